import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax import simulate
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler, integrate, soa
from hydrojax.numerics.solvers import RK4, Checkpointed
from hydrojax.plant.models import slave
from hydrojax.studies import slave_demo


def _inputs(params, n):
    """Valve command steps plus a smooth environment push, zero-order held at 1 kHz."""
    s0, (Fx, Fe) = slave_demo.step_inputs(params, n, t_step=0.02)
    t = jnp.arange(n)[:, None] * 1e-3
    Fe = Fe + jnp.array([300.0, -150.0]) * jnp.sin(2 * jnp.pi * 5 * t)
    return s0, (Fx, Fe)


def _run(params, n, substeps, **kw):
    s0, u = _inputs(params, n)
    return compiler.jit(lambda p, u: simulate(slave_demo.field, s0, p, u, **kw,
                                              solver=RK4(substeps)))(params, u)


def test_harmonic_oscillator_fourth_order():
    """Global error of RK4 on y'' = -y scales as h^4."""
    def field(t, y, u, args):
        return jnp.array([y[1], -y[0]])
    errs = []
    for sub in (1, 2, 4):
        tr = simulate(field, jnp.array([1.0, 0.0]), n_steps=20, dt=0.25, solver=RK4(sub))
        errs.append(float(jnp.abs(tr.y[-1, 0] - jnp.cos(5.0))))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - 4) < 0.3), rates


@pytest.mark.slow  # two RK4 programs of the slave
def test_stage_loop_is_the_same_rk4_step(params):
    """rk4_step(stage_loop=True) does the inlined step's arithmetic in the same order: equal
    to a few ulps on the hydraulic slave (state, and reverse-mode gradient), also when run
    through soa.evaluate (its coefficients are chosen elementwise)."""
    s0, (Fx, Fe) = _inputs(params, 1)
    u = (Fx[0], Fe[0])

    def step(p, loop):
        return integrate.rk4_step(slave_demo.field, 0.0, s0, u, p, 1e-4, stage_loop=loop)

    ref = compiler.jit(lambda p: step(p, False))(params)
    for got in (compiler.jit(lambda p: step(p, True))(params),
                compiler.jit(lambda p: soa.evaluate(lambda q: step(q, True), p))(params)):
        for a, b in zip(got, ref):
            np.testing.assert_allclose(a, b, rtol=1e-14, atol=0)
    leaves = jax.tree_util.tree_leaves(params)
    sens = [[g * v for g, v in zip(jax.tree_util.tree_leaves(compiler.jit(jax.grad(
        lambda p, loop=loop: jnp.sum(step(p, loop).P1 * 1e-6)))(params)), leaves)]
        for loop in (False, True)]  # g * p, as test_checkpoint_modes_give_the_same_gradient
    scale = max(float(np.max(np.abs(r))) for r in sens[0])
    for a, b in zip(sens[1], sens[0]):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13 * scale)


@pytest.mark.slow  # both layouts of the closed loop compiled
def test_packed_sample_loop_is_the_same_loop(params):
    """sample_loop(flat=True) carries the state as one vector (rk4.Packing), the unread
    leaves apart: the same states as the pytree loop to a few ulps, and the same gradient;
    a state whose read leaves are not of one floating dtype runs the pytree loop."""
    from hydrojax.numerics import rk4

    n = 40
    s0, u = _inputs(params, n)
    unread = slave.SlaveState(False, False, False, True, False)  # P2 carried apart

    def run(p, flat):
        return rk4.sample_loop(slave_demo.field, s0, p, u, n, 1e-3, 3, 0.0, True, True,
                               stage_loop=True, flat=flat, unread=unread)

    packing = rk4.Packing(s0, unread)
    v, rest = packing.pack(s0)
    assert v.shape == (8,) and len(rest) == 1
    for a, b in zip(packing.unpack((v, rest)), s0):
        np.testing.assert_array_equal(a, b)
    ref = compiler.jit(lambda p: run(p, False))(params)
    got = compiler.jit(lambda p: run(p, True))(params)
    for a, b in zip(got, ref):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * float(jnp.max(jnp.abs(b))))
    grads = [compiler.jit(jax.grad(lambda p, f=f: jnp.sum(run(p, f).x[-1]) / INCH))(params)
             for f in (False, True)]
    for a, b in zip(*(jax.tree_util.tree_leaves(g) for g in grads)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * float(np.max(np.abs(b))))
    mixed = s0._replace(xv=jnp.zeros(2, jnp.int32))
    assert rk4.Packing.fits(s0, unread) and not rk4.Packing.fits(mixed)
    assert not rk4.Packing.fits(mixed, slave.SlaveState(False, False, False, False, False))
    assert rk4.Packing.fits(mixed, slave.SlaveState(False, False, False, False, True))


