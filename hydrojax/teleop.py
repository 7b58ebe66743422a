"""The closed-loop teleoperator: joystick (3.1) + controller (ch. 4 or 5) + passified
valves (3.17) + compressible actuators (3.18) + boom-locked backhoe (3.23) + the digging
environment and operator (``hydrojax.plant.environment``), as one pure vector field, and
``simulate`` returning the trajectory logged at the 1 kHz sample rate.

Controllers (``Controller.kind``, one row each of ``LAWS``): ``kinematic`` (ch. 4),
``locked4`` (4th-order locked system, (5.16)-(5.22)), ``locked2`` (2nd-order,
(5.28)-(5.35)). ``model="perfect"`` uses the
true parameters in the controller; ``model="imperfect"`` uses ``estimate`` (its own
pytree, so mismatch can be swept) and the robust terms. ``derivative="exact"`` takes the
time derivatives of the controller's signals as Lie derivatives along the true closed loop
(a perfect differentiator of the measured signals; the formulas use the estimates);
``sampled=True`` (the default, chapter 7 as the rig ran it) runs every law as a
sampled-data controller at the 1 kHz sample rate, its outputs (Fq, Fx and the kinematic
controller's flywheel torque) held over the sample, as the xPC target did;
``sampled=False`` evaluates them at every integrator stage (the continuous-time design of
the theorems, for verification; many times the cost: ``docs/performance.md``, "The
continuous-time law"). ``passivation`` says how the sampled law is made passive as
implemented (``hydrojax.controllers.passivation``: ``"tank"``, the default, a midpoint
hold plus an energy tank; None, the thesis's plain hold); its state rides in the sample
loop's controller state and the tank is logged in ``Trajectory.log["tank"]``.
``load`` (kinematic controller only): ``"model"`` designs on the kinematic model's FL = Fe
(4.8), ``"measured"`` feeds it the FL of the pressures.
``derivative="fd"`` replaces the exact Lie derivatives by first-order-filtered backward
differences (time constant ``fd_tau``), as a real-time implementation would.

State ``TeleopState(q, qd, slave, fly, ledger, op, boom)``: ``fly`` is the kinematic
controller's flywheel rate (unused otherwise); ``op`` the operator's integrated tracking
error (``environment.Operator``); ``boom`` the flexible boom's ``(eta, eta', eta_n)`` when
``Params.boom`` is set (``hydrojax.plant.models.boom``; None for the rigid boom), and the
arm's, environment's and ledger's terms then include the boom's coordinate;
``ledger`` integrates, in the same scan as the dynamics,
the powers named in ``LEDGER``: every supply rate of the thesis (ports (3.25)/(5.26),
locked (5.10), controller (3.27), joystick, valve (3.13), actuator (3.19), backhoe (3.24)),
the dissipation of each lossy element, and the energy in through each port
(``hydrojax.passivity.ledger`` turns them into an energy ledger).
"""

import dataclasses
import functools
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from hydrojax.controllers import bondgraph, kinematic
from hydrojax.controllers import passivation as passivation_
from hydrojax.numerics import (
    adaptive,
    integrate,
    linalg,
    paths,
    rk4,
    runtime,
    smooth,
    soa,
    solvers,
)
from hydrojax.numerics import adjoint as adjoint_
from hydrojax.plant import environment
from hydrojax.plant import rig as rig_
from hydrojax.plant.models import actuator, backhoe, boom, joystick, slave, valve
from hydrojax.plant.params import Params, default_params, pytree_dataclass

LEDGER = (
    "operator",           # rho q'^T Tq: scaled operator power into the teleoperator (3.25)
    "environment",        # x'^T Fe: power delivered to the environment (Fe: soil/box/forcing)
    "controller_supply",  # (3.27), power into the controller
    "locked_supply",      # (5.10) qL'^T (rho Tq - alpha Fe_tot)
    "teleop_supply",      # (5.26) rho q'^T Tq - x'^T Fe_tot (the thesis's Fe)
    "joystick_supply",    # rho q'^T (Fq + Tq) (below (3.1), rho-weighted)
    "valve_supply",       # (3.13)
    "actuator_supply",    # (3.19)
    "backhoe_supply",     # (3.24) x'^T (FL - Fe)
    "valve_dissipation",  # Omega1 and shunt KT losses, >= 0
    "friction_dissipation",     # -x'^T Ff >= 0
    "environment_dissipation",  # p'^T C p' >= 0 in the soil and box
    "operator_in",        # max(rho q'^T Tq, 0): energy in through the operator port
    "environment_in",     # max(-x'^T Fe, 0): energy in through the environment port
)


class TeleopState(NamedTuple):
    q: jax.Array
    qd: jax.Array
    slave: slave.SlaveState
    fly: jax.Array
    ledger: jax.Array
    op: jax.Array  # the operator's integrated tracking error (environment.Operator.K_i)
    boom: Any = None  # (eta, eta', eta_n) of a flexible boom (Params.boom; models/boom.py)


# the ledger only integrates powers: neither the field nor the controllers read it, so the
# discrete adjoint drops it when a loss does not use it (adjoint.Config.unread) and the
# sample loop carries it apart from the packed state (rk4.Packing)
UNREAD = TeleopState(False, False, slave.SlaveState(False, False, False, False, False), False,
                     True, False)


def unread(X0):
    """``UNREAD`` shaped like the state ``X0`` (with a flexible boom's state, read)."""
    return UNREAD if X0.boom is None else UNREAD._replace(boom=False)


@pytree_dataclass
class Scenario:
    """The task: operator model, soil/obstacle environment and an optional extra forcing
    (``environment.Forcing``: the adversary's torques and forces)."""

    operator: environment.Operator
    soil: environment.Soil
    forcing: environment.Forcing = dataclasses.field(default_factory=environment.Forcing)


def digging() -> Scenario:
    """Chapter 7's digging task as the experiments run it: ``environment.Operator()`` (a
    stiff operator, 20 N m/rad, whose integral action reaches the box with every
    controller) and ``environment.Soil()``."""
    return Scenario(operator=environment.Operator(), soil=environment.Soil())


def human_arm() -> Scenario:
    """The digging task with the operator a human arm holding the joystick
    (``environment.human_arm_operator``: 5 N m/rad, 0.2 N m s/rad) and the same soil."""
    return Scenario(operator=environment.human_arm_operator(), soil=environment.Soil())


