"""Chapter 5: passive teleoperation of the dynamic backhoe designed with bond graphs.

Decomposition (5.2)-(5.5). With ``E = alpha q - x`` and
``Psi = alpha (rho Mx^-1 Mq + alpha^2 I)^-1`` (MODEL_NOTES §5: the print's
``(rho Mq Mx^-1 + alpha^2 I)^-1`` is its transpose; this one makes the kinetic energy
split, tested), ``q' = qL' + Psi E'`` and ``x' = alpha qL' + (alpha Psi - I) E'``. With
``T = [[Psi, I], [alpha Psi - I, alpha I]]`` the mechanical part becomes block diagonal:
``ME = rho Psi^T Mq Psi + (alpha Psi^T - I) Mx (alpha Psi - I)``,
``ML = rho Mq + alpha^2 Mx``, and ``T^T C T`` gives
``CE = rho Psi^T Cq Psi + (alpha Psi^T - I) Cx (alpha Psi - I)``,
``CEL = rho Psi^T Cq + alpha (alpha Psi^T - I) Cx``, ``CL = rho Cq + alpha^2 Cx``,
``CLE = rho Cq Psi + alpha Cx (alpha Psi - I) + ML Psi'`` (the Psi' term comes from T' and
lands only in the qL' row, because ``Psi^T ML = alpha Mx``). ``ME' - 2CE`` and
``ML' - 2CL`` are skew and ``CEL = -CLE^T`` (tested).

Ports. ``rho q'^T Tq - x'^T Fe = qL'^T (rho Tq - alpha Fe) + rho E'^T Psi^T TE`` with
``TE = Tq - rho^-1 (alpha I - Psi^-T) Fe``. Fe here is everything the backhoe pushes
against besides FL: environment, gravity and friction (the thesis's Fe, (3.23)). With
alpha != 1 the locked port force is ``rho Tq - alpha Fe`` (the print drops the alpha).

Coordination (5.12)/(5.39): ``Fq = -TE + (Psi^-T/rho)[CEL qL' - (alpha Psi^T - I) FL - KE E
- BE E' - ge s(E')]`` gives (5.13) ``ME E'' + CE E' = -BE E' - KE E`` (ge = 0, perfect model).
The qL' row becomes ``ML qL'' = -CL qL' + Psi^-T FL + D + (rho Tq - alpha Fe)`` with
``D = rho Fq + (alpha I - Psi^-T) FL - CLE E'`` (= the notes' D for (5.12); FL cancels).

Locked systems. ``z1 = FL + Psi^T D``; 4th order (5.16):
``KQ z2 = KQ xv + (Psi^-1 - alpha I) qL' + KT Psi^T D + Delta1 d/dt(Psi^T D) + (I - alpha Psi)E'``
so that (5.20) ``ML qL'' = -CL qL' + Psi^-T z1 + (rho Tq - alpha Fe)``,
``Delta1 z1' = -Psi^-1 qL' - KT z1 + KQ z2``, ``KQ Gamma^-1 z2' = -KQ z1 - Omega1bar z2``
(skew coupling: the z1 row carries ``-Psi^-1``). 2nd order (5.28): ``KQ z3 = KQ xv - alpha
qL' + KT Psi^T D + Delta1 d/dt(Psi^T D) + (I - alpha Psi)E'``, with the same z-rows but no
qL' coupling, so ``(z1, z3) -> 0`` and the locked system tends to (5.33)
``ML qL'' + CL qL' = rho Tq - alpha Fe``. The print omits the ``(I - alpha Psi)E'`` forcing
(zero once coordinated); it is kept here.

Valve law (5.18)-(5.19), (5.30). Writing ``z = xv + w``, the z-row asks
``z' = -Gamma z1 - Omega1 z``. ``w`` contains ``KT(xv, FL)``, so ``w'`` contains ``xv'`` and
hence Fx: ``w' = w'_0 + B Fx`` with ``B = dw/dxv``. Fx solves the linear equation
``(I + B) Fx = -Gamma (z1 - FL) - Omega1 w - w'_0 - Gamma KQ^-1 gx s(z)`` (the last term
is the robustifying term of (5.51)/(5.68), 0 for the perfect model);
``min |1 + eig(B)|`` is reported as ``solve_margin``.

Derivatives. ``d/dt (Psi^T D)`` and ``w'_0`` are Lie derivatives along the true closed
loop (what a perfect differentiator of the measured signals returns), computed with
``jax.jvp`` in ``hydrojax.teleop``; the
sampled-data alternative (filtered finite differences at the loop rate) is in
``hydrojax.teleop``. The imperfect-model controller is the same law evaluated with an
estimated parameter pytree (``estimate``), plus the robust terms ``ge s(E')`` and
``gx s(z)`` with smooth signs of width ``width`` ("nearly passive", (5.58)).
"""

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from hydrojax.numerics import linalg, smooth
from hydrojax.numerics.integrate import SAMPLE_DT
from hydrojax.numerics.linalg import T, mm, mv
from hydrojax.plant.models import actuator, backhoe, joystick, valve
from hydrojax.plant.params import check_field, pytree_dataclass

