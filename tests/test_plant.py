"""Plant files (hydrojax.plant): the round trip, partial files, the Gamma rule, bad files
(one line naming the key, exit 2, nothing written) and a fuzz over mutated files."""

import dataclasses
import json
import os

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hydrojax import plant
from hydrojax.cli import main
from hydrojax.io.units import INCH, PSI
from hydrojax.plant import rig
from hydrojax.plant.file import SCHEMA
from hydrojax.plant.params import default_params, passifying_gain


def _leaves_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.asarray(x).dtype == np.asarray(y).dtype
                            and np.asarray(x).tobytes() == np.asarray(y).tobytes()
                            for x, y in zip(la, lb))


def _odd(params, rng):
    """Every float of ``params`` times its own irrational-looking factor: values with no
    short decimal form, to test the round trip's last bit."""
    leaves, tree = jax.tree_util.tree_flatten(params)
    out = [np.asarray(x) * rng.uniform(0.7, 1.3, np.shape(x)) if np.asarray(x).size else x
           for x in leaves]
    return jax.tree_util.tree_unflatten(tree, [np.asarray(x, dtype=float) for x in out])


@pytest.mark.parametrize("reading", ["calibrated", "literal"])
def test_load_of_save_is_bit_exact(tmp_path, rng, reading):
    p = _odd(default_params(reading), rng)
    p = dataclasses.replace(p, backhoe=dataclasses.replace(p.backhoe, g=np.asarray(9.81)))
    r = dataclasses.replace(rig.thesis_rig(), deadband=0.1234567891234, seed=7)
    fit = {"log": "x.npz", "values": {"backhoe.phi": [1.0, 2.0, 3.0]}}
    path = plant.save(p, tmp_path / "p.toml", r, base=reading, description="odd", fit=fit)
    pf = plant.read(path)
    assert _leaves_equal(pf.params, p)
    assert _leaves_equal(pf.rig, r)
    assert pf.base == reading and pf.description == "odd" and pf.fit == fit
    assert _leaves_equal(plant.load(path), p)
    assert pf.from_base == ()  # a saved file is complete


def test_the_boom_table_is_optional_complete_and_round_trips(tmp_path):
    from hydrojax.plant.models import boom

    p = default_params()
    flex = dataclasses.replace(p, boom=boom.mode_at(p, 12.0))
    pf = plant.read(plant.save(flex, tmp_path / "b.toml"))
    assert _leaves_equal(pf.params, flex)
    assert plant.read(plant.save(p, tmp_path / "r.toml")).params.boom is None
    bad = tmp_path / "half.toml"
    bad.write_text('schema = 1\n[boom]\nstiffness = {value = 1e5, unit = "N*m/rad"}\n')
    with pytest.raises(plant.PlantFileError, match="boom.damping: missing"):
        plant.read(bad)
    q, _ = plant.with_entries(p, None, [("boom.stiffness", 2e5)])  # from the oil column
    assert float(q.boom.stiffness) == 2e5 and float(q.boom.damping) > 0


