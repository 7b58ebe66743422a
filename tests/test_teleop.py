import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax import teleop
from hydrojax.controllers import bondgraph, kinematic
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler, paths
from hydrojax.numerics.solvers import RK4
from hydrojax.plant import environment
from hydrojax.plant.models import actuator, backhoe, joystick, valve

N = 500


@pytest.fixture(scope="module")
def setup2():
    return teleop.make_setup(teleop.Controller(kind="locked2"))


@functools.lru_cache
def _sim(controller, duration):
    """``simulate`` jitted with the setup and E0 traced: the tests of one controller and
    duration share one compiled program (a locked2 loop compiles for ~20 s)."""
    return compiler.jit(lambda s, E0: teleop.simulate(controller, s, duration, E0=E0))


def _random_states(rng, setup, n=N):
    a = float(setup.gains.alpha)
    q = rng.uniform(0.3, 1.2, (n, 2))
    x = a * q + rng.uniform(-0.01, 0.01, (n, 2))
    return (jnp.asarray(q), jnp.asarray(rng.uniform(-1, 1, (n, 2))), jnp.asarray(x),
            jnp.asarray(rng.uniform(-0.1, 0.1, (n, 2))))


def test_decomposition_splits_energy_and_keeps_skew_structure(setup2, rng):
    """(5.3) with the corrected Psi decouples ME and ML; ME'-2CE, ML'-2CL skew; CEL=-CLE^T."""
    est, g = setup2.estimate, setup2.gains
    q, qd, x, xd = _random_states(rng, setup2)

    def check(q, qd, x, xd):
        d = bondgraph.decomposition(q, qd, x, xd, est, g)
        ke = 0.5 * g.rho * qd @ d["Mq"] @ qd + 0.5 * xd @ d["Mx"] @ xd
        ke_split = 0.5 * d["qLd"] @ d["ML"] @ d["qLd"] + 0.5 * d["Ed"] @ d["ME"] @ d["Ed"]

        def mats(q, x):
            dd = bondgraph.decomposition(q, qd, x, xd, est, g)
            return dd["ME"], dd["ML"]

        (ME, ML), (dME, dML) = jax.jvp(mats, (q, x), (qd, xd))
        sE = dME - 2 * d["CE"]
        sL = dML - 2 * d["CL"]
        return (jnp.abs(ke - ke_split) / ke, jnp.max(jnp.abs(sE + sE.T)),
                jnp.max(jnp.abs(sL + sL.T)), jnp.max(jnp.abs(d["CEL"] + d["CLE"].T)))

    rel, skE, skL, cel = compiler.jit(jax.vmap(check))(q, qd, x, xd)
    assert float(jnp.max(rel)) < 1e-12
    assert float(jnp.max(skE)) < 1e-10 and float(jnp.max(skL)) < 1e-10
    assert float(jnp.max(cel)) < 1e-10
    # the printed Psi (its transpose) does not decouple them
    Mq = joystick.mass_matrix(q[0], est.joystick)
    Mx = backhoe.mass_matrix(x[0], est.backhoe)
    P = bondgraph.psi_matrix(Mq, Mx, g.alpha, g.rho)
    cross = g.rho * Mq @ P + g.alpha * Mx @ (g.alpha * P - jnp.eye(2))
    cross_print = g.rho * Mq @ P.T + g.alpha * Mx @ (g.alpha * P.T - jnp.eye(2))
    assert float(jnp.max(jnp.abs(cross))) < 1e-12 < float(jnp.max(jnp.abs(cross_print)))


def test_coordination_law_gives_5_13_pointwise(setup2, rng):
    """With (5.12), ME E'' + CE E' + BE E' + KE E = 0 at random states and forces."""
    p, g = setup2.params, setup2.gains
    q, qd, x, xd = _random_states(rng, setup2)
    FL = jnp.asarray(rng.uniform(-3e3, 3e3, (N, 2)))
    Tq = jnp.asarray(rng.uniform(-3, 3, (N, 2)))
    Fe = jnp.asarray(rng.uniform(-500, 500, (N, 2)))

    def residual(q, qd, x, xd, FL, Tq, Fe):
        Fq = bondgraph.coordination_torque(q, qd, x, xd, FL, Tq, Fe, p, g)
        qdd = joystick.acceleration(q, qd, Fq, Tq, p.joystick)
        xdd = backhoe.acceleration(x, xd, FL, Fe, p.backhoe, p.smoothing)
        d = bondgraph.decomposition(q, qd, x, xd, p, g)
        KE, BE = bondgraph.coordination_gains(p, g)
        E, Ed, Edd = g.alpha * q - x, d["Ed"], g.alpha * qdd - xdd
        r = d["ME"] @ Edd + d["CE"] @ Ed + BE * Ed + KE * E
        return jnp.max(jnp.abs(r)) / (jnp.max(jnp.abs(KE * E)) + jnp.max(jnp.abs(FL)))

    assert float(jnp.max(compiler.jit(jax.vmap(residual))(q, qd, x, xd, FL, Tq, Fe))) < 1e-10


