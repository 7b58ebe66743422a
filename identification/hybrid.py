"""Physics plus a learned residual, for any model (docs/identification.md, "Physics plus a
learned residual").

The user's vector field ``field(t, x, u, params)`` is corrected by a small neural network:

    dx/dt = field(t, x, u, params) + into @ net(features(t, x, u, params); w)

``net`` is an ``equinox.nn.MLP`` (tanh hidden layers, linear output) whose last layer
starts at zero, so the fit starts from the physics model. ``into`` (nx, n_out) says which
state equations the network's outputs enter, and in what units; ``features`` (the user's)
gives it O(1) inputs. The physical parameters (a ``parameters.Space``, as for
``core.fit``) and the weights w are fitted together by output error through
``hydrojax.numerics.integrate.simulate`` (RK4, inputs held over each sample), with LM or
optax (``core.fit``'s methods) and a ridge prior ``reg |w|²`` appended to the residual.

Why the network loses its affine part (``affine=False``, the default): a tanh network
imitates any constant or linear term of the physics cheaply (a viscous ``−b v`` is one
tanh unit in its linear range), so the data alone do not say which of the two explains it,
and a ridge prior does not settle it. Measured on ``x' = −a x + b u − c x³`` with physics
``−a x + b u``, the unconstrained network took 83 % of ``a``. With its affine part at
the features' origin subtracted, it can only carry 2nd-order-and-up terms, and ``a``
came out within 4 % (``tests/test_hybrid.py``). ``reg`` then only keeps the weights small
where the data are thin.

``fit_model`` is the same for a model with its own simulator (a custom integrator,
projections, delayed inputs), which calls the network where its field adds the term.

Why equinox: it is a dependency already (diffrax is built on it); its ``MLP`` is a pytree,
so ``jax.flatten_util.ravel_pytree`` turns its weights into core.fit's extra unknowns,
which the LM solver fits beside the physical parameters (so the physical parameters'
standard errors account for them).
"""

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import RK4
from identification import core


@dataclasses.dataclass(frozen=True)
class Network:
    """A small MLP as a flat weight vector: ``w0`` (its start), ``apply(w, features) ->
    (n_out,)``; ``n_in``, ``n_out``, ``hidden`` (units per layer), ``depth`` (hidden
    layers)."""

    w0: Any
    apply: Callable
    n_in: int
    n_out: int
    hidden: int
    depth: int

    @property
    def size(self):
        return int(self.w0.size)


def network(n_in, n_out, hidden=8, depth=1, seed=0, affine=False):
    """An ``equinox.nn.MLP`` of ``depth`` tanh layers of ``hidden`` units, its output layer
    zero (the correction starts at 0), as a ``Network``. ``affine=False`` (the hybrid's
    default) subtracts the network's own affine part at the origin of its features,
    ``net(f) − net(0) − ∂net(0) f``: the correction is then of 2nd order and up, and
    cannot imitate the physics' constant and linear terms (module docstring).

    Raises:
        ValueError: a size that is not a positive integer.
    """
    for name, v in (("n_in", n_in), ("n_out", n_out), ("hidden", hidden), ("depth", depth)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"hybrid.network: {name}: expected a positive integer, got {v!r}")
    import equinox as eqx  # here, not at import: ``import identification`` stays light

    mlp = eqx.nn.MLP(int(n_in), int(n_out), int(hidden), int(depth), activation=jnp.tanh,
                     key=jax.random.PRNGKey(seed))
    mlp = eqx.tree_at(lambda m: m.layers[-1].weight, mlp,
                      jnp.zeros_like(mlp.layers[-1].weight))
    arrays, static = eqx.partition(mlp, eqx.is_array)
    w0, unravel = ravel_pytree(jax.tree_util.tree_map(lambda a: jnp.asarray(a, float),
                                                      arrays))

    def raw(w, feat):
        return eqx.combine(unravel(w), static)(feat)

    def apply(w, feat):
        if affine:
            return raw(w, feat)
        zero = jnp.zeros_like(feat)
        at0, slope = jax.jvp(lambda f: raw(w, f), (zero,), (feat,))
        return raw(w, feat) - at0 - slope

    return Network(w0, apply, int(n_in), int(n_out), int(hidden), int(depth))


def corrected(field, features, into, net):
    """The hybrid vector field ``(t, x, u, (params, w)) -> dx/dt`` (module docstring)."""
    into = jnp.asarray(into, dtype=float)

    def f(t, x, u, args):
        params, w = args
        return field(t, x, u, params) + into @ net.apply(w, features(t, x, u, params))

    return f


def correction(result, t, x, u):
    """The fitted network's term ``into @ net(features)`` at one point (t, x, u): what the
    physics lacked there, in the state equations' units."""
    h = result.hybrid
    return h["into"] @ h["net"].apply(result.extra, h["features"](t, x, u, result.params))