#: The named tasks (``scenario``, ``hydrojax simulate --scenario``).
SCENARIOS = {"digging": digging, "human-arm": human_arm}


def scenario(name: str) -> Scenario:
    """The named task of ``SCENARIOS``; ``ValueError`` for another name."""
    if name not in SCENARIOS:
        raise ValueError(f"scenario: expected one of {tuple(SCENARIOS)}, got {name!r}")
    return SCENARIOS[name]()


def ports_scenario(Tq=(0.0, 0.0), Fe=(0.0, 0.0)) -> Scenario:
    """The teleoperator with its two ports open: operator impedance and soil off, Tq (N m)
    and Fe (N) entering as the forcing's biases (certificates, linearisation)."""
    f = dataclasses.replace(environment.Forcing.band_limited([]), Tq_bias=jnp.asarray(Tq),
                            Fe_bias=jnp.asarray(Fe))
    return Scenario(environment.Operator(K_h=(0.0, 0.0), B_h=(0.0, 0.0), K_i=(0.0, 0.0)),
                    environment.Soil(k=0.0, c=0.0, k_box=0.0, c_box=0.0), f)


@dataclasses.dataclass(frozen=True)
class Controller:
    """Static description of the controller (hashable: a jitted caller takes it static, and
    a change recompiles).

    Attributes:
        kind: ``"kinematic"`` (ch. 4), ``"locked4"`` or ``"locked2"`` (ch. 5): a row of
            ``LAWS``.
        model: ``"perfect"`` (the controller knows the plant) or ``"imperfect"`` (it uses
            the setup's ``estimate`` and the robust terms).
        derivative: ``"exact"`` (Lie derivatives along the true loop) or ``"fd"``
            (filtered backward differences; locked-system laws, sampled only).
        sampled: True: the 1 kHz sampled-data law, outputs held over each sample; False:
            the continuous-time law of the theorems.
        load: the kinematic controller's load: ``"model"`` (FL = Fe, (4.8)) or
            ``"measured"`` (FL from the pressures).
        passivation: how the sampled law is made passive as implemented
            (``hydrojax.controllers.passivation``): ``"tank"`` (the default for a sampled
            law), ``"midpoint"``, ``"observer"``, or None, the thesis's plain hold. The
            continuous-time law has none (None).

    Raises:
        ValueError: a value outside those above, ``fd`` with a law that cannot use it, or a
            passivation given to the continuous-time law.
    """

    kind: str = "locked2"
    model: str = "perfect"
    derivative: str = "exact"
    sampled: bool = True  # the 1 kHz sampled-data law; False: the continuous-time design
    load: str = "model"
    passivation: str | None = "default"

    def __post_init__(self):
        if self.passivation == "default":  # the sampled law's default; none in continuous time
            object.__setattr__(self, "passivation",
                               passivation_.DEFAULT if self.sampled is True else None)
        passivation_.check(self.passivation)
        if self.passivation is not None and self.sampled is False:
            raise ValueError(f"Controller.passivation: the continuous-time law "
                             f"(sampled=False) has no hold to passivate; got "
                             f"{self.passivation!r}, expected None")
        if not isinstance(self.sampled, bool):
            raise ValueError(f"Controller.sampled: expected True or False, got "
                             f"{self.sampled!r}")
        if self.kind not in KINDS:
            raise ValueError(f"Controller.kind: expected one of {KINDS}, got {self.kind!r}")
        if self.model not in ("perfect", "imperfect"):
            raise ValueError(f"Controller.model: expected 'perfect' or 'imperfect', got "
                             f"{self.model!r}")
        if self.derivative not in ("exact", "fd"):
            raise ValueError(f"Controller.derivative: expected 'exact' or 'fd', got "
                             f"{self.derivative!r}")
        if self.load not in ("model", "measured"):
            raise ValueError(f"Controller.load: expected 'model' (FL = Fe, (4.8)) or "
                             f"'measured' (FL from the pressures), got {self.load!r}")
        if self.derivative == "fd" and not LAWS[self.kind].order:
            raise ValueError("Controller.derivative: the kinematic controller needs no "
                             "derivative estimates; use 'exact'")
        if self.derivative == "fd" and not self.sampled:
            raise ValueError("Controller.sampled: finite differences need a sample rate; "
                             "use sampled=True with derivative='fd'")

    @property
    def continuous(self):
        """Laws evaluated at every integrator stage (the continuous-time design)."""
        return not self.sampled

    @property
    def law(self):
        return "continuous" if self.continuous else "sampled"

    @property
    def implementation(self) -> str:
        """The law as run: ``"continuous"``, ``"sampled"`` (the thesis's plain hold) or
        ``"sampled+<passivation>"``."""
        if self.passivation is None:
            return self.law
        return f"sampled+{self.passivation}"

    @property
    def order(self) -> int:
        """The locked system's order (4 or 2; 0 for the kinematic controller)."""
        return LAWS[self.kind].order

    @property
    def locked(self) -> bool:
        """A locked-system (chapter 5) law, whose derivative estimates may be ``fd``."""
        return LAWS[self.kind].order > 0


@pytree_dataclass
class Setup:
    """Everything traced: true plant, controller estimates, gains, scenario, and the rig's
    sensors and valve deadband (``hydrojax.plant.rig.Rig``; None: ideal sensors). Update a
    field with ``dataclasses.replace(setup, params=p)``, a nested one with
    ``paths.put(setup, "gains.rho", 18.0)``."""

    params: Params
    estimate: Params
    gains: Any
    scenario: Scenario
    rig: Any = None
    _optional = ("rig",)


# --- plant ------------------------------------------------------------------------------


def _flexible(X, p):
    return X.boom is not None and p.boom is not None


def environment_force_full(X, p, scen):
    """With a flexible boom: the environment force on the deflected arm along its three
    coordinates (N; ``boom.full_strokes``)."""
    xf, xdf = boom.full_strokes(X.slave.x, X.slave.xd, X.boom, p.backhoe)
    return environment.force(xf, xdf, scen.soil, p.backhoe)


def exogenous(X, t, p, scen):
    """Operator torque Tq and environment force Fe along the stick and bucket (true models,
    plus the forcing); on a flexible boom, at the deflected arm's tip."""
    Tq = (environment.operator_torque(X.q, X.qd, t, scen.operator, X.op)
          + scen.forcing.torque(t))
    if _flexible(X, p):
        Fe = environment_force_full(X, p, scen)[1:]
    else:
        Fe = environment.force(X.slave.x, X.slave.xd, scen.soil, p.backhoe)
    return Tq, Fe + scen.forcing.force(t)


