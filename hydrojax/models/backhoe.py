"""Hydraulic backhoe, the slave's mechanism (3.23)-(3.24), Table 3.2.

Joint space. ``Mx(theta) theta'' + Cx theta' = tau - Gr(theta) + Ff(theta')`` for the
3-link arm [boom, stick, bucket], with Table 3.2's Mx and Gr (l1, l2 = 46, 28 in;
cijk = cos(theta_i + theta_j + theta_k)). Cx is the Christoffel form derived from Mx by
automatic differentiation (``rigid_body.coriolis_matrix``); the printed entries are in
``coriolis_matrix_printed`` and compared with it in the tests (C31 as printed,
``(l1 s23 x1' + l2 s23 x12')phi2``, differs; ``(l1 s23 x1' + l2 s3 x12')phi2`` matches).
Gravity is conservative, ``Gr = dU/dtheta`` with ``U = g (s1 phi3 + s12 phi1 + s123 phi2)``.
Friction ``Ff = -(coulomb sgn(theta') + viscous theta')`` is the force on the link and
always dissipates (the sign decision is documented in ``BackhoeParams``).

Actuator (stroke) coordinates. The cylinders act through constant moment arms:
``theta = theta0 + x / r`` (``BackhoeParams``), so with ``J = dtheta/dx`` the stroke-space
model is ``Mx(x) = J^T M J``, ``Gr(x) = J^T Gr``, friction ``J^T Ff(J x')``, and the load
force FL (N) enters as in (3.23). A 3-vector x is the full arm; a 2-vector x is the
boom-locked slave of chapter 7 (strokes of [stick, bucket], boom at ``boom_angle``).
Storage is kinetic plus potential energy, supply ``x'^T (FL - Fe)`` with Fe the external
(environment) force along the cylinders (3.24); gravity's energy is stored, friction's
dissipated, so ``dW/dt = s - (friction dissipation) <= s``.
"""

import jax.numpy as jnp

from hydrojax import linalg, smooth
from hydrojax.models import rigid_body

# --- joint space (Table 3.2) ----------------------------------------------------------


def mass_matrix_joint(theta, p):
    """Mx(theta) of Table 3.2 (3 x 3, kg m^2)."""
    phi1, phi2, _ = p.phi
    psi1, psi2, psi3 = p.psi
    l1, l2, _ = p.lengths
    c2, c3, c23 = jnp.cos(theta[1]), jnp.cos(theta[2]), jnp.cos(theta[1] + theta[2])
    m11 = psi1 + psi2 + psi3 + 2 * l1 * c2 * phi1 + 2 * (l2 * c3 + l1 * c23) * phi2
    m21 = psi1 + psi2 + l1 * c2 * phi1 + (2 * l2 * c3 + l1 * c23) * phi2
    m22 = psi1 + psi2 + 2 * l2 * c3 * phi2
    m31 = psi1 + (l2 * c3 + l1 * c23) * phi2
    m32 = psi1 + l2 * c3 * phi2
    m33 = psi1
    return jnp.array([[m11, m21, m31], [m21, m22, m32], [m31, m32, m33]])


def potential_energy_joint(theta, p):
    """U(theta) with ``dU/dtheta = Gr`` of Table 3.2 (J)."""
    phi1, phi2, phi3 = p.phi
    t1, t12, t123 = theta[0], theta[0] + theta[1], theta[0] + theta[1] + theta[2]
    return p.g * (jnp.sin(t1) * phi3 + jnp.sin(t12) * phi1 + jnp.sin(t123) * phi2)


def gravity_joint(theta, p):
    """Gr(theta) of Table 3.2: g [c1 phi3 + c12 phi1 + c123 phi2, c12 phi1 + c123 phi2,
    c123 phi2] (N m)."""
    phi1, phi2, phi3 = p.phi
    c1 = jnp.cos(theta[0])
    c12 = jnp.cos(theta[0] + theta[1])
    c123 = jnp.cos(theta[0] + theta[1] + theta[2])
    return p.g * jnp.array([c1 * phi3 + c12 * phi1 + c123 * phi2, c12 * phi1 + c123 * phi2,
                            c123 * phi2])


def friction_joint(omega, p, sm):
    """Friction torque on each link, ``-(coulomb sgn(omega) + viscous omega)`` (N m);
    Table 3.2's Fr with its printed signs (delta_odd < 0) read as the force on the link."""
    return -(p.coulomb * smooth.sign(omega, sm.velocity) + p.viscous * omega)


def coriolis_matrix_joint(theta, omega, p):
    """Cx(theta, theta') derived from Mx (Christoffel symbols)."""
    return rigid_body.coriolis_matrix(lambda t: mass_matrix_joint(t, p), theta, omega)


