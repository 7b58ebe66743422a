"""One flexible mode of the locked boom (``Params.boom``, a ``BoomMode``).

Chapter 7 locks the boom and the thesis's model takes it rigid. A real locked boom still
moves: the trapped oil of its cylinder and the boom's structure are a spring between the
boom and the chassis. Here the boom's joint angle is ``theta_1 = boom_angle + eta``, and
``eta`` is held by a torsional spring and damper, ``tau = -k (eta - eta_n) - c eta'``. The
neutral angle ``eta_n`` is set at the start so that the boom rests at ``eta = 0`` under the
initial load (``neutral_angle``).

The arm is then (3.23)'s full three-link backhoe, in the coordinates
``xf = (r1 (boom_angle + eta - theta0_1), x_stick, x_bucket)`` of ``backhoe.py``, with
Table 3.2's coupling between the boom and the other links. The boom's own friction is left
out: its cylinder is locked, so the mode is the structure's and the trapped oil's, and its
loss is the damper c. The environment acts on the tip of the deflected arm.

State ``boom = (eta, eta', eta_n)`` (rad, rad/s, rad; ``TeleopState.boom``). Storage: the
arm's kinetic and gravitational energy plus ``1/2 k (eta - eta_n)^2``; dissipation: the
stick and bucket friction plus ``c eta'^2``; supply ``xf'^T (FL - Fe)`` with the boom's FL
zero, so the arm stays passive (tested pointwise with the rest of the slave).
"""

import dataclasses

import jax.numpy as jnp
import numpy as np

from hydrojax.io.units import INCH
from hydrojax.numerics import linalg
from hydrojax.plant.models import backhoe, slave
from hydrojax.plant.params import (
    _TABLE_3_1,
    BoomMode,
    default_actuator,
    in2_to_m2,
)

#: The strokes (m) at which the mode's inertia is evaluated: the middle of the digging
#: cycle, as ``bondgraph.coordination_gains``'s pose.
POSE = (5.0 * INCH, 3.0 * INCH)
#: The mode's damping ratio when none is given: welded steel structures and the boom's
#: trapped-oil column lose 2-10 % of critical per cycle; 5 %.
ZETA = 0.05


def _arm(bh):
    """The backhoe with the locked boom's friction removed (its loss is the mode's c)."""
    z = jnp.zeros(1)
    return dataclasses.replace(bh, coulomb=jnp.concatenate([z, jnp.asarray(bh.coulomb)[1:]]),
                               viscous=jnp.concatenate([z, jnp.asarray(bh.viscous)[1:]]))


def full_strokes(x, xd, b, bh):
    """``(xf, xf')``: the three-link coordinates of the deflected arm (m, m/s)."""
    r1 = bh.moment_arm[0]
    xb = r1 * (bh.boom_angle + b[0] - bh.theta0[0])
    return (jnp.concatenate([jnp.reshape(xb, (1,)), x]),
            jnp.concatenate([jnp.reshape(r1 * b[1], (1,)), xd]))


def spring_torque(b, mode):
    """``-k (eta - eta_n) - c eta'`` (N m) on the boom."""
    return -mode.stiffness * (b[0] - b[2]) - mode.damping * b[1]


def rates(s, b, Fx, Fe3, params):
    """``(SlaveState rate, boom rate)`` of the slave on the flexible boom: (3.17), (3.18)
    as ``slave.vector_field``, and (3.23) of the three-link arm with the boom's spring.
    ``Fe3``: the environment force along ``xf`` (N; ``environment.force`` of ``xf``)."""
    bh = params.backhoe
    xf, xdf = full_strokes(s.x, s.xd, b, bh)
    FL = slave.load_force(s, params)
    FL3 = jnp.concatenate([jnp.reshape(spring_torque(b, params.boom) / bh.moment_arm[0], (1,)),
                           FL])
    xdd = backhoe.acceleration(xf, xdf, FL3, Fe3, _arm(bh), params.smoothing)
    return (slave.vector_field(s, Fx, Fe3[1:], params, xdd=xdd[1:]),
            jnp.stack([b[1], xdd[0] / bh.moment_arm[0], jnp.zeros_like(b[2])]))