def plant_rate(X, t, Fq, Fx, Tq, Fe, p, scen):
    """d/dt of the joystick, slave, operator and flexible-boom parts of X (fly and ledger
    rates left 0)."""
    qdd = joystick.acceleration(X.q, X.qd, Fq, Tq, p.joystick)
    brate = None
    if _flexible(X, p):
        Fe3 = jnp.concatenate([environment_force_full(X, p, scen)[:1], Fe])
        srate, brate = boom.rates(X.slave, X.boom, Fx, Fe3, p)
    else:
        srate = slave.vector_field(X.slave, Fx, Fe, p)
    z = jnp.zeros_like(X.fly)
    return TeleopState(X.qd, qdd, srate, z, jnp.zeros_like(X.ledger),
                       environment.operator_rate(X.q, t, scen.operator), brate)


# --- controllers --------------------------------------------------------------------------


def _bondgraph_parts(X, t, setup):
    """Fq and the locked-system signal g = Psi^T D, computed with the estimates."""
    est, g, scen = setup.estimate, setup.gains, setup.scenario
    s = X.slave
    Tq, Fe = exogenous(X, t, est, scen)
    FL = slave.load_force(s, est)
    dec = bondgraph.decomposition(X.q, X.qd, s.x, s.xd, est, g)
    Fq = bondgraph.coordination_torque(X.q, X.qd, s.x, s.xd, FL, Tq, Fe, est, g, dec)
    D = bondgraph.locked_disturbance(X.q, X.qd, s.x, s.xd, FL, Fq, est, g, dec)
    return dict(Tq=Tq, Fe=Fe, FL=FL, dec=dec, Fq=Fq, gD=linalg.mv(linalg.T(dec["Psi"]), D))


def _rate0(X, t, setup, Fq):
    """The true closed loop's rate with Fx = 0 (Fx enters only xv'), given the controller's
    Fq: derivatives of the controller's signals are those of the measured signals (a
    perfect differentiator; the ``fd`` implementation approximates it), while the formulas
    use the estimates."""
    Tq, Fe = exogenous(X, t, setup.params, setup.scenario)
    return plant_rate(X, t, Fq, jnp.zeros(2), Tq, Fe, setup.params, setup.scenario)


def _with_lie(fn, X, t, setup):
    """``(value, d/dt value, aux)`` of ``fn(X, t) -> (value, aux)`` along the closed loop
    (exact where Fx is absent from fn). ``aux`` must hold the controller's ``Fq``: the
    direction, the loop's rate, needs it, so the primal is evaluated once
    (``jax.linearize``) rather than once for the rate and again inside ``jax.jvp`` — the
    nested derivatives of (5.16)/(5.28) otherwise multiply the program's size."""
    value, lin, aux = jax.linearize(fn, X, t, has_aux=True)
    return value, lin(_rate0(X, t, setup, aux["Fq"]), jnp.ones_like(t)), aux


def _w(X, t, setup, order):
    """w of (5.18)/(5.30) (the valve-law offset) and the controller's parts."""
    def signal(Y, s):
        parts = _bondgraph_parts(Y, s, setup)
        return parts["gD"], parts

    gD, dgD, parts = _with_lie(signal, X, t, setup)
    w = bondgraph.w_signal(order, parts["dec"], X.slave.xv, parts["FL"], gD, dgD,
                           setup.estimate, setup.gains)
    return w, parts


def bondgraph_exact(X, t, setup, order):
    """(Fq, Fx, info) of the locked-system controller with exact Lie derivatives."""
    est, g = setup.estimate, setup.gains
    w, dw0, parts = _with_lie(lambda Y, s: _w(Y, s, setup, order), X, t, setup)

    # w depends on xv only through KT(xv, FL) Psi^T D: dw/dxv is diagonal
    v = est.valve
    dKT = jax.jvp(lambda xv: valve.shunt_conductance(xv, parts["FL"], v, est.actuator,
                                                     est.smoothing),
                  (X.slave.xv,), (jnp.ones(2),))[1]
    b = dKT * parts["gD"] / v.KQ
    z1 = parts["FL"] + parts["gD"]
    z = X.slave.xv + w
    rhs = (-v.Gamma * (z1 - parts["FL"]) - v.Omega1 * w - dw0
           - v.Gamma / v.KQ * g.gx * smooth.sign(z, g.width))
    Fx = rhs / (1.0 + b)
    margin = jnp.min(jnp.abs(1.0 + b))
    return parts["Fq"], Fx, dict(parts, z1=z1, z=z, w=w, b=b, solve_margin=margin)


def kinematic_law(X, t, setup, load="model"):
    """(4.10)-(4.12). ``load="model"``: the kinematic model's FL = Fe (4.8), with Fe' along
    the true loop; ``"measured"``: FL from the pressures and its rate from (3.18)."""
    est, g = setup.estimate, setup.gains
    s = X.slave
    Tq, Fe = exogenous(X, t, est, setup.scenario)
    if load == "model":
        xdd = slave.vector_field(s, jnp.zeros(2), Fe, setup.params).xd
        FL, dFL = jax.jvp(lambda x, xd: environment.force(x, xd, setup.scenario.soil,
                                                           est.backhoe), (s.x, s.xd), (s.xd, xdd))
    else:
        FL = slave.load_force(s, est)
        dFL = kinematic.load_force_rate(s.xv, FL, s.xd, est)
    Fq, Fx, Ff = kinematic.control(X.q, X.qd, s.x, s.xd, FL, dFL, s.xv, X.fly, Tq, est, g)
    return Fq, Fx, dict(Tq=Tq, Fe=Fe, FL=FL, Ff=Ff)


# --- closed loop ----------------------------------------------------------------------------


