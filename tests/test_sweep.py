"""Sweeps: designs, the setup at a point, points = single simulations, chunks and resume,
sharded = unsharded (2 CPU devices, and 2 processes over 127.0.0.1)."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from hydrojax import teleop
from hydrojax.controllers import bondgraph
from hydrojax.numerics import compiler, paths
from hydrojax.studies import sweep

# The fast tests sweep the kinematic controller: the sweep's machinery does not depend on the
# law, and its closed loop compiles ~5x faster than the locked 2nd-order one, which the slow
# tests sweep (the same equalities, and sharded/multi-process runs)
# the plain hold: its points equal single runs to 1e-12; the tank's passivity controller
# divides by the tank's shortfall, which magnifies rounding (tests/test_passivation.py)
CTRL = teleop.Controller(kind="kinematic", passivation=None)
LOCKED2 = teleop.Controller(kind="locked2")
T = 0.05  # s: the equalities hold sample by sample; a short run keeps the test fast
LAYOUT = "array"


def test_grid_random_and_axis_parsing():
    d = sweep.grid({"rho": [6.0, 12.0], "KE[0]": [1e4, 2e4, 3e4]})
    assert d.names == ("gains.rho", "gains.KE[0]") and len(d) == 6
    np.testing.assert_array_equal(d.values[:3, 0], 6.0)  # first axis slowest
    r = sweep.random(64, {"rho": (1.0, 24.0), "params.valve.KQ": (0.03, 0.06)}, seed=3,
                     log=("rho",))
    assert r.values.shape == (64, 2)
    assert np.all((r.values[:, 0] >= 1) & (r.values[:, 0] <= 24))
    # Latin hypercube: one point in each of the 64 strata of every axis
    strata = np.floor(64 * np.log(r.values[:, 0]) / np.log(24.0)).astype(int)
    assert sorted(strata) == list(range(64))
    np.testing.assert_array_equal(sweep.random(64, {"rho": (1.0, 24.0)}, seed=3).values,
                                  sweep.random(64, {"rho": (1.0, 24.0)}, seed=3).values)
    assert sweep.parse_axis("rho=6:18:3")[1].tolist() == [6.0, 12.0, 18.0]
    assert sweep.parse_axis("mismatch.inertia=0.8,1")[1].tolist() == [0.8, 1.0]


@pytest.mark.parametrize("call, match", [
    (lambda: sweep.parse_axis("rho"), "NAME=START:STOP:N"),
    (lambda: sweep.parse_axis("rho=1:2:x"), "with numbers"),
    (lambda: sweep.grid({}), "at least one axis"),
    (lambda: sweep.Design(("rho",), np.array([[np.nan]])), "NaN"),
    (lambda: sweep.Design(("rho", "gains.rho"), np.ones((2, 2))), "duplicate"),
    (lambda: sweep.random(4, {"rho": (1.0, 2.0)}, log=("alpha",)), "not axes"),
    (lambda: sweep.random(4, {"rho": (2.0, 1.0)}), r"lo < hi"),
    (lambda: sweep.canonical("mismatch.colour"), "mismatch.<factor>"),
    (lambda: sweep.check(teleop.make_setup(), sweep.grid({"rhoo": [1.0]})), "no field 'rhoo'"),
    (lambda: sweep.check(teleop.make_setup(), sweep.grid({"params.valve.KQ[7]": [1.0]})),
     "out of range"),
    (lambda: sweep.run(CTRL, sweep.grid({"rho": [1.0]}), -1.0), "duration"),
    (lambda: sweep.run(CTRL, sweep.grid({"rho": [1.0]}), 1.0, layout="aos"), "layout"),
])
def test_bad_sweeps_are_refused_naming_the_field(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_apply_builds_the_setup_of_a_point():
    s = teleop.make_setup(LOCKED2)
    names = ("gains.rho", "params.valve.KQ[1]", "gains.BE", "mismatch.inertia")
    got = compiler.jit(lambda v: sweep.apply(s, names, v))(np.array([7.0, 0.05, 300.0, 0.9]))
    p = paths.put(s.params, "valve.KQ[1]", 0.05)
    exact = dict(friction=1.0, volume=1.0, flow=1.0)  # factors not swept stay exact
    # an axis on BE writes the base setup's placed KE in (placed at its rho, 12; compiled,
    # as the sweep's is)
    placed = compiler.jit(bondgraph.place)(s.gains, s.estimate)
    want = dataclasses.replace(s, params=p,
                               gains=dataclasses.replace(placed, rho=7.0, BE=(300.0, 300.0)),
                               estimate=teleop.mismatched_estimate(p, inertia=0.9, **exact))
    _same_tree(got, want)
    # a swept plant carries its estimate with it: perfect model = the swept plant itself
    got = sweep.apply(s, ("params.valve.KQ[1]",), np.array([0.05]), "perfect")
    _same_tree(got, dataclasses.replace(s, params=p, estimate=p))
    got = sweep.apply(s, ("params.valve.KQ[1]",), np.array([0.05]), "imperfect")
    _same_tree(got, dataclasses.replace(s, params=p, estimate=teleop.mismatched_estimate(p)))
    # ... unless the estimate is an axis of its own
    got = sweep.apply(s, ("params.valve.KQ[1]", "estimate.valve.KQ[1]"), np.array([0.05, 0.04]))
    assert float(got.params.valve.KQ[1]) == 0.05 and float(got.estimate.valve.KQ[1]) == 0.04


def _same_tree(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=0)


@pytest.fixture(scope="module")
def small_design():
    return sweep.grid({"rho": [6.0, 18.0], "mismatch.friction": [0.8, 1.0]})


@pytest.fixture(scope="module")
def small_table(small_design):
    # chunks of 2: the resume and CLI tests below run the same sweep in the same chunk
    # shape, so they reuse this run's compiled programs (sweep._evaluator). The array
    # layout compiles ~2.5x faster than the default SoA one (tests/test_soa.py equates the
    # two; the slow locked2 and sharded sweeps run the default)
    return sweep.run(CTRL, small_design, T, chunk=2, passivity=True, layout=LAYOUT)


def _points_equal_single_simulations(ctrl, design, table):
    s0 = teleop.make_setup(ctrl)
    sim = compiler.jit(lambda s: teleop.metrics(teleop.simulate(ctrl, s, T), s))
    for i in (0, 3):
        s = sweep.apply(s0, design.names, design.values[i])
        m = sim(s)
        row = table.rows[i]
        for k in ("max_abs_coordination_error_in", "locked_force_range_Nm",
                  "peak_pressure_psi", "supply_integral_min"):
            np.testing.assert_allclose(row[k], np.asarray(m[k]), rtol=1e-12, atol=0)
    assert all(r["verdict"] == "passive" and r["margin"] >= 0 for r in table.rows)
    assert [r["rho"] for r in table.rows] == [6.0, 6.0, 18.0, 18.0]


def test_sweep_points_equal_single_simulations(small_design, small_table):
    _points_equal_single_simulations(CTRL, small_design, small_table)


@pytest.mark.slow
def test_locked2_sweep_points_equal_single_simulations(small_design):
    table = sweep.run(LOCKED2, small_design, T, chunk=2, passivity=True)
    _points_equal_single_simulations(LOCKED2, small_design, table)


def test_a_repeated_sweep_compiles_nothing(small_table, small_design, monkeypatch,
                                           compile_events):
    """The same sweep again, with an equal but new setup, neither traces nor compiles (JAX's
    own compilation events, counted); the kept programs are bounded."""
    with compile_events() as events:
        again = sweep.run(CTRL, small_design, T, chunk=2, passivity=True, layout=LAYOUT,
                          setup=teleop.make_setup(CTRL))
    assert not events, events
    assert again.rows == small_table.rows
    monkeypatch.setattr(sweep, "_EVALUATORS", {})  # leave the other tests' programs alone
    s = teleop.make_setup(CTRL)
    opts = (("gains.rho",), T, 10, 2, True, (0.0, 0.0), "default", jax.devices())
    for k in range(sweep._KEEP + 1):  # bounded: the oldest are dropped
        sweep._evaluator(CTRL, s, *opts[:1], T * (k + 3), *opts[2:])
    assert len(sweep._EVALUATORS) == sweep._KEEP


def test_chunked_sweep_resumes_to_the_same_table(tmp_path, small_design, small_table):
    out = str(tmp_path / "sw")
    part = sweep.run(CTRL, small_design, T, chunk=2, out=out, stop_after=1,  # "killed"
                     layout=LAYOUT)
    assert len(part) == 2 and not os.path.exists(os.path.join(out, "sweep.csv"))
    first = os.path.join(out, "chunks", "000000.json")
    stamp = os.stat(first).st_mtime_ns
    done = sweep.run(CTRL, small_design, T, chunk=2, out=out, layout=LAYOUT)
    assert os.stat(first).st_mtime_ns == stamp  # loaded, not recomputed
    assert done.rows[:2] == part.rows
    _same_rows(done.rows, small_table.rows)
    with open(os.path.join(out, "sweep.json")) as f:
        assert json.load(f)["rows"] == done.rows
    header = open(os.path.join(out, "sweep.csv")).readline()
    assert "max_abs_coordination_error_in_2" in header and "verdict" in header
    with pytest.raises(ValueError, match="holds a different sweep"):
        sweep.run(CTRL, small_design, 2 * T, chunk=2, out=out, layout=LAYOUT)
    # a finished chunk that does not hold its points, or cannot be read, is named
    good = open(first).read()
    for bad, match in (("[]", "holds 0 rows, expected 2"), ('[{"x": 1', "cannot be read"),
                       (json.dumps(json.loads(good)[::-1]), "row 0 is not point 0")):
        open(first, "w").write(bad)
        with pytest.raises(ValueError, match=match) as e:
            sweep.run(CTRL, small_design, T, chunk=2, out=out, layout=LAYOUT)
        assert first in str(e.value)
    open(os.path.join(out, "spec.json"), "w").write("{")
    with pytest.raises(ValueError, match="spec.json: the sweep's spec cannot be read"):
        sweep.run(CTRL, small_design, T, chunk=2, out=out, layout=LAYOUT)


_SHARDED = textwrap.dedent("""
    import json, sys
    import jax
    import hydrojax
    from hydrojax import teleop
    from hydrojax.studies import sweep
    hydrojax.configure()
    if len(sys.argv) > 1:
        sweep.initialize_distributed(sys.argv[1], 2, int(sys.argv[2]))
    c = teleop.Controller(kind="locked2")
    d = sweep.grid({"rho": [6.0, 9.0, 12.0, 18.0]})
    rows = sweep.run(c, d, %r, chunk=4, passivity=False).rows
    one = sweep.run(c, d, %r, chunk=4, passivity=False, devices=jax.local_devices()[:1]).rows
    print(json.dumps({"devices": len(jax.devices()), "rows": rows, "one": one}))