def kinetic_energy(s, b, bh):
    """The three-link arm's kinetic energy (J)."""
    xf, xdf = full_strokes(s.x, s.xd, b, bh)
    return backhoe.kinetic_energy(xf, xdf, bh)


def potential_energy(s, b, params):
    """Gravity on the deflected arm plus the boom spring's ``1/2 k (eta - eta_n)^2`` (J)."""
    bh = params.backhoe
    xf, _ = full_strokes(s.x, s.xd, b, bh)
    return (backhoe.potential_energy(xf, bh)
            + 0.5 * params.boom.stiffness * (b[0] - b[2]) ** 2)


def dissipation(s, b, params):
    """Stick and bucket friction plus the boom's ``c eta'^2`` (W), ``>= 0``."""
    _, xdf = full_strokes(s.x, s.xd, b, params.backhoe)
    return (backhoe.dissipation(xdf, _arm(params.backhoe), params.smoothing)
            + params.boom.damping * b[1] ** 2)


def supply(s, b, FL, Fe3, bh):
    """``xf'^T (FL - Fe)`` (W) over the three coordinates, the boom's FL zero (its spring is
    stored in the arm's potential energy)."""
    _, xdf = full_strokes(s.x, s.xd, b, bh)
    return linalg.dot(xdf, jnp.concatenate([jnp.zeros(1), FL]) - Fe3)


def neutral_angle(x, Fe_boom, params):
    """``eta_n`` (rad) that holds the boom at ``eta = 0``, at rest at strokes x, against
    gravity and the environment's force ``Fe_boom`` (N, along the boom's coordinate)."""
    bh = params.backhoe
    xf, _ = full_strokes(x, jnp.zeros_like(x), jnp.zeros(3), bh)
    G = backhoe.gravity(xf, bh)[0]
    return bh.moment_arm[0] * (G + Fe_boom) / params.boom.stiffness


def inertia(params, pose=POSE):
    """The boom's inertia about its pivot with the stick and bucket held (kg m^2): Table
    3.2's Mx11 at ``pose`` (strokes, m)."""
    bh = params.backhoe
    th = backhoe.joint_angles(jnp.asarray(pose, dtype=float), bh)
    return float(backhoe.mass_matrix_joint(th, bh)[0, 0])


def frequency(params, mode, pose=POSE):
    """The mode's natural frequency (Hz) with the stick and bucket held."""
    return float(np.sqrt(float(mode.stiffness) / inertia(params, pose)) / (2 * np.pi))


def mode_at(params, frequency_hz, zeta=ZETA, pose=POSE):
    """The ``BoomMode`` whose frequency, with the stick and bucket held, is
    ``frequency_hz`` (Hz), damped to ``zeta`` of critical."""
    if not frequency_hz > 0:
        raise ValueError(f"boom.mode_at: frequency_hz: expected a positive frequency, got "
                         f"{frequency_hz!r}")
    I = inertia(params, pose)
    k = I * (2 * np.pi * frequency_hz) ** 2
    return BoomMode(stiffness=k, damping=2 * zeta * np.sqrt(k * I))


def oil_column(params, zeta=ZETA, pose=POSE):
    """The mode's estimate from the locked boom cylinder (Table 3.1's boom bores, the
    default 30 in^3 of chamber and hose per side, the plant's beta): its trapped oil is a
    spring ``beta (A1^2/V1 + A2^2/V2)`` along the cylinder, ``r1^2`` times that at the joint;
    the structure in series, stiffer, is left out (an upper bound on the frequency)."""
    A1, A2 = (float(in2_to_m2(_TABLE_3_1[k]["boom"])) for k in ("A1_in2", "A2_in2"))
    V = float(np.asarray(default_actuator().V1)[0])
    beta = float(np.max(np.asarray(params.actuator.beta)))
    r1 = float(params.backhoe.moment_arm[0])
    k = beta * (A1**2 + A2**2) / V * r1**2
    I = inertia(params, pose)
    return BoomMode(stiffness=k, damping=2 * zeta * np.sqrt(k * I))
