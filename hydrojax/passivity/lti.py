"""Local LTI cross-check of passivity with python-control's ``ispassive`` (optional
dependency: ``pip install control cvxopt``).

Ports. Inputs ``u' = [sqrt(rho) Tq; Fe]``, outputs ``y' = [sqrt(rho) q'; -x']``, so
``y'^T u' = rho q'^T Tq - x'^T Fe``, the teleoperator's supply (3.25) = (5.26). The
closed loop is linearised in a "ports" scenario (``teleop.ports_scenario``): operator impedance
and soil off, the inputs entering as the biases of ``environment.Forcing``. The slave alone
(Fig. 3.1) uses ``u' = [sqrt(KQ/Gamma) Fx; Fe]``, ``y' = [sqrt(KQ/Gamma) xv; -x']`` (3.13),
(3.24); unpassified, Fx := Omega12 U as in ``valve.supply``.

What the check finds (``tests/test_lti.py``; default plant, g = 0, friction 0, rho = 12):

* ``control.ispassive`` cannot be trusted as is. It returns ``solution is not None``, and
  cvxopt's SDP returns a (non-converged) iterate when it stops with status ``"unknown"``;
  the states here span Pa, m and V and the hydraulic modes 250-650 Hz (|A| ~ 1e8 in SI),
  so on the raw matrices it stops there and *every* system tested, the unpassified slave
  included, comes out "passive" (for locked2 its P has norm 3e12 and misses ``PB = C^T/2``
  by 9e3 |C|).
  ``is_passive`` therefore balances the state (``scipy.linalg.matrix_balance``, a
  similarity, which changes no input-output property) and counts only status
  ``"optimal"`` as passive. It agrees then with a frequency-domain check
  (``positive_real_margin``: ``min eig He G(jw)``).
* Slave: the passified linearisation is passive, the unpassified is not (margin < 0):
  (3.17)'s ``-Gamma FL`` feedback is what makes the valve passive, at linear order too.
* ``locked2`` / ``locked4`` (perfect model, continuous, exact derivatives): *not* passive
  at linear order (primal infeasible; ``He G(jw)`` has a negative eigenvalue, most negative
  near Omega1 = 282 rad/s for locked2). Not a conditioning artefact and not a contradiction
  of Theorem 3: the laws use time derivatives of ``Psi^T D``, which contains Tq and Fe
  (through Fq and TE), so the thesis's controller differentiates the *inputs*
  (``derivative="exact"`` along the true loop includes ``d/dt`` of the forcing). A
  linearisation with the inputs as constant biases is the same law blind to ``u'``'s rate:
  then ``z1 = FL + Psi^T D`` jumps with the input instead of obeying its autonomous row,
  and drives the q_L' row through ``Psi^-T z1``, which has no skew partner. The exact-
  derivative loop is not a proper LTI system in u' (it needs u'' too). Direct nonlinear
  check (``supply_drift``): the same sinusoid at the worst frequency, seen by the
  controller's differentiator (a ``Forcing`` series) vs held per sample (blind): the blind
  loop's supply integral drifts negative at the rate the LTI margin predicts, the seen
  one stays bounded.
* ``kinematic``: not passive at linear order either, for a different reason: the flywheel
  (4.2) is an energy reservoir at ``f' = f0 > 0``. Its storage ``1/2 Mf f'^2`` is
  *linear* in the deviation ``Mf f0 df`` and its rate ``Ff`` is bilinear (``lam q'``,
  ``lam xv``), so at linear order the flywheel decouples (its rows of A are 0) and the
  rest is a static, non-skew feedback (the law is designed on the incompressible model
  (4.6)-(4.8)): a hydraulic mode at 269 Hz is unstable at linear order (+4.9 s^-1) and
  ``He G(jw) < 0`` near it (no steady-state witness for an unstable system: driven at
  that frequency the nonlinear loop's int s stays >= 0 while the flywheel loses energy).
  The nonlinear loop is passive w.r.t. (3.25) with W(0)
  including the flywheel's W0 = 200 J, which pays for what the ports take -- passivity
  bounds the energy that can be extracted; it does not make an equilibrium locally
  passive (a storage linear in the state is no LTI storage). ``control.ispassive`` can say
  True here even on the balanced system, with status ``"unknown"`` (under XLA's fusion
  emitters; under the classic ones, ``hydrojax.numerics.compiler``, cvxopt stops "primal
  infeasible": the outcome turns on the last bits of A).
* Equilibrium: ``teleop.initial_state`` in the ports scenario is an exact equilibrium
  with g = 0. With gravity the closed loops' spool rate is not 0 there (the laws do not
  cancel (3.17)'s ``-Gamma FL`` of the holding force; ``Linearization.residual``).
"""

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from hydrojax import teleop
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler, integrate, paths
from hydrojax.numerics.solvers import RK4, Checkpointed
from hydrojax.plant import environment
from hydrojax.plant.models import slave, valve

