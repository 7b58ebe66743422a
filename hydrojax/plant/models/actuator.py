"""Single-rod hydraulic cylinder with compressible fluid (3.18)-(3.20), and the
kinematic (incompressible, massless) actuator (3.21)-(3.22).

Per link, arrays of shape (n,). Pressures are gauge pressures (tank = atmosphere = 0);
chamber volumes are constant (the thesis takes V constant, hose-dominated).

The fluid. (3.18) with a constant ``beta`` is ``C Ṗ = Q - A ẋ`` with the chamber's
capacitance ``C = V/beta``. With entrained air (``ActuatorParams.air`` > 0) the capacitance
adds the gas's: ``C(P) = V/beta + V g(u)/(n u)``, ``g(u) = air (d/u)^(1/n)``, where
``u = P + p_atm - p_cav`` is the pressure above cavitation and ``d = p_atm - p_cav`` its
value at gauge 0: the gas, a fraction ``air`` of the chamber at atmospheric pressure,
is polytropic with index n (the dilute form of the standard mixture modulus
``beta_eff = beta (1 + g) / (1 + beta g/(n u))``, equal to it to first order in g, whose
storage has a closed form). The storage generalising (3.20) is
``W = sum integral_0^P p C(p) dp``; ``dW/dt = P C Ṗ = P (Q - A ẋ)`` whatever ``C(P) > 0``,
so the actuator stays lossless with supply (3.19). As ``u -> 0`` the gas term of W grows
like ``u^(-1/n)``: a chamber fed finite energy cannot reach ``p_cav``.
"""

import jax
import jax.numpy as jnp

# the pressure above cavitation is clamped to this fraction of d where it is evaluated, so
# a constant-beta fluid (air = 0) driven below p_cav keeps finite, zero-weighted gas terms
_U_FLOOR = 1e-9


def load_force(P1, P2, act):
    """FL = A1 P1 - A2 P2 (N), the differential hydraulic force (below (3.4))."""
    return act.A1 * P1 - act.A2 * P2


def _over_cavitation(P, act):
    """(r, d): the pressure above cavitation relative to its value at gauge 0, ``u/d``
    (clamped above 0), and ``d = p_atm - p_cav`` (Pa)."""
    d = act.p_atm - act.p_cav
    return jnp.maximum((P + d) / d, _U_FLOOR), d


def capacitance_per_volume(P, act):
    """``C(P)/V`` (1/Pa): the fluid's compressibility at gauge pressure P, ``1/beta`` for
    the liquid plus ``g/(n u)`` for the entrained air (the module's docstring)."""
    r, d = _over_cavitation(P, act)
    n = act.polytropic
    return 1.0 / act.beta + act.air * jnp.exp(-(1.0 + 1.0 / n) * jnp.log(r)) / (n * d)


def bulk_modulus(P, act):
    """The effective bulk modulus ``V/C(P)`` (Pa) at gauge pressure P: ``beta`` for the
    constant-beta fluid, lower where entrained air is compressed less, 0 at cavitation."""
    return 1.0 / capacitance_per_volume(P, act)


def pressure_rates(P1, P2, Q1, Q2, xd, act):
    """(P1', P2') from (3.18) with the fluid's capacitance: ``C1(P1) P1' = Q1 - A1 xd``,
    ``C2(P2) P2' = Q2 + A2 xd``; for ``air = 0``, ``(V/beta) P' = ...`` as printed."""
    return ((Q1 - act.A1 * xd) / (act.V1 * capacitance_per_volume(P1, act)),
            (Q2 + act.A2 * xd) / (act.V2 * capacitance_per_volume(P2, act)))


def stiffness(act):
    """Hydraulic stiffness ``A1^2 beta/V1 + A2^2 beta/V2`` (N/m) of the liquid, i.e. 1/Delta_1
    of (5.5): with the flows (3.3)-(3.4), ``Delta_1 FL' = KQ xv - KT FL - xd``. This is the
    constant the controllers are designed with; the plant's at pressures P with entrained
    air is ``stiffness_at``."""
    return act.beta * (act.A1**2 / act.V1 + act.A2**2 / act.V2)


