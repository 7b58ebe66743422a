import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax import simulate
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler
from hydrojax.plant.models import backhoe, rigid_body

N = 2000


def _joint_samples(rng, n=N):
    return (jnp.asarray(rng.uniform(-np.pi, np.pi, (n, 3))),
            jnp.asarray(rng.uniform(-2, 2, (n, 3))))


def test_mass_matrix_positive_definite(params, rng):
    th, _ = _joint_samples(rng)
    ev = jax.vmap(lambda t: jnp.linalg.eigvalsh(backhoe.mass_matrix_joint(t, params.backhoe)))(th)
    assert float(jnp.min(ev)) > 0


@pytest.mark.parametrize("dof", [3, 2])
def test_mdot_minus_2c_is_skew_in_stroke_coordinates(params, rng, dof):
    p = params.backhoe
    x = jnp.asarray(rng.uniform(-0.2, 0.2, (N, dof)))
    xd = jnp.asarray(rng.uniform(-0.3, 0.3, (N, dof)))

    def n_matrix(x, xd):
        Md = rigid_body.mass_matrix_rate(lambda r: backhoe.mass_matrix(r, p), x, xd)
        return Md - 2 * backhoe.coriolis_matrix(x, xd, p)

    Nm = jax.vmap(n_matrix)(x, xd)
    assert float(jnp.max(jnp.abs(Nm + jnp.swapaxes(Nm, 1, 2)))) < 1e-14 * float(
        jnp.max(jnp.abs(Nm)))
    assert float(jnp.max(jnp.abs(Nm))) > 1e-3


def test_printed_cx_against_derived(params, rng):
    """Table 3.2's printed Cx agrees with the Christoffel form except C31.

    Printed: C31 = (l1 s23 x1' + l2 s23 x12') phi2. Derived: (l1 s23 x1' + l2 s3 x12') phi2.
    """
    p = params.backhoe
    th, om = _joint_samples(rng)
    derived = jax.vmap(lambda t, w: backhoe.coriolis_matrix_joint(t, w, p))(th, om)
    printed = jax.vmap(lambda t, w: backhoe.coriolis_matrix_printed(t, w, p))(th, om)
    err = np.max(np.abs(np.asarray(derived - printed)), axis=0)
    differing = {f"C{i + 1}{j + 1}" for i in range(3) for j in range(3) if err[i, j] > 1e-12}
    assert differing == {"C31"}, f"printed entries differing from derived: {differing}"
    phi2 = p.phi[1]
    l1, l2 = p.lengths[0], p.lengths[1]
    s3, s23 = jnp.sin(th[:, 2]), jnp.sin(th[:, 1] + th[:, 2])
    corrected = (l1 * s23 * om[:, 0] + l2 * s3 * (om[:, 0] + om[:, 1])) * phi2
    np.testing.assert_allclose(derived[:, 2, 0], corrected, atol=1e-14)
    # and the printed C31 breaks the skew property that the derived one has
    def skew_defect(t, w, C):
        Md = rigid_body.mass_matrix_rate(lambda r: backhoe.mass_matrix_joint(r, p), t, w)
        Nm = Md - 2 * C
        return jnp.max(jnp.abs(Nm + Nm.T))
    bad = jax.vmap(lambda t, w, C: skew_defect(t, w, C))(th, om, printed)
    assert float(jnp.max(bad)) > 1e-3


def test_gravity_is_conservative(params, rng):
    p = params.backhoe
    th, _ = _joint_samples(rng)
    g_ad = jax.vmap(jax.grad(lambda t: backhoe.potential_energy_joint(t, p)))(th)
    g = jax.vmap(lambda t: backhoe.gravity_joint(t, p))(th)
    np.testing.assert_allclose(g_ad, g, atol=1e-14)
    # in stroke coordinates as well (locked slave): Gr(x) = dU/dx
    x = jnp.asarray(rng.uniform(-0.2, 0.2, (N, 2)))
    gx = jax.vmap(lambda r: backhoe.gravity(r, p))(x)
    gx_ad = jax.vmap(jax.grad(lambda r: backhoe.potential_energy(r, p)))(x)
    np.testing.assert_allclose(gx_ad, gx, atol=1e-13)


@pytest.mark.parametrize("width", [0.0, 0.02, 1.0])
def test_friction_dissipates(params, rng, width):
    p, sm = params.backhoe, dataclasses.replace(params.smoothing, velocity=width)
    xd = jnp.asarray(rng.uniform(-0.5, 0.5, (N, 2)))
    d = jax.vmap(lambda v: backhoe.dissipation(v, p, sm))(xd)
    assert float(jnp.min(d)) >= 0
    assert float(jnp.max(d)) > 0


