"""Chapter 7's digging task: an operator model producing Tq, soil below a ground line and
a stiff buried obstacle (the "wooden box"), all smooth.

Environment. Forces act on the bucket tip ``p(x)`` (``backhoe.tip_position``). Soil and
box are each a conservative spring with a smooth penetration depth plus a damper scaled
by that depth:
``U = 1/2 k_s d_s^2 + 1/2 k_b d_b^2``, ``F_damp = (c_s d_s + c_b d_b) p'``, where
``d_s = softplus(y_ground - p_y)`` and ``d_b = softplus(smin(y_box - p_y, p_x - x0,
x1 - p_x))``: the box's penetration is the distance to its nearest face, lid or side wall
(a smooth minimum), so a tip that meets a side wall is pushed back along it with the box's
stiffness, as one that meets the lid is. The force along the cylinders is
``Fe = J^T (grad U + C p')`` (``J = dp/dx``), so ``x'^T Fe = dU/dt + p'^T C p' >= dU/dt``:
the environment is passive (it stores U and dissipates), which the tests check.

Operator. An impedance tracking a digging-cycle reference in joystick angles, with the
integral action of a human who learns to hold the load he feels,
``Tq = K_h (q_ref(t) - q) + B_h (q_ref'(t) - q') + K_i int (q_ref - q) dt``: the human is the
energy source of the task, not a prescribed torque, so Tq reacts to what the operator
feels, and the integral (``TeleopState.op``) lets him reach the soil and the box whatever
the controller reflects of the arm's weight. ``q_ref`` is smooth (a sum of sinusoids), so
every derivative the controllers need exists.
"""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from hydrojax.io.units import INCH
from hydrojax.numerics import linalg, smooth, trig
from hydrojax.plant.models import backhoe
from hydrojax.plant.params import check_field, pytree_dataclass


@pytree_dataclass
class Soil:
    """Ground line ``y_ground`` (m), soil stiffness ``k`` (N/m) and depth-scaled damping
    ``c`` (N s/m^2); the buried box: top ``y_box`` (m), horizontal extent
    ``[box_x0, box_x1]`` (m), stiffness ``k_box`` (N/m), damping ``c_box`` (N s/m^2),
    and the smoothing ``width`` (m) of penetrations and of the box's corners.

    The box is the thesis's wooden box in sand (ch. 7): a plywood lid bedded on sand and
    struck by the bucket's teeth. Its stiffness is the sand bedding's, a subgrade modulus
    of 50-100 MN/m^3 for compacted sand over a ~0.015 m^2 loaded patch: ``k_box`` =
    1e6 N/m. It is sharp on the scale of the sand grains and the wood's surface: the
    contact builds up over ``width`` = 0.5 mm. Damping ``c_box``: 2e3 N s/m at 1 mm of
    penetration, 15-20 % of critical for the 30-35 kg the tip's vertical motion carries.
    Its strength, the crushing stress of plywood across the grain (5-10 MPa) under a
    tooth's ~4 cm^2, is 2-4 kN: the model is elastic, so the experiments check that the
    contact force stays below that (docs/teleoperation.md)."""

    y_ground: Any = -0.50
    k: Any = 3.0e3
    c: Any = 1.0e4
    y_box: Any = -0.54
    box_x0: Any = 1.15
    box_x1: Any = 1.30
    k_box: Any = 1.0e6
    c_box: Any = 2.0e6
    width: Any = 5e-4

    def _validate(self):
        for n in ("k", "c", "k_box", "c_box"):
            check_field(self, n, low=0.0, strict=False, shape=())
        check_field(self, "width", low=0.0, shape=())


