"""hydrojax.numerics.adaptive through teleop.simulate(solver=Adaptive(...)): the continuous-time
loop against a tight fixed-step reference, its error shrinking with the tolerance, failures
reported as non-finite, and the refusals."""

import jax
import jax.numpy as jnp
import pytest

from hydrojax import teleop
from hydrojax.numerics import compiler, integrate, paths
from hydrojax.numerics.solvers import RK4, Adaptive, DiscreteAdjoint

CTRL = teleop.Controller(kind="kinematic", sampled=False)
T = 0.3  # s: the start of the digging task, where the spool crosses its smoothing band


def _rel_error(Y, ref):
    """max over samples and physical state components of |Y - ref| / range(ref)."""
    worst = 0.0
    for a, b in zip(jax.tree_util.tree_leaves((Y.q, Y.qd, Y.slave, Y.fly)),
                    jax.tree_util.tree_leaves((ref.q, ref.qd, ref.slave, ref.fly))):
        a, b = a.reshape(len(a), -1), b.reshape(len(b), -1)
        scale = jnp.maximum(jnp.ptp(b, axis=0), 1e-6 * jnp.max(jnp.abs(b), axis=0) + 1e-300)
        worst = max(worst, float(jnp.max(jnp.abs(a - b) / scale)))
    return worst


@pytest.fixture(scope="module")
def runs():
    setup = teleop.make_setup(CTRL)
    ref = compiler.jit(lambda s: teleop.simulate(CTRL, s, T, solver=RK4(80)))(setup)

    def adaptive(s, r):  # a tolerance is static: each compiles its own program
        return compiler.jit(lambda s: teleop.simulate(
            CTRL, s, T, solver=Adaptive(rtol=r, atol=r * 0.001)))(s)

    return setup, ref, adaptive


@pytest.mark.slow
def test_adaptive_matches_a_tight_reference_and_converges_with_the_tolerance(runs):
    setup, ref, adaptive = runs
    errs = {r: _rel_error(adaptive(setup, r).y, ref.y) for r in (1e-5, 1e-7, 1e-9)}
    assert errs[1e-9] < 1e-6
    # a 5th-order pair under error control: 100x tighter tolerances, >= 10x smaller error
    assert errs[1e-5] > 10 * errs[1e-7] > 100 * errs[1e-9]
    tr = adaptive(setup, 1e-7)
    assert tr.t.shape == ref.t.shape and bool(jnp.allclose(tr.t, ref.t))
    assert bool(tr.finite)


@pytest.mark.slow
def test_adaptive_out_of_steps_is_non_finite_not_an_exception():
    setup = teleop.make_setup(CTRL)
    tr = compiler.jit(lambda s: teleop.simulate(CTRL, s, 0.05,
                                                solver=Adaptive(max_steps=3)))(setup)
    assert not bool(tr.finite)
    with pytest.raises(integrate.SimulationError):
        integrate.check_finite(tr)


def test_adaptive_refuses_what_it_does_not_integrate():
    sampled = teleop.Controller(kind="kinematic")
    setup = teleop.make_setup(sampled)
    with pytest.raises(TypeError, match="continuous-time law"):
        teleop.simulate(sampled, setup, 0.01, solver=Adaptive())
    setup = teleop.make_setup(CTRL)
    with pytest.raises(TypeError, match="solver: expected hydrojax.RK4"):
        teleop.simulate(CTRL, setup, 0.01, solver="dopri")
    with pytest.raises(TypeError, match="DiscreteAdjoint\\(\\) differentiates the RK4 map"):
        teleop.simulate(CTRL, setup, 0.01, solver=Adaptive(), adjoint=DiscreteAdjoint())
    with pytest.raises(ValueError, match="Adaptive: rtol: expected a number in"):
        Adaptive(rtol=0.0)
    with pytest.raises(ValueError, match="Adaptive: max_steps"):
        Adaptive(max_steps=0)
    with pytest.raises(ValueError, match="RK4: substeps"):
        RK4(0)
    with pytest.raises(TypeError, match="runs layout='array'"):
        teleop.simulate(CTRL, setup, 0.01, layout="soa", solver=Adaptive())


@pytest.mark.slow
def test_adaptive_vmaps_and_its_gradient_matches_finite_differences():
    """Reverse mode through diffrax's adjoint against central differences of the same
    tight-tolerance solve, w.r.t. rho; and a vmap over rho equals the single runs."""

    setup = teleop.make_setup(CTRL)

    def end(rho):
        s = paths.put(setup, "gains.rho", rho)
        tr = teleop.simulate(CTRL, s, 0.05, solver=Adaptive(rtol=1e-10, atol=1e-13))
        return tr.y.slave.P1[-1, 0] * 1e-6 + tr.y.q[-1, 1]

    rho, h = 12.0, 1e-3
    g = float(compiler.jit(jax.grad(end))(rho))
    f = compiler.jit(end)
    fd = (float(f(rho + h)) - float(f(rho - h))) / (2 * h)
    assert abs(g) > 0 and abs(g - fd) <= 1e-4 * abs(fd), (g, fd)
    both = compiler.jit(jax.vmap(end))(jnp.array([rho, 18.0]))
    assert abs(float(both[0]) - float(f(rho))) <= 1e-12 * (1 + abs(float(f(rho))))
