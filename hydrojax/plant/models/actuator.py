"""Single-rod hydraulic cylinder with compressible fluid (3.18)-(3.20), and the
kinematic (incompressible, massless) actuator (3.21)-(3.22).

Per link, arrays of shape (n,). Pressures are gauge pressures (tank = 0); cavitation
and chamber-volume change are not modelled (the thesis takes V constant, hose-dominated).
"""

import jax.numpy as jnp


def load_force(P1, P2, act):
    """FL = A1 P1 - A2 P2 (N), the differential hydraulic force (below (3.4))."""
    return act.A1 * P1 - act.A2 * P2


def pressure_rates(Q1, Q2, xd, act):
    """(P1', P2') from (3.18): (V1/beta) P1' = Q1 - A1 xd, (V2/beta) P2' = Q2 + A2 xd."""
    return act.beta / act.V1 * (Q1 - act.A1 * xd), act.beta / act.V2 * (Q2 + act.A2 * xd)


def stiffness(act):
    """Hydraulic stiffness ``A1^2 beta/V1 + A2^2 beta/V2`` (N/m), i.e. 1/Delta_1 of (5.5):
    with the flows (3.3)-(3.4), ``Delta_1 FL' = KQ xv - KT FL - xd``."""
    return act.beta * (act.A1**2 / act.V1 + act.A2**2 / act.V2)


def pressures_for_load(FL, act):
    """Chamber pressures that produce load force FL with the least stored energy (3.20).

    The combination of P1, P2 orthogonal to FL (in the metric V/beta) is constant under
    (3.3)-(3.4), (3.18) (MODEL_NOTES §5, F_perp of (5.5)); this picks it to be 0, so the
    actuator storage is ``1/2 FL^2 / stiffness``.
    """
    c1, c2 = act.V1 / act.beta, act.V2 / act.beta
    k = stiffness(act)
    return FL * act.A1 / (c1 * k), -FL * act.A2 / (c2 * k)


def storage(P1, P2, act):
    """(3.20): 1/2 sum (V1/beta P1^2 + V2/beta P2^2) (J)."""
    return 0.5 * jnp.sum(act.V1 / act.beta * P1**2 + act.V2 / act.beta * P2**2)


def supply(P1, Q1, P2, Q2, FL, xd):
    """(3.19): P1 Q1 + P2 Q2 - FL xd (W), summed over links. The actuator is lossless."""
    return jnp.sum(P1 * Q1 + P2 * Q2 - FL * xd)


def kinematic_velocity(Q1, act):
    """(3.21): A1 xd = Q1 (and A2 xd = -Q2, consistent with (3.3)-(3.4))."""
    return Q1 / act.A1
