"""The fitting core on a user's own model: any parameter pytree, signed parameters, checked
inputs, why a fit stopped, resume files that know their problem, compile once, and
uncertainty that is honest about coloured residuals (``identification.core``)."""

import dataclasses
import typing

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.numerics.solvers import RK4
from identification import core, parameters

T = np.linspace(0.0, 1.0, 200)


def line(p, data):
    """A straight line a + b t against measured y: the textbook linear problem."""
    return p["a"] + p["b"] * data["t"] - data["y"]


def _data(a=0.3, b=-1.2, noise=None, seed=0, t=T):
    rng = np.random.default_rng(seed)
    e = rng.normal(0, 0.05, t.size) if noise is None else noise(rng, t.size)
    return {"t": jnp.asarray(t), "y": jnp.asarray(a + b * t + e)}


NOMINAL = {"a": 0.0, "b": 0.0}  # both nominals zero: the signed transform serves them
SPACE = parameters.space(NOMINAL, ["a", "b"])


class Stage(typing.NamedTuple):
    M: float
    offset: float


@dataclasses.dataclass
class StageDC:
    M: float = 2.0
    offset: float = -0.5


@pytest.mark.parametrize("nominal", [Stage(2.0, -0.5), StageDC(), {"M": 2.0, "offset": -0.5}])
def test_any_parameter_pytree_and_a_negative_offset_are_fitted(nominal):
    t = jnp.asarray(T)
    y = 3.0 * t**2 + 0.7  # M = 3, offset = +0.7: the offset changes sign from its nominal

    def residual(p):
        get = (lambda k: p[k]) if isinstance(p, dict) else (lambda k: getattr(p, k))
        return get("M") * t**2 + get("offset") - y

    sp = parameters.space(nominal, ["M", "offset"])
    assert sp.transforms == ("positive", "signed")
    res = core.fit(residual, sp, steps=50)
    assert res.status == "converged", res.message
    assert res.values["M"] == pytest.approx(3.0, rel=1e-9)
    assert res.values["offset"] == pytest.approx(0.7, rel=1e-9)
    assert res.identifiability["unidentifiable"] == []


def test_a_zero_nominal_is_not_frozen_and_scales_are_used():
    sp = parameters.space(NOMINAL, ["a", "b"], scales={"b": 10.0})
    z = jnp.array([0.5, 0.5])
    assert sp.values(z) == {"a": 0.5, "b": 5.0}
    np.testing.assert_allclose(sp.to_z({"a": 0.5, "b": 5.0}), z)
    with pytest.raises(ValueError, match="'c' is not one of the fitted paths"):
        parameters.space(NOMINAL, ["a", "b"], scales={"c": 1.0})
    with pytest.raises(ValueError, match="'positive'"):
        parameters.space(NOMINAL, ["a"], transforms={"a": "positive"})


def test_fit_checks_its_inputs():
    data = _data()
    with pytest.raises(ValueError, match="z0: expected the unconstrained vector"):
        core.fit(line, SPACE, data=data, z0={"a": 1.0, "b": 1.0})
    with pytest.raises(ValueError, match="z0: expected the unconstrained vector"):
        core.fit(lambda p: p.M * jnp.asarray(T) + p.offset - 1.0,
                 parameters.space(Stage(2.0, -0.5), ["M", "offset"]), z0=Stage(2.0, 0.0))
    with pytest.raises(ValueError, match="z0: expected 2 finite numbers"):
        core.fit(line, SPACE, data=data, z0=[1.0, np.nan])
    with pytest.raises(ValueError, match="steps"):
        core.fit(line, SPACE, data=data, steps=2.5)
    with pytest.raises(ValueError, match="residual is not finite at the start"):
        core.fit(lambda p, d: jnp.log(p["a"] - 1.0) + d["y"], SPACE, data=data)
    res = core.fit(line, SPACE, data=data, steps=np.int64(20), start={"a": 0.1, "b": 0.1})
    assert res.status == "converged"
    zero = core.fit(line, SPACE, data=data, steps=0)
    assert zero.status == "not_fitted" and zero.iterations == 0
    assert zero.to_json()["status"] == "not_fitted"


