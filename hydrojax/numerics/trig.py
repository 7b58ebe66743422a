"""Sine and cosine from multiplies and adds, so that XLA CPU vectorises them in float64.

XLA CPU lowers a float64 ``sin``/``cos`` to one scalar libm call per element (≈ 13 ns
each on the 2-core benchmark machine, at any batch size), while multiplies, adds and
``floor`` run four or eight elements per instruction. The closed loop needs sines and
cosines in every field evaluation (Table 3.2's mass matrix, gravity and tip kinematics,
(3.1)'s joystick, the operator's reference): as libm calls they were ≈ 3/4 of a batched
sweep's run time (``docs/sweep.md``, "Vectorised trigonometry").

Method: Cody–Waite reduction ``r = x − k π/2``, ``k = round(2x/π)``, with π/2 split into
four parts, the first three of 26 significant bits (each ``k · part`` exact for
``|k| < 2**27``, i.e. ``|x| < 2.1e8``); the minimax polynomials of fdlibm's
``__kernel_sin``/``__kernel_cos`` on ``|r| ≤ π/4``; the quadrant ``k mod 4``. Within 2 ulp
of libm up to ``|x| = XMAX = 1e13`` (tested); beyond it both functions return NaN rather
than what the float64 reduction would give there (``simulate``'s finiteness flag then
reports it). The model's arguments are joint angles and ``ω t`` with ``t`` in seconds.

Each result is computed once per program. XLA's fusion copies an inexpensive producer
(multiplies, adds, selects) into every kernel that reads it; the closed loop reads the
sines and cosines of its angles in ~30 kernels per field evaluation (the environment's
softplus and exponentials each start a kernel), so they were evaluated ~30 times, half of
a batched sub-step's arithmetic. Both results end in a division (by 1, or
by NaN beyond ``XMAX``), which XLA counts as expensive and does not copy
(``docs/performance.md``, "Each sine once"). The division is exact.

Derivatives are exact rules (``sin' = cos``, ``cos' = −sin``, ``jax.custom_jvp``), so nested
forward-mode derivatives (the controllers' Lie derivatives) and reverse mode use these same
two functions, not derivatives of the polynomials.
"""

import jax
import jax.numpy as jnp

# pi/2 = P1 + P2 + P3 + P4 (+ 2e-41): P1 to P3 with 26 significant bits, so k * Pi is exact
# for |k| < 2**27; P4 rounded to 53 bits
_P = (1.5707963407039642, -1.3909067675399456e-08, 6.123233932053594e-17,
      6.36831716351095e-25)
XMAX = 1e13
_TWO_OVER_PI = 6.36619772367581382433e-01
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)


def _horner(z, coefs):
    acc = coefs[-1]
    for c in reversed(coefs[:-1]):
        acc = c + z * acc
    return acc


def _kernels(r):
    """sin r, cos r for |r| <= pi/4 (fdlibm's kernels, without the reduction's tail)."""
    z = r * r
    s = r + r * z * _horner(z, _S)
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * _horner(z, _C))
    return s, c


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)`` elementwise: within 2 ulp of libm for ``|x| <= XMAX``, NaN beyond."""
    return _sincos(jnp.asarray(x, dtype=float))


@jax.jit  # traced once per shape: a closed loop calls it hundreds of times while tracing
def _sincos(x):
    k = jnp.floor(x * _TWO_OVER_PI + 0.5)
    r = x
    for part in _P:
        r = r - k * part
    s, c = _kernels(r)
    q = k - 4.0 * jnp.floor(0.25 * k)  # k mod 4, exact, in {0, 1, 2, 3}
    sin = jnp.where(q == 0.0, s, jnp.where(q == 1.0, c, jnp.where(q == 2.0, -s, -c)))
    cos = jnp.where(q == 0.0, c, jnp.where(q == 1.0, -s, jnp.where(q == 2.0, -c, s)))
    # the NaN beyond XMAX as a division by 1 (NaN there): XLA counts a division as
    # expensive and so computes each result once, in one kernel, where it would otherwise
    # copy the whole reduction and polynomial into every kernel that reads it
    one = jnp.where(jnp.abs(x) <= XMAX, 1.0, jnp.nan)
    return sin / one, cos / one


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def sin(x):
    """``sin x`` (see ``sincos``)."""
    return sincos(x)[0]


def cos(x):
    """``cos x`` (see ``sincos``)."""
    return sincos(x)[1]
