import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax.numerics import compiler
from hydrojax.studies import synthetic_logs
from identification import core, inertia, parameters

BOOM = {"backhoe.phi[2]", "backhoe.psi[2]", "backhoe.coulomb[0]", "backhoe.viscous[0]"}


@pytest.fixture(scope="module")
def truth():
    return hj.default_params()


@pytest.fixture(scope="module")
def poses_log():
    # realistic sensor noise (LVDT 25 um, load cells 5 N), one minute about four poses
    return synthetic_logs.make("poses", duration=60.0, noise=1.0, seed=1)


def _start(p):
    b = p.backhoe
    return dataclasses.replace(p, backhoe=dataclasses.replace(
        b, phi=b.phi * 1.3, psi=b.psi * 0.7, coulomb=b.coulomb * 1.3, viscous=b.viscous * 0.7))


def _truth_of(name, truth_dict):
    path, _, i = name.partition("[")
    v = truth_dict[path]
    return v[int(i[:-1])] if i else v


@pytest.fixture(scope="module")
def inertia_fit(poses_log, truth):
    return inertia.fit(poses_log, truth, start=_start(truth), steps=50)


def test_inertia_and_friction_recovered_from_30_percent_off(inertia_fit, poses_log):
    r = inertia_fit
    tv = poses_log.meta["truth"]
    assert set(r.identifiability["unidentifiable"]) == BOOM  # the locked boom's
    assert r.identifiability["rank"] == 8
    for name, v in r.values.items():
        if name in BOOM:
            assert r.std_err[name] == np.inf
            continue
        t = _truth_of(name, tv)
        rel = abs(v - t) / abs(t)
        assert rel < (0.01 if name.startswith(("backhoe.phi", "backhoe.psi")) else 0.03), name
        # white-residual standard errors: finite for what the log determines. They do not
        # cover the truth on the calibrated arm: its inertial forces dominate, so the
        # filtered second derivative's bias (0.17 % on the bucket's inertia with clean data)
        # exceeds the noise (docs/identification.md, "Standard errors")
        assert 0 < r.std_err[name] < np.inf, name


@pytest.mark.slow  # optax's methods compiled (every method reaches the solution in the fast suite)
def test_gradient_fit_equals_least_squares_on_the_linear_problem(inertia_fit, poses_log, truth):
    ls, rank = inertia.least_squares(poses_log, truth)
    assert rank == 8
    for name, v in inertia_fit.values.items():
        if name not in BOOM:
            assert v == pytest.approx(ls[name], rel=1e-7), name


@pytest.mark.slow  # one more optimiser's program (LM and Adam are fast-tested)
def test_lbfgs_reaches_the_same_optimum(poses_log, truth, inertia_fit):
    r = inertia.fit(poses_log, truth, start=_start(truth), method="lbfgs", steps=300,
                    tol=1e-14)
    for name, v in inertia_fit.values.items():
        if name not in BOOM:
            assert r.values[name] == pytest.approx(v, rel=1e-4), name


def test_fit_saves_its_progress_and_resumes_to_the_same_result(tmp_path, poses_log, truth):
    ck = str(tmp_path / "fit.npz")
    full = inertia.fit(poses_log, truth, start=_start(truth), steps=4)
    part = inertia.fit(poses_log, truth, start=_start(truth), steps=2, resume_file=ck)
    assert part.iterations == 2
    rest = inertia.fit(poses_log, truth, start=_start(truth), steps=4, resume_file=ck)
    assert rest.resumed_from == 2 and rest.iterations == full.iterations
    np.testing.assert_allclose(np.asarray(rest.z), np.asarray(full.z), rtol=0, atol=1e-12)
    assert rest.history == pytest.approx(full.history, rel=1e-12)


def test_space_transforms_and_errors(truth):
    sp = parameters.space(truth, ["valve", "backhoe.psi"],
                          transforms={"backhoe.psi": "box"},
                          bounds={"backhoe.psi": (0.0, 100.0)})
    z = sp.to_z(truth)
    assert np.allclose(np.asarray(sp.to_params(z).valve.KQ), np.asarray(truth.valve.KQ))
    assert np.allclose(np.asarray(sp.to_params(z).backhoe.psi), np.asarray(truth.backhoe.psi))
    assert np.all(np.asarray(sp.to_params(z + 50.0).backhoe.psi) <= 100.0)  # the box holds
    assert np.all(np.asarray(sp.to_params(z - 50.0).valve.KQ) > 0)  # positivity holds
    with pytest.raises(ValueError, match="valve.nope"):
        parameters.space(truth, ["valve.nope"])
    with pytest.raises(ValueError, match="bounds"):
        parameters.space(truth, ["backhoe.psi"], transforms={"backhoe.psi": "box"})
    with pytest.raises(ValueError, match="method"):
        core.fit(lambda p: jnp.zeros(1), sp, method="newton")