def _powers(X, t, Fq, Fx, Tq, Fe, setup):
    """The LEDGER integrands (W), true parameters except the controller's own supply."""
    p, est, g = setup.params, setup.estimate, setup.gains
    s = X.slave
    op = g.rho * linalg.dot(X.qd, Tq)
    env = linalg.dot(s.xd, Fe)
    ctrl = kinematic.controller_supply(X.qd, s.xv, Fq, Fx, est, g)
    Fe_tot = bondgraph.load_force_total(s.x, s.xd, Fe, p)
    if isinstance(g, bondgraph.BondgraphGains):
        dec = bondgraph.decomposition(X.q, X.qd, s.x, s.xd, p, g)
        locked = linalg.dot(dec["qLd"], g.rho * Tq - g.alpha * Fe_tot)
    else:
        locked = jnp.zeros(())
    FL = slave.load_force(s, p)
    Q1, Q2 = slave.flows(s, p)
    sm = p.smoothing
    soil = setup.scenario.soil
    if _flexible(X, p):  # the arm's three coordinates, the boom's included
        Fe3 = jnp.concatenate([environment_force_full(X, p, setup.scenario)[:1], Fe])
        xf, xdf = boom.full_strokes(s.x, s.xd, X.boom, p.backhoe)
        env = linalg.dot(xdf, Fe3)
        arm_supply = boom.supply(s, X.boom, FL, Fe3, p.backhoe)
        friction = boom.dissipation(s, X.boom, p)
        env_loss = environment.dissipation(xf, xdf, soil, p.backhoe)
    else:
        arm_supply = backhoe.supply(s.xd, FL, Fe)
        friction = backhoe.dissipation(s.xd, p.backhoe, sm)
        env_loss = environment.dissipation(s.x, s.xd, soil, p.backhoe)
    return jnp.stack([
        op, env, ctrl, locked, op - linalg.dot(s.xd, Fe_tot),
        g.rho * joystick.supply(X.qd, Fq, Tq),
        valve.supply(s.xv, Fx, s.P1, Q1, s.P2, Q2, p.valve),
        actuator.supply(s.P1, Q1, s.P2, Q2, FL, s.xd),
        arm_supply,
        valve.dissipation(s.xv, FL, p.valve, p.actuator, sm),
        friction, env_loss,
        jnp.maximum(op, 0.0), jnp.maximum(-env, 0.0),
    ])


def _kinematic_outputs(X, t, controller, setup):
    Fq, Fx, info = kinematic_law(X, t, setup, controller.load)
    est, g = setup.estimate, setup.gains
    # the observer's design storage: the teleoperator's energy with the estimates, the
    # environment's springs outside it as in ledger.record, and the flywheel's (its supply
    # is (3.25), _observed_supply)
    H = (g.rho * joystick.storage(X.q, X.qd, est.joystick) + slave.storage(X.slave, est)
         + kinematic.flywheel_storage(X.fly, g))
    obs = dict(H=H, zeta=X.slave.xv, gain=jnp.ones(2),
               weight=est.valve.KQ / est.valve.Gamma,
               Mq=joystick.mass_matrix(X.q, est.joystick), qd=X.qd, rho=g.rho)
    return (Fq, Fx, info["Ff"] / jnp.asarray(g.Mf)), obs


def _locked_observed(X, info, setup, gain):
    """The observer's signals of a locked-system law: the design storage ``W_locked + V``,
    the valve law's storage coordinate z, and the joystick's inertia and rate (the passivity
    controller's two channels)."""
    est, g = setup.estimate, setup.gains
    dec = info["dec"]
    H = bondgraph.design_storage(dec, info["z1"], info["z"], g.alpha * X.q - X.slave.x, est, g)
    return dict(H=H["locked"] + H["coordination"],
                zeta=info["z"],
                gain=gain, weight=est.valve.KQ / est.valve.Gamma, Mq=dec["Mq"], qd=X.qd,
                rho=g.rho)


def _locked_outputs(X, t, controller, setup):
    Fq, Fx, info = bondgraph_exact(X, t, setup, controller.order)
    # Fx enters z' through (1 + b) (bondgraph: w depends on xv): a correction dFx moves
    # z' by (1 + b) dFx
    return (Fq, Fx, jnp.zeros_like(X.fly)), _locked_observed(X, info, setup, 1.0 + info["b"])


@dataclasses.dataclass(frozen=True)
class Law:
    """What a controller kind is: its outputs ``(X, t, controller, setup) -> ((Fq, Fx,
    fly_acc), observed)`` with exact Lie derivatives (``observed``: the passivity
    observer's signals, ``_passivate``), the gains it starts from, and the order of its
    locked system (0: none)."""

    outputs: Any
    gains: Any
    order: int


#: the controller kinds, one row each: ch. 4's kinematic controller (4.10)-(4.12), and the
#: locked-system controllers of 4th order (5.16)-(5.22) and 2nd order (5.28)-(5.35)
LAWS = {"kinematic": Law(_kinematic_outputs, kinematic.KinematicGains, 0),
        "locked4": Law(_locked_outputs, bondgraph.BondgraphGains, 4),
        "locked2": Law(_locked_outputs, bondgraph.BondgraphGains, 2)}
KINDS = tuple(LAWS)


def control(X, t, controller, setup):
    """The controller's outputs at (X, t): ``(Fq, Fx, fly_acc)``, the joystick torque, the
    valve command and the kinematic controller's flywheel acceleration ``Ff/Mf`` (4.2)
    (zero for the locked-system controllers), with exact Lie derivatives (``LAWS``)."""
    return LAWS[controller.kind].outputs(X, t, controller, setup)[0]


def field(t, X, u, ctx):
    """The closed-loop vector field; ``u`` = the sampled-data controller's outputs
    ``(Fq, Fx, fly_acc)`` held over the sample (None: the continuous-time law), and with a
    rig the passifying feedback ``Gamma FL`` of the measured pressures, held with them."""
    controller, setup = ctx
    p = setup.params
    Tq, Fe = exogenous(X, t, p, setup.scenario)
    Fq, Fx, ffly = control(X, t, controller, setup) if u is None else u[:3]
    if setup.rig is not None:
        # the valve sees U = (Fx - Gamma FL_measured)/Omega12 through its deadband; Fx below
        # is what the plant's (3.17) needs to reproduce that spool rate
        fb_true = valve.pressure_feedback(slave.load_force(X.slave, p), p.valve)
        fb = fb_true if u is None else u[3]
        Fx = fb_true + p.valve.Omega12 * rig_.deadband((Fx - fb) / p.valve.Omega12, setup.rig)
    r = plant_rate(X, t, Fq, Fx, Tq, Fe, p, setup.scenario)
    return r._replace(fly=ffly, ledger=_powers(X, t, Fq, Fx, Tq, Fe, setup))


# --- sampled-data (finite-difference) controller ------------------------------------------------


class FDState(NamedTuple):
    gD: jax.Array
    dgD: jax.Array
    w: jax.Array
    dw: jax.Array
    started: jax.Array


def _fd_init():
    z = jnp.zeros(2)
    return FDState(z, z, z, z, jnp.zeros((), bool))