_INSTALL = "pip install control cvxopt"


def _control():
    try:
        import control
        import cvxopt  # noqa: F401  (ispassive's LMI solver)
    except ImportError as e:
        raise ImportError(f"hydrojax.passivity.lti needs python-control and cvxopt: "
                          f"{_INSTALL}") from e
    return control


class Linearization(NamedTuple):
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray  # the flattened state linearised about
    residual: dict  # max |rate| per state part at x0 (0 at an equilibrium)
    unravel: Any  # flat state -> the state parts linearised


def _with_bias(setup, Tq, Fe):
    f = dataclasses.replace(setup.scenario.forcing, Tq_bias=Tq, Fe_bias=Fe)
    return paths.put(setup, "scenario.forcing", f)


def _parts(controller, X):
    # the ledger integrates powers (no feedback); fly is used by the kinematic law only
    if controller.kind == "kinematic":
        return (X.q, X.qd, X.slave, X.fly)
    return (X.q, X.qd, X.slave)


def _closed_loop(controller, setup, X0):
    _, unravel = ravel_pytree(_parts(controller, X0))
    rho = setup.gains.rho

    def full(z):
        p = unravel(z)
        fly = p[3] if controller.kind == "kinematic" else X0.fly
        return teleop.TeleopState(p[0], p[1], p[2], fly, X0.ledger, X0.op)

    def f(z, u, t=0.0):
        st = _with_bias(setup, u[:2] / jnp.sqrt(rho), u[2:])
        r = teleop.field(jnp.asarray(t, float), full(z), None, (controller, st))
        return ravel_pytree(_parts(controller, r))[0]

    def h(z):
        X = full(z)
        return jnp.concatenate([jnp.sqrt(rho) * X.qd, -X.slave.xd])

    return f, h, unravel, full


def linearize(controller, setup, X0=None) -> Linearization:
    """(A, B, C, D) of ``teleop.field`` at X0 (default ``teleop.initial_state``) in the
    ports u' = [sqrt(rho) Tq; Fe], y' = [sqrt(rho) q'; -x'] (3.25). ``setup.scenario`` is
    replaced by ``teleop.ports_scenario()``; the controller must be continuous
    (``Controller(kind, sampled=False)``): a sampled-data law is not an LTI field."""
    if not controller.continuous:
        raise ValueError("linearize: controller: expected a continuous-time law "
                         "(Controller(kind=..., sampled=False))")
    setup = dataclasses.replace(setup, scenario=teleop.ports_scenario())
    X0 = teleop.initial_state(setup) if X0 is None else X0
    f, h, unravel, _ = _closed_loop(controller, setup, X0)
    z0, _ = ravel_pytree(_parts(controller, X0))
    u0 = jnp.zeros(4)
    A, B = compiler.jit(jax.jacfwd(f, (0, 1)))(z0, u0)
    C = jax.jacfwd(h)(z0)
    r = unravel(f(z0, u0))
    names = ("q", "qd", "slave", "fly")
    residual = {n: float(jnp.max(jnp.abs(ravel_pytree(v)[0]))) for n, v in zip(names, r)}
    return Linearization(np.asarray(A), np.asarray(B), np.asarray(C), np.zeros((4, 4)),
                         np.asarray(z0), residual, unravel)