def coriolis_matrix_printed(theta, omega, p):
    """Cx exactly as printed under Table 3.2 (C31 included as printed; C33 = 0)."""
    phi1, phi2, _ = p.phi
    l1, l2, _ = p.lengths
    s2, s3, s23 = jnp.sin(theta[1]), jnp.sin(theta[2]), jnp.sin(theta[1] + theta[2])
    x1, x2, x3 = omega
    x12, x23, x123 = x1 + x2, x2 + x3, x1 + x2 + x3
    c11 = -l1 * s2 * x2 * phi1 - (l1 * s23 * x23 + l2 * s3 * x3) * phi2
    c12 = -l1 * s2 * x12 * phi1 - (l1 * s23 * x123 + l2 * s3 * x3) * phi2
    c13 = -(l1 * s23 + l2 * s3) * x123 * phi2
    c21 = l1 * s2 * x1 * phi1 + (l1 * s23 * x1 - l2 * s3 * x3) * phi2
    c22 = -l2 * s3 * x3 * phi2
    c23 = -l2 * s3 * x123 * phi2
    c31 = (l1 * s23 * x1 + l2 * s23 * x12) * phi2
    c32 = l2 * s3 * x12 * phi2
    return jnp.array([[c11, c12, c13], [c21, c22, c23], [c31, c32, 0.0 * x1]])


# --- stroke coordinates -----------------------------------------------------------------


def joint_angles(x, p):
    """theta(x): all three joints for a 3-vector x, boom locked for a 2-vector x."""
    if x.shape[-1] == 3:
        return p.theta0 + x / p.moment_arm
    return jnp.concatenate([jnp.reshape(p.boom_angle, (1,)), p.theta0[1:] + x / p.moment_arm[1:]])


def strokes(theta, p, locked=True):
    """x(theta), the inverse of ``joint_angles``."""
    if locked:
        return (theta[1:] - p.theta0[1:]) * p.moment_arm[1:]
    return (theta - p.theta0) * p.moment_arm


def jacobian(x, p):
    """J = dtheta/dx (3 x n): constant moment arms; the locked boom's row is 0."""
    if x.shape[-1] == 3:
        return jnp.diag(1.0 / p.moment_arm)
    return jnp.concatenate([jnp.zeros((1, 2)), jnp.diag(1.0 / p.moment_arm[1:])])


def mass_matrix(x, p):
    """Mx(x) = J^T Mx(theta) J in stroke coordinates (kg)."""
    J = jacobian(x, p)
    return linalg.mm(linalg.mm(linalg.T(J), mass_matrix_joint(joint_angles(x, p), p)), J)


def coriolis_matrix(x, xd, p):
    """Christoffel Cx(x, x') of the stroke-space mass matrix (kg/s)."""
    return rigid_body.coriolis_matrix(lambda r: mass_matrix(r, p), x, xd)


def gravity(x, p):
    """Gr along the cylinders, J^T Gr(theta) (N)."""
    return linalg.mv(linalg.T(jacobian(x, p)), gravity_joint(joint_angles(x, p), p))


def friction(xd, p, sm):
    """Friction force on the links along the cylinders, J^T Ff(J x') (N)."""
    J = jacobian(xd, p)
    return linalg.mv(linalg.T(J), friction_joint(linalg.mv(J, xd), p, sm))


def acceleration(x, xd, FL, Fe, p, sm):
    """x'' from (3.23): Mx x'' + Cx x' = FL - Fe - Gr + Ff."""
    rhs = FL - Fe - gravity(x, p) + friction(xd, p, sm) - linalg.mv(coriolis_matrix(x, xd, p), xd)
    return linalg.solve(mass_matrix(x, p), rhs)


def kinetic_energy(x, xd, p):
    """(3.24): 1/2 x'^T Mx x' (J)."""
    return rigid_body.kinetic_energy(lambda r: mass_matrix(r, p), x, xd)


def potential_energy(x, p):
    """Gravitational energy U(theta(x)) (J)."""
    return potential_energy_joint(joint_angles(x, p), p)


def storage(x, xd, p):
    """Kinetic (3.24) plus gravitational energy (J)."""
    return kinetic_energy(x, xd, p) + potential_energy(x, p)


def supply(xd, FL, Fe):
    """s_b = x'^T (FL - Fe) (below (3.23)), Fe the external force along the cylinders."""
    return linalg.dot(xd, FL - Fe)


def dissipation(xd, p, sm):
    """Friction power ``-x'^T Ff >= 0`` (W)."""
    return -linalg.dot(xd, friction(xd, p, sm))


def tip_position(x, p):
    """Bucket-tip position (m) in the vertical plane, boom pivot at the origin:
    ``sum_i l_i [cos, sin](theta_1 + ... + theta_i)``."""
    th = jnp.cumsum(joint_angles(x, p))
    return jnp.array([jnp.sum(p.lengths * jnp.cos(th)), jnp.sum(p.lengths * jnp.sin(th))])
