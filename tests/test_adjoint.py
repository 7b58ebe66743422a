"""``integrate.simulate(adjoint=DiscreteAdjoint())``: the same forward pass, and a reverse mode
computed across time (hydrojax/numerics/adjoint.py) that must be the scan's gradient."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax import simulate
from hydrojax.numerics import adjoint, compiler, rk4
from hydrojax.numerics.solvers import RK4, Adaptive, Checkpointed, DiscreteAdjoint
from hydrojax.studies import slave_demo


def _oscillator(t, y, u, args):
    """A forced, damped, stiffening oscillator: y = (position, velocity); args hold float
    gains and an integer leaf (a mode switch, not differentiated); u = (force, int flag)."""
    k, c, eps, mode = args["k"], args["c"], args["eps"], args["mode"]
    force, flag = u
    sign = jnp.where(mode == 1, 1.0, -1.0)
    a = -k * y["x"] - c * y["v"] - eps * y["x"] ** 3 + force * flag + sign * 0.1 * jnp.sin(3 * t)
    return {"x": y["v"], "v": a}


ARGS = {"k": jnp.array([4.0, 9.0]), "c": jnp.asarray(0.3), "eps": jnp.asarray(0.5),
        "mode": jnp.asarray(1, jnp.int32)}
Y0 = {"x": jnp.array([1.0, -0.5]), "v": jnp.array([0.0, 0.2])}


def _inputs(n):
    t = jnp.arange(n) * 0.01
    return (jnp.stack([jnp.cos(t), jnp.sin(2 * t)], 1), (jnp.arange(n) % 3 > 0).astype(jnp.int32))


def _loss(ck, n, dt=0.01, substeps=3, t0=0.25):
    def loss(y0, args, u):
        y = simulate(_oscillator, y0, args, u, dt=dt, t0=t0, adjoint=ck, solver=RK4(substeps)).y
        w = jnp.linspace(0.5, 1.5, n + 1)[:, None]
        return jnp.sum(w * y["x"] ** 2) + 0.3 * jnp.sum(y["v"][-1] ** 3)
    return loss


def _grads(ck, n, **kw):
    return compiler.jit(jax.grad(_loss(ck, n, **kw), argnums=(0, 1, 2), allow_int=True))(
        Y0, ARGS, _inputs(n))


@pytest.mark.parametrize("n", [7, 250])  # shorter than one chunk; two chunks and a padded one
def test_gradient_is_the_scans_gradient(n):
    """w.r.t. the initial state, every float parameter and every float input sample; the
    integer leaves get float0 cotangents, as from jax.grad of the scan."""
    assert n < adjoint.CHUNK or n % adjoint.CHUNK
    got, ref = _grads(DiscreteAdjoint(), n), _grads(Checkpointed(), n)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(ref)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
        assert a.dtype == b.dtype and a.shape == b.shape
        if a.dtype != jax.dtypes.float0:
            np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12 * np.max(np.abs(b)))
    assert got[1]["mode"].dtype == jax.dtypes.float0 and got[2][1].dtype == jax.dtypes.float0


def _coupled(t, y, u, args):
    """State leaves of three shapes, each read by the others' rates (the Jacobian's columns
    come one leaf at a time, in ravel_pytree's order), and an explicit time dependence."""
    a, b, m = y["a"], y["b"], y["m"]
    return {"a": -args["g"] * a + jnp.sum(b * jnp.cos(3.0 * t)) + m[0, 1] * u,
            "b": -2.0 * b + a * jnp.arange(1.0, 4.0) + jnp.tanh(m.ravel()[:3]),
            "m": -m + 0.5 * jnp.outer(b[:2], b[1:]) + a * u * args["w"]}


def test_state_leaves_of_several_shapes():
    y0 = {"a": jnp.asarray(0.7), "b": jnp.array([0.1, -0.4, 0.3]),
          "m": jnp.array([[0.2, -0.1], [0.5, 0.0]])}
    args = {"g": jnp.asarray(1.5), "w": jnp.array([[1.0, -2.0], [0.5, 3.0]])}
    u = jnp.sin(jnp.arange(130) * 0.1)

    def grads(ck):
        def loss(y0, args, u):
            y = simulate(_coupled, y0, args, u, dt=0.02, t0=0.1, adjoint=ck, solver=RK4(2)).y
            return jnp.sum(y["a"] ** 2) + jnp.sum(jnp.sin(y["b"])) + jnp.sum(y["m"][-40:] ** 3)
        return compiler.jit(jax.grad(loss, argnums=(0, 1, 2)))(y0, args, u)

    got, ref = grads(DiscreteAdjoint()), grads(Checkpointed())
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-13 * np.max(np.abs(b)))