@pytest.mark.parametrize("method", ["lm", "gauss-newton", "adam", "lbfgs"])
def test_every_method_reaches_the_least_squares_solution(truth, method):
    """On a small linear least-squares problem in two parameters of a real parameter
    space, each optimiser reaches NumPy's lstsq solution."""
    sp = parameters.space(truth, ["valve.KQ"])
    rng = np.random.default_rng(3)
    A = rng.standard_normal((40, 2))
    b = A @ np.array([0.7, -0.4]) + 0.01 * rng.standard_normal(40)
    kq0 = np.asarray(truth.valve.KQ)

    def residual(p):  # linear in the relative change of KQ
        return jnp.asarray(A) @ (p.valve.KQ / kq0 - 1.0) - jnp.asarray(b)

    want = np.linalg.lstsq(A, b, rcond=None)[0]
    steps, lr = {"adam": (3000, 2e-2), "lbfgs": (200, None)}.get(method, (50, None))
    r = core.fit(residual, sp, method=method, steps=steps, **({"lr": lr} if lr else {}))
    got = np.array([r.values["valve.KQ[0]"], r.values["valve.KQ[1]"]]) / kq0 - 1.0
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 if method != "adam" else 1e-4)


@pytest.mark.slow
def test_valve_flow_gains_and_poles_recovered_from_prbs(truth):
    from identification import valve

    log = synthetic_logs.make("valve-prbs", duration=12.0, noise=1.0, seed=2)
    v = truth.valve
    start = dataclasses.replace(truth, valve=dataclasses.replace(
        v, KQ=v.KQ * 1.3, Omega1=v.Omega1 * 0.7, Omega12=v.Omega12 * 1.3))
    r = valve.fit(log, truth, start=start, steps=30)
    assert r.identifiability["rank"] == 6 and not r.identifiability["unidentifiable"]
    for name, val in r.values.items():
        t = _truth_of(name, log.meta["truth"])
        assert abs(val - t) / t < 0.01, name
        # the white-residual standard errors are finite; on the calibrated arm they do not
        # cover this 0.4 % error (13 sigma for KQ[0]): docs/identification.md, "Standard
        # errors"
        assert 0 < r.std_err[name] < np.inf, name
    for link in (1, 2):  # the frequency-domain (Levy) fit, for comparison
        ff = valve.frequency_fit(log, link)
        assert ff["Omega1"] == pytest.approx(282.0, rel=0.02)
        assert ff["Omega12"] == pytest.approx(280.0, rel=0.02)