""") % (T, T)


def _same_rows(a, b):
    """Equal to roundoff: a batch split over devices runs a different batch size, so XLA's
    vectorised loops may round differently (1e-12 relative; the ledger residual is itself
    roundoff, compared absolutely)."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            if isinstance(ra[k], (bool, str)) or ra[k] is None:
                assert ra[k] == rb[k], k
            else:
                atol = 1e-11 if k == "ledger_residual" else 0.0
                np.testing.assert_allclose(ra[k], rb[k], rtol=1e-12, atol=atol, err_msg=k)


def _run(args, env):
    return subprocess.run([sys.executable, "-c", _SHARDED, *args], env=env,
                          capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_sweep_sharded_over_two_devices_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    p = _run([], env)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.splitlines()[-1])
    assert out["devices"] == 2
    _same_rows(out["rows"], out["one"])


@pytest.mark.slow
def test_sweep_across_two_processes_equals_one_process():
    import socket

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    addr = f"127.0.0.1:{port}"
    env = dict(os.environ, XLA_FLAGS="")
    procs = [subprocess.Popen([sys.executable, "-c", _SHARDED, addr, str(i)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, e) in zip(procs, outs):
        assert p.returncode == 0, e[-2000:]
    res = [json.loads(o.splitlines()[-1]) for o, _ in outs]
    assert res[0]["devices"] == 2 and res[0]["rows"] == res[1]["rows"]  # gathered to all
    _same_rows(res[0]["rows"], res[0]["one"])
    p = _run([], dict(os.environ, XLA_FLAGS=""))
    _same_rows(res[0]["rows"], json.loads(p.stdout.splitlines()[-1])["rows"])


@pytest.mark.slow  # ~30 s: the command end to end, with figures (the API's sweep: fast suite)
def test_cli_sweep_writes_rows_files_and_figures(tmp_path, capsys):
    from hydrojax import cli

    out = str(tmp_path / "cli")
    # small_design's sweep (its compiled programs are reused: sweep._evaluator)
    rc = cli.main(["sweep", "--controller", "kinematic", "--rho", "6,18", "--gains",
                   "mismatch.friction=0.8,1", "--duration", str(T), "--chunk", "2",
                   "--layout", LAYOUT, "--out", out, "--plot", "--json", "--quiet"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["points"] == 4 and res["axes"] == ["gains.rho", "mismatch.friction"]
    assert res["layout"] == LAYOUT
    assert [r["rho"] for r in res["rows"]] == [6.0, 6.0, 18.0, 18.0]
    assert all(r["verdict"] == "passive" for r in res["rows"])
    for f in res["files"] + res["figures"]:
        assert os.path.getsize(f) > 0
    assert any(f.endswith("sweep_heatmap.png") for f in res["figures"])
    assert cli.main(["sweep", "--controller", "kinematic", "--rho", "6", "--gains", "rhoo=1",
                     "--duration", str(T), "--quiet"]) == 2
    assert "no field 'rhoo'" in capsys.readouterr().err


_DEVICES = ("import jax; from hydrojax.numerics import runtime; "
            "asked = runtime.cpu_devices_per_core(); print(asked, len(jax.devices()))")


def test_the_sweep_command_asks_for_one_cpu_device_per_core():
    from hydrojax.cli import build_parser
    from hydrojax.cli import sweep as cli_sweep
    from hydrojax.numerics import runtime

    args = build_parser().parse_args(["sweep", "--controller", "kinematic", "--rho", "6"])
    assert args.start is cli_sweep.start  # run by ``main`` before JAX's backend starts
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    cores = len(os.sched_getaffinity(0))
    for extra, expected in (({}, f"{cores} {cores}"), ({"JAX_NUM_CPU_DEVICES": "1"}, "None 1"),
                            ({"XLA_FLAGS": "--xla_force_host_platform_device_count=3"},
                             "None 3")):
        p = subprocess.run([sys.executable, "-c", _DEVICES], env={**env, **extra},
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr[-2000:]
        assert p.stdout.split("\n")[-2] == expected, (extra, p.stdout)
    # a host program whose backend has started keeps its devices, with no error
    n = len(jax.devices())
    assert runtime.cpu_devices_per_core() is None and len(jax.devices()) == n
