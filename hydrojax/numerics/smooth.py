"""Smooth regularisations of sgn, |.|, sqrt(max(., 0)) and max, each with an explicit width.

The valve flow (3.3)-(3.7) and the backhoe friction of Table 3.2 contain sgn(xv),
|xv|, the area switch As(sgn xv), sqrt(As Ps - sgn(xv) FL) and sgn(xdot); the kinematic
controller's threshold (4.12) contains a max. Identification needs gradients through
them, and a pointwise dissipation test needs them defined everywhere. Each function
here returns the sharp function exactly when ``width == 0`` and is C^infinity for
``width > 0``. |.|, sqrt_pos and maximum converge uniformly (error O(width) and
O(sqrt(width)) for the root); sgn converges uniformly outside any band about 0, with
error O((width/x)^2). The regularisations preserve what
passivity needs: ``x * sign(x, w) >= 0``, ``abs(x, w) >= 0`` and ``sqrt_pos(y, w) > 0``.
"""

import jax.numpy as jnp


def _hypot(x, width):
    """sqrt(x^2 + width^2) with a finite gradient where both vanish."""
    r2 = x * x + width * width
    pos = r2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, r2, 1.0)), 0.0)


def sign(x, width):
    """``x / sqrt(x^2 + width^2)``; sharp sign (0 at 0) when width == 0."""
    d = _hypot(x, width)
    return jnp.where(d > 0, x / jnp.where(d > 0, d, 1.0), 0.0)


def abs(x, width):  # noqa: A001 - mirrors the sharp function's name
    """``sqrt(x^2 + width^2) - width``: exactly 0 at 0, |x| when width == 0."""
    return _hypot(x, width) - width


def step(x, width):
    """Heaviside step ``(1 + sign(x, width)) / 2`` (1 at 0 in the sharp limit, as As(xv >= 0))."""
    return jnp.where((width == 0) & (x == 0), 1.0, 0.5 * (1.0 + sign(x, width)))


def softplus(y, width):
    """Smooth ``max(y, 0)``: ``width * log(1 + exp(y / width))``; > 0 for width > 0."""
    w = jnp.where(width > 0, width, 1.0)
    return jnp.where(width > 0, w * jnp.logaddexp(0.0, y / w), jnp.maximum(y, 0.0))


def sqrt_pos(y, width):
    """``sqrt(softplus(y, width))``: the square root continued past the edge of its domain.

    For y >> width it equals sqrt(y) to machine precision; for y < 0 it decays to 0
    instead of becoming NaN. The gradient stays bounded (by ~ 1/sqrt(width)).
    """
    s = softplus(y, width)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def maximum(a, b, width):
    """Smooth ``max(a, b)``: ``(a + b + sqrt((a - b)^2 + width^2)) / 2`` (>= max(a, b))."""
    return 0.5 * (a + b + _hypot(a - b, width))
