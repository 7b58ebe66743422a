import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax import simulate
from hydrojax.io.units import PSI
from hydrojax.numerics import compiler
from hydrojax.plant.models import actuator, spool, valve

N = 4000


def _hydraulic_samples(rng, params, n=N, beyond=1.5):
    AsPs = params.actuator.A1 * params.valve.Ps
    return dict(
        xv=jnp.asarray(rng.uniform(-10, 10, (n, 2))),
        Fx=jnp.asarray(rng.uniform(-3000, 3000, (n, 2))),
        P1=jnp.asarray(rng.uniform(-500, 1500, (n, 2)) * PSI),
        P2=jnp.asarray(rng.uniform(-500, 1500, (n, 2)) * PSI),
        FL=jnp.asarray(rng.uniform(-beyond, beyond, (n, 2)) * AsPs),
    )


def test_flow_is_the_orifice_law(any_params, rng):
    """(3.3)-(3.6) equal Q1 = A1 KQ xv sqrt(1 - sgn(xv) FL/(As Ps)) inside the region."""
    params = any_params
    p = hj.sharp(params)
    d = _hydraulic_samples(rng, p, beyond=0.95)
    a = p.actuator
    xv, FL = d["xv"], d["FL"] * 0.5 * jnp.minimum(1.0, a.A2 / a.A1)  # |FL| < A2 Ps too
    Q1, Q2 = valve.flows(xv, FL, p.valve, p.actuator, p.smoothing)
    As = jnp.where(xv >= 0, p.actuator.A1, p.actuator.A2)
    expect = p.actuator.A1 * p.valve.KQ * xv * jnp.sqrt(1 - jnp.sign(xv) * FL / (As * p.valve.Ps))
    np.testing.assert_allclose(Q1, expect, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(Q2 / p.actuator.A2, -Q1 / p.actuator.A1, rtol=1e-12)


@pytest.mark.parametrize("sharp", [True, False])
def test_shunt_conductance_nonnegative_everywhere(params, rng, sharp):
    p = hj.sharp(params) if sharp else params
    d = _hydraulic_samples(rng, p, beyond=3.0)
    KT = valve.shunt_conductance(d["xv"], d["FL"], p.valve, p.actuator, p.smoothing)
    if sharp:  # beyond stall the sharp root is 0, KT stays finite
        assert jnp.all(jnp.isfinite(KT))
    assert float(jnp.min(KT)) >= 0


def test_smoothed_flow_converges_to_sharp(params, rng):
    d = _hydraulic_samples(rng, params, beyond=0.9)
    xv, FL = d["xv"], d["FL"] * 0.5
    ref = valve.flows(xv, FL, params.valve, params.actuator, hj.sharp(params).smoothing)[0]
    errs = []
    for w in (1e-1, 1e-2, 1e-3):
        sm = hj.Smoothing(xv=w, force=100 * w, velocity=w)
        q = valve.flows(xv, FL, params.valve, params.actuator, sm)[0]
        errs.append(float(jnp.max(jnp.abs(q - ref))))
    assert errs[0] > 5 * errs[1] > 25 * errs[2]


def _passified_valve_terms(d, p):
    v, a, sm = p.valve, p.actuator, p.smoothing
    FL = actuator.load_force(d["P1"], d["P2"], a)
    Q1, Q2 = valve.flows(d["xv"], FL, v, a, sm)
    dxv = valve.spool_rate(d["xv"], d["Fx"], FL, v)
    dW = jax.jvp(lambda x: valve.storage(x, v), (d["xv"],), (dxv,))[1]
    s = valve.supply(d["xv"], d["Fx"], d["P1"], Q1, d["P2"], Q2, v)
    return dW, s, valve.dissipation(d["xv"], FL, v, a, sm)


@pytest.mark.parametrize("sharp", [True, False])
def test_passified_valve_dissipation_inequality(any_params, rng, sharp):
    """dW/dt <= s_v of (3.13) at random samples, in and beyond the operating region."""
    params = any_params
    p = hj.sharp(params) if sharp else params
    d = _hydraulic_samples(rng, p)
    dW, s, D = jax.vmap(lambda dd: _passified_valve_terms(dd, p))(
        {k: v[:, None] for k, v in d.items()})
    scale = jnp.abs(dW) + jnp.abs(s) + 1e-6
    assert float(jnp.max((dW - s) / scale)) < 1e-12
    np.testing.assert_allclose(s - dW, D, rtol=1e-9, atol=1e-9)
    assert float(jnp.min(D)) >= 0


def _valve_field(passified):
    """Valve with a prescribed load: the load holds FL(t) and absorbs the metered flow."""
    def field(t, y, u, p):
        xv, _ = y
        Fx, FL = u
        if passified:
            dxv = valve.spool_rate(xv, Fx, FL, p.valve)
        else:
            dxv = valve.spool_rate_unpassified(xv, Fx / p.valve.Omega12, p.valve)
        Q1, Q2 = valve.flows(xv, FL, p.valve, p.actuator, p.smoothing)
        P1, P2 = actuator.pressures_for_load(FL, p.actuator)
        s = valve.supply(xv, Fx, P1, Q1, P2, Q2, p.valve)
        return dxv, s
    return field


def test_unpassified_valve_is_not_passive(params):
    """Witness: hold a small opening xv = c with Fx = Omega1 c against an aiding load
    FL = As Ps / 2. The unpassified valve delivers FL KQ c sqrt(1/2) of hydraulic power
    for (KQ Omega1/Gamma) c^2 of input power: for small c, the integral of (3.13) falls
    without bound (below -W(0) - 100 J here), so no storage function exists. The passified
    valve under the same Fx, FL history closes its spool and stays above -W(0)."""
    n = 5000  # 5 s
    c = 0.05  # V
    Fx = jnp.full((n, 2), params.valve.Omega1 * c)
    FL = jnp.broadcast_to(0.5 * params.actuator.A1 * params.valve.Ps, (n, 2))
    y0 = (jnp.full(2, c), jnp.zeros(()))
    W0 = float(valve.storage(y0[0], params.valve))
    out = {}
    for passified in (False, True):
        field = _valve_field(passified)
        tr = compiler.jit(lambda p, u, f=field: simulate(f, y0, p, u))(params, (Fx, FL))
        out[passified] = np.asarray(tr.y[1])
    assert out[False].min() < -W0 - 100.0
    # the deficit grows linearly: no bound c^2 can hold
    assert out[False][-1] < 1.9 * out[False][n // 2]
    assert out[True].min() >= -W0 - 1e-9


def _spool_terms(d, sp, p, width):
    v, a = p.valve, p.actuator
    FL = actuator.load_force(d["P1"], d["P2"], a)
    Q1, Q2 = valve.flows(d["xv"], FL, v, a, p.smoothing)
    d_true = d["dFx"] - sp.gamma * d["dFL"]
    U = spool.stroking_force(d["xv"], d["vv"], d["Fx"], FL, d_true + d["err"], sp, width)
    dxv, dvv = spool.rates(d["xv"], d["vv"], U, sp)
    dW = jax.jvp(lambda xv, vv, Fx, FL: spool.storage(xv, vv, Fx, FL, v.KQ, sp),
                 (d["xv"], d["vv"], d["Fx"], FL), (dxv, dvv, d["dFx"], d["dFL"]))[1]
    s = spool.supply(d["xv"], d["Fx"], d["P1"], Q1, d["P2"], Q2, v.KQ, sp)
    return dW, s


@pytest.mark.parametrize("case", ["exact", "sliding"])
def test_second_order_spool_dissipation_inequality(params, rng, case):
    """(3.9)-(3.12) make the second-order spool passive w.r.t. (3.13): with exact
    derivative estimates, and with estimate errors |e| < g2 under the (sharp) sliding term."""
    sp = hj.default_spool(params.valve)
    d = _hydraulic_samples(rng, params)
    d["vv"] = jnp.asarray(rng.uniform(-2000, 2000, (N, 2)))
    d["dFx"] = jnp.asarray(rng.uniform(-1e5, 1e5, (N, 2)))
    d["dFL"] = jnp.asarray(rng.uniform(-1e6, 1e6, (N, 2)))
    if case == "sliding":
        g2 = 5e4
        sp = dataclasses.replace(sp, g2=np.full(2, g2))
        d["err"] = jnp.asarray(rng.uniform(-0.99 * g2, 0.99 * g2, (N, 2)))
    else:
        d["err"] = jnp.zeros((N, 2))
    dW, s = jax.vmap(lambda dd: _spool_terms(dd, sp, params, 0.0))(
        {k: v[:, None] for k, v in d.items()})
    scale = jnp.abs(dW) + jnp.abs(s) + 1e-6
    assert float(jnp.max((dW - s) / scale)) < 1e-10
    if case == "sliding":
        # near the sliding surface (small z), the same estimate errors break passivity
        # without the sliding term: dW/dt - s = c z (e/B - B z/eps) - KT FL^2 > 0
        z = jnp.asarray(rng.uniform(1e-3, 1e-2, (N, 2))) * jnp.sign(d["err"])
        d["P1"], d["P2"] = jnp.zeros((N, 2)), jnp.zeros((N, 2))  # FL = 0
        d["vv"] = d["Fx"] / sp.B + z
        d["err"] = jnp.sign(z) * jnp.maximum(jnp.abs(d["err"]), 0.5 * g2)
        for g, worse in ((sp.g2, False), (np.zeros(2), True)):
            spg = dataclasses.replace(sp, g2=g)
            dW, s = jax.vmap(lambda dd, spg=spg: _spool_terms(dd, spg, params, 0.0))(
                {k: v[:, None] for k, v in d.items()})
            assert (float(jnp.min(dW - s)) > 0) if worse else (float(jnp.max(dW - s)) <= 1e-9)


def test_actuator_is_lossless(any_params, rng):
    params = any_params
    a = params.actuator
    P1, P2 = (jnp.asarray(rng.uniform(-500, 1500, (N, 2)) * PSI) for _ in range(2))
    Q1, Q2 = (jnp.asarray(rng.uniform(-1e-3, 1e-3, (N, 2))) for _ in range(2))
    xd = jnp.asarray(rng.uniform(-0.5, 0.5, (N, 2)))

    def excess(P1, P2, Q1, Q2, xd):
        rates = actuator.pressure_rates(P1, P2, Q1, Q2, xd, a)
        dW = jax.jvp(lambda u, w: actuator.storage(u, w, a), (P1, P2), rates)[1]
        s = actuator.supply(P1, Q1, P2, Q2, actuator.load_force(P1, P2, a), xd)
        return (dW - s) / (jnp.abs(s) + jnp.abs(dW) + 1e-9)

    assert float(jnp.max(jnp.abs(jax.vmap(excess)(P1, P2, Q1, Q2, xd)))) < 1e-11


def test_kinematic_actuator_matches_valve_flow(params, rng):
    """(3.21): A1 x' = Q1 and A2 x' = -Q2 hold together for the flows (3.3)-(3.4)."""
    d = _hydraulic_samples(rng, params)
    Q1, Q2 = valve.flows(d["xv"], d["FL"], params.valve, params.actuator, params.smoothing)
    xd = actuator.kinematic_velocity(Q1, params.actuator)
    np.testing.assert_allclose(params.actuator.A2 * xd, -Q2, rtol=1e-12, atol=1e-18)


def test_least_energy_pressures(params, rng):
    a = params.actuator
    FL = jnp.asarray(rng.uniform(-1e4, 1e4, (N, 2)))
    P1, P2 = actuator.pressures_for_load(FL, a)
    np.testing.assert_allclose(actuator.load_force(P1, P2, a), FL, rtol=1e-12)
    W = jax.vmap(lambda u, w: actuator.storage(u, w, a))(P1, P2)
    np.testing.assert_allclose(W, 0.5 * jnp.sum(FL**2 / actuator.stiffness(a), axis=1),
                               rtol=1e-12)


def test_passifying_command_gives_3_17(params, rng):
    """(3.16): Omega12 U = Fx - Gamma FL turns xv' = -Omega1 xv + Omega12 U into (3.17)."""
    d = _hydraulic_samples(rng, params)
    U = valve.passifying_command(d["Fx"], d["FL"], params.valve)
    np.testing.assert_allclose(valve.spool_rate_unpassified(d["xv"], U, params.valve),
                               valve.spool_rate(d["xv"], d["Fx"], d["FL"], params.valve),
                               rtol=1e-12, atol=1e-9)
