"""Local LTI cross-check with python-control's ispassive (hydrojax.passivity.lti): what the
LMI says about the slave and the closed loops, why, and the direct nonlinear checks."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax import teleop
from hydrojax.passivity import lti

pytest.importorskip("control")
pytest.importorskip("cvxopt")


def _no_gravity_no_friction(params):
    b = dataclasses.replace(params.backhoe, g=jnp.asarray(0.0), coulomb=jnp.zeros(3),
                            viscous=jnp.zeros(3))
    return dataclasses.replace(params, backhoe=b)


@pytest.mark.parametrize("plain", [False, True])
def test_slave_passified_is_passive_unpassified_is_not(params, plain):
    """The slave at its holding state: passive with (3.17), not without -Gamma FL; the
    frequency-domain margin agrees. Raw (unbalanced) ispassive says "passive" for both,
    from a non-converged solve: that is why is_passive balances and checks the status."""
    p = _no_gravity_no_friction(params) if plain else params
    good = lti.linearize_slave(p)
    bad = lti.linearize_slave(p, passified=False)
    assert max(good.residual.values()) < 1e-9 and max(bad.residual.values()) < 1e-9
    assert lti.is_passive(good.A, good.B, good.C, good.D)
    assert not lti.is_passive(bad.A, bad.B, bad.C, bad.D)
    m_good, _ = lti.positive_real_margin(good.A, good.B, good.C, good.D)
    m_bad, _ = lti.positive_real_margin(bad.A, bad.B, bad.C, bad.D)
    assert m_good > -1e-12 and m_bad < -1e-6
    raw = lti.passivity_lmi(bad.A, bad.B, bad.C, bad.D, balanced=False)
    assert raw.ispassive and raw.status != "optimal"  # control.ispassive's false positive


def test_is_passive_on_textbook_systems():
    """A mass (G = 1/(m s)) and a damped oscillator with collocated ports are passive; the
    same with the output sign flipped is not."""
    A = np.array([[0.0, 1.0], [-4.0, -0.3]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[0.0, 1.0]])
    D = np.zeros((1, 1))
    assert lti.is_passive(A, B, C, D)
    assert not lti.is_passive(A, B, -C, D)
    assert lti.positive_real_margin(A, B, C, D)[0] > -1e-12


@pytest.mark.slow  # the closed loop's linearisation compiles for ~8 s
def test_kinematic_closed_loop_is_not_locally_passive(params):
    """Kinematic controller (ch. 4), g = 0, no friction: initial_state is an exact
    equilibrium; the flywheel decouples at linear order (its rows and columns of A are 0)
    and the rest is stable (on the calibrated arm; the literal reading's light arm has a
    lightly unstable hydraulic mode, +4.9 s^-1) but not passive: He G(jw) < 0. The
    nonlinear loop is passive only with the flywheel's energy in the storage."""
    c = teleop.Controller(kind="kinematic", sampled=False)
    lin = lti.linearize(c, teleop.make_setup(c, params=_no_gravity_no_friction(params)))
    assert max(lin.residual.values()) == 0.0
    fly = slice(lin.A.shape[0] - 2, None)
    assert np.abs(lin.A[fly]).max() < 1e-12 and np.abs(lin.A[:, fly]).max() < 1e-12
    assert np.linalg.eigvals(lin.A).real.max() < 1e-6  # s^-1: marginal integrators only
    assert not lti.is_passive(lin.A, lin.B, lin.C, lin.D)
    assert lti.positive_real_margin(lin.A, lin.B, lin.C, lin.D)[0] < -1e-3
    r = lti.passivity_lmi(lin.A, lin.B, lin.C, lin.D)
    # cvxopt's outcome here turns on the last bits of A: "unknown" with control.ispassive
    # True (which alone would say "passive") under XLA's fusion emitters, "primal
    # infeasible" under the classic ones (hydrojax.numerics.compiler); only "optimal" counts
    assert not r.passive and r.status in ("unknown", "primal infeasible")


@pytest.mark.slow
def test_kinematic_direct_check_flywheel_pays(params):
    """The nonlinear kinematic loop near the equilibrium, driven at the LTI's worst frequency
    (a Forcing series): W = physical + flywheel energy never exceeds W(0) + int s (passive
    w.r.t. (3.25)), and the flywheel's energy falls: the reservoir pays. He G(jw) < 0 of
    the linearisation is no witness of a violation of the nonlinear loop: the energy the
    port gives out stays far within the storage."""
    c = teleop.Controller(kind="kinematic", sampled=False)
    setup = teleop.make_setup(c, params=_no_gravity_no_friction(params))
    lin = lti.linearize(c, setup)
    m, w = lti.positive_real_margin(lin.A, lin.B, lin.C, lin.D)
    lam, d = lti.worst_direction(lin, w)
    r = lti.supply_drift(c, setup, w, d, 1.0, 1.0, seen=True)
    S, W = np.asarray(r.supply_integral), np.asarray(r.storage)
    assert bool(r.finite)
    assert np.max(W - W[0] - S) < 1e-9 * W[0]
    # the 200 J flywheel pays, beyond roundoff (measured 0.011 J on the calibrated arm)
    assert W[0] - W.min() > 1e-5 * W[0]
    # what the port gives out stays within what the storage holds (2.2) with c^2 = W(0)
    # (measured: -0.004 J on the calibrated arm, the flywheel paying for it)
    assert S.min() >= -W[0]


@pytest.mark.slow
def test_locked2_linearisation_is_not_passive_blind_to_input_rates(params):
    """locked2, perfect model, continuous, g = 0, no friction: the linearisation with the
    inputs as constant biases (the law blind to their rates) is not passive, most
    negative near Omega1; the nonlinear loop driven by that input drifts at the predicted
    rate when the input is held per sample, and not when the controller's differentiator
    sees it (a Forcing series), as Theorem 3 assumes."""
    c = teleop.Controller(kind="locked2", sampled=False)
    setup = teleop.make_setup(c, params=_no_gravity_no_friction(params))
    lin = lti.linearize(c, setup)
    assert max(lin.residual.values()) < 1e-12
    r = lti.passivity_lmi(lin.A, lin.B, lin.C, lin.D)
    assert not r.passive and r.status == "primal infeasible"
    m, w = lti.positive_real_margin(lin.A, lin.B, lin.C, lin.D)
    assert m < -1e-2 and 0.5 * 282 < w < 2 * 282
    lam, d = lti.worst_direction(lin, w)
    blind = lti.supply_drift(c, setup, w, d, 1.0, 0.3, seen=False)
    seen = lti.supply_drift(c, setup, w, d, 1.0, 0.3, seen=True)
    assert bool(blind.finite) and bool(seen.finite)
    predicted = 0.3 * 0.5 * lam  # J over 0.3 s: mean power 1/2 |u|^2 lam (measured -0.074)
    assert float(blind.supply_integral[-1]) < 0.5 * predicted  # measured -0.069 J
    # seen: the supply integral stays bounded below (measured min -5e-6 J); the physical
    # energy is no storage here (the locked system's is, with virtual z and E terms)
    assert float(jnp.min(seen.supply_integral)) > 0.01 * predicted
