import json
import subprocess
import sys

import numpy as np
import pytest

from hydrojax.cli import main


def test_demo_json_and_files(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path), "--json", "--quiet", "--duration", "1.0"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["finite"] is True and [r["rho"] for r in out["runs"]] == [12.0, 18.0]
    for r in out["runs"]:
        assert r["steps"] == 1000 and max(r["max_abs_coordination_error_in"]) < 0.5
    for name in ("displacements.png", "locked_force.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert json.loads((tmp_path / "summary.json").read_text())["finite"] is True


def test_simulate_json_contract(tmp_path, capsys):
    npz = tmp_path / "run.npz"
    rc = main(["simulate", "--controller", "kinematic", "--rho", "12", "--duration", "0.5",
               "--json", "--quiet", "--out", str(npz)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("controller", "model", "rho", "duration_s", "steps", "finite",
                "max_abs_coordination_error_in", "rms_coordination_error_in",
                "supply_integral_min", "initial_storage", "wall_s", "law", "sample_hz",
                "reading"):
        assert key in out, key
    assert out["steps"] == 500 and len(out["max_abs_coordination_error_in"]) == 2
    assert out["law"] == "sampled" and out["sample_hz"] == 1000.0
    assert out["reading"] == "calibrated" and out["rig"] == "ideal"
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
