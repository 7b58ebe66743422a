"""The experiment scripts' analysis, the claims table generated from their JSON, and the
benchmark driver's goal rows."""

import json
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import _digging, benchmarks, claims
from hydrojax import teleop
from hydrojax.numerics import compiler
from hydrojax.numerics.solvers import RK4
from hydrojax.plant.models import joystick


def _window(f):
    t = np.arange(0.0, 2.0, 1e-3)
    return t, np.stack([f(t), 0.5 * f(t)], axis=1)


def test_ringing_tells_a_ringing_force_from_a_step_and_an_impact_spike():
    tc = np.array([0.5])
    step = lambda t: np.tanh((t - 0.5) / 0.02)  # noqa: E731
    spike = lambda t: np.exp(-((t - 0.55) / 0.01) ** 2) - 0.3 * np.exp(  # noqa: E731
        -((t - 0.58) / 0.01) ** 2)
    ring = lambda t: np.where(t > 0.5, np.exp(-(t - 0.5) / 0.15)  # noqa: E731
                              * np.sin(2 * np.pi * 40 * (t - 0.5)), 0.0) + 0.2 * t
    assert max(_digging.ringing(*_window(step), tc)) <= 3
    assert max(_digging.ringing(*_window(spike), tc)) <= 5
    assert min(_digging.ringing(*_window(ring), tc)) >= claims.RINGING
    assert _digging.ringing(*_window(step), np.array([])) == [None, None]
    smooth = max(_digging.highpass_fraction(*_window(step), tc, 1e-3))
    assert smooth < 0.3 * max(_digging.highpass_fraction(*_window(ring), tc, 1e-3))


@pytest.mark.slow  # a closed loop of its own
def test_haptic_torque_is_the_torque_that_drove_the_joystick():
    """(3.1) along a logged run of the 1 kHz sampled kinematic law: over each sample the
    change of q' equals the joystick's acceleration under the recomputed Fq, held from the
    sample instant (trapezoid over the sample, to 1 %, O(dt^2), after the first 50 ms of
    start-up transient), and not without it. The plain hold: a passivation's midpoint
    extrapolation and correction are not in the recomputed torque (its docstring)."""
    ctrl = teleop.Controller(kind="kinematic", passivation=None)
    s = teleop.make_setup(ctrl)
    tr = compiler.jit(lambda s: teleop.simulate(ctrl, s, 0.4))(s)
    Fq = np.asarray(teleop.haptic_torque(tr, ctrl, s))
    Tq = np.asarray(teleop.signals(tr, s)["Tq"])
    qd = np.asarray(tr.y.qd)
    dt = float(tr.t[1] - tr.t[0])
    fd = (qd[1:] - qd[:-1]) / dt
    a = compiler.jit(jax.vmap(lambda q, v, f, T: joystick.acceleration(q, v, f, T,
                                                                  s.params.joystick)))

    def acc(F):  # the sample's Fq at both ends of the sample
        return 0.5 * (np.asarray(a(tr.y.q[:-1], tr.y.qd[:-1], F[:-1], Tq[:-1]))
                      + np.asarray(a(tr.y.q[1:], tr.y.qd[1:], F[:-1], Tq[1:])))

    k = slice(50, None)
    scale = np.max(np.abs(fd[k]))
    assert np.max(np.abs(acc(Fq) - fd)[k]) < 1e-2 * scale
    assert np.max(np.abs(acc(0 * Fq) - fd)[k]) > 0.1 * scale
    with pytest.raises(ValueError, match="derivative='fd'"):
        teleop.haptic_torque(tr, teleop.Controller(kind="locked2", derivative="fd"), s)


@pytest.mark.slow  # three closed loops (python -m experiments runs them all)
def test_digging_experiment_writes_its_json_and_figures(tmp_path):
    # the kinematic loop compiles ~5x faster than locked2; the plumbing is the same
    res = _digging.experiment("kinematic", (12.0, 18.0), 0.3, ("a.png", "b.png"), ("7.7", "7.8"),
                              "locked_force", str(tmp_path))
    assert [os.path.exists(tmp_path / f) for f in ("a.png", "b.png")] == [True, True]
    assert [r["rho"] for r in res["runs"]] == [12.0, 18.0]
    for r in res["runs"]:
        assert r["finite"] and len(r["series_100hz"]["t"]) == 31
        assert all(np.isfinite(r["max_abs_coordination_error_in"]))
    # the default task: the box 40 mm under the ground, which every controller reaches
    assert res["box_top_below_ground_m"] == pytest.approx(0.04)
    assert all("box_spring_force_peak_N" in r for r in res["runs"])