@pytree_dataclass
class Operator:
    """Operator impedance ``K_h`` (N m/rad), ``B_h`` (N m s/rad), integral gain ``K_i``
    (N m/(rad s); ``K_h/K_i`` = 0.5 s, the time a human takes to settle onto a steady load)
    per joystick link and the digging-cycle reference
    ``q_ref(t) = q_mean + a sin(2 pi t/T + phase1) + b sin(4 pi t/T + phase2)`` (rad, per
    link) with period ``T`` (s). The default cycle starts with the bucket in the air, digs
    about 6 cm into the soil, drags across the buried box and lifts out."""

    K_h: Any = (20.0, 20.0)
    B_h: Any = (0.5, 0.5)
    K_i: Any = (40.0, 40.0)
    q_mean: Any = (5.0 / 5.0, 3.0 / 5.0)
    a: Any = (0.30, -0.35)
    b: Any = (0.05, 0.10)
    phase1: Any = (1.5707963267948966, 1.5707963267948966)
    phase2: Any = (3.141592653589793, 4.141592653589793)
    T: Any = 6.0

    def _validate(self):
        for n in ("K_h", "B_h", "K_i"):
            check_field(self, n, low=0.0, strict=False, shape=(2,))
        check_field(self, "T", low=0.0, shape=())


def human_arm_operator() -> Operator:
    """The operator as a human arm holding the joystick's handle: endpoint stiffness about
    220 N/m and damping about 9 N s/m, in the range measured for a hand holding a posture
    (Tsuji, Morasso, Goto and Ito, Biol. Cybern. 72, 1995: stiffness 100-700 N/m, viscosity
    5-30 N s/m), on a 0.15 m handle (assumed: the thesis gives no joystick geometry):
    ``K_h`` = 5 N m/rad, ``B_h`` = 0.2 N m s/rad; ``K_i = 2 K_h`` as ``Operator``'s, the
    same digging reference."""
    return Operator(K_h=(5.0, 5.0), B_h=(0.2, 0.2), K_i=(10.0, 10.0))


@pytree_dataclass
class Forcing:
    """Band-limited extra operator torque and environment force, added to the operator's
    Tq (N m) and to Fe (N) (the adversary's and the linearisation's inputs):
    ``bias + sum_k cos_k cos(omega_k t) + sin_k sin(omega_k t)`` per link, with
    ``omega`` (rad/s, shape (K,)) and coefficients of shape (K, 2). K = 0 (default) is no
    forcing. Adding it keeps the environment passive only if the caller says so: a forcing
    is an energy source, which is the point of the adversary."""

    omega: Any = ()
    Tq_cos: Any = dataclasses.field(default_factory=lambda: jnp.zeros((0, 2)))
    Tq_sin: Any = dataclasses.field(default_factory=lambda: jnp.zeros((0, 2)))
    Fe_cos: Any = dataclasses.field(default_factory=lambda: jnp.zeros((0, 2)))
    Fe_sin: Any = dataclasses.field(default_factory=lambda: jnp.zeros((0, 2)))
    Tq_bias: Any = (0.0, 0.0)
    Fe_bias: Any = (0.0, 0.0)

    def _validate(self):
        K = jnp.shape(self.omega)[0] if jnp.ndim(self.omega) else 0
        for n in ("Tq_cos", "Tq_sin", "Fe_cos", "Fe_sin"):
            check_field(self, n, shape=(K, 2))
        for n in ("Tq_bias", "Fe_bias"):
            check_field(self, n, shape=(2,))

    @staticmethod
    def band_limited(omega):
        """Zero coefficients on the given angular frequencies (rad/s)."""
        omega = jnp.asarray(omega, dtype=float).reshape(-1)
        z = jnp.zeros((omega.shape[0], 2))
        return Forcing(omega, z, z, z, z, jnp.zeros(2), jnp.zeros(2))

    def torque(self, t):
        return jnp.asarray(self.Tq_bias) + self._series(t, self.Tq_cos, self.Tq_sin)

    def force(self, t):
        return jnp.asarray(self.Fe_bias) + self._series(t, self.Fe_cos, self.Fe_sin)

    def _series(self, t, c, s):
        wt = jnp.asarray(self.omega, dtype=float) * t
        sin, cos = trig.sincos(wt)
        return linalg.vm(cos, jnp.asarray(c)) + linalg.vm(sin, jnp.asarray(s))