@dataclasses.dataclass
class _Problem:
    residual: Callable
    net: Network
    n_out_rows: int


_PROBLEMS = {}


def _problem(field, features, into, output, net_key, dt, substeps, t0, shapes):
    """One compiled residual per model and shapes (core.fit caches by the residual), so a
    second fit on new data of the same shapes reuses it."""
    key = (field, features, output, net_key, float(dt), int(substeps), float(t0), shapes,
           np.asarray(into).tobytes(), np.shape(into))
    if key in _PROBLEMS:
        return _PROBLEMS[key]
    net = network(*net_key)
    hf = corrected(field, features, into, net)

    def residual(params, w, data):
        inputs, outputs, x0, sigma, lam = data
        tr = integrate.simulate(hf, x0, (params, w), inputs, dt=dt, t0=t0,
                                solver=RK4(substeps))
        y = jax.vmap(lambda x: output(x, params))(tr.y[:-1])
        return jnp.concatenate([jnp.ravel((y - outputs) / sigma), lam * w])

    prob = _Problem(residual, net, int(np.prod(shapes[1])))
    if len(_PROBLEMS) >= 16:  # a bounded cache: the oldest problem goes
        _PROBLEMS.pop(next(iter(_PROBLEMS)))
    _PROBLEMS[key] = prob
    return prob


def fit(field, space, inputs, outputs, output, *, x0, dt, features, into, hidden=8,
        depth=1, reg=1e-2, seed=0, affine=False, substeps=4, noise=1.0, t0=0.0, weights=None,
        **fit_kw):
    """Fit the physical parameters of ``space`` and a network correction together, by
    output error from ``x0`` (module docstring).

    Args:
        field: ``field(t, x, u, params) -> dx/dt`` (nx,), the physics.
        space: the fitted physical parameters (``parameters.space``).
        inputs: (N, ...) the inputs, each held over its sample.
        outputs: (N, ny) the measured outputs at the sample instants t0 + k dt.
        output: ``output(x, params) -> (ny,)``.
        x0: (nx,) the state at the first sample (held fixed).
        dt: the sample period, > 0.
        features: ``features(t, x, u, params) -> (n_in,)``, the network's inputs, scaled
            to O(1) (the tanh units saturate beyond a few units).
        into: (nx, n_out) how the network's outputs enter dx/dt.
        hidden, depth, seed, affine: the network (``network``); ``affine=True`` lets it
            carry constant and linear terms too.
        reg: the ridge weight λ of ``λ |w|²``, in units of the output residual's
            (``noise``-scaled) squared sum; ≥ 0.
        substeps: RK4 steps per sample.
        noise: the output noise scale, scalar or (ny,).
        weights: a start for the weights (default: the zero-output network).
        fit_kw: ``core.fit``'s keywords (``method``, ``steps``, ``tol``, ``start``,
            ``resume_file``, ``progress``).

    Returns:
        The ``core.FitResult``: ``values``/``std_err``/``std_err_robust`` of the physical
        parameters (the weights are its ``extra``), ``whiteness`` of the output residuals
        alone, and ``hybrid``: the network and how it was built, ``reg``, and
        ``correction_rms`` (per state equation, the RMS of the fitted correction along
        the estimation run) beside ``physics_rms`` (the physics field's).

    Raises:
        ValueError: shapes that disagree (naming the argument), a negative ``reg``.
    """
    outputs = jnp.asarray(outputs, dtype=float)
    if outputs.ndim != 2:
        raise ValueError(f"hybrid.fit: outputs: expected (N, ny), got shape {outputs.shape}")
    x0 = jnp.asarray(x0, dtype=float)
    if x0.ndim != 1:
        raise ValueError(f"hybrid.fit: x0: expected the (nx,) start state, got shape "
                         f"{x0.shape}")
    into = np.asarray(into, dtype=float)
    if into.ndim != 2 or into.shape[0] != x0.shape[0]:
        raise ValueError(f"hybrid.fit: into: expected ({x0.shape[0]}, n_out), got shape "
                         f"{into.shape}")
    if not (np.isfinite(reg) and reg >= 0):
        raise ValueError(f"hybrid.fit: reg: expected a number >= 0, got {reg!r}")
    n_in = int(np.size(features(t0, x0, jax.tree_util.tree_map(lambda a: a[0], inputs),
                                space.nominal)))
    net_key = (n_in, into.shape[1], hidden, depth, seed, affine)
    shapes = (jax.tree_util.tree_map(jnp.shape, inputs), tuple(outputs.shape), x0.shape)
    prob = _problem(field, features, into, output, net_key, dt, substeps, t0,
                    (str(shapes[0]),) + shapes[1:])
    net = prob.net
    w0 = net.w0 if weights is None else jnp.asarray(weights, dtype=float)
    if w0.shape != net.w0.shape:
        raise ValueError(f"hybrid.fit: weights: expected {net.size} numbers, got shape "
                         f"{w0.shape}")
    data = (inputs, outputs, x0, jnp.asarray(noise, dtype=float), jnp.sqrt(float(reg)))
    res = core.fit(prob.residual, space, data=data, n_extra=net.size, extra0=w0, **fit_kw)
    r = np.asarray(prob.residual(res.params, res.extra, data))[:prob.n_out_rows]
    res.whiteness = core.ljung_box(r)
    hf = corrected(field, features, into, net)
    tr = integrate.simulate(hf, x0, (res.params, res.extra), inputs, dt=dt, t0=t0,
                            solver=RK4(substeps))
    ts = t0 + dt * jnp.arange(outputs.shape[0])
    us = inputs
    phys = jax.vmap(lambda t, x, u: field(t, x, u, res.params))(ts, tr.y[:-1], us)
    corr = jax.vmap(lambda t, x, u: jnp.asarray(into) @ net.apply(
        res.extra, features(t, x, u, res.params)))(ts, tr.y[:-1], us)
    rms = lambda a: np.sqrt(np.mean(np.asarray(a) ** 2, axis=0)).tolist()  # noqa: E731
    res.hybrid = {"net": net, "into": jnp.asarray(into), "features": features,
                  "reg": float(reg), "hidden": hidden, "depth": depth, "affine": affine,
                  "weights": net.size,
                  "correction_rms": rms(corr), "physics_rms": rms(phys)}
    return res