def _coordination_poles(params, gains, rho, x=None):
    """Poles of (5.13) linearised at strokes ``x`` (default: the placement pose)."""
    g = dataclasses.replace(gains, rho=jnp.asarray(rho))
    x = jnp.asarray(g.pose if x is None else x)
    q = x / g.alpha
    d = bondgraph.decomposition(q, jnp.zeros(2), x, jnp.zeros(2), params, g)
    ME = np.asarray(d["ME"])
    KE, BE = bondgraph.coordination_gains(params, g)
    K, B = np.diag(np.asarray(KE)), np.diag(np.asarray(BE))
    A = np.block([[np.zeros((2, 2)), np.eye(2)],
                  [-np.linalg.solve(ME, K), -np.linalg.solve(ME, B)]])
    return np.linalg.eigvals(A)


def _big_arm():
    from hydrojax.plant.params import default_params

    p = default_params()
    b = p.backhoe
    return dataclasses.replace(p, backhoe=dataclasses.replace(
        b, phi=b.phi * 4.0, psi=b.psi * 6.0, lengths=b.lengths * 1.4))


@pytest.mark.parametrize("which", ["thesis", "big arm"])
def test_placed_coordination_gains_keep_the_poles_below_w_max(setup2, which):
    """The placement rule (docs/teleoperation.md, "Coordination gains"): for every rho in
    [1, 24], on the thesis's arm and on a heavier, longer one, the poles of (5.13) at the
    placement pose are stable, damped, and no faster than w_max (a tenth of the 1 kHz law's
    Nyquist frequency); where w_max does not bind, the slower pole pair sits at wE."""
    p = setup2.params if which == "thesis" else _big_arm()
    g = setup2.gains
    assert g.KE is None and g.BE is None
    for rho in np.linspace(1.0, 24.0, 12):
        lam = _coordination_poles(p, g, rho)
        assert np.all(lam.real < 0), (rho, lam)
        assert np.abs(lam).max() <= float(g.w_max) * (1 + 1e-9), (rho, lam)
        assert np.abs(lam).min() <= float(g.wE) * (1 + 1e-9), (rho, lam)
    # at rho = 12 on the thesis's arm the bound does not bind: w = wE, as the constant gains
    # the thesis's arm was tuned with (KE ~ 6.5e5, 7.5e4 N/m)
    KE, _ = bondgraph.coordination_gains(setup2.params, dataclasses.replace(g, rho=12.0))
    np.testing.assert_allclose(np.asarray(KE), [6.5e5, 7.5e4], rtol=0.05)


def test_given_coordination_gains_are_used_as_given(setup2):
    g = dataclasses.replace(setup2.gains, KE=jnp.array([1e4, 2e4]), BE=jnp.array([3.0, 4.0]))
    KE, BE = bondgraph.coordination_gains(setup2.params, g)
    assert np.asarray(KE).tolist() == [1e4, 2e4] and np.asarray(BE).tolist() == [3.0, 4.0]