def fd_control(X, t, c, setup, order, dt, tau):
    """One sample of the real-time implementation: derivatives of Psi^T D and w by
    first-order-filtered backward differences; returns ``((Fq, Fx, 0), observed)``, the
    outputs to hold over the sample and the passivity observer's signals, and the filter
    state."""
    est, g = setup.estimate, setup.gains
    parts = _bondgraph_parts(X, t, setup)
    gD = parts["gD"]
    k = dt / (tau + dt)
    raw = jnp.where(c.started, (gD - c.gD) / dt, 0.0)
    dgD = jnp.where(c.started, c.dgD + k * (raw - c.dgD), 0.0)
    w = bondgraph.w_signal(order, parts["dec"], X.slave.xv, parts["FL"], gD, dgD, est, g)
    raw_w = jnp.where(c.started, (w - c.w) / dt, 0.0)
    dw = jnp.where(c.started, c.dw + k * (raw_w - c.dw), 0.0)
    z1 = parts["FL"] + gD
    z = X.slave.xv + w
    v = est.valve
    Fx = (-v.Gamma * (z1 - parts["FL"]) - v.Omega1 * w - dw
          - v.Gamma / v.KQ * g.gx * smooth.sign(z, g.width))
    obs = _locked_observed(X, dict(parts, z1=z1, z=z), setup, jnp.ones(2))
    return ((parts["Fq"], Fx, jnp.zeros(2)), obs), FDState(gD, dgD, w, dw,
                                                            jnp.ones((), bool))


# --- set-up and simulation ---------------------------------------------------------------------


def initial_state(setup: Setup, E0=(0.0, 0.0), t0: float = 0.0) -> TeleopState:
    """The task's initial state: the joystick on the operator's reference at ``t0`` (s), the
    backhoe at x = alpha q - ``E0`` (m, per link) at rest, the chamber pressures holding
    gravity and the environment's static force, the ledger at zero.

    Returns:
        A ``TeleopState`` of unbatched leaves (q, qd: (2,); slave: 2-vectors; ledger:
        ``(len(LEDGER),)``).
    """
    p, g, scen = setup.params, setup.gains, setup.scenario
    q0, _ = environment.reference(jnp.asarray(t0), scen.operator)
    x0 = g.alpha * q0 - jnp.asarray(E0)
    FL = backhoe.gravity(x0, p.backhoe) + environment.force(x0, jnp.zeros(2), scen.soil,
                                                           p.backhoe)
    P1, P2 = actuator.pressures_for_load(FL, p.actuator)
    z = jnp.zeros(2)
    s0 = slave.SlaveState(x0, z, P1, P2, z)
    fly = kinematic.initial_flywheel_rate(g) if isinstance(g, kinematic.KinematicGains) else z
    b0 = None
    if p.boom is not None:  # at rest at eta = 0: the spring's neutral angle holds the load
        b = jnp.zeros(3)
        xf, xdf = boom.full_strokes(x0, z, b, p.backhoe)
        Fb = environment.force(xf, xdf, scen.soil, p.backhoe)[0]
        b0 = b.at[2].set(boom.neutral_angle(x0, Fb, p))
    return TeleopState(q0, z, s0, fly, jnp.zeros(len(LEDGER)), z, b0)


def default_gains(kind: str):
    """The gains controller kind ``kind`` starts from (``LAWS``)."""
    return LAWS[kind].gains()


def make_setup(controller: "Controller | None" = None, params: Params | None = None,
               estimate: Params | None = None, gains=None, scenario: "Scenario | None" = None,
               rho: float | None = None, alpha: float | None = None, rig=None) -> "Setup":
    """A ``Setup`` with defaults.

    Args:
        controller: the law (default ``Controller()``: locked2, perfect model, sampled).
        params: the true plant (default: Tables 3.1-3.2, ``default_params()``).
        estimate: the controller's model of the plant; for ``model="perfect"`` it is
            ``params`` itself, for ``"imperfect"`` ``mismatched_estimate(params)`` unless
            given.
        gains: the controller's gains (default: the kind's, ``default_gains``).
        scenario: the task (default: ``digging()``).
        rho: the power scaling ρ (W/W), replacing the gains' one.
        alpha: the kinematic scaling α (m/rad), replacing the gains' one.
        rig: a ``hydrojax.plant.rig.Rig`` (``rig.thesis_rig()``) for the sampled law's sensors
            and the valve's deadband (default None: ideal sensors).

    Given coordination gains ``KE``, ``BE`` whose poles a sampled law cannot hold fall back
    to feasible ones, with a ``UserWarning`` that states both (``bondgraph.feasible_gains``).

    Returns:
        A ``Setup`` (a pytree: trace it, vmap over its leaves, differentiate by it).
    """
    controller = controller or Controller()
    params = params or default_params()
    gains = gains or default_gains(controller.kind)
    if rho is not None:
        gains = dataclasses.replace(gains, rho=jnp.asarray(float(rho)))
    if alpha is not None:
        gains = dataclasses.replace(gains, alpha=jnp.asarray(float(alpha)))
    if controller.model == "perfect":
        estimate = params
    elif estimate is None:
        estimate = mismatched_estimate(params)
    if isinstance(gains, bondgraph.BondgraphGains) and controller.sampled:
        gains, note = bondgraph.feasible_gains(gains, estimate)
        if note:
            warnings.warn(note, stacklevel=2)
    return Setup(params, estimate, gains, scenario or digging(), rig)


def mismatched_estimate(params, inertia=0.9, volume=1.0, flow=1.0, friction=0.8):
    """An estimate with inertia and friction off by the given factors (defaults -10 %,
    -20 %). That is the thesis's imperfect model (5.39): uncertain Mq, Mx and disturbance
    forces (TE, here friction), hydraulic parameters known. ``volume`` and ``flow`` scale
    the hose volumes and KQ too, for sweeps beyond it (docs/teleoperation.md, finding 2)."""
    b = dataclasses.replace(params.backhoe, psi=params.backhoe.psi * inertia,
                            phi=params.backhoe.phi * inertia,
                            viscous=params.backhoe.viscous * friction,
                            coulomb=params.backhoe.coulomb * friction)
    j = dataclasses.replace(params.joystick, m11=params.joystick.m11 * inertia,
                            m22=params.joystick.m22 * inertia, h=params.joystick.h * inertia)
    a = dataclasses.replace(params.actuator, V1=params.actuator.V1 * volume,
                            V2=params.actuator.V2 * volume)
    v = dataclasses.replace(params.valve, KQ=params.valve.KQ * flow)
    return dataclasses.replace(params, backhoe=b, joystick=j, actuator=a, valve=v)