def _fake(out, **runs):
    os.makedirs(out, exist_ok=True)
    errors = {}
    for name, (E, lf_scale, extrema, T) in runs.items():
        kind = name.split("_")[1]
        errors[{"3": "kinematic", "5": "locked4", "7": "locked2"}[kind[0]]] = E
        t = np.arange(0, T + 1e-9, 0.01)
        run = {"max_abs_coordination_error_in": [E, E / 2], "haptic_extrema": [extrema, 1],
               "locked_force_extrema": [extrema, 1],
               "series_100hz": {"t": t.tolist(), "locked_force": (lf_scale * np.stack(
                   [np.sin(t), np.cos(t)], 1)).tolist()}}
        with open(os.path.join(out, f"{name}.json"), "w") as f:
            json.dump({"duration_s": T, "runs": [run, run]}, f)
    rig = {"thesis_in": {"kinematic": 0.5, "locked4": 0.1, "locked2": 0.01}, "controllers": {
        k: {c: {"max_abs_coordination_error_in": [E, E / 2]} for c in ("ideal", "rig")}
        for k, E in errors.items()}}
    with open(os.path.join(out, "rig_errors.json"), "w") as f:
        json.dump(rig, f)


def test_claim_verdicts_follow_the_numbers(tmp_path):
    ok = str(tmp_path / "ok")
    _fake(ok, fig7_3_kinematic=(0.3, 10.0, 12, 6.0), fig7_5_locked4=(0.05, 10.0, 2, 3.0),
          fig7_7_locked2=(0.005, 2.0, 2, 6.0))
    rows = {r[0]: r[4] for r in claims.claims(ok)}
    assert rows["max coordination error, kinematic"] == "agrees (bound)"
    assert rows["coordination ranks kinematic > 4th > 2nd"] == "agrees"
    assert rows["locked-force range, 2nd-order / 4th-order"] == "agrees"
    assert rows["haptic torque oscillates on box contact, kinematic"] == "agrees"
    bad = str(tmp_path / "bad")
    _fake(bad, fig7_3_kinematic=(0.6, 10.0, 2, 6.0), fig7_5_locked4=(1e-9, 10.0, 9, 3.0),
          fig7_7_locked2=(0.005, 9.0, 2, 6.0))
    rows = {r[0]: r for r in claims.claims(bad)}
    assert rows["max coordination error, kinematic"][4] == "differs"
    assert rows["coordination ranks kinematic > 4th > 2nd"][4] == "differs"
    assert rows["locked-force range, 2nd-order / 4th-order"][4] == "differs"
    assert rows["haptic torque oscillates on box contact, kinematic"][4] == "differs"
    assert rows["no oscillation of the locked-system force on contact, 4th-order"][4] == \
        "differs"
    # a disagreement always carries its reason
    assert all(r[5] for r in rows.values() if r[4] == "differs")


def test_readme_and_docs_results_are_generated_from_the_committed_json():
    assert claims.main(["--check"]) == 0, "run python -m experiments.claims"


def test_benchmark_goal_rows():
    out = {"forward_sampled": {"speedup_vs_scipy": 80.0, "ratio_vs_diffrax": 0.6},
           "forward": {"speedup_vs_scipy": 0.5},
           "grad_closed_loop": {"reverse_over_forward": 3.0}}
    g = {(r["section"], r["quantity"]): r["met"] for r in benchmarks.goals(out)}
    assert g[("forward_sampled", "speedup_vs_scipy")] is True
    assert g[("forward_sampled", "ratio_vs_diffrax")] is False
    assert g[("forward", "speedup_vs_scipy")] is False
    assert g[("grad_closed_loop", "reverse_over_forward")] is True
    assert g[("batch", "per_traj_speedup_at_256")] is None
    assert "NO" in benchmarks.table(out)