def test_fourth_order_convergence_on_the_hydraulic_slave(params):
    """Against a 512-substep reference: order 4 on the slave (relative errors over every
    field, docs/modelling.md "Sub-steps"). The default 1 mV smoothing of sgn(xv) is crossed
    in a few microseconds when the spool reverses, which makes the error irregular until the
    step resolves it (16 -> 32 substeps gains only 1.4x); with a 50 mV band the order is 4.0
    from 4 substeps on. At the default band and substeps the error is below 1e-6 anyway."""
    n = 200
    wide = dataclasses.replace(params, smoothing=dataclasses.replace(params.smoothing, xv=0.05))
    ref = _run(wide, n, 512)
    errs = []
    subs = (4, 8, 16, 32)
    for sub in subs:
        tr = _run(wide, n, sub)
        errs.append(max(float(jnp.max(jnp.abs(a - b) / (jnp.max(jnp.abs(b)) + 1e-30)))
                        for a, b in zip(tr.y, ref.y)))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 3.7) and np.all(rates < 4.3), (errs, rates)
    ref = _run(params, n, 512)
    default = _run(params, n, integrate.SUBSTEPS)
    assert max(float(jnp.max(jnp.abs(a - b) / (jnp.max(jnp.abs(b)) + 1e-30)))
               for a, b in zip(default.y, ref.y)) < 1e-6
    strokes = float(jnp.max(jnp.abs(_run(params, n, integrate.SUBSTEPS).y.x - ref.y.x)))
    assert strokes < 1e-6 * float(jnp.max(jnp.abs(ref.y.x)))


@pytest.mark.slow  # a second reference (the fourth-order convergence test stays fast)
def test_agrees_with_scipy_radau(params):
    """Full hydraulic trajectory against scipy's Radau (rtol 1e-9: the fine run's error is
    the same to 1e-11 against rtol 1e-10), sample by sample over 60 ms of valve steps."""
    from scipy.integrate import solve_ivp

    n = 60
    s0, (Fx, Fe) = _inputs(params, n)
    fine = _run(params, n, 64)
    default = _run(params, n, integrate.SUBSTEPS)
    f = compiler.jit(lambda y, a, b: slave.flatten(slave.vector_field(slave.unflatten(y), a, b,
                                                                   params)))
    jac = compiler.jit(jax.jacfwd(lambda y, a, b: slave.flatten(
        slave.vector_field(slave.unflatten(y), a, b, params))))
    y = np.asarray(slave.flatten(s0))
    ys = [y]
    for k in range(n):
        a, b = Fx[k], Fe[k]
        sol = solve_ivp(lambda t, y, a=a, b=b: np.asarray(f(y, a, b)),
                        (k * 1e-3, (k + 1) * 1e-3), y, method="Radau", rtol=1e-9, atol=1e-14,
                        jac=lambda t, y, a=a, b=b: np.asarray(jac(y, a, b)))
        y = sol.y[:, -1]
        ys.append(y)
    ref = np.stack(ys)
    scale = np.max(np.abs(ref), axis=0) + 1e-30

    def err(tr):
        return np.max(np.abs(np.asarray(jax.vmap(slave.flatten)(tr.y)) - ref) / scale)

    assert err(fine) < 1e-6, err(fine)
    assert err(default) < 2e-3, err(default)  # the default's error is RK4's, ~(h)^4
    assert np.max(np.abs(ref[-1] - ref[0]) / scale) > 0.1  # a non-trivial trajectory


def _loss(params, n=100, substeps=integrate.SUBSTEPS, smoothing=None):
    if smoothing is not None:
        params = dataclasses.replace(params, smoothing=smoothing)
    s0, u = _inputs(params, n)
    tr = simulate(slave_demo.field, s0, params, u, solver=RK4(substeps))
    return jnp.mean(tr.y.x[:, 0] / INCH) + jnp.mean(tr.y.P1[:, 1]) * 1e-6


def _fd(f, params, path, h_rel=1e-5):
    get = lambda p: getattr(getattr(p, path[0]), path[1])  # noqa: E731
    v = np.asarray(get(params))
    out = np.zeros_like(v)
    for i in range(v.size):
        h = h_rel * abs(v.flat[i])
        vals = []
        for sgn in (1, -1):
            w = v.copy()
            w.flat[i] += sgn * h
            p = dataclasses.replace(params, **{path[0]: dataclasses.replace(
                getattr(params, path[0]), **{path[1]: w})})
            vals.append(float(f(p)))
        out.flat[i] = (vals[0] - vals[1]) / (2 * h)
    return out


