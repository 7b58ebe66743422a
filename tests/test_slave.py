import jax
import jax.numpy as jnp
import numpy as np

import hydrojax as hj
from hydrojax.io.units import INCH, PSI
from hydrojax.plant.models import slave
from hydrojax.studies import slave_demo

N = 3000


def _states(rng, params, n=N):
    return hj.SlaveState(
        x=jnp.asarray(rng.uniform(0, 8, (n, 2)) * INCH),
        xd=jnp.asarray(rng.uniform(-0.3, 0.3, (n, 2))),
        P1=jnp.asarray(rng.uniform(-300, 1500, (n, 2)) * PSI),
        P2=jnp.asarray(rng.uniform(-300, 1500, (n, 2)) * PSI),
        xv=jnp.asarray(rng.uniform(-10, 10, (n, 2))),
    )


def test_cascade_dissipation_inequality(any_params, rng):
    """The interconnected slave: dW/dt = s - D with D >= 0 at random (state, input)."""
    params = any_params
    S = _states(rng, params)
    Fx = jnp.asarray(rng.uniform(-3000, 3000, (N, 2)))
    Fe = jnp.asarray(rng.uniform(-2000, 2000, (N, 2)))

    def terms(s, Fx, Fe):
        f = slave.vector_field(s, Fx, Fe, params)
        dW = jax.jvp(lambda z: slave.storage(z, params), (s,), (f,))[1]
        return dW, slave.supply(s, Fx, Fe, params), slave.dissipation(s, params)

    dW, s, D = jax.vmap(terms)(S, Fx, Fe)
    scale = jnp.abs(dW) + jnp.abs(s) + jnp.abs(D) + 1e-6
    assert float(jnp.max((dW - s) / scale)) < 1e-10
    assert float(jnp.max(jnp.abs(s - dW - D) / scale)) < 1e-10
    assert float(jnp.min(D)) >= 0


def test_holding_state_is_an_equilibrium(params):
    s0, Fx = slave.holding_state(jnp.array([5.0, 3.0]) * INCH, params)
    f = slave.vector_field(s0, Fx, jnp.zeros(2), params)
    for name, v in zip(s0._fields, f):
        assert float(jnp.max(jnp.abs(v))) < 1e-9, name


def test_energy_balance_along_a_run(params):
    traj, energy = slave_demo.run(params, duration=0.5)
    assert bool(traj.finite)
    moved = float(jnp.max(jnp.abs(traj.y.x[-1] - traj.y.x[0])))
    assert moved > 0.5 * INCH
    # storage never exceeds what the ports supplied (up to the quadrature's O(dt^2))
    margin = energy["supply_integral"] - energy["storage_change"]
    assert margin.min() > -1e-6 * np.abs(energy["supply_integral"]).max()
    assert margin[-1] > 0  # valves and friction dissipated
