"""Critically centred 4-way valve on a single-rod cylinder (3.3)-(3.7) and the
first-order Vickers proportional valve, passified (3.16)-(3.17) and not.

All functions act per link on arrays of shape (n,) (or scalars) and broadcast.

Flow (3.3)-(3.4): ``Q1 = A1 (KQ xv - KT FL)``, ``Q2 = -A2 (KQ xv - KT FL)`` with load force
``FL = A1 P1 - A2 P2`` and shunt conductance (3.6)
``KT = KQ |xv| / (sqrt(As Ps) (sqrt(As Ps) + sqrt(As Ps - sgn(xv) FL)))``, ``As`` = A1 for
xv >= 0 and A2 otherwise (3.7). Algebraically ``KQ xv - KT FL = KQ xv sqrt(1 - sgn(xv) FL /
(As Ps))``, the orifice law (tested). ``KT >= 0`` always, so ``KT FL^2 >= 0``.

Regularisation: sgn, |.| and the As switch use ``smoothing.xv``; the square root,
undefined for ``sgn(xv) FL > As Ps`` (load beyond stall), is continued by
``smooth.sqrt_pos`` with ``smoothing.force``. Both keep ``KT >= 0`` everywhere, so the
passivity of (3.17) holds in and outside the normal operating region.
"""

import jax.numpy as jnp

from hydrojax.numerics import smooth


def supply_area(xv, act, sm):
    """As of (3.7): A1 for xv >= 0, A2 for xv < 0 (smoothed switch)."""
    return act.A2 + (act.A1 - act.A2) * smooth.step(xv, sm.xv)


def shunt_conductance(xv, FL, valve, act, sm):
    """KT(|xv|, FL) of (3.6), m/(s N)."""
    AsPs = supply_area(xv, act, sm) * valve.Ps
    a = jnp.sqrt(AsPs)
    b = smooth.sqrt_pos(AsPs - smooth.sign(xv, sm.xv) * FL, sm.force)
    return valve.KQ * smooth.abs(xv, sm.xv) / (a * (a + b))


def load_velocity(xv, FL, valve, act, sm):
    """The common factor ``KQ xv - KT FL`` of (3.3)-(3.4) (m/s): the piston velocity the
    valve meters at load FL."""
    return valve.KQ * xv - shunt_conductance(xv, FL, valve, act, sm) * FL


def flows(xv, FL, valve, act, sm):
    """(Q1, Q2) of (3.3)-(3.4), m^3/s (Q1 into the cap side, Q2 into the rod side)."""
    v = load_velocity(xv, FL, valve, act, sm)
    return act.A1 * v, -act.A2 * v


def pressure_feedback(FL, valve):
    """The passifying feedback of (3.17), ``feedback * Gamma FL`` (V/s)."""
    return valve.feedback * valve.Gamma * FL


def spool_rate(xv, Fx, FL, valve):
    """Passified Vickers valve (3.17): ``xv' = -Omega1 xv + Fx - Gamma FL`` (V/s); with
    ``valve.feedback`` < 1 only that fraction of ``Gamma FL`` is fed back (0: (3.16) with
    ``Omega12 U = Fx``, unpassified)."""
    return -valve.Omega1 * xv + Fx - pressure_feedback(FL, valve)


def spool_rate_unpassified(xv, U, valve):
    """Vickers valve without the pressure feedback (3.16 with U the plain command):
    ``xv' = -Omega1 xv + Omega12 U``. Not passive w.r.t. (3.13) (tested)."""
    return -valve.Omega1 * xv + valve.Omega12 * U


def passifying_command(Fx, FL, valve):
    """The valve command U of (3.16) that passifies the valve: Omega12 U = Fx - Gamma FL."""
    return (Fx - valve.Gamma * FL) / valve.Omega12


def storage(xv, valve):
    """Valve storage ``1/2 (KQ/Gamma) xv^2`` (J), summed over links (first-order form of
    (3.14))."""
    return 0.5 * jnp.sum(valve.KQ / valve.Gamma * xv**2)


def supply(xv, Fx, P1, Q1, P2, Q2, valve):
    """Supply rate (3.13): ``(KQ/Gamma) Fx xv - P1 Q1 - P2 Q2`` (W), summed over links.
    For the unpassified valve, Fx is ``Omega12 U``."""
    return jnp.sum(valve.KQ / valve.Gamma * Fx * xv - P1 * Q1 - P2 * Q2)


def dissipation(xv, FL, valve, act, sm):
    """``s - dW/dt`` of the passified valve: ``(KQ Omega1/Gamma) xv^2 + KT FL^2 >= 0`` (W)."""
    KT = shunt_conductance(xv, FL, valve, act, sm)
    return jnp.sum(valve.KQ * valve.Omega1 / valve.Gamma * xv**2 + KT * FL**2)