def test_given_gains_the_hold_cannot_follow_fall_back_and_say_so():
    """Constant gains placed for rho = 12 put a coordination pole past the sampled law's
    reach at rho = 1 (ME ten times smaller): the setup says so and scales them until the
    fastest pole is w_max; placed gains, and given ones within reach, are kept."""
    ctrl = teleop.Controller(kind="locked2")
    est = teleop.make_setup(ctrl).estimate
    g12 = bondgraph.place(bondgraph.BondgraphGains(), est)
    g1 = dataclasses.replace(g12, rho=jnp.asarray(1.0))
    assert float(bondgraph.fastest_pole(est, g1)) > 10 * float(g1.w_max)
    with pytest.warns(UserWarning, match="above w_max"):
        s = teleop.make_setup(ctrl, gains=g1)
    np.testing.assert_allclose(float(bondgraph.fastest_pole(est, s.gains)), float(g1.w_max),
                               rtol=1e-9)
    f = float(s.gains.BE[0] / g1.BE[0])
    np.testing.assert_allclose(np.asarray(s.gains.KE), np.asarray(g1.KE) * f**2, rtol=1e-12)
    for g in (g12, dataclasses.replace(g12, KE=None, BE=None, rho=jnp.asarray(1.0))):
        assert bondgraph.feasible_gains(g, est) == (g, None)


def test_placed_gains_follow_rho_and_are_differentiable(setup2):
    """ME grows with rho, and so do the placed gains; their derivative in rho is finite
    and matches a central difference."""
    def ke(rho):
        return bondgraph.coordination_gains(
            setup2.params, dataclasses.replace(setup2.gains, rho=rho))[0][1]

    k1, k12 = float(ke(1.0)), float(ke(12.0))
    assert k12 > 2 * k1
    dk = float(jax.grad(ke)(jnp.asarray(6.0)))
    h = 1e-4
    fd = (float(ke(6.0 + h)) - float(ke(6.0 - h))) / (2 * h)
    assert np.isfinite(dk) and abs(dk - fd) <= 1e-5 * abs(fd)


@pytest.mark.slow  # a locked closed loop of 1 s at rho = 1 compiled, each kind
@pytest.mark.parametrize("kind", ["locked2", "locked4"])
def test_sampled_locked_laws_stay_finite_at_rho_1(kind):
    """At rho = 1 the constant gains tuned for rho = 12 put a coordination pole past the
    1 kHz law's Nyquist frequency and the sampled law diverged; the placed gains keep it
    finite and coordinated."""
    c = teleop.Controller(kind=kind, model="imperfect")
    base = teleop.make_setup(c)
    s = paths.put(base, "gains.rho", jnp.asarray(1.0))
    tr = compiler.jit(lambda s: teleop.simulate(c, s, 1.5))(s)
    assert bool(tr.finite)
    assert float(jnp.max(jnp.abs(teleop.coordination_error(tr, s)))) < 0.1 * INCH


@pytest.mark.slow  # a sampled locked2 loop of its own
def test_coordination_error_converges_from_nonzero_start(setup2):
    """(5.13): from a 0.2 in offset the error decays onto the run started coordinated (the
    sampled law's own tracking error, ~1e-4 in), to 1e-3 of the offset within 0.9 s."""
    c = teleop.Controller(kind="locked2")
    tr = _sim(c, 1.0)(setup2, jnp.array([0.2 * INCH, -0.2 * INCH]))
    ref = _sim(c, 1.0)(setup2, jnp.zeros(2))
    E = np.asarray(teleop.coordination_error(tr, setup2))
    E_ref = np.asarray(teleop.coordination_error(ref, setup2))
    assert bool(tr.finite) and bool(ref.finite)
    assert np.max(np.abs(E[-100:] - E_ref[-100:])) < 1e-3 * np.max(np.abs(E[0]))