@pytest.mark.slow
def test_quick_benchmarks_run_every_section(tmp_path):
    """``python -m experiments.benchmarks --quick`` as CI-sized checks: every section runs
    (devices in the quick process itself, with two CPU devices) and its JSON has each
    goal's number; written to a temporary folder, not over the committed one."""
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-m", "experiments.benchmarks", "--quick", "--out",
                        str(tmp_path)], cwd=root, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    with open(tmp_path / "benchmarks_quick.json") as f:
        out = json.load(f)
    assert out["quick"] and len(out["jax_devices"]) == 2
    for name in benchmarks.SECTIONS:
        assert "error" not in out[name], (name, out[name].get("error"))
    assert out["devices"]["process"].startswith("in place")
    assert all(r["value"] is not None for r in out["goals"]), out["goals"]
    assert out["grad"]["gradient_finite"]


@pytest.mark.slow
def test_the_accelerator_command_runs_on_a_cpu(tmp_path):
    """``--only accelerator --quick``: the GPU's command, at small sizes on this CPU; its
    JSON has a row per size and says which device it ran on."""
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-m", "experiments.benchmarks", "--only",
                        "accelerator", "--quick", "--out", str(tmp_path)], cwd=root,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    with open(tmp_path / "benchmarks_quick.json") as f:
        acc = json.load(f)["accelerator"]
    assert acc["platform"] == "cpu" and acc["single_s"] > 0
    assert [r["batch"] for r in acc["rows"]] == [4, 16]
    assert all(r["s_per_trajectory"] > 0 for r in acc["rows"])


def test_rel_error_is_per_component_range():
    X = teleop.initial_state(teleop.make_setup())
    Y = jax.tree_util.tree_map(lambda a: np.stack([a, a + 1.0]), X)
    Z = jax.tree_util.tree_map(lambda a: a.copy(), Y)
    Z = Z._replace(q=Z.q + 0.01)  # q spans 1.0 along Y: 1 % of its range
    assert benchmarks.rel_error(Z, Y) == pytest.approx(0.01)


def test_profile_attribution_charges_kernels_to_their_source_functions():
    """experiments/profile_batch: each fused kernel's time goes to the function most of
    its operations came from (read from the compiled HLO's stack frames)."""
    import jax.numpy as jnp

    from experiments.perf import profile_batch

    def heavy_part(x):
        return jnp.sin(x) * jnp.cos(2 * x) + jnp.exp(-x * x)

    def light_part(x):
        return jnp.cumsum(x)  # a reduce-window: its own kernel

    fn = compiler.jit(lambda x: light_part(heavy_part(x)))
    hlo = fn.lower(jnp.ones(64)).compile().as_text()
    kernels = re.findall(r"%([\w.-]+) = \S+ fusion\(", hlo)
    assert kernels, "expected fused kernels in the compiled program"
    owners = profile_batch.attribute(hlo, {k: (10.0, 1) for k in kernels}, depth=1)
    named = " ".join(k for _, k in owners)
    assert "heavy_part" in named
    assert sum(owners.values()) == pytest.approx(10.0 * len(kernels))


def test_layout_benchmark_versions_compute_the_same_trajectory():
    from experiments.perf import bench_layout as bl

    p = jnp.stack([jnp.linspace(0.5, 2.0, 3), jnp.full(3, 0.1)], axis=1)
    arr = jax.vmap(bl.run("array", 7))(p)
    np.testing.assert_allclose(jax.vmap(bl.run("soa", 7))(p), arr, rtol=1e-14)
    sc = jnp.stack(jax.vmap(bl.run("scalars", 7))(p), axis=1).reshape(3, 2, 2)
    np.testing.assert_allclose(sc, arr, rtol=1e-12)
    assert not np.allclose(arr, 0.3)  # it moved


