"""Hydraulic backhoe, the slave's mechanism (3.23)-(3.24), Table 3.2.

Joint space. ``Mx(theta) theta'' + Cx theta' = tau - Gr(theta) + Ff(theta')`` for the
3-link arm [boom, stick, bucket], with Table 3.2's Mx and Gr (l1, l2 = 46, 28 in;
cijk = cos(theta_i + theta_j + theta_k)). Cx is the Christoffel form of Mx
(``rigid_body.christoffel`` of Mx's closed-form partials, tested equal to the
automatic-differentiation ``rigid_body.coriolis_matrix``); the printed entries are in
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

from hydrojax.numerics import linalg, smooth, trig
from hydrojax.plant.models import rigid_body

# --- joint space (Table 3.2) ----------------------------------------------------------
# The configuration enters Mx only through c2, c3, c23 and every entry is affine in them,
# so Mx and its partials dMx/dtheta_i are one expression. Entries are kept as nested tuples
# of scalars down to the solve: no jacfwd or matrix assembly in the vector field, which
# fuses into a few elementwise kernels (docs/performance.md, "The backhoe's inertia as
# scalars"); the matrix forms below stack them for callers that want arrays.


def _mass_terms(p, c2, c3, c23, const=True):
    """Table 3.2's Mx entries (m11, m21, m22, m31, m32, m33) at (c2, c3, c23); with
    ``const=False`` only the configuration-dependent part (for the partials)."""
    phi1, phi2 = p.phi[0], p.phi[1]
    l1, l2 = p.lengths[0], p.lengths[1]
    a, b = l2 * c3 + l1 * c23, l2 * c3
    m = (2 * l1 * c2 * phi1 + 2 * a * phi2, l1 * c2 * phi1 + (2 * b + l1 * c23) * phi2,
         2 * b * phi2, a * phi2, b * phi2, 0.0 * c2)
    if not const:
        return m
    psi1, psi2, psi3 = p.psi[0], p.psi[1], p.psi[2]
    base = (psi1 + psi2 + psi3, psi1 + psi2, psi1 + psi2, psi1, psi1, psi1)
    return tuple(b_ + m_ for b_, m_ in zip(base, m))


def _angle_sum(a, b):
    """(sin, cos) of the sum of two angles given as (sin, cos) pairs."""
    return a[0] * b[1] + a[1] * b[0], a[1] * b[1] - a[0] * b[0]


def _link_trig(th):
    """(sin, cos) of theta_1, theta_2, theta_3 and of the sums theta_23, theta_12,
    theta_123 that Table 3.2 and the tip use: one ``trig.sincos`` per joint, the sums by
    the angle-sum identities (each ``sincos`` is a kernel of its own in a compiled program;
    ``trig``)."""
    sc1, sc2, sc3 = (trig.sincos(t) for t in th)
    sc12 = _angle_sum(sc1, sc2)
    return {"1": sc1, "2": sc2, "3": sc3, "23": _angle_sum(sc2, sc3), "12": sc12,
            "123": _angle_sum(sc12, sc3)}


def _sym(m):
    m11, m21, m22, m31, m32, m33 = m
    return ((m11, m21, m31), (m21, m22, m32), (m31, m32, m33))


def _joint_mass_entries(th, p):
    """(Mx, (dMx/dtheta_1, dMx/dtheta_2, dMx/dtheta_3)) of Table 3.2, nested tuples."""
    sc = _link_trig(th)
    (s2, c2), (s3, c3), (s23, c23) = sc["2"], sc["3"], sc["23"]
    zero = _sym((0.0 * c2,) * 6)
    return (_sym(_mass_terms(p, c2, c3, c23)),
            (zero, _sym(_mass_terms(p, -s2, 0.0 * c2, -s23, const=False)),
             _sym(_mass_terms(p, 0.0 * c2, -s3, -s23, const=False))))


def _stack(m):
    return jnp.stack([jnp.stack(row) for row in m])


def mass_matrix_joint(theta, p):
    """Mx(theta) of Table 3.2 (3 x 3, kg m^2)."""
    return _stack(_joint_mass_entries(_unpack(theta), p)[0])


def potential_energy_joint(theta, p):
    """U(theta) with ``dU/dtheta = Gr`` of Table 3.2 (J)."""
    phi1, phi2, phi3 = p.phi
    sc = _link_trig(_unpack(theta))
    return p.g * (sc["1"][0] * phi3 + sc["12"][0] * phi1 + sc["123"][0] * phi2)


def _gravity_entries(th, p):
    phi1, phi2, phi3 = p.phi[0], p.phi[1], p.phi[2]
    sc = _link_trig(th)
    c1, c12, c123 = sc["1"][1], sc["12"][1], sc["123"][1]
    g2 = p.g * c123 * phi2
    g1 = p.g * c12 * phi1 + g2
    return (p.g * c1 * phi3 + g1, g1, g2)


def gravity_joint(theta, p):
    """Gr(theta) of Table 3.2: g [c1 phi3 + c12 phi1 + c123 phi2, c12 phi1 + c123 phi2,
    c123 phi2] (N m)."""
    return jnp.stack(_gravity_entries(_unpack(theta), p))


def friction_joint(omega, p, sm):
    """Friction torque on each link, ``-(coulomb sgn(omega) + viscous omega)`` (N m);
    Table 3.2's Fr with its printed signs (delta_odd < 0) read as the force on the link."""
    return -(p.coulomb * smooth.sign(omega, sm.velocity) + p.viscous * omega)