def test_dissipation_inequality_random_samples(params, rng):
    """dW/dt <= x'^T (FL - Fe) for the locked slave mechanism at random samples."""
    p, sm = params.backhoe, params.smoothing
    x = jnp.asarray(rng.uniform(-0.1, 0.3, (N, 2)))
    xd = jnp.asarray(rng.uniform(-0.5, 0.5, (N, 2)))
    FL = jnp.asarray(rng.uniform(-1e4, 1e4, (N, 2)))
    Fe = jnp.asarray(rng.uniform(-1e3, 1e3, (N, 2)))

    def terms(x, xd, FL, Fe):
        xdd = backhoe.acceleration(x, xd, FL, Fe, p, sm)
        dW = jax.jvp(lambda a, b: backhoe.storage(a, b, p), (x, xd), (xd, xdd))[1]
        return dW, backhoe.supply(xd, FL, Fe), backhoe.dissipation(xd, p, sm)

    dW, s, d = jax.vmap(terms)(x, xd, FL, Fe)
    scale = jnp.abs(s) + jnp.abs(dW) + 1.0
    assert float(jnp.max((dW - s) / scale)) <= 1e-10
    # the deficit is exactly the friction dissipation
    assert float(jnp.max(jnp.abs(s - dW - d) / scale)) < 1e-10


def _free_field(t, y, u, p):
    x, xd = y
    z = jnp.zeros_like(x)
    return xd, backhoe.acceleration(x, xd, z, z, p.backhoe, p.smoothing)


@pytest.mark.parametrize("dof", [pytest.param(3, marks=pytest.mark.slow), 2])
def test_frictionless_backhoe_conserves_energy(params, dof):
    b = dataclasses.replace(params.backhoe, coulomb=np.zeros(3), viscous=np.zeros(3))
    p = dataclasses.replace(params, backhoe=b)
    x0 = jnp.array([0.0, 2.0, 1.0][-dof:]) * INCH
    xd0 = jnp.array([0.1, -0.3, 0.5][-dof:])
    traj = compiler.jit(lambda p: simulate(_free_field, (x0, xd0), p, n_steps=2000))(p)
    E = jax.vmap(lambda x, xd: backhoe.storage(x, xd, b))(*traj.y)
    swing = float(jnp.max(jnp.abs(traj.y[1])))
    assert swing > 0.1  # it really moved (falls under gravity, swings)
    assert float(jnp.max(jnp.abs(E - E[0]))) < 1e-9 * (1 + float(jnp.abs(E[0])))
    # with friction the energy decays monotonically (up to integration error)
    trf = compiler.jit(lambda p: simulate(_free_field, (x0, xd0), p, n_steps=2000))(params)
    Ef = jax.vmap(lambda x, xd: backhoe.storage(x, xd, params.backhoe))(*trf.y)
    assert float(jnp.max(jnp.diff(Ef))) < 1e-9 and float(Ef[-1]) < float(Ef[0]) - 1e-3


def test_stroke_transmission_preserves_power(params, rng):
    p = params.backhoe
    x = jnp.asarray(rng.uniform(-0.1, 0.2, 2))
    xd = jnp.asarray(rng.uniform(-0.3, 0.3, 2))
    FL = jnp.asarray(rng.uniform(-1e3, 1e3, 2))
    J = backhoe.jacobian(x, p)
    tau = jnp.linalg.pinv(J.T) @ FL  # joint torques of the teleoperated joints
    np.testing.assert_allclose(xd @ FL, (J @ xd) @ tau, rtol=1e-12)
    np.testing.assert_allclose(backhoe.strokes(backhoe.joint_angles(x, p), p), x, atol=1e-15)



# slow tier (~10 s of compile each); the quick suite keeps the 2-DOF skew and energy tests
@pytest.mark.slow
@pytest.mark.parametrize("dof", [3, 2])
def test_closed_forms_match_automatic_differentiation(params, rng, dof):
    """The closed-form Christoffel Cx, the scalar solve of (3.23) and the tip Jacobian equal
    what automatic differentiation and a matrix solve give from Mx(x) and p(x) alone."""
    p, sm = params.backhoe, params.smoothing
    x = jnp.asarray(rng.uniform(-0.2, 0.2, (200, dof)))
    xd = jnp.asarray(rng.uniform(-0.3, 0.3, (200, dof)))
    f = jnp.asarray(rng.uniform(-2e3, 2e3, (200, dof)))

    def pair(x, xd, f):
        M = lambda r: backhoe.mass_matrix(r, p)  # noqa: E731
        C_ad = rigid_body.coriolis_matrix(M, x, xd)
        rhs = f - backhoe.gravity(x, p) + backhoe.friction(xd, p, sm) - C_ad @ xd
        J_ad = jax.jacfwd(lambda r: backhoe.tip_position(r, p))(x)
        ad = (C_ad, jnp.linalg.solve(M(x), rhs), J_ad)
        closed = (backhoe.coriolis_matrix(x, xd, p),
                  backhoe.acceleration(x, xd, f, jnp.zeros(dof), p, sm),
                  backhoe.tip_kinematics(x, p)[1])
        return closed, ad

    closed, ad = jax.vmap(pair)(x, xd, f)
    for name, c, a in zip(("Cx", "x''", "dp/dx"), closed, ad):
        scale = float(jnp.max(jnp.abs(a)))
        assert scale > 0
        assert float(jnp.max(jnp.abs(c - a))) < 1e-12 * scale, name
    th, om = _joint_samples(rng, 200)
    Cj = jax.vmap(lambda t, w: backhoe.coriolis_matrix_joint(t, w, p))(th, om)
    Cj_ad = jax.vmap(lambda t, w: rigid_body.coriolis_matrix(
        lambda r: backhoe.mass_matrix_joint(r, p), t, w))(th, om)
    np.testing.assert_allclose(Cj, Cj_ad, atol=1e-12 * float(jnp.max(jnp.abs(Cj_ad))))
