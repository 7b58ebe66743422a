"""2-DOF planar force-feedback joystick, the master (3.1)-(3.2).

``Mq(q) qdd + Cq(q, qd) qd = Fq + Tq`` with motor torque ``Fq`` (control) and human
torque ``Tq``; horizontal plane, so no gravity. Storage (3.2) ``1/2 qd^T Mq qd``, supply
``qd^T (Fq + Tq)``: the joystick is lossless, ``dW/dt = s`` exactly.
"""

import jax.numpy as jnp

from hydrojax.numerics import linalg, trig
from hydrojax.plant.models import rigid_body


def mass_matrix(q, p):
    """Mq(q) of (3.1): [[m11 + 2h c2, m22 + h c2], [m22 + h c2, m22]]."""
    c2 = trig.cos(q[1])
    m12 = p.m22 + p.h * c2
    return jnp.array([[p.m11 + 2.0 * p.h * c2, m12], [m12, p.m22]])


def coriolis_matrix(q, qd, p):
    """Cq(q, qd) of (3.1) as printed, with the extraction's ``sin(qd2)`` read as
    ``sin(q2) qd2``: h s2 [[-qd2, -(qd1 + qd2)], [qd1, 0]]. Equal to the Christoffel
    form derived from Mq (tested)."""
    s2 = trig.sin(q[1])
    return p.h * s2 * jnp.array([[-qd[1], -(qd[0] + qd[1])], [qd[0], 0.0]])


def acceleration(q, qd, Fq, Tq, p):
    """qdd from (3.1)."""
    return linalg.solve(mass_matrix(q, p), Fq + Tq - linalg.mv(coriolis_matrix(q, qd, p), qd))


def storage(q, qd, p):
    """Kinetic energy (3.2)."""
    return rigid_body.kinetic_energy(lambda r: mass_matrix(r, p), q, qd)


def supply(qd, Fq, Tq):
    """s_j = qd^T (Fq + Tq) (below (3.1))."""
    return linalg.dot(qd, Fq + Tq)
