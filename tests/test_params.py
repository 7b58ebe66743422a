import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax.cli.plant_report import report
from hydrojax.plant import params as P


def test_table_3_1_conversions(params):
    v, a = params.valve, params.actuator
    np.testing.assert_allclose(v.Ps, 1000 * 6894.757293168, rtol=1e-12)
    np.testing.assert_allclose(a.A1, np.array([3.14, 3.14]) * 0.0254**2)
    np.testing.assert_allclose(a.A2, np.array([1.67, 1.67]) * 0.0254**2)
    np.testing.assert_allclose(a.beta, 165000 * P.PSI)
    np.testing.assert_allclose(v.KQ, 1.85 * 0.0254)  # (in/s)/V -> (m/s)/V
    np.testing.assert_allclose(v.Omega1, 282.0)
    np.testing.assert_allclose(v.Omega12, 280.0)


def test_table_3_2_conversions_and_friction_sign():
    b = P.default_params("literal").backhoe
    np.testing.assert_allclose(b.psi / P.LBF_IN, [0.063, 0.5759, 4.3355])
    np.testing.assert_allclose(b.phi / P.LBF, [0.014, 0.0015, 0.128])
    # printed deltas: (-4.56, 3.814), (-1.1272, 4.99), (-2.33, 0.93): stored as magnitudes
    np.testing.assert_allclose(b.coulomb / P.LBF_IN, [4.56, 1.1272, 2.33])
    np.testing.assert_allclose(b.viscous / P.LBF_IN, [3.814, 4.99, 0.93])
    np.testing.assert_allclose(b.lengths, np.array([46, 28, 17]) * 0.0254)
    assert np.all(b.coulomb >= 0) and np.all(b.viscous >= 0)
    # gravity in US units: g phi3 = 386.09 in/s^2 * 0.128 lbf s^2 = 49.4 lbf in
    np.testing.assert_allclose(b.g * b.phi[2] / P.LBF_IN, 386.0886 * 0.128, rtol=1e-5)


def test_readings_of_table_3_2(params):
    """The default is the calibrated reading: every psi, phi and delta of the literal one
    times READINGS["calibrated"], everything else the same; an unknown reading names the
    argument and the choices."""
    lit = P.default_params("literal")
    k = P.READINGS["calibrated"]
    assert P.DEFAULT_READING == "calibrated" and k == 100.0
    for n in ("psi", "phi", "coulomb", "viscous"):
        np.testing.assert_allclose(getattr(params.backhoe, n), k * getattr(lit.backhoe, n),
                                   rtol=1e-15)
    for n in ("lengths", "moment_arm", "theta0", "boom_angle", "g"):
        np.testing.assert_array_equal(getattr(params.backhoe, n), getattr(lit.backhoe, n))
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(
        lambda a, b: np.array_equal(a, b), params.valve, lit.valve))
    with pytest.raises(ValueError, match=r"reading: expected one of \('literal', 'calibrated'\)"):
        P.default_params("metric")


def test_calibrated_reading_meets_the_static_anchors():
    """docs/modelling.md, "Reading Table 3.2": at the demo pose the stick's holding pressure
    is one a 1 psi transducer resolves (>= 5 psi; literal: 0.18 psi), the reflected masses
    are a real arm's (hundreds of kg for the stick; literal: 4.7 kg), and the link masses
    implied by Table 3.2's first moments are a 44-in steel arm's."""
    cal, lit = report(P.default_params()), report(P.default_params("literal"))
    assert cal["holding_pressure_psi"][0] >= 5.0 > 1.0 > lit["holding_pressure_psi"][0]
    assert 100 < cal["reflected_mass_kg"][0] < 1000 and lit["reflected_mass_kg"][0] < 10
    b = P.default_params().backhoe
    # psi3/phi3 is a length independent of the reading: between 2/3 and all of link 1
    ratio = float(b.psi[2] / b.phi[2])
    assert 2 / 3 * float(b.lengths[0]) < ratio < float(b.lengths[0])
    # the stick's and bucket's first moment phi3 - (m_boom) l1/2: tens of kg at link 1's tip
    assert 20.0 < float(b.phi[2]) / float(b.lengths[0]) < 100.0  # kg