def _passivate(u, obs, c, passivation, dt, supply, rate):
    """The held outputs of one sample under ``passivation``
    (``hydrojax.controllers.passivation``) and the implementation's next state: the
    law's outputs ``u`` extrapolated to the hold's midpoint, and/or the passivity
    controller's damping of the valve law's storage coordinate and of the joystick,
    ``Fx -= beta zeta``, ``Fq -= beta Mq q'``. ``supply(X)``: the observer's supply rate
    at the (measured) state; ``rate(u)``: the loop's rate there with ``u`` held (the
    supply's one-sided slopes at the sample, for the observer's quadrature)."""
    held = passivation_.hold(u, c, passivation_.uses_midpoint(passivation))
    if not passivation_.uses_observer(passivation):
        return held, c._replace(u=u, started=jnp.ones((), bool))
    down = passivation_.stands_down(passivation, c)
    held = jax.tree_util.tree_map(lambda a, b: jnp.where(down, a, b), u, held)
    s, slope = supply()
    T = passivation_.observe(c, obs["H"], s, slope(rate(c.held)), dt)
    dT, noise = passivation_.noise(c, T)
    Mqd = linalg.mv(obs["Mq"], obs["qd"])
    room = jnp.sum(obs["weight"] * obs["zeta"]**2) + obs["rho"] * linalg.dot(obs["qd"], Mqd)
    beta = jnp.where(down, 0.0, passivation_.damping(
        T, room, dt, passivation_.reserve(passivation, noise)))
    Fq, Fx, ffly = held
    held = (Fq - beta * Mqd, Fx - beta * obs["zeta"] / obs["gain"], ffly)
    return held, passivation_.State(u, held, T, obs["H"], s, slope(rate(held)), dT, noise,
                                    c.k + 1.0, jnp.ones((), bool))


def _observed_supply(X, t, controller, setup):
    """The passivity observer's supply rate (W) at a (measured) state, with the estimates:
    (5.10) for the locked-system laws, (3.25) for the kinematic controller."""
    est, g = setup.estimate, setup.gains
    Tq, Fe = exogenous(X, t, est, setup.scenario)
    if not controller.locked:
        return g.rho * linalg.dot(X.qd, Tq) - linalg.dot(X.slave.xd, Fe)
    dec = bondgraph.decomposition(X.q, X.qd, X.slave.x, X.slave.xd, est, g)
    return bondgraph.locked_supply(dec, Tq, bondgraph.load_force_total(
        X.slave.x, X.slave.xd, Fe, est), g)


def controller_state0(controller: Controller):
    """The sampled controller's state before its first sample: ``(fd filter, passivation)``
    (each None where unused), or None for the plain law with exact derivatives."""
    fd = _fd_init() if controller.derivative == "fd" else None
    pas = None
    if controller.passivation is not None:
        z = jnp.zeros(2)
        pas = passivation_.initial((z, z, z))
    return None if fd is None and pas is None else (fd, pas)


def sampled_control(controller: Controller, dt=integrate.SAMPLE_DT, fd_tau=0.0):
    """The 1 kHz sampled-data controller as ``rk4.sample_loop``'s ``control(k, t, X, _, c,
    setup) -> (u, c')``: with a rig it reads ``rig.measure(X)`` (the JR3 reads the true Tq
    plus its noise) and adds the passifying feedback Gamma FL of the measured pressures to
    ``u``; ``c`` is ``controller_state0``'s pair, the ``fd`` implementation's filter state
    and the passivation's state (``_passivate``), or None."""
    def control_at(k, t, X, _, c, setup):
        Xm, seen = X, setup
        if setup.rig is not None:
            Xm, dTq = rig_.measure(X, k, setup.rig, dt)
            op = setup.scenario.operator
            dTq = (dTq + environment.operator_torque(X.q, X.qd, t, op, X.op)
                   - environment.operator_torque(Xm.q, Xm.qd, t, op, Xm.op))
            seen = paths.put(setup, "scenario.forcing.Tq_bias",
                             setup.scenario.forcing.Tq_bias + dTq)
        c_fd, c_pas = (None, None) if c is None else c
        if controller.derivative == "fd":
            (u, obs), c_fd = fd_control(Xm, t, c_fd, seen, controller.order, dt, fd_tau)
        else:  # exact Lie derivatives at the sample instant, held over the sample
            u, obs = LAWS[controller.kind].outputs(Xm, t, controller, seen)
        fb = () if setup.rig is None else (
            valve.pressure_feedback(slave.load_force(Xm.slave, setup.params),
                                    setup.params.valve),)
        if controller.passivation is not None:
            def supply():  # s and its derivative along a rate, at the measured state
                s, lin = jax.linearize(lambda Y: _observed_supply(Y, t, controller, seen), Xm)
                return s, lin

            u, c_pas = _passivate(u, obs, c_pas, controller.passivation, dt, supply,
                                  lambda v: field(t, Xm, (*v, *fb), (controller, setup)))
        if c is not None:
            c = (c_fd, c_pas)
        return (*u, *fb), c

    return control_at


LAYOUTS = ("array", "soa")


def check_layout(layout: str, where: str = "teleop.simulate") -> None:
    """Raise ``ValueError`` naming ``where`` unless ``layout`` is one of ``LAYOUTS``."""
    if layout not in LAYOUTS:
        raise ValueError(f"{where}: layout: expected 'array' or 'soa', got {layout!r}")


def check_strategies(controller: Controller, solver, adjoint, layout: str,
                     where: str = "teleop.simulate") -> None:
    """Raise ``TypeError`` naming ``where`` for a (controller, solver, adjoint, layout) that
    does not run together, ``ValueError`` for an unknown layout."""
    check_layout(layout, where)
    solvers.check(solver, adjoint, where)
    if isinstance(solver, solvers.Adaptive):
        if not controller.continuous:
            raise TypeError(f"{where}: solver=Adaptive(...) integrates the continuous-time "
                            "law (Controller(sampled=False)); a sampled law holds its output "
                            "over each sample, so it runs solver=RK4(substeps)")
        if layout != "array":
            raise TypeError(f"{where}: solver=Adaptive(...) runs layout='array'")
    if isinstance(adjoint, solvers.DiscreteAdjoint):
        if controller.continuous or controller.derivative == "fd":
            raise TypeError(f"{where}: adjoint=DiscreteAdjoint() needs the sampled law with "
                            "exact derivatives (sampled=True, derivative='exact')")
        if controller.passivation is not None:
            raise TypeError(f"{where}: adjoint=DiscreteAdjoint() differentiates a law "
                            "without a state of its own; passivation="
                            f"{controller.passivation!r} carries one: use "
                            "Controller(passivation=None) or adjoint=Checkpointed()")
        if layout != "array":
            raise TypeError(f"{where}: adjoint=DiscreteAdjoint() runs layout='array'")


