"""The decomposition (6.2)-(6.11) and the plant (6.1) as ``s' = A s + B1 u1 + B2 u2 + E
(T1, T2)``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.controllers.cascade.params import _mnp, ns
from hydrojax.numerics import linalg


def psi(N11, N21):
    """Ψ = (N11 + N21)⁻¹ N21 = (I + N21⁻¹N11)⁻¹ (6.4), derived (module docstring)."""
    xp = ns(N11, N21)
    return linalg.inv(xp.asarray(N11) + xp.asarray(N21), xp) @ xp.asarray(N21)


def decomposition(params):
    """Every matrix of (6.2)-(6.8) (with the cross dissipation ``Lc`` (6.9) omits)."""
    xp = ns(params)
    N11, N21 = xp.asarray(params.N1)[0], xp.asarray(params.N2)[0]
    L1, O1 = xp.asarray(params.L)[0], xp.asarray(params.O)[0]
    p = N11.shape[-1]
    I = xp.eye(p)
    Psi = psi(N11, N21)
    Pm = Psi - I
    return dict(
        Psi=Psi,
        Ne=Psi.T @ N11 @ Psi + Pm.T @ N21 @ Pm,  # (6.6)
        Neperp=N11 + N21,  # (6.7)
        Le=Psi.T @ L1 @ Psi + Pm.T @ O1 @ Pm,
        Leperp=L1 + O1,
        Lc=Psi.T @ L1 + Pm.T @ O1,
        T=xp.block([[I, -I], [I - Psi, Psi]]),  # (6.2): (e, e⊥) = T (x1, y1)
    )


def transformed_system(params):
    """(6.3): ``N1 ξ' = Ω1 ξ + G_T (T1, T2) + G_u (u1, u2)`` in ``ξ = (e, e⊥, x2..xm,
    y2..yn)``, with ``N1`` of (6.5) and ``Ω1 = [[A, B], [-Bᵀ, C]]`` of (6.8)-(6.11), A's
    (e, e⊥) block ``[[-Le, -Lc], [-Lcᵀ, -Le⊥]]`` (the print has zeros off the diagonal)."""
    m, n, p = _mnp(params)
    d = decomposition(params)
    Psi = d["Psi"]
    I = jnp.eye(p)
    N1s, N2s = jnp.asarray(params.N1), jnp.asarray(params.N2)
    Ls, Os = jnp.asarray(params.L), jnp.asarray(params.O)
    Ms, Ks = jnp.asarray(params.M), jnp.asarray(params.K)
    S = (m + n) * p
    bl = [d["Ne"], d["Neperp"]] + [N1s[i] for i in range(1, m)] + [N2s[j] for j in range(1, n)]
    Nb = jax.scipy.linalg.block_diag(*bl)
    Om = jnp.zeros((S, S))

    def put(Om, i, j, X):
        return Om.at[i * p:(i + 1) * p, j * p:(j + 1) * p].add(X)

    xi = {("x", k): k for k in range(2, m + 1)}  # block index of x_k (k >= 2)
    xi.update({("y", k): m + k - 1 for k in range(2, n + 1)})
    Om = put(Om, 0, 0, -d["Le"])
    Om = put(Om, 0, 1, -d["Lc"])
    Om = put(Om, 1, 0, -d["Lc"].T)
    Om = put(Om, 1, 1, -d["Leperp"])
    # x2 couples to x1 = e⊥ + Ψe, y2 to y1 = e⊥ + (Ψ - I)e
    Om = put(Om, 0, xi["x", 2], Psi.T @ Ms[0])
    Om = put(Om, 1, xi["x", 2], Ms[0])
    Om = put(Om, xi["x", 2], 0, -Ms[0].T @ Psi)
    Om = put(Om, xi["x", 2], 1, -Ms[0].T)
    if n >= 2:
        Om = put(Om, 0, xi["y", 2], (Psi.T - I) @ Ks[0])
        Om = put(Om, 1, xi["y", 2], Ks[0])
        Om = put(Om, xi["y", 2], 0, -Ks[0].T @ (Psi - I))
        Om = put(Om, xi["y", 2], 1, -Ks[0].T)
    for k in range(2, m + 1):
        Om = put(Om, xi["x", k], xi["x", k], -Ls[k - 1])
        if k < m:
            Om = put(Om, xi["x", k], xi["x", k + 1], Ms[k - 1])
            Om = put(Om, xi["x", k + 1], xi["x", k], -Ms[k - 1].T)
    for k in range(2, n + 1):
        Om = put(Om, xi["y", k], xi["y", k], -Os[k - 1])
        if k < n:
            Om = put(Om, xi["y", k], xi["y", k + 1], Ks[k - 1])
            Om = put(Om, xi["y", k + 1], xi["y", k], -Ks[k - 1].T)
    GT = jnp.zeros((S, 2 * p))
    GT = GT.at[0:p, :p].set(Psi.T).at[0:p, p:].set(Psi.T - I)
    GT = GT.at[p:2 * p, :p].set(I).at[p:2 * p, p:].set(I)
    Gu = jnp.zeros((S, 2 * p))
    Gu = Gu.at[xi["x", m] * p:(xi["x", m] + 1) * p, :p].set(I)
    if n >= 2:
        Gu = Gu.at[xi["y", n] * p:(xi["y", n] + 1) * p, p:].set(I)
    else:  # u2 acts on y1 itself: into both the e- and e⊥-rows
        Gu = Gu.at[0:p, p:].set(Psi.T - I).at[p:2 * p, p:].set(I)
    return dict(N1=Nb, Omega1=Om, GT=GT, Gu=Gu)


def to_transformed(params, s):
    """ξ = (e, e⊥, x2..xm, y2..yn) of a stacked state s = (x1..xm, y1..yn)."""
    m, n, p = _mnp(params)
    x = s[:m * p].reshape(m, p)
    y = s[m * p:].reshape(n, p)
    Psi = decomposition(params)["Psi"]
    e = x[0] - y[0]
    return jnp.concatenate([e, x[0] - Psi @ e, x[1:].ravel(), y[1:].ravel()])


# --- the plant (6.1) as s' = A s + B1 u1 + B2 u2 + E (T1, T2) ---------------------------------


def _chain_matrix(diss, cpl):
    """The tridiagonal block matrix with ``-diss[i]`` on the diagonal, ``cpl[i]`` above and
    ``-cpl[i]ᵀ`` below (k blocks of p x p), assembled without scatters."""
    xp = ns(diss, cpl)
    diss = xp.asarray(diss)
    k, p = diss.shape[0], diss.shape[-1]
    cpl = xp.asarray(cpl).reshape(k - 1, p, p)
    pad = xp.concatenate([cpl, xp.zeros((1, p, p))])
    up = np.eye(k, k=1)
    Om = (-xp.einsum("ij,jab->iajb", np.eye(k), diss)
          + xp.einsum("ij,iab->iajb", up, pad)
          - xp.einsum("ij,jab->iajb", up.T, xp.swapaxes(pad, -1, -2)))
    return Om.reshape(k * p, k * p)


def _block_diag(blocks):
    xp = ns(blocks)
    blocks = xp.asarray(blocks)
    k, p = blocks.shape[0], blocks.shape[-1]
    return xp.einsum("ij,jab->iajb", np.eye(k), blocks).reshape(k * p, k * p)


def plant_matrices(params):
    """``A = N⁻¹Ω``, ``B1``, ``B2``, ``E`` of (6.1) in the stacked state (x1..xm, y1..yn),
    and ``N``, ``Ω`` themselves."""
    xp = ns(params)
    m, n, p = _mnp(params)
    S = (m + n) * p
    N = _block_diag(xp.concatenate([xp.asarray(params.N1), xp.asarray(params.N2)]))
    Ninv = _block_diag(linalg.inv(xp.concatenate([xp.asarray(params.N1),
                                                   xp.asarray(params.N2)]), xp))
    Z = xp.zeros((m * p, n * p))
    Om = xp.block([[_chain_matrix(params.L, params.M), Z],
                    [Z.T, _chain_matrix(params.O, params.K)]])
    I = np.eye(p)
    Bu1 = np.zeros((S, p))
    Bu1[(m - 1) * p:m * p] = I
    Bu2 = np.zeros((S, p))
    Bu2[(m + n - 1) * p:] = I
    ET = np.zeros((S, 2 * p))
    ET[0:p, :p] = I
    ET[m * p:(m + 1) * p, p:] = I
    return dict(N=N, Omega=Om, A=Ninv @ Om, B1=Ninv @ Bu1, B2=Ninv @ Bu2, E=Ninv @ ET)


def _tridiag(diss, cpl, p):
    xp = ns(diss, cpl)
    return _chain_matrix(xp.stack(diss), xp.stack(cpl) if cpl else xp.zeros((0, p, p)))
