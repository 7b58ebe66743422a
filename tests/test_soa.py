"""Structure-of-arrays evaluation (hydrojax/numerics/soa.py): the same function, element by
element."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax import teleop
from hydrojax.numerics import compiler, soa
from hydrojax.numerics.solvers import RK4
from hydrojax.studies import sweep


def _mixed(x, M):
    """Every rearranging primitive the closed loop uses, and loops, calls, custom rules."""
    y = M @ x + jnp.sin(x) * jnp.sum(x) - jnp.einsum("ij,j->i", M.T, x) / 3.0
    z = jnp.concatenate([y, x[:1] ** 2, jnp.pad(x, (1, 2), constant_values=0.5)[::2]])
    w = jnp.stack([z, jnp.flip(z)]).T @ jnp.arange(2.0, 4.0)
    loop = jax.lax.fori_loop(0, 3, lambda i, c: c * 1.1 + jnp.sqrt(i + c**2), y[1])
    wl = jax.lax.while_loop(lambda c: c[0] < 4, lambda c: (c[0] + 1, c[1] * y), (0, x))[1]
    ck = jax.checkpoint(lambda a: jnp.exp(-a) * jnp.cos(a))(x)
    head, tail = jnp.split(jnp.concatenate([x, y, z]), [3])  # ravel_pytree's unravel
    return {"s": head * tail[:3].sum() - tail[-1],
            "w": w, "b": jnp.max(y) + jax.nn.softplus(y[0]) + loop,
            "m": jnp.where(x > 0, M, jnp.broadcast_to(x, (2, 2))), "wl": wl + ck,
            "n": jnp.linalg.norm(M, axis=0) + jnp.prod(x) + jnp.min(M)}


X = jnp.array([0.3, -1.2])
MAT = jnp.array([[1.0, 2.0], [3.0, -4.0]])


def _close(a, b, tol=1e-14):
    for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert jnp.shape(u) == jnp.shape(v) and jnp.result_type(u) == jnp.result_type(v)
        np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=tol, atol=tol)


@pytest.mark.slow  # the closed loop under four transformations, both layouts (the sweep tests run
# the SoA layout)
def test_evaluate_equals_the_array_function_under_jit_vmap_and_grad():
    want = _mixed(X, MAT)
    _close(soa.evaluate(_mixed, X, MAT), want)
    _close(compiler.jit(lambda x, m: soa.evaluate(_mixed, x, m))(X, MAT), want)
    xs = jnp.stack([X, -2 * X, X + 0.7])
    _close(jax.vmap(lambda x: soa.evaluate(_mixed, x, MAT))(xs),
           jax.vmap(lambda x: _mixed(x, MAT))(xs))

    def loss(f):
        return lambda x: sum(jnp.sum(v) for v in jax.tree_util.tree_leaves(f(x)))

    _close(jax.jacfwd(loss(lambda x: soa.evaluate(_mixed, x, MAT)))(X),  # while: no reverse
           jax.jacfwd(loss(lambda x: _mixed(x, MAT)))(X), 1e-12)


def test_evaluate_runs_reverse_mode_programs():
    """A vjp transposes ``stack`` and ``concatenate`` into ``unstack`` and ``split`` (the
    adjoint's vjps and ravel_pytree's unravel)."""
    def f(x):
        return jnp.concatenate([jnp.stack([jnp.sin(x), x * MAT[0]]).ravel(), x[:1] ** 3])

    def vjp(x, ct):
        return jax.vjp(f, x)[1](ct)

    ct = jnp.arange(5.0) - 1.5
    names = {e.primitive.name for e in jax.make_jaxpr(vjp)(X, ct).jaxpr.eqns}
    assert {"unstack", "split"} <= names
    _close(soa.evaluate(vjp, X, ct), vjp(X, ct))


def test_scan_equals_lax_scan_and_holds_scalars_between_iterations():
    def f(c, k):
        x, m = c
        return (x + k * (m @ x) / 10.0, m * 0.9), {"x": x, "k": k}

    init, ks = (X, MAT), jnp.arange(5.0)
    _close(soa.scan(f, init, ks), jax.lax.scan(f, init, ks))

    def loss(scan):
        return lambda m: jnp.sum(scan(f, (X, m), ks)[1]["x"] ** 2)

    _close(jax.grad(loss(soa.scan))(MAT), jax.grad(loss(jax.lax.scan))(MAT), 1e-12)
    carry = jax.make_jaxpr(lambda i: soa.scan(f, i, ks))(init).jaxpr.eqns
    scan = next(e for e in carry if e.primitive.name == "scan")
    nc, ncarry = scan.params["num_consts"], scan.params["num_carry"]
    assert [v.aval.shape for v in scan.invars[nc:nc + ncarry]] == [()] * 6  # 2 + 4 scalars


def test_resharding_is_placement_only():
    """Under a sweep's device mesh JAX puts ``reshard`` into the models' jaxprs (one of
    jnp.logaddexp's constants in smooth.softplus): the SoA evaluation passes the elements
    through (it made every sharded SoA sweep fail)."""
    def f(x):
        return jax.sharding.reshard(x * 2.0, jax.sharding.PartitionSpec()) + 1.0

    with jax.set_mesh(jax.make_mesh((1,), ("batch",))):
        assert "reshard" in str(jax.make_jaxpr(f)(X))
        _close(soa.evaluate(f, X), 2.0 * X + 1.0)


def test_unknown_primitives_fall_back_to_arrays_with_a_warning():
    """An equation without a rule is bound on whole arrays: the same result, and a warning
    that names the primitive; so are scans with xs inside the function."""
    soa._WARNED.clear()
    with pytest.warns(UserWarning, match="'cumsum'"):
        _close(soa.evaluate(jnp.cumsum, X), jnp.cumsum(X))
    with pytest.warns(UserWarning, match="dynamic_slice|gather"):
        _close(soa.evaluate(lambda x, i: jax.lax.dynamic_index_in_dim(x, i, keepdims=False),
                            X, 1), X[1])

    def inner_scan(x):
        return jax.lax.scan(lambda c, v: (c + v, c * v), 0.0, x)

    with pytest.warns(UserWarning, match="'scan'"):
        _close(soa.evaluate(inner_scan, X), inner_scan(X))
    # inside soa.scan's body too, under vmap
    f = lambda c, x: (c * 1.5 + jnp.cumsum(c)[::-1], jnp.sum(c))  # noqa: E731
    c0 = jnp.stack([X, 2 * X])
    _close(jax.vmap(lambda c: soa.scan(f, c, jnp.arange(3.0)))(c0),
           jax.vmap(lambda c: jax.lax.scan(f, c, jnp.arange(3.0)))(c0), 1e-13)


def test_custom_derivative_rules_are_kept():
    """A custom_jvp / custom_vjp rule that is not the primal's derivative survives the
    element-by-element evaluation (the interpreter once dropped it)."""
    @jax.custom_jvp
    def f(x):
        return jnp.sin(x)

    f.defjvp(lambda p, t: (f(p[0]), 3.0 * t[0]))  # deliberately not cos

    @jax.custom_vjp
    def g(x):
        return x * x

    g.defvjp(lambda x: (g(x), x), lambda x, ct: (-ct,))  # deliberately not 2 x ct

    _close(jax.jvp(lambda x: soa.evaluate(f, x), (X,), (jnp.ones(2),)),
           (jnp.sin(X), 3.0 * jnp.ones(2)))
    _close(jax.grad(lambda x: jnp.sum(soa.evaluate(g, x)))(X), -jnp.ones(2))
    _close(soa.evaluate(lambda x: f(x) + g(x), X), jnp.sin(X) + X * X)


def test_outside_the_tested_jax_range_it_is_the_array_layout(monkeypatch):
    monkeypatch.setattr(soa, "TESTED", ((0, 1), (0, 2)))
    soa._WARNED.clear()
    with pytest.warns(UserWarning, match="outside the tested range"):
        _close(soa.evaluate(_mixed, X, MAT), _mixed(X, MAT))
    f = lambda c, x: (c + x, c)  # noqa: E731
    with pytest.warns(UserWarning, match="outside the tested range"):
        _close(soa.scan(f, 0.0, jnp.arange(3.0)), jax.lax.scan(f, 0.0, jnp.arange(3.0)))
    soa._WARNED.clear()


# locked2's nested Lie derivatives are the hardest case for soa.evaluate; the closed loops'
# SoA programs compile for 15 s (kinematic) to a minute (locked2): slow (the fast tests
# check the interpreter primitive by primitive)
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["locked2", "kinematic"])
def test_closed_loop_soa_layout_equals_array_layout(kind):
    """The SoA side runs as a sweep runs it: vmapped over rho and sharded over a device
    mesh (``sweep.sharded``, one device), where JAX adds primitives of its own (a
    ``reshard`` once made every sharded SoA sweep fail)."""
    ctrl = teleop.Controller(kind=kind)
    s = teleop.make_setup(ctrl)
    array = compiler.jit(lambda s: teleop.simulate(ctrl, s, 0.03, layout="array", solver=RK4(4)))(s)
    soa_sweep = sweep.sharded(lambda v: teleop.simulate(ctrl, sweep.apply(s, ("gains.rho",), v),
                                                        0.03, layout="soa", solver=RK4(4)).y,
        tuple(jax.devices()[:1]))
    out = soa_sweep(np.array([[float(s.gains.rho)]]))
    _close(jax.tree_util.tree_map(lambda a: a[0], out), array.y, 1e-12)
    with pytest.raises(ValueError, match="layout"):
        teleop.simulate(ctrl, s, 0.03, layout="aos")
