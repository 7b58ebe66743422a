import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.plant.models import joystick, rigid_body

N = 2000


def _samples(rng):
    q = rng.uniform(-np.pi, np.pi, (N, 2))
    qd = rng.uniform(-5, 5, (N, 2))
    Fq = rng.uniform(-2, 2, (N, 2))
    Tq = rng.uniform(-2, 2, (N, 2))
    return map(jnp.asarray, (q, qd, Fq, Tq))


def test_mass_matrix_matches_print(params):
    q = jnp.array([0.3, 0.7])
    M = joystick.mass_matrix(q, params.joystick)
    c2 = np.cos(0.7)
    np.testing.assert_allclose(M, [[0.08894 + 0.0142 * c2, 0.01125 + 0.0071 * c2],
                                   [0.01125 + 0.0071 * c2, 0.01125]])


def test_mdot_minus_2c_is_skew(params, rng):
    q, qd, _, _ = _samples(rng)
    p = params.joystick

    def n_matrix(q, qd):
        Md = rigid_body.mass_matrix_rate(lambda r: joystick.mass_matrix(r, p), q, qd)
        return Md - 2 * joystick.coriolis_matrix(q, qd, p)

    Nm = jax.vmap(n_matrix)(q, qd)
    assert float(jnp.max(jnp.abs(Nm + jnp.swapaxes(Nm, 1, 2)))) < 1e-15
    # and it is not trivially zero
    assert float(jnp.max(jnp.abs(Nm))) > 1e-3


def test_printed_cq_equals_christoffel(params, rng):
    q, qd, _, _ = _samples(rng)
    p = params.joystick
    derived = jax.vmap(lambda a, b: rigid_body.coriolis_matrix(
        lambda r: joystick.mass_matrix(r, p), a, b))(q, qd)
    printed = jax.vmap(lambda a, b: joystick.coriolis_matrix(a, b, p))(q, qd)
    np.testing.assert_allclose(printed, derived, atol=1e-15)


def test_lossless_dissipation_equality(params, rng):
    """dW/dt = qd^T (Fq + Tq) at random (state, input) samples."""
    q, qd, Fq, Tq = _samples(rng)
    p = params.joystick

    def excess(q, qd, Fq, Tq):
        qdd = joystick.acceleration(q, qd, Fq, Tq, p)
        dW = jax.jvp(lambda a, b: joystick.storage(a, b, p), (q, qd), (qd, qdd))[1]
        return dW - joystick.supply(qd, Fq, Tq)

    e = jax.vmap(excess)(q, qd, Fq, Tq)
    assert float(jnp.max(jnp.abs(e))) < 1e-11


def test_scalar_acceleration_equals_matrix_solve(params, rng):
    q, qd, Fq, Tq = _samples(rng)
    p = params.joystick

    def matrix_form(q, qd, Fq, Tq):
        M, C = joystick.mass_matrix(q, p), joystick.coriolis_matrix(q, qd, p)
        return jnp.linalg.solve(M, Fq + Tq - C @ qd)

    ref = jax.vmap(matrix_form)(q, qd, Fq, Tq)
    got = jax.vmap(lambda *a: joystick.acceleration(*a, p))(q, qd, Fq, Tq)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(ref))))