def _locked_residuals(X, t, setup, order):
    """Rows of the desired locked dynamics (5.20) (order 4) or (5.32) (order 2) along the
    true closed-loop vector field with the exact continuous controller."""
    p, g = setup.params, setup.gains
    c = teleop.Controller(kind="locked4" if order == 4 else "locked2", sampled=False)
    f = teleop.field(t, X, None, (c, setup))

    def zs(Y, s):
        Fq, Fx, info = teleop.bondgraph_exact(Y, s, setup, order)
        return info["z1"], info["z"], info["dec"]["qLd"]

    (z1, z, qLd), (dz1, dz, dqLd) = jax.jvp(zs, (X, t), (f, jnp.ones_like(t)))
    _, _, info = teleop.bondgraph_exact(X, t, setup, order)
    d = info["dec"]
    v, a_ = p.valve, p.actuator
    KT = valve.shunt_conductance(X.slave.xv, info["FL"], v, a_, p.smoothing)
    delta1 = 1.0 / actuator.stiffness(a_)
    Fe_tot = bondgraph.load_force_total(X.slave.x, X.slave.xd, info["Fe"], p)
    r_q = (d["ML"] @ dqLd + d["CL"] @ qLd - d["PsiinvT"] @ z1
           - (g.rho * info["Tq"] - g.alpha * Fe_tot))
    coupling = jnp.linalg.inv(d["Psi"]) @ qLd if order == 4 else 0.0
    r_1 = delta1 * dz1 + coupling + KT * z1 - v.KQ * z
    r_2 = v.KQ / v.Gamma * dz + v.KQ * z1 + v.KQ / v.Gamma * v.Omega1 * z
    scale = (jnp.max(jnp.abs(d["ML"] @ dqLd)) + jnp.max(jnp.abs(z1)) * 1e-6
             + jnp.max(jnp.abs(v.KQ * z)) + 1e-12)
    return jnp.max(jnp.abs(r_q)) / (jnp.max(jnp.abs(d["ML"] @ dqLd)) + 1e-9), \
        jnp.max(jnp.abs(r_1)) / (jnp.max(jnp.abs(delta1 * dz1)) + jnp.max(jnp.abs(v.KQ * z))
                                 + 1e-12), \
        jnp.max(jnp.abs(r_2)) / (jnp.max(jnp.abs(v.KQ / v.Gamma * dz)) + 1e-12), scale


@pytest.mark.slow  # the nested Lie derivatives of the exact law compile for 20-35 s
@pytest.mark.parametrize("order", [2, 4])
def test_states_follow_the_desired_locked_dynamics(order):
    """Along a simulated digging trajectory, the transformed states obey (5.20) / (5.32):
    row residuals of the desired locked dynamics, with z' along the closed-loop field."""
    kind = "locked4" if order == 4 else "locked2"
    c = teleop.Controller(kind=kind, sampled=(order == 2))
    setup = teleop.make_setup(c)
    tr = _sim(c, 0.3 if order == 4 else 1.0)(setup, jnp.array([0.05 * INCH, 0.0]))
    assert bool(tr.finite)
    idx = np.linspace(10, tr.t.shape[0] - 1, 6).astype(int)
    res = compiler.jit(lambda X, t: _locked_residuals(X, t, setup, order))
    for k in idx:
        X = jax.tree_util.tree_map(lambda a, k=k: a[k], tr.y)
        rq, r1, r2, _ = res(X, tr.t[k])
        assert float(rq) < 1e-8 and float(r1) < 1e-8 and float(r2) < 1e-8, (k, rq, r1, r2)


def test_kinematic_controller_is_lossless_against_its_flywheel():
    """(3.27): the continuous-time law's supply equals the flywheel's storage rate,
    pointwise and integrated along a simulated trajectory (the 1 kHz sampled law holds its
    outputs, so the balance holds at the sample instants only:
    experiments/sampled_passivity.py)."""
    c = teleop.Controller(kind="kinematic", sampled=False)
    setup = teleop.make_setup(c)
    tr = compiler.jit(lambda s: teleop.simulate(c, s, 0.5, E0=(0.1 * INCH, -0.1 * INCH)))(setup)
    assert bool(tr.finite)
    Wf = jax.vmap(lambda f: kinematic.flywheel_storage(f, setup.gains))(tr.y.fly)
    supply_int = tr.y.ledger[:, teleop.LEDGER.index("controller_supply")]
    np.testing.assert_allclose(Wf - Wf[0], supply_int, atol=1e-9 * float(Wf[0]))
    assert float(jnp.max(jnp.abs(supply_int))) > 1e-3  # the controller did work
    # pointwise: s_c = d/dt W_flywheel at the logged states
    def excess(X, t):
        Fq, Fx, info = teleop.kinematic_law(X, t, setup)
        sc = kinematic.controller_supply(X.qd, X.slave.xv, Fq, Fx, setup.estimate,
                                         setup.gains)
        return sc - X.fly @ info["Ff"]
    e = compiler.jit(jax.vmap(excess))(tr.y, tr.t)  # jitted: eager vmap compiles op by op
    assert float(jnp.max(jnp.abs(e))) < 1e-9