@pytest.mark.slow
def test_contact_rings_the_kinematic_haptics_only():
    """Figs. 7.4, 7.6, 7.8 (docs/teleoperation.md, finding 4): when the bucket strikes the
    wooden box, the 1 kHz sampled kinematic law's haptic torque rings (>= claims.RINGING
    extrema in the contact window, near the 500 Hz Nyquist frequency), the same law in
    continuous time does not, and the 2nd-order locked law's locked-system force does not."""
    def count(kind, sampled, key, duration):
        c = teleop.Controller(kind=kind, sampled=sampled)
        s = teleop.make_setup(c, alpha=_digging.ALPHA, scenario=_digging.scenario())

        def one(s):
            tr = teleop.simulate(c, s, duration)
            return tr, {**teleop.signals(tr, s), "Fq": teleop.haptic_torque(tr, c, s)}

        tr, sig = compiler.jit(one)(s)
        on = _digging.contact_onsets(tr, s)
        assert len(on) > 0, (kind, sampled)  # the operator reaches the box
        f = np.asarray(sig[key])
        t = np.asarray(tr.t)
        n = max(_digging.ringing(t, f, on))
        spec = 0.0
        if sampled and kind == "kinematic":  # where the ringing sits in frequency
            w = (t >= on[0]) & (t <= on[0] + 0.5)
            x = f[w, 1] - f[w, 1].mean()
            X = np.abs(np.fft.rfft(x * np.hanning(x.size)))
            spec = np.fft.rfftfreq(x.size, float(t[1] - t[0]))[np.argmax(X[1:]) + 1]
        return n, spec

    n, hz = count("kinematic", True, "Fq", 3.9)
    assert n >= claims.RINGING and hz > 400.0, (n, hz)
    assert count("kinematic", False, "Fq", 3.9)[0] < claims.RINGING
    assert count("locked2", True, "locked_force", 5.4)[0] < claims.RINGING


@pytest.mark.slow
def test_sampled_benchmark_engines_integrate_the_same_held_law():
    """experiments/bench_sampled: one_sample from each state of a trajectory reproduces the
    trajectory's next state (the local error's test is the simulation's own step), and
    scipy restarted at every sample with the held output, at tight tolerances, follows
    the same trajectory (the baseline integrates the same system)."""
    from jax.flatten_util import ravel_pytree

    from experiments import bench_sampled
    from hydrojax.numerics import compiler

    ctrl, setup = bench_sampled._problem()
    n, S = 10, 20  # 10 samples compared; each state's range taken over 200
    ref = compiler.jit(lambda: teleop.simulate(ctrl, setup, 0.2, solver=RK4(S)).y)()
    ks = np.arange(n)
    starts = jax.tree_util.tree_map(lambda a: a[:n], ref)
    ends = bench_sampled.one_sample(ctrl, S)(setup, starts, ks)
    assert bench_sampled.local_error(ends, ref, ks) < 1e-12
    loop = bench_sampled.ScipyLoop(ctrl, setup)
    scale = bench_sampled._scale(ref)
    ys, calls = loop.run(loop.y0, 0, n, "RK45", 1e-10, 1e-10 * scale)
    flat = np.asarray(jax.vmap(lambda X: ravel_pytree(X)[0])(ref))[1:n + 1]
    worst = np.max(np.abs(ys - flat) / scale)
    assert worst < 1e-6 and calls > 6 * n
    # and with each sample restarted from the trajectory's states: the local error
    err, _, _ = bench_sampled._local_error(loop, ref, [0], n, "RK45", 1e-10, 1e-10 * scale)
    assert err < 1e-6


@pytest.mark.slow  # scipy's simulation of a 0.2 s log, hydrojax's residual compiled
def test_the_scipy_fit_simulates_the_valve_fits_model():
    """bench_fit's scipy side (solve_ivp per constant-command interval on the jitted
    right-hand side) gives valve.fit's residuals, to the integrators' errors, at the
    start and 30 % off; so its ``speedup_vs_scipy`` compares one model."""
    import hydrojax as hj
    from experiments import bench_fit
    from hydrojax.studies import synthetic_logs
    from identification import valve

    p = hj.default_params()
    log = synthetic_logs.make("valve-prbs", duration=0.2, noise=1.0, seed=1)
    user = bench_fit.ScipyValveFit(log, p, bench_fit.states_range(log, p))
    ours = valve.residual_fn(log)
    for z in (np.zeros(user.space.size), np.full(user.space.size, 0.26)):
        theirs = user.residual(z, "RK45")
        mine = np.asarray(ours(user.space.to_params(jnp.asarray(z))))
        assert theirs.shape == mine.shape
        assert np.max(np.abs(theirs - mine)) < 1e-3 * np.max(np.abs(mine))
