import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax import cli, teleop
from hydrojax.controllers import bondgraph
from hydrojax.numerics import compiler
from hydrojax.passivity import adversary, certificate, ledger, verdict, verify
from hydrojax.passivity.ledger import Record

T = np.linspace(0.0, 1.0, 1001)


def _synthetic(storage_of):
    """run(level, eps) for a made-up system whose storage is ``storage_of(t, h, eps)``
    against the supply ``S = t`` (h = the step of the level)."""
    def run(level, eps):
        h = 1e-2 / 2**level
        return Record(T, T.copy(), storage_of(T, h, eps))
    return run


@pytest.mark.parametrize("name, storage, eps, expected", [
    # dissipates half its supply, integration error O(h^4) on top
    ("dissipative", lambda t, h, e: 0.5 * t + 3.0 * h**4 * np.sin(9 * t), None, "passive"),
    # lossless; the integrator creates energy like O(h^4) t
    ("lossless, coarse step", lambda t, h, e: t + 2e3 * h**4 * t, None, "numerical-leak"),
    # creates 10 % of its supply whatever the step
    ("active", lambda t, h, e: 1.1 * t, None, "violation"),
    # the deficit grows like delta(eps) t, delta shrinking with eps
    ("nearly", lambda t, h, e: t + e * t, (0.1, 0.05, 0.01), "nearly-passive"),
    # the deficit grows, but not less with smaller eps: a violation still
    ("not nearly", lambda t, h, e: t + 0.05 * t, (0.1, 0.05, 0.01), "violation"),
    # a bounded transient c(1 - exp(-t/tau)): passive with c^2 = W(0) + c ((2.2))
    ("transient", lambda t, h, e: t + 1e-3 * (1 - np.exp(-t / 0.01)), None, "passive"),
])
def test_verdict_rules_on_synthetic_runs(name, storage, eps, expected):
    v = verdict.assess(_synthetic(storage), steps=100, eps=eps, witness={"case": name})
    assert v.verdict == expected, (name, v)
    assert (v.margin >= 0) == (expected == "passive")
    if expected == "violation":
        assert v.witness["case"] == name and v.witness["deficit"] > v.tolerance
    if expected == "numerical-leak":
        assert 3.0 < v.observed_order < 5.0  # the integrator's order 4
    if name == "transient":
        assert v.transient == pytest.approx(1e-3, rel=1e-6)


def test_verdict_rejects_bad_input():
    run = _synthetic(lambda t, h, e: t)
    with pytest.raises(ValueError, match="refine"):
        verdict.assess(run, steps=10, refine=1)
    with pytest.raises(ValueError, match="eps"):
        verdict.assess(run, steps=10, eps=(0.1,))
    with pytest.raises(ValueError, match="not finite"):
        verdict.assess(_synthetic(lambda t, h, e: t * np.nan), steps=10)


NOT_PASSIVE_POINTWISE = ("valve-unpassified", "closed-loop-locked2")


@pytest.mark.parametrize("target", [
    pytest.param(t, marks=pytest.mark.slow) if t.endswith(("locked4", "locked2")) else t
    for t in certificate.TARGETS])
def test_pointwise_certificate(target):
    """dW/dt <= s at random (state, input) samples for every passive block, the kinematic
    closed loop and the 4th-order locked loop (theorem 2: Omega4 <= 0); the unpassified valve
    has a witness where dW/dt > s, and so has the 2nd-order locked loop, whose (5.37) keeps
    qL'^T Psi^-T z1 (passive only once integrated, theorem 4)."""
    c = certificate.certificate(target, key=jax.random.PRNGKey(1), n=512)
    if target in NOT_PASSIVE_POINTWISE:
        assert not c["passive"] and c["max_excess"] > 1.0  # W, far beyond roundoff
        sample, excess = certificate._excess_fn(target, teleop.default_params())
        leaves, tree = jax.tree_util.tree_flatten(sample(jax.random.PRNGKey(0)))
        wit = jax.tree_util.tree_unflatten(tree, [
            jnp.asarray(v) for v in jax.tree_util.tree_leaves(
                c["witness"], is_leaf=lambda x: isinstance(x, list))])
        assert float(excess(wit)[0]) == pytest.approx(c["max_excess"], rel=1e-9)
    else:
        assert c["passive"], c


