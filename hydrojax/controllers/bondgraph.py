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

from typing import Any

import jax
import jax.numpy as jnp

from hydrojax import linalg, smooth
from hydrojax.linalg import T, mm, mv
from hydrojax.models import actuator, backhoe, joystick, valve
from hydrojax.params import check_field, pytree_dataclass


@pytree_dataclass
class BondgraphGains:
    """``alpha`` (m/rad), ``rho`` (W/W), coordination stiffness ``KE`` (N/m) and damping
    ``BE`` (N s/m) per link (diagonal), robust gains ``ge`` (N, on E') and ``gx`` (W/V, in
    units of KQ Gamma^-1 Fx, on z), extra locked-system dissipation ``Kz`` (m/(s N)) on
    z1 (0 = the thesis's locked systems; a design freedom of (5.15)/(5.27)), and the
    smooth-sign ``width``.

    Default KE, BE: placed for the calibrated plant at the demo pose and rho = 12 (diag ME
    = 65 kg stick, 7.5 kg bucket) as ``KE = ME_ii w^2``, ``BE = 2 zeta ME_ii w`` with
    w = 100 rad/s, zeta = 0.75. ME's off-diagonal term (11 kg) moves the poles of (5.13)
    ``ME E'' + BE E' + KE E = 0`` to -203, -100 and -49 +- 65j rad/s: the fastest at
    32 Hz, below the ~60 Hz hydraulic modes and far below the 1 kHz sample rate. ME scales
    with rho (6.3 / 0.7 kg at rho = 1), so at rho = 1 the same gains put a pole at
    -3300 rad/s, past the sampled law's Nyquist frequency (pi/T = 3142 rad/s): re-place
    them for small rho (tested: ``test_default_coordination_gains_place_the_poles``).
    """

    alpha: Any = 5.0 * 0.0254
    rho: Any = 12.0
    KE: Any = (6.5e5, 7.5e4)
    BE: Any = (9.8e3, 1.1e3)
    ge: Any = (0.0, 0.0)
    gx: Any = (0.0, 0.0)
    Kz: Any = (0.0, 0.0)
    width: Any = 1e-3

    def _validate(self):
        check_field(self, "alpha", low=0.0, shape=())
        check_field(self, "rho", low=0.0, shape=())
        for n in ("KE", "BE"):
            check_field(self, n, low=0.0, shape=(2,))
        for n in ("ge", "gx", "Kz"):
            check_field(self, n, low=0.0, strict=False, shape=(2,))
        check_field(self, "width", low=0.0, shape=())


def psi_matrix(Mq, Mx, alpha, rho):
    """Psi = alpha (rho Mx^-1 Mq + alpha^2 I)^-1 (5.3), corrected (see module doc)."""
    n = Mq.shape[0]
    return alpha * linalg.inv(rho * mm(linalg.inv(Mx), Mq) + alpha**2 * jnp.eye(n))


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
    ME = rho * mm(mm(T(Psi), Mq), Psi) + mm(mm(T(A), Mx), A)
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
    inner = (mv(dec["CEL"], dec["qLd"]) - mv(a * T(dec["Psi"]) - jnp.eye(2), FL)
             - g.KE * E - g.BE * Ed - g.ge * smooth.sign(Ed, g.width))
    return -TE + mv(dec["PsiinvT"], inner) / rho


def locked_disturbance(q, qd, x, xd, FL, Fq, est, g, dec=None):
    """D = rho Fq + (alpha I - Psi^-T) FL - CLE E' (the qL' row's extra force)."""
    dec = decomposition(q, qd, x, xd, est, g) if dec is None else dec
    return (g.rho * Fq + mv(g.alpha * jnp.eye(2) - dec["PsiinvT"], FL)
            - mv(dec["CLE"], dec["Ed"]))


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