def linearize_slave(params, x=(5.0 * INCH, 3.0 * INCH), passified=True) -> Linearization:
    """The slave (Fig. 3.1) at its holding state at strokes x, ports
    u' = [sqrt(KQ/Gamma) Fx; Fe], y' = [sqrt(KQ/Gamma) xv; -x'] ((3.13) + (3.24)).
    ``passified=False``: the spool obeys ``valve.spool_rate_unpassified`` with
    ``Omega12 U`` in place of Fx (no -Gamma FL feedback)."""
    s0, Fx0 = slave.holding_state(jnp.asarray(x), params)
    v = params.valve
    k = jnp.sqrt(v.KQ / v.Gamma)

    def f(y, u):
        s = slave.unflatten(y)
        Fx = u[:2] / k
        r = slave.vector_field(s, Fx0 + Fx, u[2:], params)
        if not passified:
            r = r._replace(xv=valve.spool_rate_unpassified(s.xv, Fx / v.Omega12, v))
        return slave.flatten(r)

    def h(y):
        s = slave.unflatten(y)
        return jnp.concatenate([k * s.xv, -s.xd])

    y0, u0 = slave.flatten(s0), jnp.zeros(4)
    A, B = compiler.jit(jax.jacfwd(f, (0, 1)))(y0, u0)
    C = jax.jacfwd(h)(y0)
    res = {n: float(jnp.max(jnp.abs(r))) for n, r in zip(s0._fields, slave.unflatten(f(y0, u0)))}
    return Linearization(np.asarray(A), np.asarray(B), np.asarray(C), np.zeros((4, 4)),
                         np.asarray(y0), res, slave.unflatten)


def balance(A, B, C):
    """Diagonal similarity T^-1 A T with balanced row/column norms (LAPACK gebal, no
    permutation): the same input-output system, conditioned for the LMI solver."""
    from scipy.linalg import matrix_balance

    _, (scale, _) = matrix_balance(np.asarray(A), permute=False, separate=True)
    return A * (1.0 / scale)[:, None] * scale[None, :], B / scale[:, None], C * scale[None, :]


class LMIResult(NamedTuple):
    passive: bool  # ispassive's verdict and a converged solve
    ispassive: bool  # control.ispassive as it answers
    status: str  # cvxopt's status ("optimal", "primal infeasible", "unknown", ...)


def passivity_lmi(A, B, C, D, balanced=True) -> LMIResult:
    """control.ispassive(control.ss(A, B, C, D)), with cvxopt's status recorded (its SDP is
    wrapped for the duration of the call, then restored)."""
    control = _control()
    import cvxopt.solvers

    if balanced:
        A, B, C = balance(A, B, C)
    seen = {}
    sdp = cvxopt.solvers.sdp

    def recording(*args, **kwargs):
        sol = sdp(*args, **kwargs)
        seen["status"] = sol["status"]
        return sol

    cvxopt.solvers.sdp = recording
    try:
        verdict = bool(control.ispassive(control.ss(A, B, C, D)))
    finally:
        cvxopt.solvers.sdp = sdp
    status = seen.get("status", "none")
    return LMIResult(verdict and status == "optimal", verdict, status)


def is_passive(A, B, C, D, balanced=True) -> bool:
    """Passivity of ``x' = Ax + Bu, y = Cx + Du`` w.r.t. y^T u by control.ispassive on the
    balanced realisation, counting only a converged ("optimal") solve as passive."""
    return passivity_lmi(A, B, C, D, balanced).passive