def simulate(controller: Controller, setup: Setup, duration: float, *,
             dt: float = integrate.SAMPLE_DT, solver: solvers.RK4 | solvers.Adaptive =
             solvers.RK4(), adjoint: solvers.Checkpointed | solvers.DiscreteAdjoint =
             solvers.Checkpointed(), E0=(0.0, 0.0), fd_tau: float = 0.0, t0: float = 0.0,
             layout: str = "array") -> integrate.Trajectory:
    """Simulate the closed loop; jit it with ``controller``, ``solver``, ``adjoint`` and
    ``layout`` static (they are hashable), the ``setup`` traced.

    Args:
        controller: the law (``Controller``).
        setup: plant, estimate, gains, scenario and rig (``make_setup``).
        duration: the simulated time (s), > 0; rounded to a whole number of samples.
        dt: the sample period (s) of the law and of the log.
        solver: ``RK4(substeps)``, or ``Adaptive(rtol, atol, max_steps)`` for the
            continuous-time law (``Controller(sampled=False)``).
        adjoint: how reverse mode runs: ``Checkpointed(samples, substeps)``, or
            ``DiscreteAdjoint()`` for the sampled law with exact derivatives.
        E0: the initial coordination error alpha q - x (m), per link.
        fd_tau: the ``fd`` law's derivative filter time constant (s).
        t0: the start time (s) of the task.
        layout: ``"array"`` (one run) or ``"soa"`` (``soa.scan``: every state element a
            scalar, the batched sweep's layout); the same result to rounding.

    Returns:
        An ``integrate.Trajectory`` of ``TeleopState`` at the sample rate: ``t`` (n + 1,),
        every leaf of ``y`` with leading axis n + 1, and ``finite``.

    Raises:
        TypeError: a solver, adjoint, controller and layout that do not run together
            (``check_strategies``).
        ValueError: a non-positive ``duration`` or ``dt``, or an unknown ``layout``.
        RuntimeError: float64 is off (``hydrojax.configure()``).
    """
    runtime.require_x64("hydrojax.teleop.simulate")
    check_strategies(controller, solver, adjoint, layout)
    integrate.check_step(dt, "teleop.simulate")
    if not duration > 0:
        raise ValueError(f"teleop.simulate: duration: expected a positive time (s), got "
                         f"{duration!r}")
    n = int(round(duration / dt))
    X0 = initial_state(setup, E0, t0)
    log = None

    def plant(t, X, u, s):  # the controller is static, the setup traced
        return field(t, X, u, (controller, s))

    if isinstance(solver, solvers.Adaptive):
        ys = adaptive.sample_states(plant, X0, setup, n, dt, t0, solver)[0]
    elif isinstance(adjoint, solvers.DiscreteAdjoint):
        ys = adjoint_.trajectory(plant, X0, setup, None,
                                 adjoint_.Config(n, float(dt), solver.substeps, float(t0),
                                                 unread(X0), stage_loop=True, flat=True),
                                 sampled_control(controller, dt))
    else:
        ck_sub, ck_sample = integrate.checkpoint_flags(adjoint)
        law = None if controller.continuous else sampled_control(controller, dt, fd_tau)
        c0 = None if law is None else controller_state0(controller)
        observed = law is not None and passivation_.uses_observer(controller.passivation)
        ys = rk4.sample_loop(plant, X0, setup, None, n, dt, solver.substeps, t0, ck_sub,
                             ck_sample, control=law, c0=c0, stage_loop=layout == "array",
                             flat=layout == "array", unread=unread(X0),
                             scan=soa.scan if layout == "soa" else jax.lax.scan,
                             control_log=(lambda c: {
                                 "Fq": c[1].held[0],
                                 "tank": c[1].T,
                                 "reserve": passivation_.reserve(controller.passivation,
                                                                 c[1].noise),
                                 "stands_down": passivation_.stands_down(
                                     controller.passivation, c[1])})
                             if observed else None)
        if observed:
            ys, log = ys
    ys = integrate.stack_with_initial(X0, ys)
    t0 = jnp.asarray(t0, dtype=float)
    return integrate.Trajectory(t0 + dt * jnp.arange(n + 1, dtype=float), ys,
                                integrate.all_finite(ys), log)


def coordination_error(traj: integrate.Trajectory, setup: Setup) -> jax.Array:
    """E = alpha q - x along a trajectory (m): shape ``(n + 1, 2)`` (with any batch axes of
    ``traj`` in front)."""
    return setup.gains.alpha * traj.y.q - traj.y.slave.x



# --- outputs ---------------------------------------------------------------------------------


def element_storages(X: TeleopState, setup: Setup) -> dict:
    """Stored energy per physical element at one state (J, scalars): ``joystick``
    (rho-scaled), ``valve``, ``fluid``, ``backhoe_kinetic``, ``backhoe_potential`` (gravity,
    and a flexible boom's spring), ``environment`` (the soil's and box's springs) and, for
    the kinematic controller, ``flywheel``."""
    p, g = setup.params, setup.gains
    s = X.slave
    soil = setup.scenario.soil
    out = {
        "joystick": g.rho * joystick.storage(X.q, X.qd, p.joystick),
        "valve": valve.storage(s.xv, p.valve),
        "fluid": actuator.storage(s.P1, s.P2, p.actuator),
    }
    if _flexible(X, p):  # the deflected three-link arm
        xf, _ = boom.full_strokes(s.x, s.xd, X.boom, p.backhoe)
        out.update(backhoe_kinetic=boom.kinetic_energy(s, X.boom, p.backhoe),
                   backhoe_potential=boom.potential_energy(s, X.boom, p),
                   environment=environment.potential(xf, soil, p.backhoe))
    else:
        out.update(backhoe_kinetic=backhoe.kinetic_energy(s.x, s.xd, p.backhoe),
                   backhoe_potential=backhoe.potential_energy(s.x, p.backhoe),
                   environment=environment.potential(s.x, soil, p.backhoe))
    if isinstance(g, kinematic.KinematicGains):
        out["flywheel"] = kinematic.flywheel_storage(X.fly, g)
    return out


