"""Physics plus a learned residual (``identification.hybrid``) on a model whose missing term
is known: the network recovers it, and the physical parameters with it."""

import jax.numpy as jnp
import numpy as np
import pytest

from identification import hybrid, parameters

A, B, C = 1.0, 2.0, 0.8  # truth: x' = -A x + B u - C x^3
DT, N = 0.05, 300


def physics(t, x, u, p):
    return jnp.stack([-p["a"] * x[0] + p["b"] * u])


def features(t, x, u, p):
    return x / 1.5


def _log(seed=0):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1.0, 1.0, N // 15), 15)  # steps of 0.75 s
    f = lambda v, uk: -A * v + B * uk - C * v**3  # noqa: E731
    x, y, h = 0.0, np.zeros(N), DT / 20
    for k in range(N):  # the truth, finely integrated (RK4, 20 steps a sample)
        y[k] = x
        for _ in range(20):
            k1 = f(x, u[k])
            k2 = f(x + h / 2 * k1, u[k])
            k3 = f(x + h / 2 * k2, u[k])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(x + h * k3, u[k]))
    y = y + rng.normal(0, 0.01, N)
    return u, y


@pytest.fixture(scope="module")
def fitted():  # ~25 s: the fit and its Jacobian programs compiled
    u, y = _log()
    sp = parameters.space({"a": 0.6, "b": 1.4}, ("a", "b"))
    res = hybrid.fit(physics, sp, jnp.asarray(u), jnp.asarray(y[:, None]),
                     lambda x, p: x, x0=jnp.zeros(1), dt=DT, features=features,
                     into=[[1.0]], hidden=6, reg=1e-4, steps=150, tol=1e-12, noise=0.01)
    return res, u, y


@pytest.mark.slow
def test_the_missing_term_is_recovered_and_the_physics_with_it(fitted):
    res, u, y = fitted
    assert res.status in ("converged", "max_steps")
    assert res.values["a"] == pytest.approx(A, rel=0.05)
    assert res.values["b"] == pytest.approx(B, rel=0.03)
    xs = np.linspace(-0.8, 0.8, 17) * np.max(np.abs(y))  # inside the visited range
    got = np.array([float(hybrid.correction(res, 0.0, jnp.array([x]), 0.0)[0]) for x in xs])
    want = -C * xs**3
    assert np.max(np.abs(got - want)) < 0.1 * np.max(np.abs(want))
    # the fit reaches the noise: the model is complete
    assert np.sqrt(2 * res.loss / N) < 1.5
    assert set(res.hybrid) >= {"correction_rms", "physics_rms", "weights", "reg"}


@pytest.mark.slow
def test_without_the_residual_the_physics_is_biased(fitted):
    """The same fit with the network held at zero (``steps`` of a physics-only fit): its
    a absorbs the cubic term, which is why the hybrid's recovery above is a finding."""
    from identification import core

    u, y = fitted[1:]
    sp = parameters.space({"a": 0.6, "b": 1.4}, ("a", "b"))
    from hydrojax.numerics import integrate
    from hydrojax.numerics.solvers import RK4

    def residual(p):
        tr = integrate.simulate(physics, jnp.zeros(1), p, jnp.asarray(u), dt=DT,
                                solver=RK4(4))
        return (tr.y[:-1, 0] - y) / 0.01

    phys = core.fit(residual, sp, steps=50)
    assert abs(phys.values["a"] - A) > 0.1 * A
    assert phys.loss > 20 * fitted[0].loss


def test_bad_shapes_name_the_argument():
    sp = parameters.space({"a": 0.6, "b": 1.4}, ("a", "b"))
    kw = dict(x0=jnp.zeros(1), dt=DT, features=features, into=[[1.0]])
    with pytest.raises(ValueError, match="outputs"):
        hybrid.fit(physics, sp, jnp.zeros(10), jnp.zeros(10), lambda x, p: x, **kw)
    with pytest.raises(ValueError, match="into"):
        hybrid.fit(physics, sp, jnp.zeros(10), jnp.zeros((10, 1)), lambda x, p: x,
                   **{**kw, "into": [[1.0, 0.0], [0.0, 1.0]]})
    with pytest.raises(ValueError, match="reg"):
        hybrid.fit(physics, sp, jnp.zeros(10), jnp.zeros((10, 1)), lambda x, p: x,
                   **{**kw, "reg": -1.0})
    with pytest.raises(ValueError, match="hidden"):
        hybrid.network(1, 1, hidden=0)


@pytest.mark.slow  # ~2 min: the tanks' grey box from three starts, then the hybrid
def test_the_cascaded_tanks_hybrid_beats_its_grey_box_on_validation():
    """Measured data: ``hybrid.fit_model`` on a model with its own integrator (the tanks'
    overflow projection), run as a user runs the example."""
    import json
    import os
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), "..")
    r = subprocess.run([sys.executable, os.path.join(root, "examples", "cascaded_tanks.py"),
                        "--json", "--hybrid"], capture_output=True, text=True, timeout=900,
                       cwd=root)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    h = out["hybrid"]
    assert h["validation_rms_v"] < 0.8 * out["validation_rms_v"]
    assert h["estimation_rms_v"] < out["estimation_rms_v"]
    assert set(h["params"]) == set(out["params"]) == set(h["std_err_robust"])
    assert h["weights"] == 32 and 0.0 <= h["whiteness_p"] <= 1.0