@pytest.mark.slow  # the command end to end, with figures
def test_cli_fit_reports_truth_errors_and_figures(tmp_path, capsys):
    import json

    from hydrojax import cli

    log = tmp_path / "poses.npz"
    assert cli.main(["make-log", "--scenario", "poses", "--out", str(log), "--duration", "8",
                     "--noise", "1", "--quiet"]) == 0
    capsys.readouterr()
    rc = cli.main(["fit", "--log", str(log), "--params", "inertia,friction", "--start-scale",
                   "1.3", "--plot", str(tmp_path), "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert {"params", "std_err", "std_err_robust", "loss", "iterations", "wall_s",
            "truth_rel_error", "status", "message", "whiteness_p"} <= set(out)
    assert out["status"] in ("converged", "max_steps") and out["message"]
    assert out["truth_rel_error"]["backhoe.psi[1]"] < 0.05
    # the locked boom's psi3 is not identified: listed, kept at its start, left out of
    # the truth errors
    assert "backhoe.psi[2]" in out["unidentified"]
    assert "backhoe.psi[2]" not in out["truth_rel_error"]
    psi3 = float(hj.default_params().backhoe.psi[2])
    assert out["params"]["backhoe.psi[2]"] == pytest.approx(1.3 * psi3, rel=1e-6)
    assert (tmp_path / "forces.png").stat().st_size > 0
    assert cli.main(["fit", "--log", str(log), "--params", "valve", "--quiet"]) == 2


@pytest.mark.slow  # ~3 min: four models fitted
def test_real_hydraulic_actuator_grey_box_beats_arx_on_validation(capsys):
    """Measured data (Sjoberg/Ljung actuator set): the thesis's chain by output error on the
    first half; free-run on the second half beside ARX(3, 2, 1) and a NARX, through the
    example's command."""
    import json
    import os
    import runpy

    mod = runpy.run_path(os.path.join(os.path.dirname(__file__), "..", "examples",
                                      "hydraulic_actuator.py"))
    mod["main"](["--json"])
    out = json.loads(capsys.readouterr().out)
    v = out["validation_rms"]
    assert set(v) >= {"grey_box", "hybrid", "arx", "narx", "hybrid_physics_alone"}
    assert v["grey_box"] < v["arx"] < out["rms_of_signal_validation"]
    assert v["grey_box"] < 0.45 * out["rms_of_signal_validation"]
    assert v["hybrid"] < v["grey_box"]
    for k in ("status", "params", "std_err", "std_err_robust", "whiteness_p"):
        assert set(out[k]) >= {"grey_box", "hybrid"}, k
    assert out["grey_box"]["identifiability"]["rank"] == len(out["params"]["grey_box"])


@pytest.fixture(scope="module")
def digging_log():
    return synthetic_logs.make("digging", duration=2.0, noise=1.0, seed=4)


@pytest.mark.slow  # two Jacobian programs of the slave segments (~1 min to compile)
def test_multiple_shooting_jacobian_is_the_residuals_jacobian(truth):
    import jax

    from identification import trajectory

    log = synthetic_logs.make("digging", duration=0.4, noise=1.0, seed=5)
    data = trajectory.prepare(log, segment=0.1)
    sp = parameters.space(truth, ("valve.KQ", "actuator.beta", "backhoe.viscous"))
    res, jac = trajectory.residual_and_jacobian(sp, data)
    z = 0.05 * jnp.sin(jnp.arange(sp.size + data["K"] * trajectory.N_STATE, dtype=float))
    np.testing.assert_allclose(np.asarray(compiler.jit(jac)(z)),
                               np.asarray(compiler.jit(jax.jacfwd(res))(z)), rtol=1e-9,
                               atol=1e-9)


@pytest.mark.slow
def test_full_trajectory_fit_recovers_the_valves_from_a_digging_log(digging_log, truth):
    """Multiple shooting of the slave from the logged Fx, Fe (2 s, 8 segments, realistic
    noise): KQ and Omega1 of both valves from 30 % off. (beta and the light arm's
    inertia/friction are not recovered from 30 % off by this log: docs/identification.md.)"""
    from identification import trajectory

    v = truth.valve
    start = dataclasses.replace(truth, valve=dataclasses.replace(v, KQ=v.KQ * 1.3,
                                                                 Omega1=v.Omega1 * 0.7))
    r = trajectory.fit(digging_log, truth, start=start, groups=("valve.KQ", "valve.Omega1"),
                       steps=30)
    for name, val in r.values.items():
        t = _truth_of(name, digging_log.meta["truth"])
        assert abs(val - t) / t < 0.01, (name, val, t)


def test_cramer_rao_bound_is_the_linear_models_covariance(truth):
    """On a linear model y = A theta + unit noise the bound is exactly (A^T A)^-1."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(40, 2))
    sp = parameters.space(truth, ("valve.KQ",))
    k0 = np.asarray(truth.valve.KQ)

    def residual(z):
        return jnp.asarray(A) @ (sp.to_params(z).valve.KQ - k0)

    rep = core.cramer_rao(jax.jacfwd(residual), sp, target=1e-3)
    want = np.sqrt(np.diag(np.linalg.inv(A.T @ A))) / k0
    got = [rep["relative_std"][f"valve.KQ[{i}]"] for i in range(2)]
    np.testing.assert_allclose(got, want, rtol=1e-10)
    assert rep["poorly_identified"] == [n for n, g in zip(("valve.KQ[0]", "valve.KQ[1]"), got)
                                        if g > 1e-3]


@pytest.mark.slow
def test_digging_log_bounds_what_any_fit_can_recover(digging_log, truth):
    """The Cramér–Rao bound of the 2 s digging log at realistic noise: the valves are
    determined to < 0.1 %; on the calibrated arm the pressures swing by tens of psi, so the
    stick's inertia, the bucket's first moment and the viscous frictions reach < 1 %,
    while beta and the bucket's inertia do not (docs/identification.md), and the locked
    boom is unidentifiable."""
    from identification import trajectory

    rep = trajectory.cramer_rao(digging_log, truth)
    rel = rep["relative_std"]
    for k in ("valve.KQ[0]", "valve.KQ[1]", "valve.Omega1[0]", "valve.Omega1[1]"):
        assert rel[k] < 1e-3, (k, rel[k])
    for k in ("backhoe.phi[0]", "backhoe.psi[1]", "backhoe.viscous[1]", "backhoe.viscous[2]"):
        assert rel[k] < 1e-2 and k not in rep["poorly_identified"], (k, rel[k])
    for k in ("actuator.beta[0]", "actuator.beta[1]", "backhoe.psi[0]"):
        assert rel[k] > 1e-2 and k in rep["poorly_identified"], (k, rel[k])
    assert BOOM <= set(rep["unidentifiable"])