def depth(level, y, width):
    return smooth.softplus(level - y, width)


def _box_depth(px, py, soil):
    """Penetration (m) into the box: softplus of the smooth minimum of the distances inside
    its lid and its two side walls (the nearest face's)."""
    w = soil.width
    a, b, c = soil.y_box - py, px - soil.box_x0, soil.box_x1 - px
    m = jnp.minimum(jnp.minimum(a, b), c)  # the shift cancels (also in the derivative)
    wm = jnp.where(w > 0, w, 1.0)
    soft = m - wm * jnp.log(jnp.exp((m - a) / wm) + jnp.exp((m - b) / wm)
                            + jnp.exp((m - c) / wm))
    return smooth.softplus(jnp.where(w > 0, soft, m), w)


def _potential_at(px, py, soil):
    ds = depth(soil.y_ground, py, soil.width)
    db = _box_depth(px, py, soil)
    return 0.5 * soil.k * ds**2 + 0.5 * soil.k_box * db**2


def _damping_at(px, py, soil):
    ds = depth(soil.y_ground, py, soil.width)
    return soil.c * ds + soil.c_box * _box_depth(px, py, soil)


def potential(x, soil, bh):
    """Environment storage U(x) (J)."""
    p = backhoe.tip_position(x, bh)
    return _potential_at(p[0], p[1], soil)


def box_penetration(x, soil, bh):
    """How deep (m) the bucket tip is in the buried box (0 outside it): contact detection
    for the experiments' force analysis."""
    p = backhoe.tip_position(x, bh)
    return _box_depth(p[0], p[1], soil)


def damping(x, soil, bh):
    """Depth-scaled damping coefficient (N s/m) at the tip."""
    p = backhoe.tip_position(x, bh)
    return _damping_at(p[0], p[1], soil)


def force(x, xd, soil, bh):
    """Fe = J^T (grad_p U + C p') along the cylinders (N): what the soil and box resist
    with; x'^T Fe is the power delivered to the environment. The tip's position and
    Jacobian come from one closed form (``backhoe.tip_kinematics``) and grad U is taken
    in tip coordinates, so no matrix Jacobian is built by automatic differentiation."""
    pos, J = backhoe.tip_kinematics(x, bh)
    px, py = pos[0], pos[1]
    gx, gy = jax.grad(_potential_at, (0, 1))(px, py, soil)
    v = linalg.mv(J, xd)
    c = _damping_at(px, py, soil)
    return linalg.vm(jnp.stack([gx + c * v[0], gy + c * v[1]]), J)


def dissipation(x, xd, soil, bh):
    """p'^T C p' >= 0 (W)."""
    pos, J = backhoe.tip_kinematics(x, bh)
    v = linalg.mv(J, xd)
    return _damping_at(pos[0], pos[1], soil) * linalg.dot(v, v)


def reference(t, op):
    """q_ref(t) (rad) and its time derivative."""
    w = 2 * jnp.pi / op.T
    s1, c1 = trig.sincos(w * t + op.phase1)
    s2, c2 = trig.sincos(2 * w * t + op.phase2)
    q = op.q_mean + op.a * s1 + op.b * s2
    qd = op.a * w * c1 + op.b * 2 * w * c2
    return q, qd


def operator_torque(q, qd, t, op, integral=0.0):
    """Tq (N m) of the operator: impedance plus ``K_i`` times ``integral``, the integrated
    tracking error ``int (q_ref - q) dt`` (rad s)."""
    qr, qrd = reference(t, op)
    return op.K_h * (qr - q) + op.B_h * (qrd - qd) + jnp.asarray(op.K_i) * integral


def operator_rate(q, t, op):
    """d/dt of the operator's integrated tracking error."""
    return reference(t, op)[0] - q


DEFAULT_ALPHA = 5.0 * INCH  # m/rad, chapter 7