def test_status_says_why_the_fit_stopped():
    t = jnp.asarray(T)

    def curve(p):  # nonlinear in k: LM needs several steps
        return jnp.exp(-p["k"] * t) - jnp.exp(-4.0 * t)

    sp = parameters.space({"k": 1.0}, ["k"])
    short = core.fit(curve, sp, steps=1)
    assert short.status == "max_steps" and "step limit" in short.message
    done = core.fit(curve, sp, steps=100)
    assert done.status == "converged" and done.values["k"] == pytest.approx(4.0, rel=1e-8)

    def wrong_way(z):  # a Jacobian of the wrong sign: no step can lower the loss
        return -jnp.atleast_2d(jnp.ravel(
            -t * jnp.exp(-jnp.exp(z[0]) * t) * jnp.exp(z[0]))).T

    stuck = core.fit(curve, sp, steps=10, jacobian=wrong_way, method="gauss-newton")
    assert stuck.status == "line_search_failed" and stuck.iterations == 0


def test_a_resume_file_resumes_its_own_problem_and_refuses_another(tmp_path):
    ck = str(tmp_path / "fit.npz")
    data = _data()
    first = core.fit(line, SPACE, data=data, steps=1, resume_file=ck)
    again = core.fit(line, SPACE, data=data, steps=20, resume_file=ck)
    assert again.resumed_from == first.iterations == 1
    with pytest.raises(ValueError, match="written by a different problem"):
        core.fit(line, SPACE, data=_data(seed=1), steps=20, resume_file=ck)
    other = parameters.space({"a": 0.0, "b": 0.0, "c": 0.0}, ["a", "b", "c"])
    with pytest.raises(ValueError, match="written by a different problem"):
        core.fit(lambda p, d: line(p, d) + p["c"], other, data=data, steps=5, resume_file=ck)
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="not a readable fit resume file"):
        core.fit(line, SPACE, data=data, resume_file=str(tmp_path / "bad.npz"))


def test_a_problem_is_compiled_once_across_data_and_starts():
    traces = []

    def counted(p, data):
        traces.append(1)  # runs only while JAX traces
        return line(p, data)

    core.fit(counted, SPACE, data=_data(seed=0))
    n = len(traces)
    for seed in (1, 2, 3):
        core.fit(counted, SPACE, data=_data(seed=seed), start={"a": 1.0, "b": seed * 1.0})
    assert len(traces) == n


def test_a_dropped_residual_frees_its_compiled_programs():
    import gc

    def make():
        def residual(p, data):
            return line(p, data)
        return residual

    before = len(core._COMPILED)
    r = make()
    core.fit(r, SPACE, data=_data(), steps=2)
    assert len(core._COMPILED) == before + 1
    del r
    gc.collect()
    assert len(core._COMPILED) == before


def test_a_data_leaf_needed_as_a_python_value_and_a_wrong_arity_are_named():
    from hydrojax.numerics import integrate

    def decay(p, data):  # dt is checked (dt > 0) in Python: it cannot be traced data
        tr = integrate.simulate(lambda t, x, u, p: -jnp.exp(p["a"]) * x, jnp.ones(1), p,
                                None, n_steps=5, dt=data["dt"], solver=RK4(1))
        return tr.y[:, 0] - data["y"]

    with pytest.raises(ValueError, match=r"fit: data: data\['dt'\] is used where a Python "
                                         r"value is needed.*closure"):
        core.fit(decay, SPACE, data={"dt": 0.1, "y": jnp.ones(6)})
    with pytest.raises(ValueError, match=r"fit: residual: expected residual\(params, extra, "
                                         r"data\) \(n_extra=2.*got a function of \(p, data\)"):
        core.fit(line, SPACE, data=_data(), n_extra=2)
    with pytest.raises(ValueError, match=r"residual: expected residual\(params\) \(no data="):
        core.fit(line, SPACE)
    with pytest.raises(ValueError, match=r"jacobian: expected jacobian\(z, data\)"):
        core.fit(line, SPACE, data=_data(), jacobian=lambda z: None)
    two = core.fit(lambda p, e, d: jnp.concatenate([line(p, d), e - jnp.array([1.0, 2.0])]),
                   SPACE, data=_data(), n_extra=2, tol=0.0)
    np.testing.assert_allclose(two.extra, [1.0, 2.0], rtol=1e-9)


