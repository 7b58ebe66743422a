import json
import subprocess
import sys

from hydrojax.cli import main


def test_demo_json_and_files(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path), "--json", "--quiet", "--duration", "0.3"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["finite"] is True and out["steps"] == 300
    assert out["passivity_margin_J"] > -1e-6
    assert (tmp_path / "slave_step_response.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "summary.json").read_text())["steps"] == 300


def test_info_json(capsys):
    assert main(["info", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {"modes_hz", "valve_bandwidth_hz", "gravity_fraction_of_stall"} <= set(rep)


def test_console_script_help_and_bad_input():
    r = subprocess.run([sys.executable, "-m", "hydrojax.cli", "--help"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and "demo" in r.stdout
    r = subprocess.run([sys.executable, "-m", "hydrojax.cli", "demo", "--duration", "-1"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--duration" in r.stderr and "Traceback" not in r.stderr