def test_gradient_matches_finite_differences():
    n = 120
    loss = compiler.jit(_loss(DiscreteAdjoint(), n))
    u = _inputs(n)
    g = compiler.jit(jax.grad(_loss(DiscreteAdjoint(), n), argnums=1, allow_int=True))(
        Y0, ARGS, u)
    for name, idx in (("k", 1), ("c", ()), ("eps", ())):
        e = 1e-6 * max(1.0, abs(float(ARGS[name][idx])))

        def at(d, name=name, idx=idx):
            return float(loss(Y0, {**ARGS, name: ARGS[name].at[idx].add(d)}, u))

        fd = (at(e) - at(-e)) / (2 * e)
        np.testing.assert_allclose(g[name][idx], fd, rtol=1e-6)


def _numpy_rk4(n, dt=0.01, substeps=3, t0=0.0):
    """The oscillator integrated by a plain NumPy RK4 loop: an implementation independent
    of hydrojax's (no scan, no pytrees)."""
    k, c, eps = np.asarray(ARGS["k"]), float(ARGS["c"]), float(ARGS["eps"])
    force, flag = (np.asarray(a) for a in _inputs(n))
    x, v = np.asarray(Y0["x"], float).copy(), np.asarray(Y0["v"], float).copy()

    def f(t, x, v, j):
        return v, -k * x - c * v - eps * x**3 + force[j] * flag[j] + 0.1 * np.sin(3 * t)

    h, out = dt / substeps, [x.copy()]
    for j in range(n):
        for i in range(substeps):
            t = t0 + j * dt + i * h
            k1 = f(t, x, v, j)
            k2 = f(t + h / 2, x + h / 2 * k1[0], v + h / 2 * k1[1], j)
            k3 = f(t + h / 2, x + h / 2 * k2[0], v + h / 2 * k2[1], j)
            k4 = f(t + h, x + h * k3[0], v + h * k3[1], j)
            x = x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out.append(x.copy())
    return np.array(out)


def test_forward_pass_is_rk4():
    """Both modes' forward pass is classical RK4 with the zero-order hold, as a plain NumPy
    loop computes it (to rounding)."""
    n = 250
    for ck in (DiscreteAdjoint(), Checkpointed()):
        y = compiler.jit(lambda ck=ck: simulate(_oscillator, Y0, ARGS, _inputs(n), dt=0.01,
                                                adjoint=ck, solver=RK4(3)))().y
        np.testing.assert_allclose(y["x"], _numpy_rk4(n), rtol=1e-12, atol=1e-13)


def _with_energy(reads_energy=False):
    """The oscillator with an energy leaf ``e`` integrating the damper's power; nothing reads
    ``e`` unless ``reads_energy`` (which breaks ``Config.unread``'s promise on purpose)."""
    def field(t, y, u, args):
        r = _oscillator(t, {"x": y["x"], "v": y["v"]}, u, args)
        if reads_energy:
            r = {**r, "v": r["v"] - 0.2 * y["e"]}
        return {**r, "e": args["c"] * y["v"] ** 2}
    return field


@pytest.mark.slow  # four reverse-mode programs
def test_unread_leaf_is_dropped_only_when_its_cotangent_is_zero():
    """``Config.unread`` names a leaf nothing reads: the gradient is the scan's whether the
    loss uses that leaf (carried) or not (dropped). A leaf that is read but named unread
    gives a wrong gradient exactly when the loss does not use it: it was dropped."""
    n = 150  # two chunks, the last padded
    y0 = {**Y0, "e": jnp.zeros(2)}
    unread = {"e": True, "v": False, "x": False}
    u = _inputs(n)

    def grad(field, ck, uses_energy):
        def loss(y0, args):
            if isinstance(ck, DiscreteAdjoint):
                cfg = adjoint.Config(n, 0.01, 3, 0.2, unread)
                ys = adjoint.trajectory(field, y0, args, u, cfg)
            else:
                ys = rk4.sample_loop(field, y0, args, u, n, 0.01, 3, 0.2, True, True)
            return jnp.sum(ys["x"] ** 2) + (jnp.sum(ys["e"][-1] ** 2) if uses_energy else 0.0)
        return jax.tree_util.tree_leaves(
            compiler.jit(jax.grad(loss, argnums=(0, 1), allow_int=True))(y0, ARGS))

    def close(got, ref):
        return all(np.allclose(a, b, rtol=1e-11, atol=1e-12 * np.max(np.abs(b)))
                   for a, b in zip(got, ref) if a.dtype != jax.dtypes.float0)

    for uses_energy in (False, True):
        assert close(grad(_with_energy(), DiscreteAdjoint(), uses_energy),
                     grad(_with_energy(), Checkpointed(), uses_energy))
    bad = _with_energy(reads_energy=True)
    assert close(grad(bad, DiscreteAdjoint(), True), grad(bad, Checkpointed(), True))
    assert not close(grad(bad, DiscreteAdjoint(), False), grad(bad, Checkpointed(), False))
    with pytest.raises(ValueError, match="unread: expected a pytree of bools shaped like"):
        adjoint.trajectory(_with_energy(), y0, ARGS, u, adjoint.Config(n, 0.01, 3, 0.2,
                                                                       {"e": True}))