def test_standard_errors_are_the_textbook_formula_and_scale_free():
    data = _data()
    res = core.fit(line, SPACE, data=data, tol=0.0)  # to the rounding floor: rtol 1e-10
    X = np.stack([np.ones_like(T), T], axis=1)
    beta, *_ = np.linalg.lstsq(X, np.asarray(data["y"]), rcond=None)
    e = np.asarray(data["y"]) - X @ beta
    cov = e @ e / (T.size - 2) * np.linalg.inv(X.T @ X)
    np.testing.assert_allclose([res.values["a"], res.values["b"]], beta, rtol=1e-10)
    np.testing.assert_allclose([res.std_err["a"], res.std_err["b"]], np.sqrt(np.diag(cov)),
                               rtol=1e-8)
    # the same problem in other units of the residual: the same standard errors
    scaled = core.fit(lambda p, d: 1e3 * line(p, d), SPACE, data=data, tol=0.0)
    for k in ("a", "b"):
        assert scaled.std_err[k] == pytest.approx(res.std_err[k], rel=1e-8)
        assert scaled.std_err_robust[k] == pytest.approx(res.std_err_robust[k], rel=1e-8)


def _ar1(phi, sigma=0.05):
    def noise(rng, m):
        w = rng.normal(0, sigma * np.sqrt(1 - phi**2), m)
        e = np.empty(m)
        e[0] = rng.normal(0, sigma)
        for k in range(1, m):
            e[k] = phi * e[k - 1] + w[k]
        return e
    return noise


def test_robust_intervals_cover_the_truth_under_ar1_noise_and_white_ones_do_not():
    """200 records of 200 samples with AR(1) noise (phi = 0.8): the 95 % intervals of the
    prewhitened Newey-West standard errors cover the true slope near their rate (0.905);
    the white formula's, which assume independent residuals, cover it about half the time
    (0.49). On white noise both cover (0.93, 0.92)."""
    t = T
    cover = {"white": [], "robust": []}
    white_noise = {"white": [], "robust": []}
    p_values = []
    for seed in range(200):
        for noise, out in ((_ar1(0.8), cover), (_ar1(0.0), white_noise)):
            res = core.fit(line, SPACE, data=_data(noise=noise, seed=seed, t=t), steps=5)
            err = abs(res.values["b"] + 1.2)
            out["white"].append(err <= 1.96 * res.std_err["b"])
            out["robust"].append(err <= 1.96 * res.std_err_robust["b"])
            if out is cover:
                p_values.append(res.to_json()["whiteness_p"])
    rate = {k: float(np.mean(v)) for k, v in cover.items()}
    rate_white = {k: float(np.mean(v)) for k, v in white_noise.items()}
    assert rate["white"] < 0.7, rate  # s^2 (J^T J)^-1 is invalid here
    assert 0.85 <= rate["robust"] <= 0.99, rate
    assert 0.9 <= rate_white["white"] <= 0.99 and 0.88 <= rate_white["robust"] <= 0.99
    assert max(p_values) < 1e-3  # the whiteness test flags every coloured record


def test_ljung_box_accepts_white_and_flags_coloured_residuals():
    rng = np.random.default_rng(3)
    white = core.ljung_box(rng.normal(size=1000))
    assert white["p_value"] > 0.01 and white["lags"] == 20
    coloured = core.ljung_box(_ar1(0.5)(np.random.default_rng(4), 1000))
    assert coloured["p_value"] < 1e-6 and coloured["lag1_autocorrelation"] > 0.3


def _first_order(t, x, u, p):
    """A user's tank-like model: x' = -a sqrt(x) + b u."""
    return -p["a"] * jnp.sqrt(jnp.maximum(x, 1e-9)) + p["b"] * u


def _shooting_log(seed=0, n=120, dt=0.1):
    from hydrojax.numerics import integrate

    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0.5, 1.5, n // 10), 10)[:, None]
    x = integrate.simulate(lambda t, x, u, p: _first_order(t, x, u[0], p), jnp.array([1.0]),
                           {"a": 0.8, "b": 0.6}, jnp.asarray(u), dt=dt, solver=RK4(2)).y
    return u, np.asarray(x[:-1]) + rng.normal(0, 1e-3, (n, 1))