def storage(X: TeleopState, setup: Setup) -> jax.Array:
    """Physical energy of the teleoperator at one state (J, a scalar): the sum of
    ``element_storages``."""
    return sum(element_storages(X, setup).values())


@jax.jit  # called on logged runs outside any jit: eagerly, each op would compile on its own
def signals(traj: integrate.Trajectory, setup: Setup) -> dict:
    """Per-sample signals for plots and summaries (jitted: called on logged runs outside any
    jit, where each eager operation would compile on its own).

    Returns:
        A dict of arrays with leading axis n + 1: ``Tq`` (N m) and ``Fe`` (N), (n + 1, 2);
        ``locked_force`` ``rho Tq - alpha Fe`` (Fe with gravity and friction; N m),
        (n + 1, 2); ``W`` the storage (J), (n + 1,); ``E`` = alpha q - x (m), (n + 1, 2);
        ``supply_integral`` ``int (rho q'^T Tq - x'^T Fe)`` (J), (n + 1,).
    """
    p, g = setup.params, setup.gains

    def one(X, t):
        Tq, Fe = exogenous(X, t, p, setup.scenario)
        Fe_tot = bondgraph.load_force_total(X.slave.x, X.slave.xd, Fe, p)
        return dict(Tq=Tq, Fe=Fe, locked_force=g.rho * Tq - g.alpha * Fe_tot,
                    W=storage(X, setup))

    out = jax.vmap(one)(traj.y, traj.t)
    out["E"] = g.alpha * traj.y.q - traj.y.slave.x
    out["supply_integral"] = traj.y.ledger[:, 0] - traj.y.ledger[:, 1]
    return out


@functools.partial(jax.jit, static_argnums=1)  # as ``signals``
def haptic_torque(traj, controller, setup):
    """Fq (N m) per sample, recomputed from the logged states: exactly the applied torque for
    the continuous controllers and for the sampled ones with exact derivatives (held from
    each sample instant); the ``fd`` implementation's filter state is not logged. With a
    rig it is the torque the law gives the true state (the applied one read the sensors).
    Under a passivation it is the law's own value at each sample, before the midpoint
    extrapolation and the passivity controller's correction."""
    if controller.derivative == "fd" and controller.locked:
        raise ValueError("teleop.haptic_torque: controller.derivative='fd': the filtered "
                         "differences are not logged; use derivative='exact'")
    return jax.vmap(lambda X, t: control(X, t, controller, setup)[0])(traj.y, traj.t)


@jax.jit
def metrics(traj: integrate.Trajectory, setup: Setup) -> dict:
    """Per-run scalars and per-link arrays (jittable, vmappable; the sweep's table and
    ``hydrojax simulate``'s JSON).

    Returns:
        A dict: coordination error E = alpha q - x (in), max |E| and RMS, per link (2,);
        the locked-system force ``rho Tq - alpha Fe`` min/max/range (N m: alpha is in
        m/rad, so it is a torque on the joystick's axes), per link; the peak chamber
        pressure and the lowest (gauge psi), per link; min over t of the supply integral
        (J); the initial
        storage (J); ``finite`` (bool) and ``diverged_at_s``, the time of the first sample
        with a non-finite state (NaN for a finite run).
    """
    from hydrojax.io.units import INCH, PSI

    sig = signals(traj, setup)
    E = sig["E"] / INCH
    lf = sig["locked_force"]
    P = jnp.maximum(traj.y.slave.P1, traj.y.slave.P2) / PSI
    return {
        "max_abs_coordination_error_in": jnp.max(jnp.abs(E), axis=0),
        "rms_coordination_error_in": jnp.sqrt(jnp.mean(E**2, axis=0)),
        "locked_force_min_Nm": jnp.min(lf, axis=0),
        "locked_force_max_Nm": jnp.max(lf, axis=0),
        "locked_force_range_Nm": jnp.max(lf, axis=0) - jnp.min(lf, axis=0),
        "peak_pressure_psi": jnp.max(P, axis=0),
        "min_pressure_psi": jnp.min(jnp.minimum(traj.y.slave.P1, traj.y.slave.P2), axis=0) / PSI,
        "supply_integral_min": jnp.min(sig["supply_integral"]),
        "initial_storage": sig["W"][0],
        "finite": traj.finite,
        "diverged_at_s": _diverged_at(traj),
    }


def _diverged_at(traj):
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf.reshape(leaf.shape[0], -1)), axis=1)
                            for leaf in jax.tree_util.tree_leaves(traj.y)]), axis=0)
    first = jnp.argmin(ok)
    return jnp.where(jnp.all(ok), jnp.nan, traj.t[first])


def divergence_reason(t):
    """The ``reason`` of a diverged run that went non-finite at ``t`` (s)."""
    return (f"the state went non-finite at t = {t:.3f} s: the sampled law lost stability "
            "(see docs/teleoperation.md, 'Coordination gains')")


def null_if_diverged(row):
    """``row`` (a dict of ``metrics`` as lists) with every metric but ``finite`` and
    ``diverged_at_s`` set to None when the run diverged: its numbers describe a state that
    blew up, not the run."""
    if row.get("finite", True):
        return row
    keep = ("finite", "diverged_at_s")
    return {k: (None if k in _METRICS and k not in keep else v) for k, v in row.items()}


_METRICS = ("max_abs_coordination_error_in", "rms_coordination_error_in",
            "locked_force_min_Nm", "locked_force_max_Nm", "locked_force_range_Nm",
            "peak_pressure_psi", "min_pressure_psi", "supply_integral_min", "initial_storage",
            "finite", "diverged_at_s")


def summary(traj, setup=None, *, metrics_=None):
    """The JSON fields of ``hydrojax simulate`` (DESIGN.md; ``metrics`` as lists), without
    wall_s; a diverged run's metrics are None (``null_if_diverged``). ``metrics_``:
    ``metrics(traj, setup)`` when it is already computed."""
    m = metrics(traj, setup) if metrics_ is None else metrics_
    return null_if_diverged({"duration_s": float(traj.t[-1] - traj.t[0]),
                             "steps": int(traj.t.shape[0] - 1),
                             **{k: v.tolist() for k, v in m.items()}})