@pytest.mark.slow  # optax search (test_valve shows the unpassified valve non-passive fast)
def test_adversary_finds_the_unpassified_valve_and_not_the_passified_one():
    bad = adversary.adversary("valve-unpassified", steps=5, restarts=4)
    good = adversary.adversary("valve", steps=5, restarts=4)
    assert bad["violation"] and bad["worst"] < -1.0  # J extracted beyond W(0)
    assert adversary.replay(bad["witness"]) == pytest.approx(bad["worst"], rel=1e-9)
    assert not good["violation"] and good["worst"] >= -good["tolerance"]


def test_energy_ledger_closes_and_ports_add_up():
    # the continuous-time law: its controller is lossless against the flywheel, so every
    # block's closure is integration error (the sampled law's is not: sampled_passivity)
    c = teleop.Controller(kind="kinematic", sampled=False)
    s = teleop.make_setup(c)
    tr = compiler.jit(lambda s: teleop.simulate(c, s, 1.0))(s)
    L = ledger.energy_ledger(tr, c, s)
    scale = float(ledger.energy_scale(L))
    for name, r in L["residual"].items():
        assert float(jnp.max(jnp.abs(r))) < 1e-9 * scale, name
    for port in ("operator", "environment"):
        p = L["ports"][port]
        np.testing.assert_allclose(p["in"] - p["out"], p["net"], atol=1e-12 * scale)
        assert float(p["in"][-1]) >= 0 and float(p["out"][-1]) >= 0
    for name, d in L["dissipated"].items():
        assert float(jnp.min(jnp.diff(d))) >= -1e-12 * scale, name  # never negative
    assert float(L["dissipated"]["valve"][-1]) > 0


def test_broken_controller_shows_in_the_valve_closure():
    """Without the passifying feedback the valve's closure residual is the pump's power,
    not integration error: the ledger locates the slip in the valve."""
    c = teleop.Controller(kind="kinematic", sampled=False)
    s = adversary.broken(teleop.make_setup(c))
    tr = compiler.jit(lambda s: teleop.simulate(c, s, 0.5))(s)
    L = ledger.energy_ledger(tr, c, s)
    res = {k: float(jnp.max(jnp.abs(v))) for k, v in L["residual"].items()}
    assert res["valve"] > 1e3 * res["actuator"] and res["valve"] > 1e-6


