"""Second-order single-stage spool (3.8) with the passifying stroking law (3.9)-(3.12).

Spool ``eps xv'' = U`` (3.8). Stroking law (3.9): ``U = -B xv' - gamma FL + Fx + Fact``
with the sliding variable (3.11) ``z = xv' - (Fx - gamma FL)/B`` and feed-forward (3.10)
``Fact = eps (-mu B xv + (d_hat - g2 sgn z)/B)``, where ``d_hat`` estimates
``d/dt (Fx - gamma FL)`` and (3.12) asks ``g2 > |d_hat - d/dt(Fx - gamma FL)|``.
With exact estimates the closed loop is (3.15):
``xv' = z + (Fx - gamma FL)/B``, ``z' = -mu B xv - (B/eps) z``.

Storage decision. With (3.9)-(3.11) as printed, the storage that certifies the supply
rate (3.13) ``(KQ/gamma) Fx xv - P1 Q1 - P2 Q2`` is
``W = 1/2 (KQ/gamma) (B xv^2 + z^2/mu)``:
``dW/dt = s - KT FL^2 - (KQ B/(gamma mu eps)) z^2 - (KQ/(gamma mu B)) z (g2 sgn z - e)``,
e the estimate error. The printed (3.14) agrees with it for B = 1 (the normalisation the
first-order valve (3.17) uses); the B-weighted form is used here and tested. With a
smoothed sgn the sliding term dissipates only for ``|z|`` beyond its width; with exact
estimates (e = 0) the valve is passive for any width.
"""

import jax.numpy as jnp

from hydrojax.numerics import smooth


def sliding_variable(vv, Fx, FL, sp):
    """z of (3.11)."""
    return vv - (Fx - sp.gamma * FL) / sp.B


def stroking_force(xv, vv, Fx, FL, d_hat, sp, width=0.0):
    """U of (3.9)-(3.10); ``d_hat`` estimates d/dt (Fx - gamma FL)."""
    z = sliding_variable(vv, Fx, FL, sp)
    f_act = sp.eps * (-sp.mu * sp.B * xv + (d_hat - sp.g2 * smooth.sign(z, width)) / sp.B)
    return -sp.B * vv - sp.gamma * FL + Fx + f_act


def rates(xv, vv, U, sp):
    """(xv', vv') of (3.8)."""
    return vv, U / sp.eps


def storage(xv, vv, Fx, FL, valve_KQ, sp):
    """``1/2 (KQ/gamma) (B xv^2 + z^2/mu)`` summed over links (decision above; cf. (3.14))."""
    z = sliding_variable(vv, Fx, FL, sp)
    return 0.5 * jnp.sum(valve_KQ / sp.gamma * (sp.B * xv**2 + z**2 / sp.mu))


def supply(xv, Fx, P1, Q1, P2, Q2, valve_KQ, sp):
    """Supply rate (3.13) with the spool's gamma."""
    return jnp.sum(valve_KQ / sp.gamma * Fx * xv - P1 * Q1 - P2 * Q2)
