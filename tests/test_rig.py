"""The rig's imperfections (hydrojax.plant.rig): sensors quantise and add noise of their stated
size, the valve deadband ignores small commands, and the sampled loop runs with them."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import lfilter

from hydrojax import teleop
from hydrojax.io.units import PSI
from hydrojax.numerics import compiler
from hydrojax.plant import rig


@pytest.fixture(scope="module")
def state():
    return teleop.initial_state(teleop.make_setup(teleop.Controller(kind="locked2")))


def test_measurement_quantises_and_adds_noise_of_the_stated_size(state):
    r = rig.thesis_rig()
    reads = jax.vmap(lambda k: rig.measure(state, k, r, 1e-3))(jnp.arange(4000))
    Xm, dTq = reads
    # encoder angles are whole counts; the error is at most half a count
    counts = np.asarray(Xm.q) / float(r.encoder)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.max(np.abs(np.asarray(Xm.q) - np.asarray(state.q))) <= 0.5 * float(r.encoder)
    # pressures: the 1 psi noise survives the 0.73 psi quantisation (std within 10 %)
    err = (np.asarray(Xm.slave.P1) - np.asarray(state.slave.P1)) / PSI
    assert 0.9 < np.std(err) / np.sqrt(1.0 + (float(r.pressure) / PSI) ** 2 / 12) < 1.1
    # JR3 noise and the filtered-difference velocity noise have their stated sizes
    assert 0.9 < np.std(np.asarray(dTq)) / float(r.torque_noise) < 1.1
    sd = float(rig.velocity_noise(r.encoder, 0.0, 1e-3, r.filter_tau))
    assert 0.9 < np.std(np.asarray(Xm.qd) - np.asarray(state.qd)) / sd < 1.1
    # reproducible: the same sample reads the same, another sample reads differently
    a, b = rig.measure(state, 7, r, 1e-3), rig.measure(state, 7, r, 1e-3)
    c = rig.measure(state, 8, r, 1e-3)
    assert np.array_equal(np.asarray(a[0].slave.P1), np.asarray(b[0].slave.P1))
    assert not np.array_equal(np.asarray(a[0].slave.P1), np.asarray(c[0].slave.P1))


def test_velocity_noise_is_that_of_a_filtered_backward_difference(rng):
    """velocity_noise against the filter itself: independent position errors of the stated
    variance, differenced at dt and low-passed with time constant tau."""
    dt, tau, q, n = 1e-3, 0.01, 6.2e-5, 6.2e-5
    e = rng.uniform(-q / 2, q / 2, 200_000) + n * rng.standard_normal(200_000)
    d = np.diff(e) / dt
    k = dt / (tau + dt)
    y = lfilter([k], [1.0, -(1.0 - k)], d)  # y_n = (1 - k) y_(n-1) + k d_n
    measured = np.std(y[1000:])
    assert measured == pytest.approx(float(rig.velocity_noise(q, n, dt, tau)), rel=0.02)


def test_a_rig_with_every_imperfection_zero_reads_the_true_state(state):
    r = rig.thesis_rig(scale=0.0)
    Xm, dTq = rig.measure(state, 3, r, 1e-3)
    for a, b in zip(jax.tree_util.tree_leaves(Xm), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(jnp.max(jnp.abs(dTq))) == 0.0
    u = jnp.linspace(-1.0, 1.0, 11)
    np.testing.assert_allclose(rig.deadband(u, r), u, atol=1e-15)


def test_valve_deadband_ignores_small_commands():
    r = rig.thesis_rig()
    d = float(r.deadband)
    inside = rig.deadband(jnp.asarray([-0.5 * d, 0.0, 0.5 * d]), r)
    assert float(jnp.max(jnp.abs(inside))) < 1e-3 * d
    far = jnp.asarray([-5.0, 5.0])
    np.testing.assert_allclose(rig.deadband(far, r), far - jnp.sign(far) * d, rtol=1e-9)
    slope = jax.vmap(jax.grad(lambda u: rig.deadband(u, r)))(far)
    np.testing.assert_allclose(slope, 1.0, rtol=1e-9)


def test_rig_validation_names_the_field():
    with pytest.raises(ValueError, match=r"Rig\.pressure_noise"):
        dataclasses.replace(rig.thesis_rig(), pressure_noise=-1.0)


@pytest.mark.slow
def test_rig_imperfections_raise_the_sampled_laws_errors():
    """The sampled 2nd-order law with the whole rig: finite, and its coordination error
    grows from the ideal sensors' to the order of the thesis's hardware 0.01 in
    (experiments/rig_errors.py has every controller and each imperfection's share)."""
    c = teleop.Controller(kind="locked2", model="imperfect")
    run = compiler.jit(lambda s: teleop.metrics(teleop.simulate(c, s, 2.0), s))
    ideal = run(teleop.make_setup(c, rig=rig.thesis_rig(scale=0.0)))
    real = run(teleop.make_setup(c, rig=rig.thesis_rig()))
    assert bool(real["finite"]) and bool(ideal["finite"])
    e0 = float(jnp.max(ideal["max_abs_coordination_error_in"]))
    e1 = float(jnp.max(real["max_abs_coordination_error_in"]))
    assert e1 > 2 * e0 and 0.001 < e1 < 0.1, (e0, e1)