#: the fastest coordination pole the placement allows (rad/s): a tenth of the Nyquist
#: frequency of the 1 kHz sampled law, where its hold adds ~9 degrees of lag
W_MAX = 0.1 * math.pi / SAMPLE_DT


@pytree_dataclass
class BondgraphGains:
    """``alpha`` (m/rad), ``rho`` (W/W), coordination stiffness ``KE`` (N/m) and damping
    ``BE`` (N s/m) per link (diagonal), robust gains ``ge`` (N, on E') and ``gx`` (W/V, in
    units of KQ Gamma^-1 Fx, on z), extra locked-system dissipation ``Kz`` (m/(s N)) on
    z1 (0 = the thesis's locked systems; a design freedom of (5.15)/(5.27)), and the
    smooth-sign ``width``.

    ``KE``, ``BE`` left as None (the default) are placed from the controller's plant
    estimate (``coordination_gains``): the coordination error dynamics (5.13)
    ``ME E'' + BE E' + KE E = 0`` get the natural frequency ``wE`` (rad/s) and damping
    ratio ``zetaE`` on ME's diagonal at the strokes ``pose`` (m), with ``wE`` lowered so
    that the fastest pole, moved by ME's off-diagonal coupling, stays below ``w_max``
    (rad/s; default ``W_MAX``, a tenth of the 1 kHz law's Nyquist frequency). ME grows
    with rho, so the gains follow rho and the plant; docs/teleoperation.md ("Coordination
    gains") states the rule. Given values are used as they are.
    """

    alpha: Any = 5.0 * 0.0254
    rho: Any = 12.0
    KE: Any = None
    BE: Any = None
    ge: Any = (0.0, 0.0)
    gx: Any = (0.0, 0.0)
    Kz: Any = (0.0, 0.0)
    width: Any = 1e-3
    wE: Any = 100.0
    zetaE: Any = 0.75
    w_max: Any = W_MAX
    pose: Any = (5.0 * 0.0254, 3.0 * 0.0254)

    _optional = ("KE", "BE")

    def _validate(self):
        check_field(self, "alpha", low=0.0, shape=())
        check_field(self, "rho", low=0.0, shape=())
        for n in ("KE", "BE"):
            if getattr(self, n) is not None:
                check_field(self, n, low=0.0, shape=(2,))
        for n in ("ge", "gx", "Kz"):
            check_field(self, n, low=0.0, strict=False, shape=(2,))
        for n in ("width", "wE", "zetaE", "w_max"):
            check_field(self, n, low=0.0, shape=())
        check_field(self, "pose", shape=(2,))


def psi_matrix(Mq, Mx, alpha, rho):
    """Psi = alpha (rho Mx^-1 Mq + alpha^2 I)^-1 (5.3), corrected (see module doc)."""
    n = Mq.shape[0]
    return alpha * linalg.inv(rho * mm(linalg.inv(Mx), Mq) + alpha**2 * jnp.eye(n))


def coordination_inertia(Mq, Mx, Psi, alpha, rho):
    """ME = rho Psi^T Mq Psi + (alpha Psi^T - I) Mx (alpha Psi - I) (5.5)."""
    A = alpha * Psi - jnp.eye(Psi.shape[0])
    return rho * mm(mm(T(Psi), Mq), Psi) + mm(mm(T(A), Mx), A)


def coordination_gains(est, g):
    """``(KE, BE)`` of (5.12)-(5.13): the given ones, or those placed from the estimate's
    ME(rho) at the strokes ``g.pose`` (``BondgraphGains``). With ``D = diag(ME)`` and
    ``KE = w^2 D``, ``BE = 2 zetaE w D``, the modes of (5.13) are
    ``s^2 + 2 zetaE w lam s + w^2 lam = 0`` for the eigenvalues ``lam`` of ``ME^-1 D``, the
    largest ``1/(1 - |k|)`` with ``k = ME12/sqrt(ME11 ME22)``; ``w = min(wE, w_max/f)``
    where ``f w`` is that mode's fastest pole. Traceable (rho and the plant may be
    batched)."""
    if g.KE is not None and g.BE is not None:
        return g.KE, g.BE
    x = jnp.asarray(g.pose, dtype=float)
    q = x / g.alpha
    Mq = joystick.mass_matrix(q, est.joystick)
    Mx = backhoe.mass_matrix(x, est.backhoe)
    ME = coordination_inertia(Mq, Mx, psi_matrix(Mq, Mx, g.alpha, g.rho), g.alpha, g.rho)
    D = jnp.diagonal(ME)
    k = jnp.abs(ME[0, 1]) / jnp.sqrt(D[0] * D[1])
    lam = 1.0 / (1.0 - k)
    zeta = jnp.asarray(g.zetaE)
    over = lam * zeta**2 >= 1.0
    root = jnp.sqrt(jnp.where(over, lam**2 * zeta**2 - lam, 1.0))
    f = jnp.where(over, lam * zeta + root, jnp.sqrt(lam))
    w = jnp.minimum(g.wE, g.w_max / f)
    KE = w**2 * D if g.KE is None else g.KE
    BE = 2.0 * zeta * w * D if g.BE is None else g.BE
    return KE, BE


