"""hydrojax.numerics.trig: the vectorisable sine and cosine equal libm's to 2 ulp, with exact
derivative rules, and the model uses them."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.numerics import compiler, trig

_SINCOS = compiler.jit(trig.sincos)


def _ulps(got, want):
    return np.abs(np.asarray(got) - want) / np.spacing(np.abs(want))


@pytest.mark.parametrize("bound,max_ulp", [(4.0, 1), (1e4, 1), (2.1e8, 2), (1e13, 2)])
def test_within_ulps_of_libm(rng, bound, max_ulp):
    x = rng.uniform(-bound, bound, 100_000)
    s, c = _SINCOS(x)
    assert _ulps(s, np.sin(x)).max() <= max_ulp
    assert _ulps(c, np.cos(x)).max() <= max_ulp


def test_accurate_next_to_the_zeros(rng):
    # where sin or cos crosses 0 the reduction x - k pi/2 cancels almost completely
    k = np.arange(-5000, 5000)
    x = k * (np.pi / 2) + rng.uniform(-1e-9, 1e-9, k.size)
    s, c = _SINCOS(x)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=1e-20)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=1e-20)
    assert float(trig.sin(0.0)) == 0.0 and float(trig.cos(0.0)) == 1.0


def test_nan_outside_the_tested_range_and_for_nonfinite_input():
    s, c = _SINCOS(jnp.array([1.5 * trig.XMAX, -np.inf, np.nan, trig.XMAX]))
    assert np.isnan(s[:3]).all() and np.isnan(c[:3]).all()
    assert np.isfinite(s[3]) and np.isfinite(c[3])


def test_derivatives_are_the_exact_derivatives(rng):
    """Against libm and against central differences of the functions themselves, in
    reverse, forward and nested forward mode."""
    x = jnp.asarray(rng.uniform(-10, 10, 64))
    d_sin = jax.vmap(jax.grad(trig.sin))(x)
    d_cos = jax.vmap(jax.jacfwd(trig.cos))(x)
    dd_sin = jax.vmap(jax.jacfwd(jax.jacfwd(trig.sin)))(x)  # nested forward mode
    xs = np.asarray(x)
    np.testing.assert_allclose(d_sin, np.cos(xs), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(d_cos, -np.sin(xs), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(dd_sin, -np.sin(xs), rtol=0, atol=2.3e-16)
    h = 1e-5
    for f, df in ((trig.sin, d_sin), (trig.cos, d_cos)):
        fd = (np.asarray(f(x + h)) - np.asarray(f(x - h))) / (2 * h)
        np.testing.assert_allclose(df, fd, rtol=0, atol=1e-9)


def test_the_models_trigonometry_is_trig(params):
    """The closed-form backhoe terms run on trig: a jaxpr of the mass matrix holds no
    libm sine or cosine primitive (the point of the module: docs/sweep.md, "Vectorised
    trigonometry")."""
    from hydrojax.plant.models import backhoe, joystick
    th = jnp.array([0.3, -0.8, 1.1])
    prims = {e.primitive.name for e in jax.make_jaxpr(
        lambda t: backhoe.mass_matrix_joint(t, params.backhoe))(th).jaxpr.eqns}
    prims |= {e.primitive.name for e in jax.make_jaxpr(
        lambda q: joystick.mass_matrix(q, params.joystick))(th[:2]).jaxpr.eqns}
    assert not prims & {"sin", "cos"}


def test_each_result_is_computed_once_however_many_kernels_read_it():
    """Twelve kernels (each starting at an exponential) read one sine and one cosine: the
    compiled program holds the reduction (its two ``floor``s) once per result, not once
    per reader (the final division keeps XLA from copying it; module docstring)."""
    def f(x):
        s, c = trig.sincos(x)
        return [jnp.exp(k * s) * (c + k) for k in range(1, 7)] + [jnp.exp(-k * c) * s
                                                                   for k in range(1, 7)]
    hlo = compiler.jit(f).lower(jnp.linspace(-3.0, 3.0, 256)).compile().as_text()
    assert hlo.count(" floor(") <= 4, hlo.count(" floor(")
