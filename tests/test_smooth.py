import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.numerics import smooth

X = jnp.linspace(-3, 3, 601)


@pytest.mark.parametrize("fn,sharp", [
    (smooth.sign, jnp.sign),
    (smooth.abs, jnp.abs),
    (lambda x, w: smooth.sqrt_pos(x, w), lambda x: jnp.sqrt(jnp.maximum(x, 0.0))),
    (lambda x, w: smooth.maximum(x, 0.5, w), lambda x: jnp.maximum(x, 0.5)),
])
def test_exact_at_zero_width_and_converges(fn, sharp):
    np.testing.assert_allclose(fn(X, 0.0), sharp(X), atol=1e-15)
    away = jnp.abs(X) >= 0.05  # sgn converges uniformly only outside a band about 0
    errs = [float(jnp.max(jnp.where(away, jnp.abs(fn(X, w) - sharp(X)), 0.0)))
            for w in (1e-1, 1e-2, 1e-3)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.05


def test_sign_convergence_away_from_zero_is_second_order():
    x = jnp.linspace(0.5, 3, 50)
    e1 = jnp.max(jnp.abs(smooth.sign(x, 1e-2) - 1))
    e2 = jnp.max(jnp.abs(smooth.sign(x, 1e-3) - 1))
    assert 80 < e1 / e2 < 120  # O(width^2)


def test_properties_passivity_needs():
    for w in (0.0, 1e-3, 1.0):
        assert jnp.all(X * smooth.sign(X, w) >= 0)
        assert jnp.all(smooth.abs(X, w) >= 0)
        assert jnp.all(smooth.sqrt_pos(X, w) >= 0)
    assert smooth.abs(0.0, 1e-3) == 0.0


@pytest.mark.parametrize("fn", [smooth.sign, smooth.abs, smooth.sqrt_pos, smooth.step])
def test_gradients_finite_everywhere(fn):
    for w in (0.0, 1e-3):
        g = jax.vmap(jax.grad(lambda x, w=w: fn(x, w)))(jnp.concatenate([X, jnp.zeros(1)]))
        assert jnp.all(jnp.isfinite(g))