@pytest.mark.slow  # a 12-segment shooting fit compiled (the core's fits: quick suite)
def test_multiple_shooting_enforces_continuity_and_recovers_a_users_model():
    from identification import shooting

    u, y = _shooting_log()
    space = parameters.space({"a": 0.5, "b": 1.0}, ["a", "b"])
    kw = dict(segment=20, x0=y, dt=0.1, substeps=2, noise=1e-3, state_scale=1e-2)
    field = lambda t, x, u, p: _first_order(t, x, u[0], p)  # noqa: E731
    res = shooting.fit(field, space, u, y, lambda x, p: x, **kw)
    assert res.status == "converged" and res.shooting["enforced"]
    assert res.shooting["max_defect"] <= 1e-8 and res.shooting["segments"] == 6
    assert res.values["a"] == pytest.approx(0.8, rel=0.02)
    assert res.values["b"] == pytest.approx(0.6, rel=0.02)
    weak = shooting.fit(field, space, u, y, lambda x, p: x, continuity=1.0, **kw)
    assert weak.shooting["max_defect"] > 1e3 * res.shooting["max_defect"]
    with pytest.raises(ValueError, match="x0: expected"):
        shooting.fit(field, space, u, y, lambda x, p: x, **{**kw, "x0": y[:7]})


def _tank_field(t, x, u, p):
    return _first_order(t, x, u[0], p)


def _identity(x, p):
    return x


def test_an_enforced_shooting_fit_resumes_from_its_stage_files(tmp_path):
    """Each continuation stage is its own problem (the weight is its data): each keeps its
    own resume file, and a rerun returns the same fit from them."""
    from identification import shooting

    kw = dict(segment=10, dt=0.1, substeps=2, noise=1e-3, state_scale=1e-2, steps=20,
              x0=None, resume_file=str(tmp_path / "run.npz"))
    u, y = _shooting_log(seed=0, n=40)
    kw["x0"] = y
    sp = parameters.space({"a": 0.5, "b": 1.0}, ["a", "b"])
    first = shooting.fit(_tank_field, sp, u, y, _identity, **kw)
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == [f"run.stage{k}.npz" for k in range(len(first.shooting["weights"]))]
    again = shooting.fit(_tank_field, sp, u, y, _identity, **kw)
    assert again.values == pytest.approx(first.values, rel=1e-9)
    assert again.shooting["enforced"]


def test_a_second_shooting_fit_on_new_data_compiles_nothing_and_reports_totals(
        compile_events):
    """A second fit of new data of the same shapes, with an equal (new) space, neither
    traces nor compiles (JAX's compilation events, counted), through every continuation
    stage; iterations and wall time are the stages' totals; a start moved far from its x0
    warns, naming the segment and state."""
    from identification import shooting

    kw = dict(segment=10, dt=0.1, substeps=2, noise=1e-3, state_scale=1e-2, steps=20)
    make_space = lambda: parameters.space({"a": 0.5, "b": 1.0}, ["a", "b"])  # noqa: E731
    u, y = _shooting_log(seed=0, n=40)
    first = shooting.fit(_tank_field, make_space(), u, y, _identity, x0=y, **kw)
    u2, y2 = _shooting_log(seed=1, n=40)
    with compile_events() as events:
        again = shooting.fit(_tank_field, make_space(), u2, y2, _identity, x0=y2, **kw)
    assert not events, events
    for res in (first, again):
        stages = res.shooting["stages"]
        assert res.shooting["enforced"] and len(stages) == len(res.shooting["weights"]) > 1
        assert res.iterations == sum(s["iterations"] for s in stages) > stages[-1]["iterations"]
        assert res.wall_s == pytest.approx(sum(s["wall_s"] for s in stages))
        assert res.values["a"] == pytest.approx(0.8, rel=0.03)
        assert max(res.shooting["start_moved"]) < res.shooting["start_tol"] == 10.0
    assert again.values != first.values  # new data, not a cached result
    bad = np.array(y2)
    bad[20, 0] += 0.3  # segment 2's start guess 30 state scales off its measurement
    with pytest.warns(UserWarning, match=r"segment 2's fitted start \(sample 20\) moved "
                                         r"[0-9.]+ state scales from x0 in state 0"):
        moved = shooting.fit(_tank_field, make_space(), u2, y2, _identity, x0=bad, **kw)
    assert moved.shooting["start_moved_segment"] == [2]
    assert moved.shooting["start_moved"][0] == pytest.approx(30.0, rel=0.05)
    assert moved.values["a"] == pytest.approx(again.values["a"], rel=1e-6)
    with pytest.raises(ValueError, match="dt: expected a positive sample period"):
        shooting.fit(_tank_field, make_space(), u2, y2, _identity, x0=y2, **{**kw, "dt": 0})


