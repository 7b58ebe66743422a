"""The passive hydraulic slave of Fig. 3.1: passified valves (3.17), compressible
actuators (3.18) and the boom-locked backhoe (3.23), interconnected.

State ``SlaveState(x, xd, P1, P2, xv)`` per teleoperated link [stick, bucket]; inputs the
valve command ``Fx`` (V/s) and the environment force ``Fe`` (N, along the cylinders).
The ports between the blocks (P, Q) and (FL, x') cancel, so the cascade's supply rate is
``(KQ/Gamma) Fx^T xv - x'^T Fe`` and its storage the sum of the blocks' (interconnection
lemma (2.3) with unit scalings); the blocks' dissipations add up to ``s - dW/dt``.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import linalg
from hydrojax.plant.models import actuator, backhoe, valve


class SlaveState(NamedTuple):
    x: jax.Array  # cylinder strokes (m)
    xd: jax.Array  # stroke rates (m/s)
    P1: jax.Array  # cap-side gauge pressure (Pa)
    P2: jax.Array  # rod-side gauge pressure (Pa)
    xv: jax.Array  # spool signal (V)


def load_force(s, params):
    return actuator.load_force(s.P1, s.P2, params.actuator)


def flows(s, params):
    return valve.flows(s.xv, load_force(s, params), params.valve, params.actuator, params.smoothing)


def vector_field(s, Fx, Fe, params, xdd=None):
    """d/dt SlaveState from (3.3)-(3.4), (3.17), (3.18), (3.23); ``xdd``: the stroke
    accelerations when another arm model gives them (``boom.rates``)."""
    FL = load_force(s, params)
    Q1, Q2 = flows(s, params)
    dP1, dP2 = actuator.pressure_rates(s.P1, s.P2, Q1, Q2, s.xd, params.actuator)
    if xdd is None:
        xdd = backhoe.acceleration(s.x, s.xd, FL, Fe, params.backhoe, params.smoothing)
    dxv = valve.spool_rate(s.xv, Fx, FL, params.valve)
    return SlaveState(s.xd, xdd, dP1, dP2, dxv)


def storage(s, params):
    """Valve + fluid + backhoe kinetic and potential energy (J)."""
    return (valve.storage(s.xv, params.valve)
            + actuator.storage(s.P1, s.P2, params.actuator)
            + backhoe.storage(s.x, s.xd, params.backhoe))


def supply(s, Fx, Fe, params):
    """(KQ/Gamma) Fx^T xv - x'^T Fe (W)."""
    return jnp.sum(params.valve.KQ / params.valve.Gamma * Fx * s.xv) - linalg.dot(s.xd, Fe)


def dissipation(s, params):
    """Valve (Omega1 and shunt KT) plus friction dissipation (W), = s - dW/dt."""
    FL = load_force(s, params)
    return (valve.dissipation(s.xv, FL, params.valve, params.actuator, params.smoothing)
            + backhoe.dissipation(s.xd, params.backhoe, params.smoothing))


def holding_state(x, params):
    """The state at rest at strokes x: FL holds gravity, xv = 0 (no flow), least-energy
    chamber pressures. Returns (state, Fx) with ``Fx = Gamma FL`` the holding command."""
    x = jnp.asarray(x, dtype=float)
    FL = backhoe.gravity(x, params.backhoe)
    P1, P2 = actuator.pressures_for_load(FL, params.actuator)
    z = jnp.zeros_like(x)
    return SlaveState(x, z, P1, P2, z), params.valve.Gamma * FL


def flatten(s):
    return jnp.concatenate([jnp.ravel(v) for v in s])


def unflatten(y):
    return SlaveState(*jnp.reshape(y, (5, -1)))


def linearization(s, Fx, Fe, params):
    """A = d(vector_field)/d(state) at (s, Fx, Fe), on the flattened state (10 x 10)."""
    def f(y):
        return flatten(vector_field(unflatten(y), Fx, Fe, params))
    return jax.jacfwd(f)(flatten(s))


def modes(s, Fx, Fe, params):
    """Eigenvalues of the linearisation at (s, Fx, Fe): natural frequencies (Hz) and damping
    ratios, sorted by frequency, for the oscillatory and real modes (numpy)."""
    lam = np.linalg.eigvals(np.asarray(linearization(s, Fx, Fe, params)))
    lam = lam[np.imag(lam) >= 0]
    wn = np.abs(lam)
    zeta = np.where(wn > 0, -np.real(lam) / np.where(wn > 0, wn, 1.0), 1.0)
    order = np.argsort(wn)
    return wn[order] / (2 * np.pi), zeta[order], lam[order]