_MODELS = {}


def fit_model(predict, space, outputs, data=None, *, n_in, n_out, hidden=8, depth=1,
              reg=1e-2, seed=0, affine=False, noise=1.0, weights=None, **fit_kw):
    """``fit`` for a model with its own simulator (a custom integrator, projections, delayed
    inputs: ``examples/cascaded_tanks.py``). ``predict(params, net, data) -> (N, ny)``
    simulates the model with ``net(features) -> (n_out,)``, the network, called wherever
    the user's vector field adds its correction; ``data`` is any pytree of arrays (traced,
    so one compiled problem serves every record of the same shapes). Other arguments and
    the result as ``fit`` (``result.hybrid["net"]``: the ``Network``; ``apply(result.extra,
    features)`` evaluates the learned term).

    Raises:
        ValueError: ``outputs`` not (N, ny), a negative ``reg``, a wrong ``weights`` size.
    """
    outputs = jnp.asarray(outputs, dtype=float)
    if outputs.ndim != 2:
        raise ValueError(f"hybrid.fit_model: outputs: expected (N, ny), got shape "
                         f"{outputs.shape}")
    if not (np.isfinite(reg) and reg >= 0):
        raise ValueError(f"hybrid.fit_model: reg: expected a number >= 0, got {reg!r}")
    key = (predict, n_in, n_out, hidden, depth, seed, affine)
    if key not in _MODELS:
        net = network(n_in, n_out, hidden, depth, seed, affine)

        def residual(params, w, d):
            user, y, sigma, lam = d
            pred = predict(params, lambda f: net.apply(w, f), user)
            return jnp.concatenate([jnp.ravel((pred - y) / sigma), lam * w])

        if len(_MODELS) >= 16:  # bounded: the oldest model goes
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = (net, residual)
    net, residual = _MODELS[key]
    w0 = net.w0 if weights is None else jnp.asarray(weights, dtype=float)
    if w0.shape != net.w0.shape:
        raise ValueError(f"hybrid.fit_model: weights: expected {net.size} numbers, got "
                         f"shape {w0.shape}")
    d = (data, outputs, jnp.asarray(noise, dtype=float), jnp.sqrt(float(reg)))
    res = core.fit(residual, space, data=d, n_extra=net.size, extra0=w0, **fit_kw)
    r = np.asarray(residual(res.params, res.extra, d))[:outputs.size]
    res.whiteness = core.ljung_box(r)
    res.hybrid = {"net": net, "reg": float(reg), "hidden": hidden, "depth": depth,
                  "affine": affine, "weights": net.size}
    return res


def simulate(result, field, inputs, x0, *, dt, output, substeps=4, t0=0.0):
    """The fitted hybrid model's free run from ``x0`` over ``inputs``: (N, ny) outputs at
    the sample instants (``result`` from ``fit``)."""
    h = result.hybrid
    hf = corrected(field, h["features"], h["into"], h["net"])
    tr = integrate.simulate(hf, jnp.asarray(x0, dtype=float), (result.params, result.extra),
                            inputs, dt=dt, t0=t0, solver=RK4(substeps))
    return jax.vmap(lambda x: output(x, result.params))(tr.y[:-1])
