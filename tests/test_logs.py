import numpy as np
import pytest

from hydrojax.io import logs
from hydrojax.io.units import INCH, PSI

T = np.arange(6) * 1e-3


def _log():
    return logs.from_si(T, {"x1_in": 2 * INCH + 0 * T, "x2_m": 0.1 + T, "P1_1_psi": 500 * PSI + T,
                            "P2_1_psi": 300 * PSI + T, "xv1": np.sin(T), "Tq1_Nm": T,
                            "q1_deg": np.pi / 180 * (10 + T)},
                        {"truth": {"valve.KQ": [0.047, 0.047]}, "scenario": "test"})


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_round_trip_keeps_si_values_units_and_metadata(tmp_path, ext):
    a = _log()
    path = logs.write(a, str(tmp_path / f"log{ext}"))
    b = logs.read(path)
    np.testing.assert_array_equal(a.t, b.t)
    # the metadata, plus what write records (rows, checksum)
    assert a.units == b.units and b.meta == {**a.meta, "rows": 6, "sha256": b.meta["sha256"]}
    for k in a.signals:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-15, atol=0)
    assert b["x1_in"][0] == pytest.approx(2 * INCH) and b["q1_deg"][0] == pytest.approx(
        np.deg2rad(10))


def test_schema_lookup():
    a = _log()
    assert a.find("P", 1, chamber=2) == "P2_1_psi" and a.find("x", 2) == "x2_m"
    assert a.stack("x").shape == (6, 2)
    with pytest.raises(logs.LogError, match="x3"):
        a.find("x", 3)
    assert a.dt == pytest.approx(1e-3)


@pytest.mark.parametrize("cols, column, what", [
    ({"x1_m": T}, "'t'", "missing"),
    ({"t": T, "x1": T}, "'x1'", "no unit"),
    ({"t": T, "x1_psi": T}, "'x1_psi'", "not a length unit"),
    ({"t": T, "x1_ft": T}, "'x1_ft'", "not a length unit"),
    ({"t": T, "speed_furlong": T}, "'speed_furlong'", "unknown unit"),
    ({"t": T, "P1_psi": T}, "'P1_psi'", "P<chamber>_<link>"),
    ({"t": T, "x1_m": T * np.nan}, "'x1_m'", "non-finite"),
    ({"t": T, "x1_m": np.full(6, np.inf)}, "'x1_m'", "non-finite"),
    ({"t": T[::-1], "x1_m": T}, "'t'", "increase strictly"),
    ({"t": np.r_[T[:3], T[2], T[4:]], "x1_m": T}, "'t'", "increase strictly"),
    ({"t": np.r_[T[:5], 0.0058], "x1_m": T}, "'t'", "not uniform"),
    ({"t": T, "x1_m": T[:4]}, "'x1_m'", "rows"),
    ({"t": T[:1], "x1_m": T[:1]}, "'t'", "at least 2"),
    ({"t": T, "x1_m": T.reshape(2, 3)}, "'x1_m'", "1-D"),
])
def test_every_validation_error_names_the_column(cols, column, what):
    with pytest.raises(logs.LogError, match=f"(?s){column}.*{what}"):
        logs.validate(cols)


def test_required_column_missing():
    with pytest.raises(logs.LogError, match="'FL1'.*required"):
        logs.validate({"t": T, "x1_m": T}, required=("FL1",))
    assert logs.validate({"t": T, "FL1_lbf": T}, required=("FL1",))


def test_csv_specific_errors(tmp_path):
    dup = tmp_path / "dup.csv"
    dup.write_text("t,x1_m,x1_m\n0,1,2\n0.001,1,2\n")
    with pytest.raises(logs.LogError, match="'x1_m'.*duplicate"):
        logs.read(str(dup))
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("t,x1_m\n0,1\n0.001\n")
    with pytest.raises(logs.LogError, match="row 2"):
        logs.read(str(ragged))
    text = tmp_path / "text.csv"
    text.write_text("t,x1_m\n0,one\n0.001,2\n")
    with pytest.raises(logs.LogError, match="non-numeric"):
        logs.read(str(text))
    with pytest.raises(logs.LogError, match="no such file"):
        logs.read(str(tmp_path / "absent.csv"))
    with pytest.raises(logs.LogError, match=r"\.csv or \.npz"):
        logs.read(str(dup).replace(".csv", ".txt"))


def test_npz_is_read_without_pickle(tmp_path):
    path = tmp_path / "obj.npz"
    np.savez(path, t=T, x1_m=np.array([object()] * 6, dtype=object))
    with pytest.raises(ValueError, match="pickled"):  # numpy refuses: allow_pickle=False
        logs.read(str(path))