def positive_real_margin(A, B, C, D, omega=None):
    """(min over omega of the least eigenvalue of (G + G^H)/2 at s = j omega, argmin omega):
    negative at any omega means not passive (for a system without poles in the open right
    half plane, >= 0 at all omega is passivity)."""
    omega = np.logspace(-2, 5, 700) if omega is None else np.asarray(omega, float)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (A, B, C, D))
    n = A.shape[0]
    worst = []
    for w in omega:
        G = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D
        worst.append(np.linalg.eigvalsh(0.5 * (G + G.conj().T))[0])
    k = int(np.argmin(worst))
    return float(worst[k]), float(omega[k])


def worst_direction(lin, omega):
    """The input direction (complex 4-vector) of the least eigenvalue of He G(j omega)."""
    n = lin.A.shape[0]
    G = lin.C @ np.linalg.solve(1j * omega * np.eye(n) - lin.A, lin.B) + lin.D
    w, V = np.linalg.eigh(0.5 * (G + G.conj().T))
    return float(w[0]), V[:, 0]


# --- direct check on the nonlinear loop ---------------------------------------------------------


class Drift(NamedTuple):
    t: jax.Array
    supply_integral: jax.Array  # int y'^T u' = int rho q'^T Tq - x'^T Fe (J)
    storage: jax.Array  # teleop.storage (J)
    finite: jax.Array


def supply_drift(controller, setup, omega, direction, amplitude, duration, seen=True,
                 *, substeps=integrate.SUBSTEPS):
    """Drive the nonlinear closed loop (ports scenario) from ``teleop.initial_state`` with
    ``u'(t) = amplitude Re(direction e^{j omega t})`` and integrate the supply (3.25) in the
    same scan. ``seen=True``: u' is a ``Forcing`` series, so the controller's exact Lie
    derivatives include its rate (the thesis's design); ``seen=False``: u' is held per
    1 kHz sample as a bias, invisible to the differentiator (what ``linearize`` models)."""
    setup = dataclasses.replace(setup, scenario=teleop.ports_scenario())
    X0 = teleop.initial_state(setup)
    rho = setup.gains.rho
    d = jnp.asarray(direction)
    cos_c, sin_c = amplitude * jnp.real(d), -amplitude * jnp.imag(d)
    scale = jnp.concatenate([jnp.full(2, 1.0 / jnp.sqrt(rho)), jnp.ones(2)])
    n = int(round(duration / integrate.SAMPLE_DT))
    t = integrate.SAMPLE_DT * jnp.arange(n)
    if seen:
        c, s = cos_c * scale, sin_c * scale
        f = environment.Forcing(jnp.array([omega]), c[None, :2], s[None, :2], c[None, 2:],
                                s[None, 2:], jnp.zeros(2), jnp.zeros(2))
        st = paths.put(setup, "scenario.forcing", f)
        inputs = jnp.zeros((n, 4))
    else:
        st = setup
        inputs = (cos_c * jnp.cos(omega * t)[:, None] + sin_c * jnp.sin(omega * t)[:, None])
    return _drift(controller, st, X0, inputs, seen, substeps)


def _drift(controller, st, X0, inputs, seen, substeps):
    rho = st.gains.rho

    def fld(t, y, u, ctx):
        X, _ = y
        s = st if seen else _with_bias(st, u[:2] / jnp.sqrt(rho), u[2:])
        r = teleop.field(t, X, None, (controller, s))
        Tq = s.scenario.forcing.torque(t)
        Fe = s.scenario.forcing.force(t)
        return r, rho * X.qd @ Tq - X.slave.xd @ Fe

    run = compiler.jit(lambda X0, u: integrate.simulate(
        fld, (X0, jnp.zeros(())), None, u, solver=RK4(substeps),
        adjoint=Checkpointed(samples=False, substeps=False)))
    traj = run(X0, inputs)
    W = compiler.jit(jax.vmap(lambda X: teleop.storage(X, st)))(traj.y[0])
    return Drift(traj.t, traj.y[1], W, traj.finite)
