"""Open-loop run of the hydraulic slave (valve command steps about a holding pose), used
by ``hydrojax demo`` until the teleoperation controllers land, and by the tests."""

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.io.units import INCH
from hydrojax.numerics import compiler
from hydrojax.numerics.integrate import simulate
from hydrojax.numerics.solvers import RK4
from hydrojax.plant.models import slave


def field(t, y, u, params):
    Fx, Fe = u
    return slave.vector_field(y, Fx, Fe, params)


def step_inputs(params, n, x0_in=(5.0, 3.0), step_v=(1.0, -0.5), t_step=0.1, dt=1e-3):
    """Holding command plus spool-signal steps (V, as steady-state xv) at t_step."""
    s0, hold = slave.holding_state(jnp.asarray(x0_in) * INCH, params)
    k = jnp.arange(n, dtype=float)[:, None]
    Fx = hold + params.valve.Omega1 * jnp.asarray(step_v) * jnp.where(k * dt >= t_step, 1.0, 0.0)
    return s0, (Fx, jnp.zeros((n, 2)))


def run(params, duration=1.0, dt=1e-3, substeps=10, **kw):
    """Simulate and return (trajectory, energy dict of numpy arrays)."""
    n = int(round(duration / dt))
    s0, inputs = step_inputs(params, n, dt=dt, **kw)
    traj = compiler.jit(lambda p, u: simulate(field, s0, p, u, dt=dt,
                                              solver=RK4(substeps)))(params, inputs)
    W = jax.vmap(lambda s: slave.storage(s, params))(traj.y)
    Fx = jnp.concatenate([inputs[0], inputs[0][-1:]])
    Fe = jnp.concatenate([inputs[1], inputs[1][-1:]])
    s_rate = jax.vmap(lambda s, a, b: slave.supply(s, a, b, params))(traj.y, Fx, Fe)
    # supply on [t_k, t_k+1) uses the held input of sample k at both ends
    s_left = jax.vmap(lambda s, a, b: slave.supply(s, a, b, params))(
        jax.tree_util.tree_map(lambda a: a[1:], traj.y), inputs[0], inputs[1])
    inc = 0.5 * dt * (s_rate[:-1] + s_left)
    energy = {
        "storage_change": np.asarray(W - W[0]),
        "supply_integral": np.concatenate([[0.0], np.cumsum(np.asarray(inc))]),
    }
    return traj, energy