FIELDS = [("actuator", "V1"), ("valve", "KQ"), ("valve", "Gamma"), ("backhoe", "viscous"),
          ("backhoe", "psi")]


@pytest.mark.slow  # the slave's loss, gradient and jacfwd compiled (the fast suite checks the
# adjoint against finite differences on the oscillator, tests/test_adjoint.py)
def test_reverse_and_forward_gradients_match_finite_differences(params):
    loss = compiler.jit(_loss)
    g = compiler.jit(jax.grad(_loss))(params)
    for path in FIELDS:
        fd = _fd(loss, params, path)
        ad = np.asarray(getattr(getattr(g, path[0]), path[1]))
        np.testing.assert_allclose(ad, fd, rtol=2e-5, atol=1e-9 * np.max(np.abs(fd)),
                                   err_msg=str(path))
    # forward mode: jacfwd w.r.t. one group agrees with reverse mode
    jf = compiler.jit(jax.jacfwd(lambda v: _loss(dataclasses.replace(
        params, valve=dataclasses.replace(params.valve, KQ=v)))))(params.valve.KQ)
    np.testing.assert_allclose(jf, g.valve.KQ, rtol=1e-9)


def _band_run(p, n=300):
    s0, hold = slave.holding_state(jnp.array([5.0, 3.0]) * INCH, p)
    t = jnp.arange(n)[:, None] * 1e-3
    Fx = hold + p.valve.Omega1 * 0.5 * jnp.sin(2 * jnp.pi * 8 * t)  # xv, x' reverse
    return simulate(slave_demo.field, s0, p, (Fx, jnp.zeros((n, 2))))


# jitted once at module level with the parameters traced: the three bands share one program
_band_grad = compiler.jit(jax.value_and_grad(
    lambda p: (lambda y: jnp.sum(y.x**2) + jnp.sum(y.xv**2))(_band_run(p).y)))
_band_xv = compiler.jit(lambda p: _band_run(p).y.xv)


@pytest.mark.slow  # three more reverse-mode runs of the slave
@pytest.mark.parametrize("width", [1e-1, 1e-3, 1e-6])
def test_gradients_finite_across_smoothing_bands(params, width):
    """Commands crossing xv = 0 and motion reversals (sgn(x') bands) keep gradients finite."""
    p = dataclasses.replace(params, smoothing=hj.Smoothing(xv=width, force=width * 1e3,
                                                           velocity=width))
    _, g = _band_grad(p)
    assert all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in jax.tree_util.tree_leaves(g))
    xv = _band_xv(p)
    assert float(jnp.min(xv)) < 0 < float(jnp.max(xv))  # really crossed


@pytest.mark.slow  # a 30 s reverse-mode compilation
def test_checkpointed_gradient_of_30s_fits_in_1gib(params):
    n = 30_000
    s0, u = slave_demo.step_inputs(params, n)

    def loss(p):
        return jnp.sum(simulate(slave_demo.field, s0, p, u).y.x ** 2)

    mem = compiler.jit(jax.grad(loss)).lower(params).compile().memory_analysis()
    assert mem.temp_size_in_bytes < 2**30
    assert mem.temp_size_in_bytes < 64 * 2**20  # O(samples x state): a few MiB


@pytest.mark.slow  # three reverse-mode compilations (~1 min); the fast suite checks the
# default mode's gradient against finite differences
def test_checkpoint_modes_give_the_same_gradient(params):
    """Checkpointing changes what is stored and recomputed, not the derivative."""
    n = 60
    s0, u = slave_demo.step_inputs(params, n)

    def grad(ck):
        def loss(p):
            y = simulate(slave_demo.field, s0, p, u, adjoint=ck).y
            return jnp.sum(y.x**2) + jnp.sum((y.P1 * 1e-6) ** 2)
        return jax.tree_util.tree_leaves(compiler.jit(jax.grad(loss))(params))

    # compared as sensitivities to relative changes, g * p (one unit for every leaf):
    # a leaf whose gradient cancels to ~1e-24 differs by round-off only
    p = jax.tree_util.tree_leaves(params)
    ref = [g * v for g, v in zip(grad(Checkpointed(samples=False, substeps=False)), p)]
    scale = max(float(np.max(np.abs(r))) for r in ref)
    for ck in (Checkpointed(), Checkpointed(samples=False), Checkpointed(substeps=False)):
        for a, b in zip([g * v for g, v in zip(grad(ck), p)], ref):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13 * scale)