def fastest_pole(est, g):
    """The fastest pole (rad/s) of the coordination error dynamics (5.13)
    ``ME E'' + BE E' + KE E = 0`` at the strokes ``g.pose``, with the gains the law uses
    (``coordination_gains``): the largest ``|eig|`` of ``[[0, I], [-ME^-1 KE, -ME^-1 BE]]``."""
    x = jnp.asarray(g.pose, dtype=float)
    q = x / g.alpha
    Mq = joystick.mass_matrix(q, est.joystick)
    Mx = backhoe.mass_matrix(x, est.backhoe)
    ME = coordination_inertia(Mq, Mx, psi_matrix(Mq, Mx, g.alpha, g.rho), g.alpha, g.rho)
    KE, BE = coordination_gains(est, g)
    Mi = linalg.inv(ME)
    A = jnp.block([[jnp.zeros((2, 2)), jnp.eye(2)],
                   [-Mi * jnp.asarray(KE)[None, :], -Mi * jnp.asarray(BE)[None, :]]])
    return jnp.max(jnp.abs(jnp.linalg.eigvals(A)))


def feasible_gains(g, est):
    """``(gains, note)``: gains whose coordination poles the sampled law can hold. Placed
    gains (``KE``, ``BE`` None) are feasible by construction (``coordination_gains``) and
    come back unchanged with ``note`` None. Given ones whose fastest pole (``fastest_pole``)
    is above ``g.w_max`` fall back to ``KE f^2``, ``BE f`` with ``f = w_max / pole``, which
    scales every pole by ``f`` and keeps the damping ratios; ``note`` says so, with both
    values. Concrete gains only (a setup being built, not a traced sweep point)."""
    if g.KE is None and g.BE is None:
        return g, None
    pole = float(fastest_pole(est, g))
    if not pole > float(g.w_max):
        return g, None
    f = float(g.w_max) / pole
    KE, BE = coordination_gains(est, g)
    new = dataclasses.replace(g, KE=jnp.asarray(KE) * f**2, BE=jnp.asarray(BE) * f)
    note = (f"BondgraphGains: the given KE, BE put a coordination pole at {pole:.4g} rad/s, "
            f"above w_max = {float(g.w_max):.4g} rad/s (a tenth of the 1 kHz law's Nyquist "
            f"frequency), where the held law loses stability; using KE = "
            f"{jnp.asarray(new.KE).tolist()} N/m, BE = {jnp.asarray(new.BE).tolist()} N s/m "
            f"(every pole scaled by {f:.3g}). Set w_max to keep the given gains")
    return new, note


def place(g, est):
    """``g`` with the placed ``KE``, ``BE`` written in (concrete values, for a sweep axis
    that moves one of them)."""
    KE, BE = coordination_gains(est, g)
    return dataclasses.replace(g, KE=jnp.asarray(KE), BE=jnp.asarray(BE))


def decomposition(q, qd, x, xd, est, g):
    """Every matrix of (5.5) at the state, with the controller's parameter estimates."""
    a, rho = g.alpha, g.rho
    I = jnp.eye(2)

    def psi_of(q, x):
        return psi_matrix(joystick.mass_matrix(q, est.joystick),
                          backhoe.mass_matrix(x, est.backhoe), a, rho)

    Mq = joystick.mass_matrix(q, est.joystick)
    Mx = backhoe.mass_matrix(x, est.backhoe)
    Cq = joystick.coriolis_matrix(q, qd, est.joystick)
    Cx = backhoe.coriolis_matrix(x, xd, est.backhoe)
    Psi, Psid = jax.jvp(psi_of, (q, x), (qd, xd))
    ML = rho * Mq + a**2 * Mx
    A = a * Psi - I
    ME = coordination_inertia(Mq, Mx, Psi, a, rho)
    PsiinvT = T(linalg.inv(Psi))
    Ed = a * qd - xd
    qLd = qd - mv(Psi, Ed)
    return dict(
        Psi=Psi, Psid=Psid, PsiinvT=PsiinvT, Mq=Mq, Mx=Mx, ME=ME, ML=ML,
        CE=rho * mm(mm(T(Psi), Cq), Psi) + mm(mm(T(A), Cx), A),
        CEL=rho * mm(T(Psi), Cq) + a * mm(T(A), Cx),
        CL=rho * Cq + a**2 * Cx,
        CLE=rho * mm(Cq, Psi) + a * mm(Cx, A) + mm(ML, Psid),
        Ed=Ed, qLd=qLd,
    )