def test_environment_is_passive(setup2, rng):
    soil, bh = setup2.scenario.soil, setup2.params.backhoe
    x = jnp.asarray(rng.uniform(0, 8, (N, 2)) * INCH)
    xd = jnp.asarray(rng.uniform(-0.2, 0.2, (N, 2)))

    def excess(x, xd):
        dU = jax.jvp(lambda r: environment.potential(r, soil, bh), (x,), (xd,))[1]
        return xd @ environment.force(x, xd, soil, bh) - dU, environment.dissipation(x, xd,
                                                                                      soil, bh)

    s_minus_dU, D = compiler.jit(jax.vmap(excess))(x, xd)
    np.testing.assert_allclose(s_minus_dU, D, atol=1e-9)
    assert float(jnp.min(D)) >= 0 and float(jnp.max(D)) > 0  # really in contact somewhere


def test_controller_validation():
    with pytest.raises(ValueError, match="Controller.kind"):
        teleop.Controller(kind="locked3")
    with pytest.raises(ValueError, match="Controller.sampled"):
        teleop.Controller(derivative="fd", sampled=False)
    with pytest.raises(ValueError, match="Controller.sampled: expected True or False"):
        teleop.Controller(sampled="yes")
    # chapter 7 as the rig ran it: every law sampled at 1 kHz unless asked otherwise
    for kind in teleop.KINDS:
        c = teleop.Controller(kind=kind)
        assert c.sampled is True and c.law == "sampled" and not c.continuous
    assert teleop.Controller(kind="locked4", sampled=False).law == "continuous"
    with pytest.raises(ValueError, match=r"BondgraphGains\.rho"):
        bondgraph.BondgraphGains(rho=-1.0)
    with pytest.raises(ValueError, match=r"KinematicGains\.Mf"):
        kinematic.KinematicGains(Mf=(1.0, 0.0))
    with pytest.raises(ValueError, match="duration"):
        teleop.simulate(teleop.Controller(), teleop.make_setup(), 0.0)


@pytest.mark.slow
def test_sampled_locked4_is_stable_on_the_calibrated_arm_not_on_the_literal_one():
    """docs/modelling.md, "Reading Table 3.2": the 4th-order law sampled at 1 kHz, as the
    rig ran it, diverges within 0.3 s on the literal reading of Table 3.2 (its coupling mode
    lies above the sample rate) and stays finite and coordinated on the calibrated one."""
    c = teleop.Controller(kind="locked4")
    run = compiler.jit(lambda s: teleop.simulate(c, s, 0.3))
    lit = run(teleop.make_setup(c, params=hj.default_params("literal")))
    assert not bool(lit.finite)
    s = teleop.make_setup(c)
    cal = run(s)
    assert bool(cal.finite)
    assert float(jnp.max(jnp.abs(teleop.coordination_error(cal, s)))) < 0.01 * INCH


RHOS = (1.0, 6.0, 12.0, 18.0, 24.0)


@functools.lru_cache(maxsize=None)
def _imperfect_digging(kind):
    """Max |E| per rho and link, and finiteness, for the imperfect-model 1 kHz sampled
    controller in the digging task, batched over RHOS, one digging cycle."""
    c = teleop.Controller(kind=kind, model="imperfect")
    base = teleop.make_setup(c)
    duration = 6.0

    def one(rho):
        s = paths.put(base, "gains.rho", rho)
        tr = teleop.simulate(c, s, duration)
        return jnp.max(jnp.abs(teleop.coordination_error(tr, s)), axis=0), tr.finite

    e, fin = compiler.jit(jax.vmap(one))(jnp.asarray(RHOS))
    return np.asarray(e), np.asarray(fin)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["kinematic", "locked2", "locked4"])
def test_imperfect_model_digging_is_coordinated_for_rho_1_to_24(kind):
    e, fin = _imperfect_digging(kind)
    # the coordination gains are placed from ME(rho) (docs/teleoperation.md, "Coordination
    # gains"): every law is finite over rho in [1, 24]
    assert fin.all(), fin
    # coordinated within the thesis's bound for each law (0.5 in kinematic, 0.1 in locked)
    assert e.max() < (0.5 if kind == "kinematic" else 0.1) * INCH


@pytest.mark.slow
def test_kinematic_controller_coordinates_worst():
    """Ch. 7: the kinematic controller, designed on FL = Fe (4.8), coordinates worse than
    both dynamic controllers (imperfect models, rho = 12). docs/teleoperation.md, finding 3,
    has the numbers beside the thesis's."""
    i = RHOS.index(12.0)
    worst = {k: np.nanmax(_imperfect_digging(k)[0][i]) for k in ("kinematic", "locked2",
                                                                 "locked4")}
    assert worst["kinematic"] > worst["locked2"] and worst["kinematic"] > worst["locked4"], worst