@pytest.mark.slow  # plant check's physics report
def test_plant_check_reports_the_boom_mode(tmp_path, capsys):
    from hydrojax.plant.models import boom

    p = default_params()
    path = plant.save(dataclasses.replace(p, boom=boom.mode_at(p, 12.0)), tmp_path / "b.toml")
    assert main(["plant", "check", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["boom_mode"]["frequency_hz"] == pytest.approx(12.0)


def test_saved_file_names_units_and_thesis_references(tmp_path, params):
    text = open(plant.save(params, tmp_path / "p.toml")).read()
    assert text.count("unit =") == sum(len(e) for g, (_, _, e) in SCHEMA.items()
                                       if g not in ("rig", "boom"))  # the optional tables
    assert "Table 3.1" in text and "(3.23)" in text and "schema = 1" in text
    assert "psi" in text  # the supply pressure shown in its customary unit as a comment


def test_partial_file_takes_the_rest_from_its_base(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('schema = 1\nbase = "literal"\n[backhoe]\n'
                 'phi = {value = [1, 2, 3], unit = "lbf*s^2"}\n'
                 '[actuator]\nA1 = {value = 2.0, unit = "in^2"}\n')
    pf = plant.read(f)
    lit = default_params("literal")
    assert set(pf.given) == {"backhoe.phi", "actuator.A1"}
    assert "valve.Ps" in pf.from_base and "backhoe.phi" not in pf.from_base
    np.testing.assert_allclose(pf.params.backhoe.phi, np.array([1, 2, 3]) * 4.4482216152605,
                               rtol=1e-12)  # lbf s^2 = 4.448 kg m
    np.testing.assert_array_equal(pf.params.actuator.A1, [2 * INCH**2] * 2)  # one: both
    np.testing.assert_array_equal(pf.params.actuator.A2, lit.actuator.A2)
    np.testing.assert_array_equal(pf.params.backhoe.psi, lit.backhoe.psi)
    assert pf.rig is None


def test_left_out_gamma_follows_the_files_bore_and_supply(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('schema = 1\n[valve]\nPs = {value = 2000, unit = "psi"}\n'
                 '[actuator]\nA1 = {value = [0.0031, 0.002], unit = "m^2"}\n')
    p = plant.load(f)
    np.testing.assert_allclose(p.valve.Gamma, passifying_gain(p.valve.Omega1, p.actuator.A1,
                                                              2000 * PSI), rtol=1e-15)
    assert not np.allclose(p.valve.Gamma, default_params().valve.Gamma)
    # given, it is used as given
    f.write_text(f.read_text().replace("[valve]", '[valve]\nGamma = {value = 1e-4, '
                                                  'unit = "V/(s*N)"}'))
    np.testing.assert_array_equal(plant.load(f).valve.Gamma, [1e-4, 1e-4])


def test_with_entries_sets_a_link_or_all_and_keeps_gamma_on_its_rule(params):
    p, r = plant.with_entries(params, None, [("valve.Ps", 13.79e6),
                                             ("actuator.A1[0]", 0.0031),
                                             ("rig.deadband", 0.2)])
    assert p.valve.Ps.tolist() == [13.79e6, 13.79e6]
    assert p.actuator.A1.tolist() == [0.0031, params.actuator.A1[1]]
    assert r.deadband == 0.2 and r.encoder == rig.thesis_rig().encoder
    np.testing.assert_allclose(p.valve.Gamma, passifying_gain(p.valve.Omega1, p.actuator.A1,
                                                              p.valve.Ps))
    with pytest.raises(ValueError, match="valve.Pz"):
        plant.with_entries(params, None, [("valve.Pz", 1.0)])


def test_diff_lists_the_entries_that_differ_with_units(tmp_path, params):
    a = plant.read(plant.save(params, tmp_path / "a.toml"))
    p2, _ = plant.with_entries(params, None, [("backhoe.phi[0]", 9.0)])
    b = plant.read(plant.save(p2, tmp_path / "b.toml"))
    rows = plant.diff(a, b)
    assert [r["key"] for r in rows] == ["backhoe.phi"] and rows[0]["unit"] == "kg*m"
    assert rows[0]["b"][0] == 9.0 and rows[0]["rel"] > 0
    assert plant.diff(a, a) == []


# --- bad files --------------------------------------------------------------------------

GOOD = 'schema = 1\n[valve]\nPs = {value = 2000, unit = "psi"}\n'
BAD = {
    "unknown top key": ('schema = 1\nvalves = 3\n', "'valves'"),
    "unknown entry": ('schema = 1\n[valve]\nPz = {value = 1, unit = "Pa"}\n', "valve.Pz"),
    "unknown group key": ('schema = 1\n[valve]\nPs = {value = 1, unit = "Pa", x = 1}\n',
                          "valve.Ps"),
    "missing unit": ('schema = 1\n[valve]\nPs = {value = 1}\n', "valve.Ps: missing 'unit'"),
    "bare number": ('schema = 1\n[valve]\nPs = 2000\n', "valve.Ps"),
    "wrong-kind unit": ('schema = 1\n[valve]\nPs = {value = 1, unit = "in"}\n', "valve.Ps"),
    "unknown unit": ('schema = 1\n[actuator]\nA1 = {value = 1, unit = "acre"}\n',
                     "actuator.A1"),
    "negative beta": ('schema = 1\n[actuator]\nbeta = {value = -1e9, unit = "Pa"}\n',
                      "actuator.beta"),
    "zero supply": ('schema = 1\n[valve]\nPs = {value = 0, unit = "psi"}\n', "valve.Ps"),
    "zero area": ('schema = 1\n[actuator]\nA2 = {value = [0, 1], unit = "in^2"}\n',
                  "actuator.A2"),
    "negative volume": ('schema = 1\n[actuator]\nV1 = {value = -1, unit = "L"}\n',
                        "actuator.V1"),
    "negative mass": ('schema = 1\n[backhoe]\nphi = {value = [-1, 1, 1], unit = "kg*m"}\n',
                      "backhoe.phi"),
    "zero inertia": ('schema = 1\n[joystick]\nm11 = {value = 0, unit = "kg*m^2"}\n',
                     "joystick.m11"),
    "non-finite": ('schema = 1\n[valve]\nPs = {value = nan, unit = "Pa"}\n', "valve.Ps"),
    "infinite": ('schema = 1\n[backhoe]\ng = {value = inf, unit = "m/s^2"}\n', "backhoe.g"),
    "wrong length": ('schema = 1\n[backhoe]\npsi = {value = [1, 2], unit = "kg*m^2"}\n',
                     "backhoe.psi"),
    "string value": ('schema = 1\n[valve]\nPs = {value = "2000", unit = "psi"}\n',
                     "valve.Ps"),
    "wrong schema": ('schema = 2\n', "schema"),
    "no schema": ('[valve]\nPs = {value = 1, unit = "Pa"}\n', "schema"),
    "unknown base": ('schema = 1\nbase = "guess"\n', "base"),
    "group not a table": ('schema = 1\nvalve = 3\n', "valve"),
    "not TOML": ('this is = not [toml\n', "not a TOML file"),
    "bad rig": ('schema = 1\n[rig]\nfilter_tau = {value = -1, unit = "s"}\n',
                "rig.filter_tau"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_file_raises_naming_the_key(tmp_path, name):
    text, key = BAD[name]
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(plant.PlantFileError) as e:
        plant.read(f)
    msg = str(e.value)
    assert key in msg and str(f) in msg and "\n" not in msg, msg


@pytest.mark.parametrize("name", ["unknown entry", "negative beta", "not TOML"])
@pytest.mark.parametrize("command", [["plant", "check"], ["info", "--plant"],
                                     ["simulate", "--controller", "locked2", "--duration", "0.01",
                                      "--plant"]])
def test_bad_file_exits_2_with_one_line(tmp_path, capsys, name, command):
    text, key = BAD[name]
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main([*command, str(f)]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and len(cap.err.strip().splitlines()) == 1, cap.err
    assert key in cap.err


def test_missing_and_non_utf8_files(tmp_path, capsys):
    assert main(["plant", "check", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in capsys.readouterr().err
    f = tmp_path / "bin.toml"
    f.write_bytes(b"\xff\xfe\x00schema")
    with pytest.raises(plant.PlantFileError, match="not a TOML file"):
        plant.read(f)


def test_plant_init_with_a_bad_set_writes_nothing(tmp_path, capsys):
    out = tmp_path / "rig.toml"
    for bad in ("actuator.beta=-1", "valve.Pz=1", "valve.Ps=abc", "backhoe.phi=1,2"):
        assert main(["plant", "init", "--out", str(out), "--set", bad]) == 2, bad
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and bad.split("=")[0].split("[")[0] in err, err
        assert not out.exists() and os.listdir(tmp_path) == []


@pytest.mark.slow  # ~15 s, most of it the check's modes and holding state compiled; the
# plant commands' refusals of bad files stay in the quick suite
def test_plant_init_check_diff(tmp_path, capsys):
    out = tmp_path / "rig.toml"
    assert main(["plant", "init", "--out", str(out), "--set", "valve.Ps=13.79e6",
                 "--set", "actuator.A1[0]=0.0031", "--set", "backhoe.phi[0]=9.0",
                 "--set", "backhoe.coulomb[0]=80", "--json"]) == 0
    init = json.loads(capsys.readouterr().out)
    assert init["out"] == str(out) and len(init["plant_sha256"]) == 64
    assert main(["plant", "check", str(out), "--json"]) == 0
    chk = json.loads(capsys.readouterr().out)
    assert chk["plant"] == str(out) and chk["plant_sha256"] == init["plant_sha256"]
    assert chk["valid"] and chk["from_base"] == [] and chk["holding_pressure_psi"]
    assert len(chk["modes_hz"]) > 0
    # 2000 psi supply: the stall force A1 Ps follows
    ref = tmp_path / "ref.toml"
    assert main(["plant", "init", "--out", str(ref)]) == 0
    capsys.readouterr()
    assert main(["plant", "diff", str(ref), str(out), "--json"]) == 0
    keys = {r["key"] for r in json.loads(capsys.readouterr().out)["differences"]}
    assert keys == {"valve.Ps", "valve.Gamma", "actuator.A1", "backhoe.phi",
                    "backhoe.coulomb"}
    assert main(["plant", "diff", str(ref), str(out)]) == 0
    text = capsys.readouterr().out
    assert "valve.Ps" in text and "Pa" in text


# --- fuzz -------------------------------------------------------------------------------

_LINES = None


def _lines():
    global _LINES
    if _LINES is None:
        _LINES = plant.dumps(default_params(), rig.thesis_rig()).splitlines()
    return _LINES


_MUTATIONS = st.sampled_from([
    lambda s, r: s.replace("value = ", "value = -", 1 + r % 3),
    lambda s, r: s.replace('unit = "', 'unit = "k', 1 + r % 5),
    lambda s, r: s.replace("]", "", 1),
    lambda s, r: s.replace("=", "", 1),
    lambda s, r: s.replace("[", "[1e400, ", 1 + r % 4),
    lambda s, r: s.replace("schema = 1", f"schema = {r}"),
    lambda s, r: s.replace("value", "valeu", 1),
    lambda s, r: s.replace("e-", "e+9", 1 + r % 7),
    lambda s, r: s.replace("0.", "nan", 1),
    lambda s, r: s.replace("[valve]", f"[valve]\nQ{r} = 1"),
])


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 10_000), mutate=st.lists(st.tuples(_MUTATIONS, st.integers(0, 99)),
                                                   min_size=1, max_size=3),
       drop=st.integers(0, 200))
def test_fuzzed_files_read_or_raise_a_plant_file_error(cut, mutate, drop):
    """Mutated plant files either read into valid parameters or raise PlantFileError; never
    another exception, never NaN."""
    lines = list(_lines())
    if drop < len(lines):
        del lines[drop]
    text = "\n".join(lines)
    for m, r in mutate:
        text = m(text, r)
    if cut % 7 == 0:
        text = text[: cut % max(len(text), 1)]
    try:
        pf = plant.parse(text, "fuzz.toml")
    except plant.PlantFileError as e:
        assert str(e).startswith("plant file fuzz.toml: ") and "\n" not in str(e)
        return
    leaves = jax.tree_util.tree_leaves((pf.params, pf.rig))
    assert all(np.all(np.isfinite(np.asarray(x, dtype=float))) for x in leaves)


# --- fit --out: the fitted plant reaches every other command ---------------------------


@pytest.fixture(scope="module")
def rig_and_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    rig_toml, log = d / "rig.toml", d / "poses.npz"
    assert main(["plant", "init", "--out", str(rig_toml), "--set", "valve.Ps=13.79e6",
                 "--set", "backhoe.phi[0]=9.0", "--set", "backhoe.coulomb[0]=80",
                 "--quiet"]) == 0
    assert main(["make-log", "--plant", str(rig_toml), "--scenario", "poses", "--out",
                 str(log), "--seed", "3", "--duration", "8", "--quiet"]) == 0
    return d, rig_toml, log


@pytest.mark.slow  # ~10 s: a fit through the command line, then the plant file it writes
def test_fit_out_writes_the_nominal_with_the_identified_entries(rig_and_log, capsys):
    d, rig_toml, log = rig_and_log
    capsys.readouterr()
    fitted = d / "fitted.toml"
    assert main(["fit", "--plant", str(rig_toml), "--log", str(log), "--params",
                 "inertia,friction", "--start-scale", "1.3", "--out", str(fitted),
                 "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plant"] == str(rig_toml) and out["out"] == str(fitted)
    assert max(out["truth_rel_error"].values()) < 0.01
    pf, nominal = plant.read(fitted), plant.read(rig_toml)
    assert out["out_sha256"] == pf.sha256
    assert abs(pf.params.backhoe.phi[0] / 9.0 - 1) < 0.01
    # the entries the log cannot identify keep their nominal values, and are listed
    assert set(out["unidentified"]) == {"backhoe.phi[2]", "backhoe.psi[2]",
                                        "backhoe.coulomb[0]", "backhoe.viscous[0]"}
    assert pf.fit["unidentified"] == out["unidentified"]
    assert pf.params.backhoe.psi[2] == nominal.params.backhoe.psi[2]
    # only the fitted groups' entries differ from the nominal plant
    assert {r["key"] for r in plant.diff(nominal, pf)} <= {
        "backhoe.phi", "backhoe.psi", "backhoe.coulomb", "backhoe.viscous"}
    meta = pf.fit
    assert meta["log"] == str(log) and len(meta["log_sha256"]) == 64
    assert meta["nominal_plant"] == str(rig_toml)
    assert meta["nominal_plant_sha256"] == nominal.sha256
    for k in meta["values"]:
        assert k not in out["unidentified"] and meta["std_err"][k] > 0
        assert meta["std_err_robust"][k] > 0
    # and every command reads it, naming it
    assert main(["info", "--plant", str(fitted), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["plant"] == str(fitted) and info["plant_sha256"] == pf.sha256


@pytest.mark.slow  # compiles the PRBS output-error fit
def test_fit_out_of_the_prbs_test_keeps_the_valves_feedback(tmp_path, capsys):
    """The PRBS test runs the valve open (feedback 0); the fitted plant keeps the plant's
    passified valve (feedback 1), only KQ, Omega1, Omega12 move."""
    log, fitted = tmp_path / "prbs.npz", tmp_path / "fitted.toml"
    assert main(["make-log", "--scenario", "valve-prbs", "--out", str(log), "--duration", "2",
                 "--quiet"]) == 0
    assert main(["fit", "--log", str(log), "--params", "valve", "--start-scale", "1.1",
                 "--steps", "3", "--out", str(fitted), "--quiet"]) == 0
    capsys.readouterr()
    pf = plant.read(fitted)
    assert float(pf.params.valve.feedback) == 1.0
    ref = plant.read(plant.save(default_params(), tmp_path / "ref.toml"))
    assert {r["key"] for r in plant.diff(ref, pf)} == {"valve.KQ", "valve.Omega1",
                                                       "valve.Omega12"}


@pytest.mark.slow  # the whole tutorial: about 4 minutes
def test_your_rig_tutorial_runs_end_to_end(tmp_path):
    """examples/your_rig.py (docs/your-rig.md): the fits recover the machine's identified
    entries within 3 %, the fitted plant predicts the machine's sweep within 5 %, and the
    2nd-order law is passive on it, continuous and sampled."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).parent.parent / "examples" / "your_rig.py"
    spec = importlib.util.spec_from_file_location("your_rig", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--out", str(tmp_path), "--json"]) == 0
    out = json.loads((tmp_path / "your_rig.json").read_text())
    identified = {k: v for k, v in out["fitted_rel_error"].items()
                  if k not in out["unidentified"]}
    assert identified and max(identified.values()) < 0.03, identified
    assert max(out["data_sheet_rel_error"].values()) > 0.2  # the fits had work to do
    assert out["sweep_worst_E_rel_error"] < 0.05
    assert out["sweep_worst_force_range_rel_error"] < 0.05
    assert all(p["status"] == ["ok", "ok"] for p in out["sweep"])
    assert {v["verdict"] for v in out["verify"].values()} == {"passive"}
    for fig in out["figures"]:
        assert os.path.getsize(fig) > 10_000