def stiffness_at(P1, P2, act):
    """The hydraulic stiffness ``A1^2/C1(P1) + A2^2/C2(P2)`` (N/m) at the chamber pressures."""
    return (act.A1**2 / (act.V1 * capacitance_per_volume(P1, act))
            + act.A2**2 / (act.V2 * capacitance_per_volume(P2, act)))


def _liquid_split(FL, act):
    c1, c2 = act.V1 / act.beta, act.V2 / act.beta
    k = stiffness(act)
    return FL * act.A1 / (c1 * k), -FL * act.A2 / (c2 * k)


def pressures_for_load(FL, act, iterations=30):
    """Chamber pressures that produce load force FL with the least stored energy (3.20).

    The fluid content ``Phi1(P1)/A1 + Phi2(P2)/A2`` (``Phi = integral_0^P C``, the volume
    compressed) is constant under (3.3)-(3.4), (3.18) (MODEL_NOTES §5, F_perp of (5.5)):
    this picks it so that the storage is least at FL, ``P1 C1(P1)/A1 = -P2 C2(P2)/A2``.
    For the constant-beta fluid that is closed-form and the storage is
    ``1/2 FL^2 / stiffness``; with entrained air it is solved by ``iterations`` Newton
    steps on P2 from the liquid's split (the rod side then stays above ``p_cav``).
    """
    P1, P2 = _liquid_split(FL, act)

    def residual(P2):
        P1 = (FL + act.A2 * P2) / act.A1
        return (P1 * act.V1 * capacitance_per_volume(P1, act) / act.A1
                + P2 * act.V2 * capacitance_per_volume(P2, act) / act.A2)

    def step(P2, _):
        f, df = jax.jvp(residual, (P2,), (jnp.ones_like(P2),))
        new = P2 - f / df
        # Newton from the liquid's split can overshoot past cavitation: stay above it
        floor = act.p_cav - act.p_atm
        return jnp.where(new > floor, new, 0.5 * (P2 + floor)), None

    P2 = jnp.where(jnp.asarray(act.air) > 0, jax.lax.scan(step, P2, None, iterations)[0], P2)
    return (FL + act.A2 * P2) / act.A1, P2


def _gas_storage_per_volume(P, act):
    """``integral_0^P p g/(n u) dp`` (J/m^3), closed form:
    ``air d [(r^m - 1)/(m n) + r^(-1/n) - 1]`` with ``m = 1 - 1/n`` (``ln r`` for n = 1)."""
    r, d = _over_cavitation(P, act)
    n = act.polytropic
    m = 1.0 - 1.0 / n
    lr = jnp.log(r)
    safe_m = jnp.where(m == 0.0, 1.0, m)
    # exp(.) - 1, not expm1: XLA CPU (jaxlib 0.10) miscompiles a batched sum of two expm1
    # of one logarithm (tests/test_fluid.py); the cancellation near P = 0 costs < 1e-13 J
    first = jnp.where(m == 0.0, lr, (jnp.exp(safe_m * lr) - 1.0) / safe_m) / n
    return act.air * d * (first + jnp.exp(-lr / n) - 1.0)


def storage(P1, P2, act):
    """(3.20) for the fluid: ``sum integral_0^P p C(p) dp`` over both chambers (J), which is
    ``1/2 sum (V1/beta P1^2 + V2/beta P2^2)`` for the constant-beta fluid."""
    liquid = 0.5 * (act.V1 / act.beta * P1**2 + act.V2 / act.beta * P2**2)
    gas = act.V1 * _gas_storage_per_volume(P1, act) + act.V2 * _gas_storage_per_volume(P2, act)
    return jnp.sum(liquid + gas)


def supply(P1, Q1, P2, Q2, FL, xd):
    """(3.19): P1 Q1 + P2 Q2 - FL xd (W), summed over links. The actuator is lossless."""
    return jnp.sum(P1 * Q1 + P2 * Q2 - FL * xd)


def kinematic_velocity(Q1, act):
    """(3.21): A1 xd = Q1 (and A2 xd = -Q2, consistent with (3.3)-(3.4))."""
    return Q1 / act.A1