@pytest.mark.slow  # two kinematic closed loops compiled
def test_kinematic_load_reading_is_selectable():
    """(4.8) FL = Fe is the default; the measured FL (pressures) is the alternative. They
    differ by the neglected inertia, gravity and friction, so the laws differ."""
    X = teleop.initial_state(teleop.make_setup(teleop.Controller(kind="kinematic")))
    s = teleop.make_setup(teleop.Controller(kind="kinematic"))
    t = jnp.asarray(0.3)
    Fx_model = teleop.kinematic_law(X, t, s, "model")[1]
    Fx_meas = teleop.kinematic_law(X, t, s, "measured")[1]
    assert float(jnp.max(jnp.abs(Fx_model - Fx_meas))) > 1e-6 * float(jnp.max(jnp.abs(Fx_meas)))
    with pytest.raises(ValueError, match="Controller.load"):
        teleop.Controller(kind="kinematic", load="pressure")


@functools.lru_cache(maxsize=1)
def _linearised_field():
    """A jitted d(field)/d(state) at the initial state, the estimate an argument: one
    compilation for every flow-gain estimate."""
    from jax.flatten_util import ravel_pytree

    c = teleop.Controller(kind="locked2", model="imperfect", sampled=False)

    def A(s):
        y0, unravel = ravel_pytree(teleop.initial_state(s))
        f = lambda y: ravel_pytree(teleop.field(jnp.asarray(0.0), unravel(y), None, (c, s)))[0]  # noqa: E731
        return jax.jacfwd(f)(y0)

    return c, compiler.jit(A)


def _max_growth(flow):
    """Largest real part of the closed loop's eigenvalues at rest (locked2, imperfect)."""
    p = hj.default_params()
    c, A = _linearised_field()
    est = teleop.mismatched_estimate(p, inertia=1.0, volume=1.0, flow=flow, friction=1.0)
    A = np.asarray(A(teleop.make_setup(c, estimate=est)))[:14, :14]  # no flywheel, ledger
    return float(np.max(np.linalg.eigvals(A).real))


@pytest.mark.slow
def test_flow_gain_errors_leave_the_2nd_order_locked_system_stable():
    """Finding 2 (docs/teleoperation.md): the q_L' -> z1 -> q_L' loop that a flow-gain error
    closes through the one-way Psi^-T z1 coupling grows like (eps/ML)^(1/3); on the
    calibrated arm (ML 100x the literal one's) the linearised closed loop stays stable from
    a 40 % under-estimate of KQ to a 5 % over-estimate."""
    for flow in (0.6, 0.95, 1.0, 1.05):
        assert _max_growth(flow) < 1e-6, flow


@pytest.mark.slow
def test_finite_differences_agree_with_exact_as_the_step_shrinks():
    diffs = []
    for dt, sub in ((1e-3, 10), (5e-4, 5), (2.5e-4, 3)):
        out = []
        for deriv in ("exact", "fd"):
            c = teleop.Controller(kind="locked2", derivative=deriv)
            s = teleop.make_setup(c)
            tr = compiler.jit(lambda s, c=c, dt=dt, sub=sub: teleop.simulate(c, s, 1.0, dt=dt,
                                                                        solver=RK4(sub)))(s)
            out.append(np.asarray(tr.y.slave.x)[:: int(round(1e-3 / dt))])
        diffs.append(np.max(np.abs(out[0] - out[1])))
    assert diffs[0] > diffs[1] > diffs[2], diffs


@pytest.mark.slow  # a vmapped locked2 loop (~45 s to compile); sweeps over mismatch are fast-tested
def test_model_mismatch_can_be_swept_with_vmap():
    """The estimate is its own pytree: vmap over flow-gain estimates in one call."""
    c = teleop.Controller(kind="locked2", model="imperfect")
    p = hj.default_params()
    base = teleop.make_setup(c, estimate=p)

    def one(k):
        est = dataclasses.replace(p, valve=dataclasses.replace(p.valve, KQ=p.valve.KQ * k))
        tr = teleop.simulate(c, dataclasses.replace(base, estimate=est), 0.3, E0=(0.01 * INCH, 0.0))
        return jnp.max(jnp.abs(teleop.coordination_error(tr, base)[-50:])), tr.finite

    err, fin = compiler.jit(jax.vmap(one))(jnp.array([1.0, 1.05, 1.10]))
    assert bool(jnp.all(fin))
    assert float(err[0]) < 1e-4 * INCH  # exact estimate: coordinated
    assert float(err[2]) > float(err[0])  # mismatch shows up in the coordination error