@pytest.mark.parametrize("ext", [".csv", ".npz"])
def test_a_written_log_records_its_rows_and_checksum(tmp_path, ext):
    """``write`` records the row count and a checksum; a file cut short or altered is
    refused naming the file; without them (a user's own log) it is read as it is."""
    import json

    log = logs.from_si(T, {"x1_m": np.linspace(0, 1, len(T))}, meta={"who": "test"})
    path = str(tmp_path / f"log{ext}")
    logs.write(log, path)
    back = logs.read(path)
    assert back.meta["rows"] == len(T) and len(back.meta["sha256"]) == 64
    np.testing.assert_array_equal(back.signals["x1_m"], log.signals["x1_m"])
    if ext == ".csv":
        lines = open(path).read().splitlines()
        open(path, "w").write("\n".join(lines[:-2]) + "\n")  # cut at a line boundary
        with pytest.raises(logs.LogError, match=f"{len(T) - 2} rows, but its metadata"):
            logs.read(path)
        lines[3] = lines[3].replace(lines[3].split(",")[1], "0.123")  # one value edited
        open(path, "w").write("\n".join(lines) + "\n")
        with pytest.raises(logs.LogError, match="checksum"):
            logs.read(path)
        meta = json.loads(lines[0][1:])
        del meta["rows"], meta["sha256"]
        lines[0] = "# " + json.dumps(meta)
        open(path, "w").write("\n".join(lines) + "\n")  # a user's own log: read as it is
        assert logs.read(path).signals["x1_m"][1] == 0.123
    else:
        with np.load(path) as z:
            cols = {k: z[k] for k in z.files}
        cols["x1_m"] = cols["x1_m"][:-1]
        cols["t"] = cols["t"][:-1]
        np.savez(path, **cols)
        with pytest.raises(logs.LogError, match="metadata records"):
            logs.read(path)


# --- synthetic logs (hydrojax make-log) --------------------------------------------------


def test_valve_prbs_log_obeys_the_valve_law_and_carries_its_truth():
    import hydrojax as hj
    from hydrojax.studies import synthetic_logs

    log = synthetic_logs.make("valve-prbs", duration=1.0)
    p = hj.default_params()
    assert log.meta["truth"]["valve.Omega1"] == np.asarray(p.valve.Omega1).tolist()
    xv, U = log.stack("xv"), log.stack("U")
    # (3.16): xv' = -Omega1 xv + Omega12 U, U held over each 1 ms sample: exact in discrete time
    dt = log.dt
    w1, w12 = np.asarray(p.valve.Omega1), np.asarray(p.valve.Omega12)
    a = np.exp(-w1 * dt)
    pred = a * xv[:-1] + (1 - a) * w12 / w1 * U[:-1]
    assert np.max(np.abs(pred - xv[1:])) < 1e-7 * np.max(np.abs(xv))  # RK4 error only
    assert np.max(np.abs(xv)) > 0.05  # the PRBS really moves the spool


def test_measurement_model_noise_quantisation_and_rate():
    from hydrojax.studies import synthetic_logs

    clean = synthetic_logs.make("poses", duration=2.0, rate=250.0)
    noisy = synthetic_logs.make("poses", duration=2.0, rate=250.0, noise=2.0, seed=3)
    quant = synthetic_logs.make("poses", duration=2.0, rate=250.0, bits=6)
    assert clean.dt == pytest.approx(1 / 250.0) and clean.t.shape == (501,)
    e = noisy["FL1_N"] - clean["FL1_N"]
    assert np.std(e) == pytest.approx(2.0 * synthetic_logs.SENSOR_NOISE["force"], rel=0.15)
    assert len(np.unique(quant["x1_in"])) <= 2**6
    assert noisy.meta["noise"] == 2.0 and noisy.meta["poses"]["segments_s"][-1][1] == 2.0
    with pytest.raises(ValueError, match="rate"):
        synthetic_logs.make("poses", rate=300.0)
    with pytest.raises(ValueError, match="scenario"):
        synthetic_logs.make("bode")


def test_cli_make_log(tmp_path, capsys):
    import json

    from hydrojax import cli

    out = tmp_path / "prbs.npz"
    assert cli.main(["make-log", "--scenario", "valve-prbs", "--out", str(out), "--duration",
                     "0.5", "--noise", "0.01", "--json", "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["rows"] == 501 and "xv1" in res["columns"] and "valve.KQ" in res["truth"]
    log = logs.read(str(out))
    assert log.meta["scenario"] == "valve-prbs" and log.meta["noise"] == 0.01
    assert cli.main(["make-log", "--scenario", "poses", "--out", str(tmp_path / "x.txt")]) == 2


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    return {ext: open(logs.write(_log(), str(d / f"log{ext}")), "rb").read()
            for ext in (".csv", ".npz")}


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@given(ext=st.sampled_from([".csv", ".npz"]), cut=st.floats(0.0, 1.0),
       flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=4))
@settings(max_examples=80, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_fuzzed_corrupt_logs_are_read_or_refused_naming_the_file(tmp_path, log_bytes, ext,
                                                                 cut, flips):
    """A log truncated anywhere or with bytes flipped is either still a valid log or
    refused with a LogError naming the file: never another exception, never silent NaN."""
    data = bytearray(log_bytes[ext])
    for where, xor in flips:
        i = min(int(where * len(data)), len(data) - 1)
        data[i] ^= xor
    data = data[:max(0, int(round(cut * len(data))))] if cut < 1.0 else data
    path = tmp_path / f"fuzz{ext}"
    path.write_bytes(bytes(data))
    try:
        log = logs.read(str(path))
    except logs.LogError as e:
        assert str(path) in str(e) or repr(str(path)) in str(e)
        return
    assert np.all(np.isfinite(log.t)) and all(np.all(np.isfinite(v))
                                              for v in log.signals.values())