def coriolis_matrix_joint(theta, omega, p):
    """Cx(theta, theta') derived from Mx (Christoffel symbols of Table 3.2's Mx, from its
    closed-form partials; equal to the automatic-differentiation form, tested)."""
    _, dM = _joint_mass_entries(_unpack(theta), p)
    return _stack(rigid_body.christoffel(dM, _unpack(omega)))


def coriolis_matrix_printed(theta, omega, p):
    """Cx exactly as printed under Table 3.2 (C31 included as printed; C33 = 0)."""
    phi1, phi2, _ = p.phi
    l1, l2, _ = p.lengths
    sc = _link_trig(_unpack(theta))
    s2, s3, s23 = sc["2"][0], sc["3"][0], sc["23"][0]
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
    return jnp.stack(_angles(x, p))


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


def _unpack(v):
    return tuple(v[i] for i in range(v.shape[-1]))


def _active(x):
    """Joints the strokes drive: all three, or stick and bucket (boom locked)."""
    return (0, 1, 2) if x.shape[-1] == 3 else (1, 2)


def _angles(x, p):
    """theta(x) as three scalars."""
    if x.shape[-1] == 3:
        return tuple(p.theta0[i] + x[i] / p.moment_arm[i] for i in range(3))
    return (jnp.asarray(p.boom_angle, x.dtype),) + tuple(
        p.theta0[i + 1] + x[i] / p.moment_arm[i + 1] for i in range(2))


def _stroke_mass_entries(x, p):
    """Mx(x) = J^T Mx(theta) J and its partials d/dx_i, nested tuples: with constant
    moment arms J is diagonal (the locked boom's row 0), so entry (k, j) is joint entry
    (a_k, a_j) / (r_k r_j) and d/dx_i is d/dtheta_{a_i} / r_i."""
    a = _active(x)
    r = [p.moment_arm[i] for i in a]
    M, dM = _joint_mass_entries(_angles(x, p), p)
    n = len(a)
    Mx = tuple(tuple(M[a[k]][a[j]] / (r[k] * r[j]) for j in range(n)) for k in range(n))
    dMx = tuple(tuple(tuple(dM[a[i]][a[k]][a[j]] / (r[k] * r[j] * r[i]) for j in range(n))
                      for k in range(n)) for i in range(n))
    return Mx, dMx


def mass_matrix(x, p):
    """Mx(x) = J^T Mx(theta) J in stroke coordinates (kg)."""
    return _stack(_stroke_mass_entries(x, p)[0])


def coriolis_matrix(x, xd, p):
    """Christoffel Cx(x, x') of the stroke-space mass matrix (kg/s)."""
    return _stack(rigid_body.christoffel(_stroke_mass_entries(x, p)[1], _unpack(xd)))


def _stroke_gravity(x, p):
    G = _gravity_entries(_angles(x, p), p)
    return tuple(G[i] / p.moment_arm[i] for i in _active(x))


def gravity(x, p):
    """Gr along the cylinders, J^T Gr(theta) (N)."""
    return jnp.stack(_stroke_gravity(x, p))


def friction(xd, p, sm):
    """Friction force on the links along the cylinders, J^T Ff(J x') (N)."""
    k = 3 - xd.shape[-1]  # the locked boom (joint 0, at rest) is dropped
    r = p.moment_arm[k:]
    omega = jnp.concatenate([jnp.zeros(k, xd.dtype), xd / r])
    return friction_joint(omega, p, sm)[k:] / r


def acceleration(x, xd, FL, Fe, p, sm):
    """x'' from (3.23): Mx x'' + Cx x' = FL - Fe - Gr + Ff."""
    Mx, dMx = _stroke_mass_entries(x, p)
    w = _unpack(xd)
    C = rigid_body.christoffel(dMx, w)
    f = FL - Fe + friction(xd, p, sm)
    G = _stroke_gravity(x, p)
    n = len(w)
    rhs = [f[k] - G[k] - sum(C[k][j] * w[j] for j in range(n)) for k in range(n)]
    if n == 2:
        return linalg.solve_entries(Mx, rhs)
    return linalg.solve(_stack(Mx), jnp.stack(rhs))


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


def tip_kinematics(x, p):
    """Bucket-tip position p (m) in the vertical plane, boom pivot at the origin,
    ``sum_i l_i [cos, sin](theta_1 + ... + theta_i)``, and its Jacobian dp/dx (2 x n,
    m per m of stroke), from one set of sines and cosines."""
    trg = _link_trig(_angles(x, p))
    sc = [trg["1"], trg["12"], trg["123"]]
    lc = [p.lengths[i] * sc[i][1] for i in range(3)]
    ls = [p.lengths[i] * sc[i][0] for i in range(3)]
    # dp/dtheta_j = sum_{i >= j} l_i [-sin, cos](theta_1 + ... + theta_i)
    dth = [(-(ls[j] + sum(ls[j + 1:])), lc[j] + sum(lc[j + 1:])) for j in range(3)]
    cols = [(dth[i][0] / p.moment_arm[i], dth[i][1] / p.moment_arm[i]) for i in _active(x)]
    pos = jnp.stack([lc[0] + lc[1] + lc[2], ls[0] + ls[1] + ls[2]])
    J = jnp.stack([jnp.stack([c[0] for c in cols]), jnp.stack([c[1] for c in cols])])
    return pos, J


def tip_position(x, p):
    """Bucket-tip position (m); see ``tip_kinematics``."""
    return tip_kinematics(x, p)[0]
