import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrojax.cli import main
from hydrojax.cli.demo import DEMO_SUBSTEPS
from hydrojax.numerics import paths
from hydrojax.numerics.solvers import RK4


@pytest.mark.slow  # two locked2 runs of 12 s and their figures (simulate's JSON: quick suite)
def test_demo_json_and_files(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path), "--json", "--quiet", "--duration", "1.0"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["finite"] is True and [r["rho"] for r in out["runs"]] == [12.0, 18.0]
    for r in out["runs"]:
        assert r["steps"] == 1000 and max(r["max_abs_coordination_error_in"]) < 0.5
    for name in ("displacements.png", "locked_force.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["finite"] is True and summary["substeps"] == DEMO_SUBSTEPS


@pytest.mark.slow
def test_demo_substeps_reach_the_sampled_benchmarks_accuracy():
    """The demo's sub-steps (fewer than the library's default) keep its locked2 loop within
    forward_sampled's stated accuracy of a 40 sub-step reference, one sample at a time and
    over the run, at the demo's larger rho. The plain hold: the one-sample runs start from
    logged states, without the passivation's own state; the field and its steps are the
    same."""

    import jax

    from experiments import bench_sampled
    from experiments.benchmarks import rel_error
    from hydrojax import teleop
    from hydrojax.io.units import INCH
    from hydrojax.numerics import compiler

    ctrl = teleop.Controller(kind="locked2", model="perfect", passivation=None)
    base = teleop.make_setup(ctrl, alpha=5.0 * INCH)
    setup = paths.put(base, "gains.rho", 18.0)

    def sim(S):
        return compiler.jit(lambda s: teleop.simulate(ctrl, s, 1.0, solver=RK4(S)).y)(setup)

    ref = sim(40)
    ks = np.arange(1000)
    starts = jax.tree_util.tree_map(lambda a: a[:-1], ref)
    local = bench_sampled.local_error(
        bench_sampled.one_sample(ctrl, DEMO_SUBSTEPS)(setup, starts, ks), ref, ks)
    assert local < bench_sampled.ACCURACY / 10
    assert rel_error(sim(DEMO_SUBSTEPS), ref) < bench_sampled.ACCURACY


def test_simulate_adaptive_needs_the_continuous_law(capsys):
    for argv, what in ((["--method", "adaptive"], "--continuous"),
                       (["--continuous", "--method", "adaptive", "--rtol", "0"], "--rtol"),
                       (["--continuous", "--method", "adaptive", "--rtol", "2"], "--rtol")):
        rc = main(["simulate", "--controller", "kinematic", "--duration", "0.05", *argv])
        err = capsys.readouterr().err
        assert rc == 2 and what in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_simulate_adaptive_json(capsys):
    rc = main(["simulate", "--controller", "kinematic", "--continuous", "--method",
               "adaptive", "--rtol", "1e-7", "--duration", "0.1", "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["finite"] is True and out["law"] == "continuous"
    assert out["method"] == "adaptive" and out["rtol"] == 1e-7 and "substeps" not in out
    assert out["steps"] == 100


def test_simulate_json_contract(tmp_path, capsys):
    npz = tmp_path / "run.npz"
    rc = main(["simulate", "--controller", "kinematic", "--rho", "12", "--duration", "0.5",
               "--substeps", "4", "--json", "--quiet", "--out", str(npz)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("controller", "model", "rho", "duration_s", "steps", "finite",
                "max_abs_coordination_error_in", "rms_coordination_error_in",
                "supply_integral_min", "initial_storage", "wall_s", "law", "sample_hz",
                "reading"):
        assert key in out, key
    assert out["steps"] == 500 and len(out["max_abs_coordination_error_in"]) == 2
    assert out["law"] == "sampled" and out["sample_hz"] == 1000.0
    assert out["reading"] == "calibrated" and out["rig"] == "ideal" and out["substeps"] == 4
    data = np.load(npz, allow_pickle=False)
    assert data["x"].shape == (501, 2)


def test_info_json_for_each_reading(capsys):
    assert main(["info", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {"modes_hz", "valve_bandwidth_hz", "gravity_fraction_of_stall"} <= set(rep)
    # [plant]'s anchor: a 1 psi transducer resolves the stick's holding pressure
    assert rep["reading"] == "calibrated" and rep["holding_pressure_psi"][0] >= 5.0
    assert main(["info", "--json", "--reading", "literal"]) == 0
    lit = json.loads(capsys.readouterr().out)
    assert lit["reading"] == "literal" and lit["holding_pressure_psi"][0] < 1.0


@pytest.mark.parametrize("argv,field", [
    (["demo", "--duration", "-1"], "--duration"),
    (["simulate", "--controller", "locked2", "--rho", "0"], "--rho"),
])
def test_bad_input_is_a_clear_error(argv, field):
    r = subprocess.run([sys.executable, "-m", "hydrojax.cli", *argv], capture_output=True,
                       text=True)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr


def test_console_script_help():
    r = subprocess.run([sys.executable, "-m", "hydrojax.cli", "--help"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and "simulate" in r.stdout


def test_only_the_console_script_freezes_the_garbage_collector(monkeypatch, capsys):
    import gc

    from hydrojax import cli

    before = gc.get_freeze_count()
    assert main(["info", "--json"]) == 0 and gc.get_freeze_count() == before
    monkeypatch.setattr(sys, "argv", ["hydrojax", "info", "--json"])
    try:
        assert cli.entry() == 0 and gc.get_freeze_count() > before
    finally:
        gc.unfreeze()
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["reading"] == "calibrated"


def _bad_npz_files(tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, t=np.arange(10) * 1e-3, x1_m=np.zeros(10))
    raw = good.read_bytes()
    (tmp_path / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "empty.npz").write_bytes(b"")
    (tmp_path / "text.npz").write_text("t,x1_m\n0,0\n")
    corrupt = bytearray(raw)
    corrupt[len(raw) // 3] ^= 0xFF
    (tmp_path / "corrupt.npz").write_bytes(bytes(corrupt))
    np.save(tmp_path / "array.npy", np.zeros(3))
    (tmp_path / "array.npy").rename(tmp_path / "array.npz")
    return ["truncated.npz", "empty.npz", "text.npz", "corrupt.npz", "array.npz"]


def _one_line_error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, (argv, rc, err)
    assert err and "\n" not in err and "Traceback" not in err, (argv, err)
    return err


def test_bad_input_is_refused_before_any_work(tmp_path, capsys):
    """[cli]'s Done-when cases and their neighbours: exit 2, one line naming the argument
    or the file, no traceback, nothing computed."""
    for name in _bad_npz_files(tmp_path):
        err = _one_line_error(capsys, ["fit", "--log", str(tmp_path / name), "--params",
                                       "valve"])
        assert name in err
    assert "it is text" in _one_line_error(capsys, ["fit", "--log", str(tmp_path / "text.npz"),
                                                    "--params", "valve"])
    assert "single .npy array" in _one_line_error(
        capsys, ["fit", "--log", str(tmp_path / "array.npz"), "--params", "valve"])
    sim = ["simulate", "--controller", "kinematic"]
    assert "--out" in _one_line_error(capsys, sim + ["--out", str(tmp_path / "no/dir/r.npz")])
    for bad in ("inf", "nan", "-1", "0", "abc"):
        assert "--duration" in _one_line_error(capsys, sim + ["--duration", bad])
    assert "at most 3600 s" in _one_line_error(capsys, sim + ["--duration", "1e7"])
    assert "at least 0.01 s" in _one_line_error(capsys, sim + ["--duration", "1e-9"])
    assert "at least 0.1 s" in _one_line_error(capsys, ["verify", "--controller", "kinematic",
                                                        "--duration", "0.001"])
    for argv, flag in ((["make-log", "--scenario", "poses", "--out", str(tmp_path / "l.npz"),
                         "--duration", "1e9"], "--duration"),
                       (sim + ["--substeps", "1000000000"], "--substeps"),
                       (["sweep", "--controller", "kinematic", "--chunk", "100000000"],
                        "--chunk"),
                       (["verify", "--subsystem", "slave", "--samples", "1000000000"],
                        "--samples"),
                       (["verify", "--subsystem", "slave", "--seed", "99999999999999999999"],
                        "--seed"),
                       (["make-log", "--scenario", "poses", "--out", str(tmp_path / "l.npz"),
                         "--seed", "-1"], "--seed"),
                       (["make-log", "--scenario", "poses", "--out", str(tmp_path / "l.npz"),
                         "--bits", "100000"], "--bits"),
                       (["make-log", "--scenario", "poses", "--out", str(tmp_path / "l.npz"),
                         "--noise", "1e308"], "--noise"),
                       (["sweep", "--controller", "kinematic", "--coordinator", "nohost",
                         "--num-processes", "2"], "--coordinator"),
                       (["sweep", "--controller", "kinematic", "--num-processes", "0"],
                        "--num-processes"),
                       (["sweep", "--controller", "kinematic", "--num-processes", "2"],
                        "--num-processes"),
                       (["sweep", "--controller", "kinematic", "--gains", "rho=1:2:3"],
                        "given twice"),
                       (["sweep", "--controller", "kinematic", "--gains", "KE=1,2",
                         "KE[0]=3,4"], "given twice"),
                       (["fit", "--log", str(tmp_path / "l.npz"), "--params", ""], "--params"),
                       (["fit", "--log", str(tmp_path / "l.npz"), "--params", "inertia",
                         "--start-scale", "1e300"], "--start-scale")):
        (tmp_path / "l.npz").write_bytes(b"PK")  # fit's --log must exist to reach the check
        assert flag in _one_line_error(capsys, argv), argv
    for bad in ("0", "2.5", "x"):
        assert "--substeps" in _one_line_error(capsys, sim + ["--substeps", bad])
        assert "--substeps" in _one_line_error(capsys, ["sweep", "--controller", "kinematic",
                                                        "--substeps", bad])
    assert "GiB" in _one_line_error(capsys, ["sweep", "--controller", "kinematic", "--rho",
                                             "1:20:1000000000"])
    (tmp_path / "afile").write_text("x")
    assert "--out" in _one_line_error(capsys, ["sweep", "--controller", "kinematic", "--out",
                                               str(tmp_path / "afile")])
    assert "--steps" in _one_line_error(capsys, ["fit", "--log", str(tmp_path / "good.npz"),
                                                 "--params", "valve", "--steps", "0"])
    assert "--resume" in _one_line_error(capsys, [
        "fit", "--log", str(tmp_path / "good.npz"), "--params", "valve", "--resume",
        str(tmp_path / "no" / "ck.npz")])
    assert "--out" in _one_line_error(capsys, ["make-log", "--scenario", "poses", "--out",
                                               str(tmp_path / "no" / "log.csv")])


def test_interrupt_is_one_line_and_exit_130(monkeypatch, capsys, tmp_path):
    from hydrojax.cli import app

    real = app.build_parser

    def parser():
        ap = real()
        sweep = ap._subparsers._group_actions[0].choices["sweep"]
        def interrupted(args):
            args.points_done = (3, 8)  # as the sweep's progress callback keeps it
            raise KeyboardInterrupt

        sweep.set_defaults(func=interrupted)
        return ap

    monkeypatch.setattr(app, "build_parser", parser)
    assert main(["sweep", "--controller", "kinematic", "--out", str(tmp_path / "sw")]) == 130
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "rerun the same command to resume" in err
    assert "stopped after 3 of 8 points" in err


@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                 st.text(min_size=1, max_size=8).filter(lambda t: not t.startswith("-"))))
@settings(max_examples=60, deadline=None)
def test_fuzzed_numbers_are_refused_or_accepted_cleanly(text):
    """Every numeric option's validator either accepts a finite value in range or raises
    argparse's error: never an exception of its own."""
    import argparse

    from hydrojax.cli import checks as checks

    for check in (checks.seconds, checks.positive, checks.nonnegative, checks.count(0)):
        try:
            v = check(text)
        except argparse.ArgumentTypeError as e:
            assert str(e)
            continue
        assert np.isfinite(v)


def test_plain_text_is_for_people(capsys):
    """Without --json: rounded numbers, no array reprs."""
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "holding_pressure_psi: [18.19, 4.941]" in out
    assert "Array(" not in out and "dtype" not in out


def test_progress_lines_in_a_log_file_show_count_and_eta(capsys):
    from types import SimpleNamespace

    from hydrojax.cli.output import Progress

    shown = Progress(SimpleNamespace(quiet=False), "sweep", 4, "points", every=0.0)
    for done in range(1, 5):
        shown(done)
    lines = capsys.readouterr().err.splitlines()  # stderr is not a terminal here: lines
    assert len(lines) == 4 and lines[0].startswith("sweep: 1/4 points")
    assert "compiling included" in lines[0] and "s left" in lines[1]
    quiet = Progress(SimpleNamespace(quiet=True), "fit", 3, "iterations")
    quiet(3)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("argv, chunk, layout", [
    (["--rho", "6:18:4", "--gains", "mismatch.inertia=0.8:1:3"], 3, "array"),
    (["--rho", "1:20:1000"], 250, "soa"),
    (["--rho", "1:20:4000"], 256, "soa"),
    (["--rho", "1:20:1000", "--chunk", "7", "--layout", "soa"], 7, "soa"),
])
def test_sweep_chunks_and_layout_default_by_size(argv, chunk, layout):
    from hydrojax.cli import build_parser, sweep

    args = build_parser().parse_args(["sweep", "--controller", "locked2", *argv])
    sweep.check(args)
    assert (args.chunk, args.layout) == (chunk, layout)


def test_sweep_exit_1_names_the_diverged_points(capsys, monkeypatch):
    """The message of exit 1, from rows as the sweep gives them (its program stubbed)."""
    from hydrojax import teleop
    from hydrojax.studies import sweep

    def run(ctrl, design, duration, **kw):
        rows = []
        for j in range(len(design)):
            r = {**design.point(j), "rho": design.values[j, 0], "finite": j == 0,
                 "max_abs_coordination_error_in": [1e-4, 2e-4], "diverged_at_s": 0.2}
            r = teleop.null_if_diverged(r)
            r["status"] = "ok" if j == 0 else "diverged"
            if j:
                r["reason"] = teleop.divergence_reason(0.2)
            rows.append(r)
        return sweep.Table(rows)

    monkeypatch.setattr(sweep, "run", run)
    rc = main(["sweep", "--controller", "locked2", "--rho", "6,12,18", "--no-passivity",
               "--json", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 1
    rows = json.loads(cap.out)["rows"]
    assert rows[1]["max_abs_coordination_error_in"] is None
    assert cap.err.strip().splitlines() == [
        "hydrojax sweep: 2 of 3 points diverged: (rho=12), (rho=18); "
        + teleop.divergence_reason(0.2)]


@pytest.mark.slow  # compiles a sweep
def test_sweep_exit_1_says_which_points_diverged_and_why(capsys):
    """Coordination gains far past what 1 kHz sampling holds: every point diverges; the
    rows say so with a reason, and stderr has one line naming the points."""
    rc = main(["sweep", "--controller", "locked2", "--rho", "6,12", "--gains", "KE[0]=1e9",
               "--duration", "0.3", "--no-passivity", "--json", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 1
    rows = json.loads(cap.out)["rows"]
    assert [r["status"] for r in rows] == ["diverged", "diverged"]
    assert all(r["reason"] and r["diverged_at_s"] < 0.3 for r in rows)
    # no numbers from a state that blew up
    assert all(r["max_abs_coordination_error_in"] is None and r["margin"] is None
               if "margin" in r else r["max_abs_coordination_error_in"] is None for r in rows)
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "diverged" in err[0] and "rho" in err[0], err


def test_verify_exit_1_says_why(capsys):
    rc = main(["verify", "--subsystem", "valve-unpassified", "--samples", "256", "--steps", "0",
               "--json", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 1 and json.loads(cap.out)["certificate"]["passive"] is False
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "valve-unpassified" in err[0], err


@pytest.mark.slow  # waits for a long computation to start
@pytest.mark.parametrize("wait_s", [8.0, 30.0])  # tracing (Python) / inside XLA's run
def test_ctrl_c_stops_a_long_run_within_seconds(tmp_path, wait_s):
    import os
    import signal
    import time

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tmp_path / "long.npz"
    code = ("import sys; from hydrojax.cli import entry; sys.argv = ['hydrojax', 'make-log', "
            f"'--scenario', 'digging', '--duration', '3000', '--out', {str(out)!r}, "
            "'--quiet']; raise SystemExit(entry())")
    p = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONPATH": root},
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(wait_s)
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 130 and time.perf_counter() - t0 < 5.0
    assert err.strip().splitlines() == ["hydrojax make-log: stopped"], err
    assert os.listdir(tmp_path) == []