@pytest.mark.slow
def test_without_checkpoint_the_30s_gradient_needs_more(params):
    n = 30_000
    s0, u = slave_demo.step_inputs(params, n)

    def mem(ck):
        def loss(p):
            return jnp.sum(simulate(slave_demo.field, s0, p, u, adjoint=ck).y.x ** 2)
        compiled = compiler.jit(jax.grad(loss)).lower(params).compile()
        return compiled.memory_analysis().temp_size_in_bytes

    stored, both = Checkpointed(samples=False, substeps=False), Checkpointed()
    assert mem(stored) > 50 * mem(both)
    # one state per sub-step in between
    assert mem(both) < mem(Checkpointed(samples=False)) < mem(stored)


@pytest.mark.slow  # a batched slave compiled (sweeps are vmapped in tests/test_sweep.py)
def test_vmap_over_parameters(params):
    n = 50
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), params)
    batch = dataclasses.replace(batch, actuator=dataclasses.replace(
        batch.actuator, V1=batch.actuator.V1 * jnp.array([[1.0], [2.0]])))
    s0, u = _inputs(params, n)
    out = jax.vmap(lambda p: simulate(slave_demo.field, s0, p, u).y.P1[-1])(batch)
    single = _run(params, n, integrate.SUBSTEPS).y.P1[-1]
    np.testing.assert_allclose(out[0], single, rtol=1e-12)
    assert float(jnp.max(jnp.abs(out[1] - out[0]))) > 0


def test_tie_keeps_values_and_derivatives():
    """``integrate.tie``: bit-identical values (-0.0, NaN and inf included), batched under
    vmap when a ref is, derivative exactly zero even through non-finite refs."""
    x = jnp.array([-0.0, 0.0, jnp.nan, jnp.inf, -jnp.inf, 1.5, -3e-300])
    tied = integrate.tie((x, jnp.arange(3)), jnp.array([jnp.nan, jnp.inf]))
    assert np.array_equal(np.asarray(tied[0]).view(np.int64), np.asarray(x).view(np.int64))
    assert tied[1].dtype == jnp.arange(3).dtype  # non-floating leaves untouched
    batched = jax.vmap(lambda r: integrate.tie(x, r))(jnp.ones(4))
    assert batched.shape == (4, x.size)
    g = jax.grad(lambda r: jnp.sum(integrate.tie(jnp.ones(2), r)))(jnp.array([jnp.nan, 1.0]))
    assert np.array_equal(np.asarray(g), [0.0, 0.0])


def test_vmapped_scan_is_batched_in_one_pass():
    """The initial state is tied to the parameters, so vmap's scan rule sees a batched
    carry from its first pass over the body, instead of iterating to find it (which
    doubled the trace of a vmapped closed loop): a custom_vmap rule inside the field
    records, at every pass, whether the state it is given is batched."""
    from jax.custom_batching import custom_vmap

    passes = []

    @custom_vmap
    def ident(y):
        return y

    @ident.def_vmap
    def _(axis_size, in_batched, y):
        passes.append(in_batched[0])
        return y, in_batched[0]

    def field(t, y, u, k):
        return -k * ident(y) + u

    def run(k):
        return simulate(field, jnp.ones(2), k, jnp.zeros((5, 2)),
                        adjoint=Checkpointed(samples=False, substeps=False)).y[-1]

    out = jax.vmap(run)(jnp.array([1.0, 2.0, 3.0]))
    assert passes and all(passes), passes  # without the tie the first pass is unbatched
    np.testing.assert_allclose(out[:, 0], [run(k)[0] for k in (1.0, 2.0, 3.0)], rtol=1e-14)


def test_bad_arguments_raise_clear_errors():
    def field(t, y, u, a):
        return -y
    with pytest.raises(ValueError, match="n_steps is required"):
        simulate(field, jnp.ones(1))
    with pytest.raises(ValueError, match="substeps"):
        simulate(field, jnp.ones(1), n_steps=3, solver=RK4(0))
    with pytest.raises(ValueError, match="dt"):
        simulate(field, jnp.ones(1), n_steps=3, dt=-1.0)
    with pytest.raises(ValueError, match="same leading"):
        simulate(field, jnp.ones(1), inputs=(jnp.ones(3), jnp.ones(4)))


def test_non_finite_runs_are_reported():
    def field(t, y, u, a):
        return y * y  # blows up in finite time
    tr = simulate(field, jnp.ones(1), n_steps=3000)
    assert not bool(tr.finite)
    with pytest.raises(integrate.SimulationError, match="non-finite at sample"):
        integrate.check_finite(tr)
