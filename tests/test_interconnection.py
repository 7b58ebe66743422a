"""Lemma 1 / (2.3): the cascade of two power-scaled passive two-ports is passive w.r.t.
``u1.y1 + gamma1 gamma2 u2'.y2'`` with storage ``W1 + gamma1 W2`` -- and not with the
naive scalings; and the thesis's own cascade valve -> actuator -> backhoe (Fig. 3.1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hydrojax.io.units import INCH, PSI
from hydrojax.numerics import compiler
from hydrojax.passivity import interconnection as ic
from hydrojax.plant.models import actuator, backhoe, slave, valve

N_SAMPLES = 1000  # 1 s at 1 kHz
SUBSTEPS = 4


def _pair(lo, hi):
    return st.lists(st.floats(lo, hi), min_size=2, max_size=2)


blocks = st.fixed_dictionaries(dict(
    g1=st.floats(0.1, 10.0), g2=st.floats(0.1, 10.0),
    M=_pair(0.2, 5.0), B=_pair(0.0, 2.0), K=_pair(1.0, 100.0), C=_pair(0.0, 2.0),
    M2=_pair(0.2, 5.0), seed=st.integers(0, 2**31 - 1)))


# The fast suite draws the same examples every run (derandomized, as test_cascade's FAST);
# the slow suite draws fresh ones (test_properties_on_fresh_random_draws).
FAST = settings(max_examples=6, deadline=None, derandomize=True)


def _system(d):
    return ic.cascade(ic.Mass(M=d["M"], B=d["B"], gamma=d["g1"]),
                      ic.SpringDamperMass(K=d["K"], C=d["C"], M2=d["M2"], gamma=d["g2"]))


def _inputs(seed, n=N_SAMPLES):
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    return (ic.band_limited(k1, n, (2,), f_max=10.0, amplitude=3.0),
            ic.band_limited(k2, n, (2,), f_max=10.0, amplitude=3.0))


def _tolerance(run, fine):
    """Integration error of the energy balance (the run against one with half the step),
    with a factor 2 of headroom, plus roundoff on the energies involved."""
    scale = float(jnp.max(jnp.abs(run.supply_integral)) + jnp.max(jnp.abs(run.storage)))
    return 2.0 * float(jnp.max(jnp.abs(run.deficit - fine.deficit))) + 1e-12 * scale, scale


@FAST
@given(blocks)
def test_cascade_dissipation_deficit_within_integration_error(d):
    """W(t) - W(0) - int (2.3) <= integration error + roundoff, over a band-limited run from
    a random state (from rest, storages that under-weight W2 would pass unnoticed)."""
    sys = _system(d)
    u1, u2 = _inputs(d["seed"])
    x0 = ic.random_like(jax.random.PRNGKey(d["seed"] + 1), sys.zero_state())
    run = ic.simulate(sys, u1, u2, x0, substeps=SUBSTEPS)
    fine = ic.simulate(sys, u1, u2, x0, substeps=2 * SUBSTEPS)
    assert bool(run.finite) and bool(fine.finite)
    tol, scale = _tolerance(run, fine)
    assert scale > 1e-3  # the run exchanged energy
    assert tol < 1e-6 * scale  # the tolerance is sharp: RK4 resolves the balance
    assert float(jnp.max(run.deficit)) <= tol
    assert float(jnp.max(fine.deficit)) <= tol


@FAST
@given(blocks)
def test_lemma_pointwise(d):
    """dW/dt - s <= 0 (relative 1e-9) at random states and inputs, by jax.jvp."""
    r = ic.check_lemma(_system(d), jax.random.PRNGKey(d["seed"]), 2000, input_scale=3.0)
    assert float(r.max_rel_excess) <= 1e-9


gamma_not_one = st.one_of(st.floats(0.1, 0.8), st.floats(1.25, 10.0))
wrong_scalings = (blocks, gamma_not_one, st.sampled_from(["sum_supply", "unit_storage"]))


@FAST
@given(*wrong_scalings)
@example(d={"g1": 1.0, "g2": 0.5, "M": [1.0, 1.0], "B": [0.0, 0.0], "K": [1.0, 59.0],
            "C": [2.0, 0.0], "M2": [1.0, 1.0], "seed": 23280}, g1=0.5, wrong="sum_supply")
def test_wrong_scaling_is_violated(d, g1, wrong):
    """Supply with gamma1 + gamma2 (storage W1 + W2), or the right supply with W1 + W2: both
    break the balance for some input when gamma1 != 1. The witness: the worst random point,
    held for 0.2 ms and sampled every 10 us -- the lemma's deficit stays within the
    integration error there, the wrong one exceeds it a hundredfold. (The excess can be
    brief: in the @example the alternative deficit rises at 0.63 W from the witness and is
    negative again before 1 ms, so 1 ms samples, as this test first used, missed it.)"""
    d = dict(d, g1=g1)
    sys = _system(d)
    gs = d["g1"] + d["g2"] if wrong == "sum_supply" else d["g1"] * d["g2"]
    r = ic.check_lemma(sys, jax.random.PRNGKey(d["seed"]), 2000, input_scale=3.0,
                       gamma_supply=gs, gamma_storage=1.0)
    assert float(r.max_rel_excess_alt) > 1e-2
    x0, a, b = r.witness
    n, dt = 20, 1e-5
    u1, u2 = jnp.broadcast_to(a, (n, 2)), jnp.broadcast_to(b, (n, 2))
    run = ic.simulate(sys, u1, u2, x0, dt=dt, substeps=SUBSTEPS, gamma_supply=gs,
                      gamma_storage=1.0)
    fine = ic.simulate(sys, u1, u2, x0, dt=dt, substeps=2 * SUBSTEPS, gamma_supply=gs,
                       gamma_storage=1.0)
    tol, _ = _tolerance(run, fine)
    alt_err = float(jnp.max(jnp.abs(run.alt_deficit - fine.alt_deficit)))
    assert float(jnp.max(run.deficit)) <= tol
    assert float(jnp.max(run.alt_deficit)) > 100 * (tol + 2 * alt_err)


@pytest.mark.slow
@pytest.mark.parametrize("test, strategies", [
    (test_cascade_dissipation_deficit_within_integration_error, (blocks,)),
    (test_lemma_pointwise, (blocks,)),
    (test_wrong_scaling_is_violated, wrong_scalings)],
    ids=["deficit", "pointwise", "wrong-scaling"])
def test_properties_on_fresh_random_draws(test, strategies):
    """The three properties above on 100 fresh random examples each."""
    inner = test.hypothesis.inner_test
    settings(max_examples=100, deadline=None, database=None)(given(*strategies)(inner))()


def test_full_matrix_blocks_and_default_wrong_scaling():
    """Coupled (non-diagonal) M, B, K, C, M2; the default alternative (gamma1 + gamma2, W1 +
    W2) is what users compare against."""
    A = np.array([[2.0, 0.6], [0.6, 1.0]])
    sys = ic.cascade(ic.Mass(M=A, B=0.1 * A, gamma=4.0),
                     ic.SpringDamperMass(K=30 * A, C=0.2 * A, M2=0.5 * A, gamma=0.3))
    assert float(sys.gamma) == pytest.approx(1.2)
    r = ic.check_lemma(sys, jax.random.PRNGKey(3), 2000, input_scale=3.0)
    assert float(r.max_rel_excess) <= 1e-9 < 1e-2 < float(r.max_rel_excess_alt)
    u1, u2 = _inputs(7)
    x0 = ic.random_like(jax.random.PRNGKey(8), sys.zero_state())
    run = ic.simulate(sys, u1, u2, x0, substeps=SUBSTEPS)
    fine = ic.simulate(sys, u1, u2, x0, substeps=2 * SUBSTEPS)
    tol, _ = _tolerance(run, fine)
    assert float(jnp.max(run.deficit)) <= tol
    assert float(run.deficit[-1]) < -1e3 * tol  # the dampers dissipated


def test_block_validation_names_the_field():
    with pytest.raises(ValueError, match="Mass.M"):
        ic.Mass(M=[1.0, -1.0], B=[0.0, 0.0], gamma=1.0)
    with pytest.raises(ValueError, match="SpringDamperMass.C"):
        ic.SpringDamperMass(K=[1.0, 1.0], C=[[0.0, 1.0], [1.0, 0.0]], M2=[1.0, 1.0], gamma=1.0)
    with pytest.raises(ValueError, match="Mass.gamma"):
        ic.Mass(M=[1.0, 1.0], B=[0.0, 0.0], gamma=0.0)
    m = ic.Mass(M=[1.0, 1.0], B=[0.0, 0.0], gamma=1.0)
    with pytest.raises(ValueError, match="cascade: pi2"):
        ic.cascade(m, m)


# --- the thesis's cascade: valve (3.13) -> actuator (3.19) -> backhoe (3.24) ----------------


def _slave_samples(rng, n=2000):
    s = slave.SlaveState(
        x=jnp.asarray(rng.uniform(0, 8, (n, 2)) * INCH),
        xd=jnp.asarray(rng.uniform(-0.3, 0.3, (n, 2))),
        P1=jnp.asarray(rng.uniform(-300, 1500, (n, 2)) * PSI),
        P2=jnp.asarray(rng.uniform(-300, 1500, (n, 2)) * PSI),
        xv=jnp.asarray(rng.uniform(-10, 10, (n, 2))))
    return s, jnp.asarray(rng.uniform(-3000, 3000, (n, 2))), jnp.asarray(
        rng.uniform(-2000, 2000, (n, 2)))


def _thesis_cascade(p):
    return ic.cascade(ic.cascade(ic.ValveBlock(p), ic.ActuatorBlock(p)), ic.BackhoeBlock(p))


def _as_cascade_state(s):
    return ((s.xv, (s.P1, s.P2)), (s.x, s.xd))


def test_thesis_cascade_supplies_telescope(params, rng):
    """valve.supply + actuator.supply + backhoe.supply = slave.supply: the internal ports
    (P, Q) and (FL, x') cancel, which is Lemma 1 with gamma = 1 applied twice."""
    S, Fx, Fe = _slave_samples(rng)

    def one(s, Fx, Fe):
        FL = slave.load_force(s, params)
        Q1, Q2 = slave.flows(s, params)
        parts = (valve.supply(s.xv, Fx, s.P1, Q1, s.P2, Q2, params.valve),
                 actuator.supply(s.P1, Q1, s.P2, Q2, FL, s.xd),
                 backhoe.supply(s.xd, FL, Fe))
        return jnp.stack(parts), slave.supply(s, Fx, Fe, params)

    parts, total = compiler.jit(jax.vmap(one))(S, Fx, Fe)
    scale = jnp.sum(jnp.abs(parts), axis=1) + 1e-9
    assert float(jnp.max(jnp.abs(jnp.sum(parts, axis=1) - total) / scale)) < 1e-12
    # the internal powers are not small: the cancellation is not vacuous
    assert float(jnp.median(jnp.abs(parts[:, 1]) / (jnp.abs(total) + 1.0))) > 1.0


def test_thesis_cascade_is_the_slave(params, rng):
    """``cascade(cascade(valve, actuator), backhoe)`` reproduces slave.vector_field,
    slave.storage, slave.supply (as the lemma's (2.3) with u1 = Fx, u2 = -Fe) and
    slave.dissipation (D_valve + D_actuator + D_backhoe); and the generic pointwise check
    dW/dt - s <= 0 holds on it."""
    sys = _thesis_cascade(params)
    assert float(sys.gamma) == 1.0
    S, Fx, Fe = _slave_samples(rng)

    def one(s, Fx, Fe):
        x = _as_cascade_state(s)
        r = sys.rate(x, Fx, -Fe)
        ref = slave.vector_field(s, Fx, Fe, params)
        rate_err = jnp.max(jnp.abs(jnp.concatenate([
            (r[0][0] - ref.xv) / (jnp.abs(ref.xv) + 1.0),
            (r[0][1][0] - ref.P1) / (jnp.abs(ref.P1) + 1.0),
            (r[0][1][1] - ref.P2) / (jnp.abs(ref.P2) + 1.0),
            (r[1][0] - ref.x) / (jnp.abs(ref.x) + 1e-3),
            (r[1][1] - ref.xd) / (jnp.abs(ref.xd) + 1e-3)])))
        s_lemma = ic.supply(sys, Fx, sys.y1(x, Fx, -Fe), -Fe, sys.y2(x, Fx, -Fe))
        ex, sc = ic.dissipation_excess(lambda z, u: sys.rate(z, *u), sys.storage,
                                       lambda z, u: ic.supply(sys, u[0], sys.y1(z, *u), u[1],
                                                              sys.y2(z, *u)), x, (Fx, -Fe))
        return (rate_err, sys.storage(x) - slave.storage(s, params),
                s_lemma - slave.supply(s, Fx, Fe, params),
                sys.dissipation(x, Fx, -Fe) - slave.dissipation(s, params), ex / (sc + 1e-9),
                slave.storage(s, params), slave.supply(s, Fx, Fe, params))

    rate_err, dW, ds, dD, rel_ex, W, s = compiler.jit(jax.vmap(one))(S, Fx, Fe)
    assert float(jnp.max(rate_err)) < 1e-12
    assert float(jnp.max(jnp.abs(dW) / jnp.abs(W))) < 1e-12
    assert float(jnp.max(jnp.abs(ds) / (jnp.abs(s) + 1.0))) < 1e-12
    assert float(jnp.max(jnp.abs(dD))) < 1e-9 * float(jnp.max(jnp.abs(s)))
    assert float(jnp.max(rel_ex)) < 1e-10