@pytest.mark.parametrize("cls,field,value", [
    ("valve", "KQ", [-1.0, 1.0]),
    ("valve", "Ps", [0.0, 1.0]),
    ("valve", "Gamma", [1.0, np.nan]),
    ("actuator", "V1", [1e-4, -1e-4]),
    ("actuator", "beta", [0.0, 1e9]),
    ("actuator", "A2", [1e-3]),
])
def test_bad_per_link_values_name_the_field(params, cls, field, value):
    group = getattr(params, cls)
    with pytest.raises(ValueError, match=rf"{type(group).__name__}\.{field}"):
        dataclasses.replace(group, **{field: np.asarray(value)})


def test_bad_backhoe_and_joystick_values(params):
    with pytest.raises(ValueError, match=r"BackhoeParams\.psi"):
        dataclasses.replace(params.backhoe, psi=np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match=r"BackhoeParams\.phi: expected shape \(3,\)"):
        dataclasses.replace(params.backhoe, phi=np.ones(2))
    with pytest.raises(ValueError, match=r"BackhoeParams\.coulomb"):
        dataclasses.replace(params.backhoe, coulomb=np.array([-1.0, 0, 0]))
    with pytest.raises(ValueError, match=r"JoystickParams\.m22"):
        hj.JoystickParams(m22=0.0)
    with pytest.raises(ValueError, match="positive definite"):
        hj.JoystickParams(m11=0.012)
    with pytest.raises(ValueError, match=r"Smoothing\.force"):
        hj.Smoothing(force=-1.0)
    with pytest.raises(ValueError, match=r"Params\.actuator"):
        dataclasses.replace(params, actuator=P.default_actuator(("boom", "stick", "bucket")))


def test_params_are_pytrees_for_vmap_and_grad(params):
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, 2 * a]), params)
    out = jax.vmap(lambda p: jnp.sum(p.valve.KQ) + p.backhoe.g)(batch)
    np.testing.assert_allclose(out[1] - out[0], np.sum(params.valve.KQ) + params.backhoe.g)
    g = jax.grad(lambda p: jnp.sum(p.actuator.V1**2))(params)
    np.testing.assert_allclose(g.actuator.V1, 2 * params.actuator.V1)


def test_defaults_are_physically_plausible(params):
    rep = report(params)
    # 1000 psi holds the arm against gravity with a large margin at the demo pose
    assert max(rep["gravity_fraction_of_stall"]) < 0.5
    # valve bandwidth near Fig. 3.5's ~50 Hz and unit DC gain (Omega12 / Omega1)
    assert all(40 < f < 55 for f in rep["valve_bandwidth_hz"])
    assert all(abs(g - 1) < 0.02 for g in rep["valve_dc_gain"])
    # hydraulic-mechanical modes: tens of Hz for the calibrated arm, all stable
    osc = [f for f, z in zip(rep["modes_hz"], rep["modes_damping"]) if z < 1.0]
    assert len(osc) == 2 and all(30 < f < 200 for f in osc)
    assert all(z > 0 for z in rep["modes_damping"])


def test_gravity_held_over_the_stroke_range(params):
    from hydrojax.plant.models import backhoe
    xs = np.stack(np.meshgrid(np.linspace(0, 8, 9), np.linspace(0, 6, 7)), -1).reshape(-1, 2)
    G = jax.vmap(lambda x: backhoe.gravity(x, params.backhoe))(jnp.asarray(xs) * P.INCH)
    stall = params.actuator.A2 * params.valve.Ps  # the weaker (rod) side
    assert np.all(np.abs(G) < stall)