def _pd(k, t, y, u, c, args):
    """A sampled PD law on the oscillator: the force held over the sample is the input's
    minus the gains times the sampled state (and the input's flag passes through)."""
    force, flag = u
    return (force - args["kp"] * y["x"] - args["kd"] * y["v"] * jnp.cos(t), flag), c


def test_sampled_controller_gradient_is_the_scans_gradient():
    """With a controller evaluated from the state at each sample (``control``), the
    adjoint's gradient w.r.t. y0, every float parameter (the gains included) and every float
    input sample equals the scan's: lambda gains (du/dy)^T (df/du)^T mu at each sample."""
    n = 230  # three chunks, the last padded
    args = {**ARGS, "kp": jnp.array([1.5, 0.4]), "kd": jnp.asarray(0.7)}

    def grads(ck):
        def loss(y0, args, u):
            y = simulate(_oscillator, y0, args, u, dt=0.01, t0=0.1, adjoint=ck, control=_pd,
                         solver=RK4(3)).y
            return jnp.sum(jnp.linspace(0.5, 1.5, n + 1)[:, None] * y["x"] ** 2) + \
                0.3 * jnp.sum(y["v"][-1] ** 3)
        return compiler.jit(jax.grad(loss, argnums=(0, 1, 2), allow_int=True))(Y0, args,
                                                                          _inputs(n))

    got, ref = grads(DiscreteAdjoint()), grads(Checkpointed())
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(ref)
    assert float(jnp.max(jnp.abs(ref[1]["kp"]))) > 0.1  # the gains do matter
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
        if a.dtype != jax.dtypes.float0:
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * np.max(np.abs(b)))


@pytest.mark.slow  # a vmapped gradient and three more programs
def test_without_inputs_and_under_vmap():
    """inputs=None (n_steps), and a vmapped gradient over a batch of parameter values."""
    def loss(k):
        y = simulate(_oscillator, Y0, {**ARGS, "k": k}, (jnp.zeros((60, 2)), jnp.ones(60)),
                     dt=0.01, solver=RK4(2), adjoint=DiscreteAdjoint()).y
        return jnp.sum(y["x"] ** 2)

    ks = jnp.array([[4.0, 9.0], [2.0, 5.0], [6.0, 1.0]])
    batched = compiler.jit(jax.vmap(jax.grad(loss)))(ks)
    for k, g in zip(ks, batched):
        np.testing.assert_allclose(g, compiler.jit(jax.grad(loss))(k), rtol=1e-12)

    def free(y0):
        def f(t, y, u, args):
            return {"x": y["v"], "v": -4.0 * y["x"] - 0.1 * y["v"]}
        tr = simulate(f, y0, None, None, n_steps=40, dt=0.05, solver=RK4(2),
                      adjoint=DiscreteAdjoint())
        return jnp.sum(tr.y["x"][-1])

    empty = jax.grad(lambda y0: jnp.sum(simulate(
        _oscillator, y0, ARGS, (jnp.zeros((0, 2)), jnp.ones(0)),
        adjoint=DiscreteAdjoint()).y["x"]))
    np.testing.assert_array_equal(empty(Y0)["x"], jnp.ones(2))

    def scan(y0):
        def f(t, y, u, args):
            return {"x": y["v"], "v": -4.0 * y["x"] - 0.1 * y["v"]}
        return jnp.sum(simulate(f, y0, None, None, n_steps=40, dt=0.05,
                                solver=RK4(2)).y["x"][-1])

    ref = jax.grad(scan)(Y0)
    got = compiler.jit(jax.grad(free))(Y0)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
        np.testing.assert_allclose(a, b, rtol=1e-12)


