"""The locked boom's flexible mode (``hydrojax.plant.models.boom``): the slave on it is
passive pointwise, its mode sits where it is placed, the closed loop's ledger closes on it,
and a stiff mode is the rigid boom."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.io.units import INCH
from hydrojax.plant.models import actuator, boom, slave, valve
from hydrojax.plant.params import BoomMode, default_params


def _flexible(f=15.0):
    p = default_params()
    return dataclasses.replace(p, boom=boom.mode_at(p, f))


def test_the_slave_on_a_flexible_boom_is_passive_pointwise():
    """dW/dt <= s at 4096 random states and inputs, W the valve's, the fluid's and the
    three-link arm's (with the spring) energy, s = (KQ/Gamma) Fx xv - xf'^T Fe."""
    p = _flexible()

    def u(k, shape, lo, hi):
        return jax.random.uniform(k, shape, minval=lo, maxval=hi)

    def sample(k):
        ks = jax.random.split(k, 10)
        Ps = float(np.max(p.valve.Ps))
        s = slave.SlaveState(u(ks[0], (2,), 0.0, 8 * INCH), u(ks[1], (2,), -0.2, 0.2),
                             u(ks[2], (2,), 0.0, Ps), u(ks[3], (2,), 0.0, Ps),
                             u(ks[4], (2,), -1.0, 1.0))
        b = jnp.stack([u(ks[5], (), -0.02, 0.02), u(ks[6], (), -0.5, 0.5),
                       u(ks[7], (), -0.02, 0.02)])
        return s, b, u(ks[8], (2,), -300.0, 300.0), u(ks[9], (3,), -2e3, 2e3)

    def excess(z):
        s, b, Fx, Fe3 = z

        def W(s, b):
            return (valve.storage(s.xv, p.valve) + actuator.storage(s.P1, s.P2, p.actuator)
                    + boom.kinetic_energy(s, b, p.backhoe) + boom.potential_energy(s, b, p))
        rate = boom.rates(s, b, Fx, Fe3, p)
        dW = jax.jvp(W, (s, b), rate)[1]
        _, xdf = boom.full_strokes(s.x, s.xd, b, p.backhoe)
        supply = jnp.sum(p.valve.KQ / p.valve.Gamma * Fx * s.xv) - jnp.dot(xdf, Fe3)
        loss = (valve.dissipation(s.xv, slave.load_force(s, p), p.valve, p.actuator,
                                  p.smoothing) + boom.dissipation(s, b, p))
        return dW - supply, dW - supply + loss, jnp.abs(supply) + loss

    z = jax.vmap(sample)(jax.random.split(jax.random.PRNGKey(0), 4096))
    ex, closure, scale = jax.jit(jax.vmap(excess))(z)
    assert float(jnp.max(ex)) <= 1e-9 * float(jnp.max(scale))
    # the dissipation is exactly what the valve and the arm lose
    assert float(jnp.max(jnp.abs(closure))) <= 1e-9 * float(jnp.max(scale))


def test_the_mode_sits_where_it_is_placed_and_the_oil_column_estimate():
    p = default_params()
    for f in (3.0, 15.0, 60.0):
        m = boom.mode_at(p, f, zeta=0.05)
        assert abs(boom.frequency(p, m) - f) < 1e-9 * f
        np.testing.assert_allclose(m.damping, 2 * 0.05 * np.sqrt(m.stiffness * boom.inertia(p)))
    oil = boom.oil_column(p)
    assert 10.0 < boom.frequency(p, oil) < 20.0  # 15.2 Hz: docs/teleoperation.md
    with pytest.raises(ValueError, match="frequency_hz"):
        boom.mode_at(p, 0.0)
    with pytest.raises(ValueError, match="BoomMode.stiffness"):
        BoomMode(stiffness=-1.0, damping=0.0)


@pytest.mark.slow  # two locked2 loops compiled
def test_the_closed_loop_on_a_flexible_boom_closes_its_ledger_and_a_stiff_mode_is_rigid():
    from hydrojax import teleop
    from hydrojax.passivity import ledger

    c = teleop.Controller(kind="locked2", model="imperfect", passivation=None)
    out = {}
    for name, p in (("rigid", default_params()), ("stiff", _flexible(300.0)),
                    ("soft", _flexible(8.0))):
        s = teleop.make_setup(c, params=p, rho=12.0)
        tr = jax.jit(lambda s: teleop.simulate(c, s, 3.0))(s)
        assert bool(tr.finite)
        out[name] = np.asarray(teleop.coordination_error(tr, s))
        if name != "rigid":
            L = ledger.energy_ledger(tr, c, s)
            for k in ("teleoperator", "backhoe", "actuator", "valve"):
                assert float(jnp.max(jnp.abs(L["residual"][k]))) < 1e-7, k
            assert float(np.ptp(np.asarray(tr.y.boom)[:, 0])) > 0  # it moves
    # a 300 Hz boom is the rigid one to well within the error's own size
    assert np.max(np.abs(out["stiff"] - out["rigid"])) < 0.05 * np.max(np.abs(out["rigid"]))
    assert not np.allclose(out["soft"], out["rigid"], rtol=0.05)


@pytest.mark.slow  # four locked loops compiled
def test_the_flexible_boom_study_writes_its_table_and_figure(tmp_path):
    from experiments import flexible_boom

    res = flexible_boom.main(out_dir=str(tmp_path), duration=0.2, frequencies=(10.0,))
    assert (tmp_path / "flexible_boom.png").exists() and (tmp_path / "flexible_boom.json").exists()
    for sensors in ("ideal", "rig"):
        rows = res["sensors"][sensors]
        assert len(rows["ratio_4th_over_2nd"]) == 1 and np.isfinite(rows["ratio_rigid"])
        assert all(rows["locked4"]["finite"]) and rows["locked2"]["boom_swing_mrad"][0] > 0
