"""Rigid-body (Euler-Lagrange) structure shared by the joystick (3.1) and backhoe (3.23).

For ``M(q) qdd + C(q, qd) qd = tau`` the Christoffel choice
``C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i`` makes ``Mdot - 2C``
skew-symmetric (Spong and Vidyasagar, 1989), which is what the kinetic-energy storage
(3.2)/(3.24) needs: ``d/dt (1/2 qd^T M qd) = qd^T tau``. It is derived here from any
mass-matrix function by forward-mode automatic differentiation, so no hand-typed
Coriolis entry can disagree with its mass matrix.
"""

import jax
import jax.numpy as jnp

from hydrojax.numerics import linalg


def coriolis_matrix(mass_matrix, q, qd):
    """Christoffel-symbol C(q, qd) of ``mass_matrix(q)`` (n x n)."""
    dM = jax.jacfwd(mass_matrix)(q)  # dM[k, j, i] = dM_kj / dq_i
    term = dM + jnp.swapaxes(dM, 1, 2) - jnp.transpose(dM, (2, 1, 0))
    return 0.5 * jnp.sum(term * qd, axis=-1)  # term[k, j, i] qd[i]


def christoffel(dM, qd):
    """The same C from the partials as nested tuples, ``dM[i][k][j] = dM_kj/dq_i``, and
    qd as a tuple: scalar arithmetic only (the closed-form models' fast path)."""
    n = len(qd)
    return tuple(tuple(sum(0.5 * (dM[i][k][j] + dM[j][k][i] - dM[k][i][j]) * qd[i]
                           for i in range(n)) for j in range(n)) for k in range(n))


def mass_matrix_rate(mass_matrix, q, qd):
    """dM/dt = (dM/dq) qd along the motion."""
    return jax.jvp(mass_matrix, (q,), (qd,))[1]


def kinetic_energy(mass_matrix, q, qd):
    return 0.5 * linalg.quad(qd, mass_matrix(q), qd)