def test_shooting_keeps_a_bounded_number_of_problems(monkeypatch):
    from identification import shooting

    monkeypatch.setattr(shooting, "_PROBLEMS", type(shooting._PROBLEMS)())
    sp = parameters.space({"a": 0.5, "b": 1.0}, ["a", "b"])
    u = np.zeros((4, 10, 1))
    for k in range(shooting._KEEP + 2):  # builds the functions only: nothing is traced
        shooting._problem(_tank_field, _identity, sp, 4, 10, 1, u, 1, 0.1 * (k + 1), 2)
    assert len(shooting._PROBLEMS) == shooting._KEEP
    same = parameters.space({"a": 0.5, "b": 1.0}, ["a", "b"])
    assert shooting._problem(_tank_field, _identity, same, 4, 10, 1, u, 1, 0.1 * (k + 1),
                             2)[0] is sp  # an equal space shares the first one's programs


@pytest.mark.slow  # a second compile of the segment program; the fit above uses it
def test_multiple_shooting_jacobian_is_the_residuals_jacobian():
    from hydrojax.numerics import integrate
    from identification import shooting

    u, y = _shooting_log(n=40)
    space = parameters.space({"a": 0.5, "b": 1.0}, ["a", "b"])

    def seg(p, s0, d):
        u_k, y_k = d
        tr = integrate.simulate(lambda t, x, u, p: _first_order(t, x, u[0], p), s0, p, u_k, dt=0.1,
                                solver=RK4(2))
        return (tr.y[:-1] - y_k) / 1e-3, tr.y[-1]

    K, L = 4, 10
    data = (jnp.asarray(u).reshape(K, L, 1), jnp.asarray(y).reshape(K, L, 1))
    res, jac = shooting.segments(space, seg, y[::L][:K], data, 1e-2)
    z = 0.1 * jnp.sin(jnp.arange(space.size + K, dtype=float))
    np.testing.assert_allclose(jac(z, 3.0), jax.jacfwd(res)(z, 3.0), rtol=1e-9, atol=1e-9)


@pytest.mark.slow  # a minute: the worked example of a user's model by multiple shooting
def test_positioning_stage_example_enforces_continuity_and_finds_the_stage(capsys):
    import json
    import os
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))
    import positioning_stage

    assert positioning_stage.main(["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "converged" and out["shooting"]["enforced"]
    assert max(out["rel_error"].values()) < 0.03  # the model lacks the rig's Stribeck peak
    assert max(out["penalty"]["rel_change_vs_enforced"].values()) > 0.05
    assert max(out["penalty"]["rel_error"].values()) > 0.05 and out["penalty"]["weight"] == 1
    # the continuous trajectory's one free start absorbs the model's error (and warns)
    assert max(out["shooting"]["start_moved"]) > out["shooting"]["start_tol"]
    assert out["whiteness_p"] < 0.01 and out["validation_rms_um"] > out[
        "validation_rms_true_rig_um"]


@pytest.mark.slow  # 20-30 s: the real-data worked example, as a newcomer runs it
def test_cascaded_tanks_example_beats_the_published_nlss_on_validation():
    import json
    import os
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), "..")
    r = subprocess.run([sys.executable, os.path.join(root, "examples", "cascaded_tanks.py"),
                        "--json"], capture_output=True, text=True, timeout=600, cwd=root)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["validation_rms_v"] <= 0.34 and out["status"] == "converged"
    assert set(out["params"]) == set(out["std_err"]) == set(out["std_err_robust"])
    assert 0.0 <= out["whiteness_p"] <= 1.0


def test_a_jacobian_infinite_at_the_optimum_gives_infinite_errors_not_a_linalg_error():
    """sqrt|a - 1| at a = 1: the residual is finite, its derivative is not."""
    sp = parameters.space({"a": 1.0}, ["a"])
    res = core.fit(lambda p: jnp.sqrt(jnp.abs(p["a"] - 1.0)) * jnp.ones(5), sp, steps=0)
    assert res.std_err["a"] == float("inf") and res.std_err_robust["a"] == float("inf")
    assert "not finite" in res.identifiability["note"]
    assert res.identifiability["unidentifiable"] == ["a"]
