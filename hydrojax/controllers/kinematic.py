"""Chapter 4: the intrinsically passive controller for the kinematic backhoe.

Structure (4.3): ``[rho Fq; KQ Gamma^-1 Fx; Ff] = Psi(t) [q'; xv; f']`` with Psi skew, so the
controller is lossless with respect to (3.27): its supply ``-rho q'^T Fq - xv^T KQ Gamma^-1
Fx`` equals ``d/dt (1/2 f'^T Mf f')`` of the fictitious flywheel (4.2) ``Mf f'' = Ff``,
whatever Psi is.

Coordination (4.10) on the kinematic model (incompressible fluid ``x' = KQbar xv`` (4.6)-(4.7),
``FL = Fe`` (4.8), decoupled joystick ``Mq q'' = Fq + Tq`` (4.9)) with the first-order
passified valve (3.17): ``alpha Mq^-1 Fq - KQbar Fx = -D`` makes
``E'' + Lambda1 E' + Lambda0 E = 0``, where
``D = alpha Mq^-1 Tq - KQbar' xv + KQbar (Omega1 xv + Gamma FL) + Lambda1 E' + Lambda0 E``
(the thesis's (4.10) is written for the second-order spool; this is its first-order form).
``KQbar = KQ sqrt(1 - sgn(xv) FL/(As Ps))`` and ``KQbar'`` is its derivative through FL
(the sgn-dependence is piecewise constant).

Split (our reading of (4.11)). (4.10) fixes one combination of Fq and Fx; the split used
is the one of least control power ``1/2 rho Fq^T Mq^-1 Fq + 1/2 Fx^T KQ Gamma^-1 Fx``:
``lam = ((alpha^2/rho) Mq^-1 + KQbar^2 Gamma KQ^-1)^-1 D``, ``rho Fq = -alpha lam``,
``KQ Gamma^-1 Fx = KQbar lam``; like the thesis's ``phi`` it hands all the work to the
joystick as the valve's flow gain vanishes. Realised through the flywheel with
``xi = max(f', f_threshold)`` (4.12): ``rho Fq = -alpha lam f'/xi``,
``KQ Gamma^-1 Fx = KQbar lam f'/xi``, ``Ff = (alpha lam q' - KQbar lam xv)/xi`` — skew, so
passivity holds for any state, and (4.10) holds exactly while ``f' >= f_threshold``.
"""

from typing import Any

import jax
import jax.numpy as jnp

from hydrojax.numerics import linalg, smooth
from hydrojax.plant.models import actuator, joystick, valve
from hydrojax.plant.params import check_field, pytree_dataclass


@pytree_dataclass
class KinematicGains:
    """``alpha`` (m/rad), ``rho`` (W/W), ``Lambda0`` (1/s^2), ``Lambda1`` (1/s) per link,
    flywheel inertia ``Mf`` (kg m^2), threshold ``f_threshold`` (rad/s), initial flywheel
    energy ``W0`` (J, split equally over the links) and the width of the smooth max."""

    alpha: Any = 5.0 * 0.0254
    rho: Any = 12.0
    Lambda0: Any = (400.0, 400.0)
    Lambda1: Any = (40.0, 40.0)
    Mf: Any = (1.0, 1.0)
    f_threshold: Any = 1.0
    W0: Any = 200.0
    width: Any = 1e-2

    def _validate(self):
        for n in ("alpha", "rho", "f_threshold", "W0", "width"):
            check_field(self, n, low=0.0, shape=())
        for n in ("Lambda0", "Lambda1", "Mf"):
            check_field(self, n, low=0.0, shape=(2,))


def initial_flywheel_rate(g):
    """f'(0) from the initial flywheel energy W0 split over the links."""
    return jnp.sqrt(2.0 * (g.W0 / 2.0) / jnp.asarray(g.Mf))


def kinematic_flow_gain(xv, FL, v, a, sm):
    """KQbar (4.7): x' = KQbar xv for the incompressible actuator (m/(s V))."""
    AsPs = valve.supply_area(xv, a, sm) * v.Ps
    return v.KQ * smooth.sqrt_pos(AsPs - smooth.sign(xv, sm.xv) * FL, sm.force) / jnp.sqrt(AsPs)


def control(q, qd, x, xd, FL, dFL, xv, fly, Tq, est, g):
    """(Fq, Fx, Ff) of (4.3), (4.11)-(4.12); ``dFL`` the load-force rate."""
    v, a_, sm = est.valve, est.actuator, est.smoothing
    Mq = joystick.mass_matrix(q, est.joystick)
    kq, dkq = jax.jvp(lambda F: kinematic_flow_gain(xv, F, v, a_, sm), (FL,), (dFL,))
    E = g.alpha * q - x
    Ed = g.alpha * qd - xd
    D = (g.alpha * linalg.solve(Mq, Tq) - dkq * xv + kq * (v.Omega1 * xv + v.Gamma * FL)
         + g.Lambda1 * Ed + g.Lambda0 * E)
    X = (g.alpha**2 / g.rho) * linalg.inv(Mq) + jnp.diag(kq**2 * v.Gamma / v.KQ)
    lam = linalg.solve(X, D)
    xi = smooth.maximum(fly, g.f_threshold, g.width)
    r = fly / xi
    Fq = -g.alpha * lam * r / g.rho
    Fx = v.Gamma / v.KQ * kq * lam * r
    Ff = (g.alpha * lam * qd - kq * lam * xv) / xi
    return Fq, Fx, Ff


def controller_supply(qd, xv, Fq, Fx, est, g):
    """(3.27): s_c = -rho q'^T Fq - xv^T KQ Gamma^-1 Fx (W)."""
    return -g.rho * linalg.dot(qd, Fq) - jnp.sum(est.valve.KQ / est.valve.Gamma * xv * Fx)


def flywheel_storage(fly, g):
    return 0.5 * jnp.sum(jnp.asarray(g.Mf) * fly**2)


def load_force_rate(xv, FL, xd, est):
    """FL' from (3.3)-(3.4), (3.18): Delta1 FL' = KQ xv - KT FL - x'."""
    v = valve.load_velocity(xv, FL, est.valve, est.actuator, est.smoothing)
    return actuator.stiffness(est.actuator) * (v - xd)