@pytest.mark.slow  # the command end to end (the certificate and adversary are tested directly)
def test_cli_verify_subsystem(capsys):
    rc = cli.main(["verify", "--subsystem", "valve-unpassified", "--steps", "2",
                   "--samples", "256", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert out["target"] == "valve-unpassified" and out["verdict"] == "violation"
    assert out["margin"] < 0 and out["witness"] is not None and "ledger_residual" in out


# --- closed-loop verdicts, batched over rho (slow) ----------------------------------------

RHOS = [6.0, 12.0, 18.0]


@pytest.mark.slow
def test_passified_closed_loop_is_passive_for_every_rho():
    # the continuous-time design whose passivity theorem 1 proves (the 1 kHz sampled law's
    # verdicts: experiments/sampled_passivity.py, docs/passivity.md)
    c = teleop.Controller(kind="kinematic", sampled=False)
    vs, rows = verify.closed_loop(c, teleop.make_setup(c), RHOS, 1.0)
    assert [v.verdict for v in vs] == ["passive"] * len(RHOS), vs
    # the energy ledger closes to integration error: ~5e-13 of the 400 J initial storage
    assert all(r["ledger_residual"] < 1e-12 * r["initial_storage"] for r in rows), rows


@pytest.mark.slow  # the joystick verified at coarse steps for every rho (the rule itself:
# test_verdict_rules_on_synthetic_runs)
def test_coarse_step_is_a_numerical_leak():
    """The joystick is lossless: at a 10 ms step (RK4, operator impedance on the digging
    reference) its energy balance leaks, and the leak shrinks at the integrator's order;
    at the default 1 ms / 10 sub-steps it is passive. Batched over rho."""
    coarse = verify.joystick(RHOS, 12.0, dt=1e-2, substeps=1)
    fine = verify.joystick(RHOS, 12.0)
    assert [v.verdict for v in coarse] == ["numerical-leak"] * len(RHOS), coarse
    assert all(3.5 < v.observed_order < 5.5 for v in coarse)
    assert [v.verdict for v in fine] == ["passive"] * len(RHOS), fine


@pytest.mark.slow
def test_imperfect_model_is_nearly_passive_with_delta_shrinking():
    """Theorems 7/9: an over-estimated friction (part of TE) makes the imperfect-model
    controller inject energy at a rate delta that shrinks with the model error eps. Shown
    on the literal arm, with the gains it was studied with (docs/teleoperation.md, finding 1):
    on the calibrated arm a 10-40 % over-estimate injects nothing measurable within 1 s
    (passive), and 2-5x over-estimates are violations whose rate shrinks with eps."""
    c = teleop.Controller(kind="locked2", model="imperfect", sampled=False)
    s = teleop.make_setup(c, params=hj.default_params("literal"),
                          gains=bondgraph.BondgraphGains(KE=(4.0e4, 1.0e4), BE=(6.0e2, 1.5e2)))

    def family(setup, eps):
        return dataclasses.replace(setup, estimate=teleop.mismatched_estimate(
            setup.params, inertia=1.0, friction=1.0 + eps))

    vs, _ = verify.closed_loop(c, s, [12.0], 0.4, eps=(0.4, 0.2, 0.1), family=family)
    for v in vs:
        assert v.verdict == "nearly-passive", v
        d = list(v.delta.values())
        assert d[0] > d[1] > d[2] > 0


@pytest.mark.slow
def test_adversary_breaks_the_broken_controller_only():
    """Same budget for both: the controller without the valve's passifying feedback is
    driven into a dissipation-inequality violation; the passified loop is not."""
    c = teleop.Controller(kind="kinematic", sampled=False)
    s = teleop.make_setup(c)
    kw = dict(steps=1, restarts=6, duration=0.3, objective="dissipation", seed=0)
    bad = adversary.adversary((c, adversary.broken(s)), **kw)
    good = adversary.adversary((c, s), **kw)
    assert bad["violation"], bad["worst"]
    assert not good["violation"] and good["worst"] >= -good["tolerance"]


@pytest.mark.slow
def test_unpassified_valve_in_the_loop_is_a_violation_for_every_rho():
    """The kinematic controller on valves without the passifying feedback, pushed by a
    steady 300 N environment force: the pump's power KQ xv FL is a real, growing deficit
    (not integration error), with a witness; the passified loop under the same forces is
    passive."""
    c = teleop.Controller(kind="kinematic", sampled=False)
    s = teleop.make_setup(c)
    s = dataclasses.replace(s, scenario=teleop.ports_scenario((0.5, 0.5), (300.0, 300.0)))
    bad, _ = verify.closed_loop(c, adversary.broken(s), RHOS, 0.3)
    good, _ = verify.closed_loop(c, s, RHOS, 0.3)
    assert [v.verdict for v in bad] == ["violation"] * len(RHOS), bad
    assert all(v.witness["deficit"] > 1e3 * v.tolerance for v in bad)
    assert [v.verdict for v in good] == ["passive"] * len(RHOS), good


@pytest.mark.slow
def test_cli_verify_controller_batched_with_plots(capsys, tmp_path):
    rc = cli.main(["verify", "--controller", "kinematic", "--rho", "6", "12", "--duration",
                   "0.3", "--plot", str(tmp_path), "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["verdict"] == "passive" and out["margin"] >= 0
    assert out["law"] == "sampled" and out["horizon_s"] == 0.3  # a verdict states both
    assert [r["rho"] for r in out["runs"]] == [6.0, 12.0]
    assert out["ledger_residual"] < 1e-9
    assert all((tmp_path / f).stat().st_size > 0 for f in ("ledger.png", "supply.png"))