def test_environment_force_is_potential_gradient_at_rest(setup2, rng):
    """At x' = 0 the closed-form Fe = J^T grad_p U equals grad_x U by automatic
    differentiation of U(p(x))."""
    soil, bh = setup2.scenario.soil, setup2.params.backhoe
    x = jnp.asarray(rng.uniform(0, 8, (N, 2)) * INCH)
    Fe = jax.vmap(lambda r: environment.force(r, jnp.zeros(2), soil, bh))(x)
    g = jax.vmap(jax.grad(lambda r: environment.potential(r, soil, bh)))(x)
    assert float(jnp.max(jnp.abs(g))) > 1.0  # some samples are in the soil
    np.testing.assert_allclose(Fe, g, atol=1e-9 * float(jnp.max(jnp.abs(g))))


@pytest.mark.parametrize("kind,rigged", [
    ("kinematic", True),
    # the locked laws' tangents compile for 13-16 s each: the slow tier
    pytest.param("locked4", False, marks=pytest.mark.slow),
    pytest.param("locked2", False, marks=pytest.mark.slow)])
def test_the_ledger_is_read_by_neither_the_field_nor_the_controller(kind, rigged, rng):
    """``teleop.UNREAD``'s promise, which lets the discrete adjoint drop the ledger: the
    tangent of the field and of the sampled law w.r.t. the ledger alone is exactly zero."""
    from hydrojax.plant import rig

    ctrl = teleop.Controller(kind=kind)
    setup = teleop.make_setup(ctrl, rig=rig.thesis_rig() if rigged else None)
    X = jax.tree_util.tree_map(lambda a: a + 0.01 * rng.standard_normal(a.shape),
                               teleop.initial_state(setup))
    law = teleop.sampled_control(ctrl)

    @compiler.jit
    def tangents(L):
        def outputs(ledger):
            Y = X._replace(ledger=ledger)
            u = law(jnp.asarray(3), 0.003, Y, None, teleop.controller_state0(ctrl), setup)[0]
            return teleop.field(0.003, Y, u, (ctrl, setup)), u
        return jax.jvp(outputs, (X.ledger,), (L,))[1]

    leaves = jax.tree_util.tree_leaves(tangents(jnp.asarray(rng.standard_normal(14))))
    assert leaves and all(np.all(np.asarray(x) == 0.0) for x in leaves)
    assert jax.tree_util.tree_structure(teleop.UNREAD) == jax.tree_util.tree_structure(X)


def _in_contact_states(setup, rng, n=64):
    """Teleoperator states with the strokes spread over the digging task's range, the tip
    moving: some of them in the soil or the box (the callers check that)."""
    X0 = teleop.initial_state(setup)
    x = jnp.asarray(rng.uniform(0, 8, (n, 2)) * INCH)
    xd = jnp.asarray(rng.uniform(-0.2, 0.2, (n, 2)))
    q = jnp.asarray(rng.uniform(0.3, 1.2, (n, 2)))
    return jax.vmap(lambda x, xd, q: X0._replace(
        q=q, slave=X0.slave._replace(x=x, xd=xd)))(x, xd, q)


def test_the_sampled_law_is_held_over_the_sample(setup2, rng):
    """With a held output ``u`` the field applies ``u``, not the law evaluated at the stage's
    state: the joystick's acceleration is (3.1) under u's Fq, the spool's rate (3.17) under
    u's Fx, and two different held outputs give two different rates."""
    ctrl = teleop.Controller(kind="locked2")
    p = setup2.params
    X = jax.tree_util.tree_map(lambda a: a[0], _in_contact_states(setup2, rng, 1))
    held = [(jnp.array([0.3, -0.2]), jnp.array([0.02, -0.01]), jnp.zeros(2)),
            (jnp.array([-0.5, 0.4]), jnp.array([-0.03, 0.015]), jnp.zeros(2))]
    field = compiler.jit(lambda X, u: teleop.field(0.01, X, u, (ctrl, setup2)))
    rates = [field(X, u) for u in held]
    Tq, Fe = teleop.exogenous(X, 0.01, p, setup2.scenario)
    for (Fq, Fx, _), r in zip(held, rates):
        np.testing.assert_allclose(r.qd, joystick.acceleration(X.q, X.qd, Fq, Tq, p.joystick),
                                   rtol=1e-12, atol=1e-12)
        want = teleop.slave.vector_field(X.slave, Fx, Fe, p).xv
        np.testing.assert_allclose(r.slave.xv, want, rtol=1e-12, atol=1e-15)
    assert not np.allclose(rates[0].qd, rates[1].qd)