def load_force_total(x, xd, Fe_env, est):
    """The thesis's Fe: environment + gravity - friction (force the backhoe pushes on)."""
    return (Fe_env + backhoe.gravity(x, est.backhoe)
            - backhoe.friction(xd, est.backhoe, est.smoothing))


def coordination_torque(q, qd, x, xd, FL, Tq, Fe_env, est, g, dec=None):
    """Joystick torque Fq of (5.12) (perfect model) / (5.39) (robust term ge s(E'))."""
    dec = decomposition(q, qd, x, xd, est, g) if dec is None else dec
    a, rho = g.alpha, g.rho
    Fe = load_force_total(x, xd, Fe_env, est)
    E = a * q - x
    TE = Tq - mv(a * jnp.eye(2) - dec["PsiinvT"], Fe) / rho
    Ed = dec["Ed"]
    KE, BE = coordination_gains(est, g)
    inner = (mv(dec["CEL"], dec["qLd"]) - mv(a * T(dec["Psi"]) - jnp.eye(2), FL)
             - KE * E - BE * Ed - g.ge * smooth.sign(Ed, g.width))
    return -TE + mv(dec["PsiinvT"], inner) / rho


def locked_disturbance(q, qd, x, xd, FL, Fq, est, g, dec=None):
    """D = rho Fq + (alpha I - Psi^-T) FL - CLE E' (the qL' row's extra force)."""
    dec = decomposition(q, qd, x, xd, est, g) if dec is None else dec
    return (g.rho * Fq + mv(g.alpha * jnp.eye(2) - dec["PsiinvT"], FL)
            - mv(dec["CLE"], dec["Ed"]))


def design_storage(dec, z1, z, E, est, g):
    """The locked-system design's storages (J): ``locked``, ``W_locked`` of (5.23)
    ``1/2 qL'^T ML qL' + 1/2 Delta1 |z1|^2 + 1/2 (KQ/Gamma) |z|^2`` (z = z2 of the 4th-order,
    z3 of the 2nd-order system), and ``coordination``, ``V`` of (5.25) with eps1 = 0,
    ``1/2 E'^T ME E' + 1/2 E^T KE E``; with the controller's estimates ``est``."""
    delta1 = 1.0 / actuator.stiffness(est.actuator)
    locked = (0.5 * linalg.quad(dec["qLd"], dec["ML"], dec["qLd"])
              + 0.5 * jnp.sum(delta1 * z1**2)
              + 0.5 * jnp.sum(est.valve.KQ / est.valve.Gamma * z**2))
    coordination = (0.5 * linalg.quad(dec["Ed"], dec["ME"], dec["Ed"])
                    + 0.5 * jnp.sum(coordination_gains(est, g)[0] * E**2))
    return {"locked": locked, "coordination": coordination}


def locked_supply(dec, Tq, Fe_tot, g):
    """The locked system's supply rate (5.10) ``qL'^T (rho Tq - alpha Fe)`` (W), Fe the
    thesis's (environment + gravity - friction, ``load_force_total``)."""
    return linalg.dot(dec["qLd"], g.rho * Tq - g.alpha * Fe_tot)


def w_signal(order, dec, xv, FL, gD, dgD, est, g):
    """w = z - xv of the 4th (5.16) or 2nd (5.28) order locked system (V), for the desired
    z1 row ``Delta1 z1' = [-Psi^-1 qL'] - (KT + Kz) z1 + KQ z``."""
    v, a_ = est.valve, est.actuator
    KT = valve.shunt_conductance(xv, FL, v, a_, est.smoothing)
    delta1 = 1.0 / actuator.stiffness(a_)
    I = jnp.eye(2)
    if order == 4:
        coupling = mv(linalg.inv(dec["Psi"]) - g.alpha * I, dec["qLd"])
    else:
        coupling = -g.alpha * dec["qLd"]
    return (coupling + KT * gD + g.Kz * (FL + gD) + delta1 * dgD
            + mv(I - g.alpha * dec["Psi"], dec["Ed"])) / v.KQ
