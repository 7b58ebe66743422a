"""The fluid with entrained air (``hydrojax.plant.models.actuator``): lossless with its
storage at every state down to the cavitation pressure, the thesis's fluid at ``air = 0``,
a barrier at cavitation, differentiable, and the closed loop's pressures kept above it."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.io.units import PSI
from hydrojax.passivity import certificate
from hydrojax.plant.models import actuator
from hydrojax.plant.params import ENTRAINED_AIR, default_params, with_fluid


def _air(n=1.4, air=ENTRAINED_AIR):
    p = with_fluid(default_params(), "air")
    return dataclasses.replace(p, actuator=dataclasses.replace(
        p.actuator, polytropic=n, air=np.full(2, air)))


@pytest.mark.parametrize("n", [1.0, 1.4])
@pytest.mark.parametrize("target", ["actuator", "slave"])
def test_the_fluid_with_air_is_lossless_pointwise_down_to_cavitation(target, n):
    """dW/dt <= s at 8192 random states (the exact derivative of the storage along the
    field), half of them within 1e-8..0.1 of d above the cavitation pressure."""
    p = _air(n)
    r = certificate.certificate(target, n=8192, params=p)
    assert r["passive"], r
    # the samples reach the barrier: the certificate's pressures include near-cavitation
    P = jax.vmap(lambda k: certificate._pressure(k, p))(jax.random.split(
        jax.random.PRNGKey(0), 8192))
    u = np.asarray(P) + p.actuator.p_atm - p.actuator.p_cav
    assert u.min() < 1e-5 * (p.actuator.p_atm - p.actuator.p_cav)
    assert u.min() > 0


def test_storage_derivative_is_pressure_times_capacitance_and_is_nonnegative():
    a = _air().actuator
    P = jnp.asarray(np.concatenate([np.linspace(-101e3 + 1e3 + 1.0, 0.0, 500),
                                    np.geomspace(1.0, 2e7, 500)]))
    P2 = jnp.stack([P, P[::-1]], axis=1)

    def W(p):  # the cap chambers of both links at p, the rod chambers at gauge 0
        return actuator.storage(p, jnp.zeros(2), a)

    g = jax.jit(jax.vmap(jax.grad(W)))(P2)
    want = P2 * np.asarray(a.V1) * actuator.capacitance_per_volume(P2, a)
    np.testing.assert_allclose(g, want, rtol=1e-9, atol=1e-18)
    assert float(jnp.min(jax.jit(jax.vmap(W))(P2))) >= 0.0


def test_storage_grows_without_bound_at_cavitation():
    """The barrier: a chamber with finite energy cannot reach p_cav."""
    a = _air().actuator
    floor = float(a.p_cav - a.p_atm)
    d = float(a.p_atm - a.p_cav)
    W = [float(actuator.storage(jnp.full(2, floor + e * d), jnp.zeros(2), a))
         for e in (1e-2, 1e-4, 1e-6)]
    assert W[0] < W[1] < W[2] and W[2] > 100 * W[0]
    assert float(actuator.bulk_modulus(jnp.asarray(floor + 1e-6 * d), a)[0]) < 1.0


def test_air_zero_is_the_thesis_fluid():
    a = default_params().actuator
    rng = np.random.default_rng(0)
    P1, P2 = (jnp.asarray(rng.uniform(-500, 1500, (64, 2)) * PSI) for _ in range(2))
    Q1, Q2 = (jnp.asarray(rng.uniform(-1e-3, 1e-3, (64, 2))) for _ in range(2))
    xd = jnp.asarray(rng.uniform(-0.5, 0.5, (64, 2)))
    dP1, dP2 = actuator.pressure_rates(P1, P2, Q1, Q2, xd, a)
    np.testing.assert_allclose(dP1, a.beta / a.V1 * (Q1 - a.A1 * xd), rtol=1e-13)
    np.testing.assert_allclose(dP2, a.beta / a.V2 * (Q2 + a.A2 * xd), rtol=1e-13)
    W = jax.jit(jax.vmap(lambda u, w: actuator.storage(u, w, a)))(P1, P2)
    want = 0.5 * jnp.sum(a.V1 / a.beta * P1**2 + a.V2 / a.beta * P2**2, axis=1)
    np.testing.assert_allclose(W, want, rtol=1e-13)
    FL = jnp.asarray([250.0, 80.0])
    np.testing.assert_allclose(actuator.load_force(*actuator.pressures_for_load(FL, a), a), FL)


def test_holding_pressures_are_least_storage_and_above_cavitation():
    a = _air().actuator
    FL = jnp.asarray([800.0, -300.0])
    P1, P2 = actuator.pressures_for_load(FL, a)
    np.testing.assert_allclose(actuator.load_force(P1, P2, a), FL, rtol=1e-10)
    assert float(jnp.min(jnp.minimum(P1, P2))) > float(a.p_cav - a.p_atm)

    def W(P2):  # the storage along the line A1 P1 - A2 P2 = FL: least at the split
        return actuator.storage((FL + a.A2 * P2) / a.A1, P2, a)
    for e in (-50.0, 50.0):
        assert float(W(P2 + e)) > float(W(P2))


def test_batched_storage_is_compiled_right():
    """A regression test for XLA CPU's batched compile of a sum of two expm1 of one log
    (jaxlib 0.10 returned wrong sums), which the gas storage once used."""
    a = _air().actuator
    P = jnp.asarray(np.random.default_rng(1).uniform(-5e4, 5e6, (4096, 2)))

    def f(P):
        return actuator.storage(P, P[::-1], a)
    np.testing.assert_allclose(jax.jit(jax.vmap(f))(P), jax.vmap(f)(P), rtol=1e-12)


def test_entrained_air_is_differentiable():
    """d(P rate)/d(air) by forward mode matches a central difference, also from air = 0
    (where a fit of the fraction starts)."""
    base = _air(air=0.0).actuator
    P1, P2 = jnp.asarray([2e4, 3e5]), jnp.asarray([-4e4, 1e5])
    Q1, Q2, xd = jnp.asarray([1e-4, -2e-5]), jnp.asarray([-5e-5, 1e-5]), jnp.asarray([.05, 0.])

    def rate(air):
        a = dataclasses.replace(base, air=air)
        return actuator.pressure_rates(P1, P2, Q1, Q2, xd, a)[1]
    for air0 in (0.0, 0.005):
        x = jnp.full(2, air0)
        jvp = jax.jvp(rate, (x,), (jnp.ones(2),))[1]
        h = 1e-10
        fd = (rate(x + h) - rate(jnp.maximum(x - h, 0.0))) / (h + min(h, air0))
        np.testing.assert_allclose(jvp, fd, rtol=1e-5)


def test_the_fluid_flag_and_plant_file_entry(tmp_path):
    from hydrojax import plant

    p = with_fluid(default_params(), "air")
    path = tmp_path / "air.toml"
    plant.save(p, str(path))
    back = plant.read(str(path)).params
    np.testing.assert_array_equal(back.actuator.air, p.actuator.air)
    with pytest.raises(ValueError, match="fluid: expected one of"):
        with_fluid(p, "oil")
    with pytest.raises(ValueError, match="ActuatorParams.air"):
        dataclasses.replace(p.actuator, air=np.full(2, 1.5))
    with pytest.raises(ValueError, match="ActuatorParams.p_atm"):
        dataclasses.replace(p.actuator, p_cav=2e5)


@pytest.mark.slow  # two 12 s kinematic loops compiled
def test_the_digging_task_with_air_stays_above_cavitation_and_its_ledger_closes():
    """The kinematic law's digging task (imperfect model, rho = 12): with the constant-beta
    fluid the chambers reach below vacuum after the box strike; with entrained air they stay
    above p_cav, and the teleoperator's energy ledger (the fluid's storage is the gas's
    too) closes to roundoff."""
    from hydrojax import teleop
    from hydrojax.numerics import compiler
    from hydrojax.passivity import ledger

    c = teleop.Controller(kind="kinematic", model="imperfect")
    low = {}
    for fluid in ("constant", "air"):
        s = teleop.make_setup(c, params=with_fluid(default_params(), fluid), rho=12.0)
        tr = compiler.jit(lambda s: teleop.simulate(c, s, 12.0))(s)
        assert bool(tr.finite)
        low[fluid] = float(jnp.min(jnp.minimum(tr.y.slave.P1, tr.y.slave.P2)))
        L = ledger.energy_ledger(tr, c, s)
        scale = float(jnp.max(jnp.abs(L["supplied"]["operator"])))
        assert float(jnp.max(jnp.abs(L["residual"]["teleoperator"]))) < 1e-9 * max(scale, 1)
        assert float(jnp.max(jnp.abs(L["residual"]["actuator"]))) < 1e-9 * max(scale, 1)
    a = s.params.actuator
    vacuum = -float(a.p_atm)
    assert low["constant"] < vacuum < float(a.p_cav - a.p_atm) < low["air"]


@pytest.mark.slow  # the closed loop's reverse mode through the gas
def test_the_adjoint_works_through_the_entrained_air():
    """d(final squared coordination error)/d(air) of a 0.2 s locked2 run by the checkpointed
    adjoint matches a central difference."""
    from hydrojax import teleop
    from hydrojax.numerics import paths

    c = teleop.Controller(kind="locked2", passivation=None)
    s0 = teleop.make_setup(c, params=with_fluid(default_params(), "air"), rho=12.0)

    def loss(air):
        s = paths.put(s0, "params.actuator.air", air)
        tr = teleop.simulate(c, s, 0.2)
        return jnp.sum(teleop.coordination_error(tr, s)[-1] ** 2) * 1e6

    f = jax.jit(loss)
    x = jnp.full(2, ENTRAINED_AIR)
    g = jax.jit(jax.grad(loss))(x)
    h = 1e-5
    fd = np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(2)])
    assert np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(g, fd, rtol=1e-3, atol=1e-6 * float(np.max(np.abs(fd))))


@pytest.mark.slow  # an output-error fit
def test_the_entrained_air_fraction_is_identified_from_a_valve_prbs_log():
    """From a clean PRBS log of a plant with 0.5 % air, the output-error fit of the fluid
    group recovers the fraction from 0.2 %; from a constant-beta start it says how to
    start."""
    from hydrojax.studies import synthetic_logs
    from identification import parameters, valve

    truth = with_fluid(default_params(), "air")
    log = synthetic_logs.make("valve-prbs", params=truth, duration=0.5)
    start = dataclasses.replace(truth, actuator=dataclasses.replace(
        truth.actuator, air=np.full(2, 0.002)))
    r = valve.fit(log, start, groups=("fluid",))
    assert r.status == "converged"
    got = np.array([r.values[f"actuator.air[{i}]"] for i in range(2)])
    np.testing.assert_allclose(got, ENTRAINED_AIR, rtol=1e-6)
    assert all(np.isfinite(r.std_err[f"actuator.air[{i}]"]) for i in range(2))
    with pytest.raises(ValueError, match="positive start"):
        parameters.space(default_params(), ("fluid",))


@pytest.mark.slow  # a sampled kinematic run compiled
def test_cli_simulate_names_the_fluid_and_writes_the_haptic_torque(tmp_path, capsys):
    from hydrojax import cli

    out = tmp_path / "run.npz"
    rc = cli.main(["simulate", "--controller", "kinematic", "--duration", "0.3", "--fluid",
                   "air", "--out", str(out), "--json", "--quiet"])
    import json

    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["fluid"] == "air" and d["air"] == [ENTRAINED_AIR] * 2
    assert len(d["min_pressure_psi"]) == 2 and d["below_vacuum"] is False
    z = np.load(out)
    assert z["Fq"].shape == z["Tq"].shape == (301, 2) and np.all(np.isfinite(z["Fq"]))


@pytest.mark.slow  # three PRBS fits
def test_the_air_fraction_standard_error_holds_on_noisy_logs():
    """On 1 s PRBS logs with realistic transducer noise (three seeds), the fitted fraction
    lies within 3 robust standard errors of the truth: the fit's start states are fitted
    with it (``valve.fit(fit_start=...)``), without which one seed was 34 sigma off."""
    from hydrojax.studies import synthetic_logs
    from identification import valve

    truth = with_fluid(default_params(), "air")
    start = dataclasses.replace(truth, actuator=dataclasses.replace(
        truth.actuator, air=np.full(2, 0.002)))
    for seed in (1, 2, 3):
        log = synthetic_logs.make("valve-prbs", params=truth, duration=1.0, noise=1.0,
                                  seed=seed)
        r = valve.fit(log, start, groups=("fluid",))
        assert r.extra is not None and np.shape(r.extra) == (6,)
        for i in range(2):
            k = f"actuator.air[{i}]"
            assert abs(r.values[k] - ENTRAINED_AIR) < 3 * r.std_err_robust[k], (seed, k, r)