def test_the_ledger_books_the_environments_dissipation(setup2, rng):
    """The ledger's own entries close on the environment's storage pointwise: the power
    into the environment x'ᵀFe (its "environment" entry) is dU/dt of the soil's and box's
    springs plus its "environment_dissipation" entry, which is > 0 in contact. Dropping the
    soil's dissipation from the ledger breaks it."""
    ctrl = teleop.Controller(kind="locked2")
    soil, bh = setup2.scenario.soil, setup2.params.backhoe
    X = _in_contact_states(setup2, rng)
    held = (jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))
    env, diss = (teleop.LEDGER.index("environment"),
                 teleop.LEDGER.index("environment_dissipation"))

    @compiler.jit
    def books(X):
        def one(X):
            rate = teleop.field(0.0, X, held, (ctrl, setup2)).ledger
            dU = jax.jvp(lambda r: environment.potential(r, soil, bh), (X.slave.x,),
                         (X.slave.xd,))[1]
            return rate[env], dU, rate[diss]
        return jax.vmap(one)(X)

    power, dU, D = books(X)
    np.testing.assert_allclose(power, dU + D, rtol=1e-9, atol=1e-9)
    assert float(jnp.min(D)) >= 0 and int(jnp.sum(D > 1e-3)) >= 5  # in contact, really


def test_named_scenarios():
    from hydrojax.plant import environment

    assert set(teleop.SCENARIOS) == {"digging", "human-arm"}
    arm = teleop.scenario("human-arm").operator
    np.testing.assert_array_equal(arm.K_h, (5.0, 5.0))
    np.testing.assert_array_equal(teleop.scenario("digging").operator.K_h,
                                  environment.Operator().K_h)
    with pytest.raises(ValueError, match="scenario: expected one of"):
        teleop.scenario("sandbox")


@pytest.mark.slow  # a 12 s kinematic run compiled
def test_the_kinematic_haptic_torque_is_the_passified_valve_damping_reflected():
    """docs/teleoperation.md, finding 5: with the soil off and a human arm's impedance, the
    kinematic law's Fq is a damper on q' of about alpha^2 A1 Ps / (10 rho KQ) (the spool's
    Omega1 loss at the Gamma decision) plus the arm's viscous friction reflected."""
    from hydrojax.io.units import INCH
    from hydrojax.plant import environment

    ctrl = teleop.Controller(kind="kinematic", passivation=None)
    sc = teleop.Scenario(environment.human_arm_operator(),
                         environment.Soil(k=0.0, c=0.0, k_box=0.0, c_box=0.0))
    s = teleop.make_setup(ctrl, alpha=5 * INCH, rho=12.0, scenario=sc)
    tr = jax.jit(lambda s: teleop.simulate(ctrl, s, 12.0))(s)
    Fq = np.asarray(teleop.haptic_torque(tr, ctrl, s))[1000:]
    qd = np.asarray(tr.y.qd)[1000:]
    p = s.params
    B = ((5 * INCH) ** 2 * np.asarray(p.actuator.A1) * np.asarray(p.valve.Ps)
         / (10 * np.asarray(p.valve.KQ)) / 12.0)
    for i in range(2):
        X = np.column_stack([qd[:, i], np.ones(len(qd))])
        coef = np.linalg.lstsq(X, Fq[:, i], rcond=None)[0]
        fit = 1 - np.sum((Fq[:, i] - X @ coef) ** 2) / np.sum((Fq[:, i] - Fq[:, i].mean()) ** 2)
        assert fit > 0.85 and 1.0 < -coef[0] / B[i] < 1.5, (coef, B)