@pytest.mark.slow  # the slave's reverse-mode programs (the oscillator's cover the algebra)
def test_hydraulic_slave_gradient(params):
    """The slave's output-error gradient (the benchmark's loss, 0.23 s: three chunks, the
    last padded) w.r.t. every parameter leaf equals the scan's, as sensitivities g * p."""
    n = 230
    s0, u = slave_demo.step_inputs(params, n, t_step=0.02)

    def grad(ck):
        def loss(p):
            y = simulate(slave_demo.field, s0, p, u, adjoint=ck).y
            return jnp.sum((y.x * 1e2) ** 2) + jnp.sum((y.P1 * 1e-6) ** 2)
        return jax.tree_util.tree_leaves(compiler.jit(jax.grad(loss))(params))

    p = jax.tree_util.tree_leaves(params)
    ref = [g * v for g, v in zip(grad(Checkpointed()), p)]
    scale = max(float(np.max(np.abs(r))) for r in ref)
    for a, b in zip([g * v for g, v in zip(grad(DiscreteAdjoint()), p)], ref):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * scale)


def test_forward_mode_and_bad_modes_raise():
    def f(k):
        return simulate(_oscillator, Y0, {**ARGS, "k": k}, _inputs(5),
                        adjoint=DiscreteAdjoint()).y["x"]
    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jvp(f, (ARGS["k"],), (jnp.ones(2),))
    with pytest.raises(TypeError, match="adjoint: expected hydrojax.Checkpointed"):
        simulate(_oscillator, Y0, ARGS, _inputs(5), adjoint="adjoint")
    with pytest.raises(TypeError, match="solver: expected hydrojax.RK4"):
        simulate(_oscillator, Y0, ARGS, _inputs(5), solver=Adaptive())
    from hydrojax import teleop
    for ctrl in (teleop.Controller(kind="kinematic", sampled=False),
                 teleop.Controller(kind="locked2", derivative="fd")):
        with pytest.raises(TypeError, match=r"DiscreteAdjoint\(\) needs the sampled law"):
            teleop.simulate(ctrl, teleop.make_setup(ctrl), 0.01, adjoint=DiscreteAdjoint())


# each closed loop's reverse-mode program compiles for 1-3 minutes: slow
@pytest.mark.slow
@pytest.mark.parametrize("kind,rigged,ledger", [("kinematic", True, False),
                                                ("locked2", False, True)])
def test_closed_loop_gradient_is_the_scans_gradient(kind, rigged, ledger):
    """``teleop.simulate(adjoint=DiscreteAdjoint())``: the sampled law (with the rig: its
    measurements and held feedback) differentiated through the discrete adjoint gives the
    checkpointed scan's gradient w.r.t. every plant parameter, to 1e-9; with the energy
    ledger dropped (the loss does not use it: ``teleop.UNREAD``) and carried."""
    from hydrojax import teleop
    from hydrojax.plant import rig

    ctrl = teleop.Controller(kind=kind, model="imperfect", passivation=None)
    s = teleop.make_setup(ctrl, rig=rig.thesis_rig() if rigged else None)

    def grad(ck):
        def loss(p):
            tr = teleop.simulate(ctrl, dataclasses.replace(s, params=p), 0.02, adjoint=ck)
            return (jnp.sum(tr.y.slave.x[:, 0] ** 2) * 1e3 + jnp.sum(tr.y.q ** 2)
                    + (jnp.sum(tr.y.ledger[-1]) if ledger else 0.0))
        return jax.tree_util.tree_leaves(compiler.jit(jax.grad(loss))(s.params))

    got, ref = grad(DiscreteAdjoint()), grad(Checkpointed())
    scale = max(float(np.max(np.abs(r))) for r in ref)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * scale)


@pytest.mark.slow  # one more 30 s reverse-mode compilation (~30 s)
def test_adjoint_gradient_of_30s_needs_little_memory(params):
    """O(samples x state) as Checkpointed(): the trajectory and one chunk's buffers."""
    n = 30_000
    s0, u = slave_demo.step_inputs(params, n)

    def loss(p):
        return jnp.sum(simulate(slave_demo.field, s0, p, u, adjoint=DiscreteAdjoint()).y.x ** 2)

    mem = compiler.jit(jax.grad(loss)).lower(params).compile().memory_analysis()
    assert mem.temp_size_in_bytes < 64 * 2**20, mem.temp_size_in_bytes
