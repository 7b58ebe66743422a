"""The passive sampled implementations (``hydrojax.controllers.passivation``): the hold,
the observer's books, the passivity controller's correction, and, in the closed loop, the
2nd-order locked law passive where the thesis's plain hold is not."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax import cli, teleop
from hydrojax.controllers import passivation
from hydrojax.numerics import compiler, solvers
from hydrojax.passivity import ledger


def test_passivation_is_validated_and_named():
    assert teleop.Controller().passivation == passivation.DEFAULT == "tank"
    assert teleop.Controller().implementation == "sampled+tank"
    assert teleop.Controller(passivation=None).implementation == "sampled"
    assert teleop.Controller(sampled=False).passivation is None
    assert teleop.Controller(sampled=False).implementation == "continuous"
    with pytest.raises(ValueError, match="Controller.passivation: expected one of"):
        teleop.Controller(passivation="damping")
    with pytest.raises(ValueError, match="continuous-time law"):
        teleop.Controller(sampled=False, passivation="tank")
    with pytest.raises(TypeError, match="passivation=None"):
        teleop.check_strategies(teleop.Controller(), solvers.RK4(), solvers.DiscreteAdjoint(),
                                "array")
    teleop.check_strategies(teleop.Controller(passivation=None), solvers.RK4(),
                            solvers.DiscreteAdjoint(), "array")


def test_the_midpoint_hold_extrapolates_half_a_sample():
    """A law whose output ramps at a constant rate gets, held, its value at the middle of
    the next hold interval; the first sample holds the law's own value."""
    u_prev, u = (jnp.array([1.0, 2.0]),), (jnp.array([1.5, 1.0]),)
    first = passivation.initial(u_prev)
    assert np.array_equal(passivation.hold(u, first, True)[0], u[0])
    started = first._replace(u=u_prev, started=jnp.ones((), bool))
    np.testing.assert_allclose(passivation.hold(u, started, True)[0], [1.75, 0.5])
    assert passivation.hold(u, started, False) is u


def test_the_observer_integrates_a_kinked_supply_exactly_for_cubics():
    """The supply rate is continuous at the samples but its slope jumps there (the held
    outputs change): on a random piecewise cubic of that kind the observer's Hermite rule
    books the exact integral, where the trapezoid alone drifts."""
    rng = np.random.default_rng(3)
    dt, n = 1e-3, 200
    nodes = rng.normal(size=n + 1)
    slopes_r, slopes_l = rng.normal(size=(2, n)) * 1e3  # one-sided slopes, jumping
    # the cubic on [t_k, t_k+1] through the nodes with those end slopes, integrated exactly
    exact = np.cumsum(dt / 2 * (nodes[:-1] + nodes[1:]) + dt**2 / 12 * (slopes_r - slopes_l))
    st = passivation.initial(())
    st = st._replace(s=jnp.asarray(nodes[0]), ds=jnp.asarray(slopes_r[0]),
                     started=jnp.ones((), bool))
    T = []
    for k in range(n):
        Tk = passivation.observe(st, 0.0, nodes[k + 1], slopes_l[k], dt)
        T.append(float(Tk))
        nxt = slopes_r[k + 1] if k + 1 < n else 0.0
        st = st._replace(T=Tk, s=jnp.asarray(nodes[k + 1]), ds=jnp.asarray(nxt))
    np.testing.assert_allclose(T, exact, rtol=0, atol=1e-14)
    trapezoid = np.cumsum(dt / 2 * (nodes[:-1] + nodes[1:]))
    assert np.max(np.abs(trapezoid - exact)) > 1e-5


def _obs(zeta, qd, H=0.0):
    return dict(H=jnp.asarray(H), zeta=jnp.asarray(zeta), gain=jnp.array([2.0, 0.5]),
                weight=jnp.array([10.0, 20.0]), Mq=jnp.array([[0.3, 0.05], [0.05, 0.2]]),
                qd=jnp.asarray(qd), rho=jnp.asarray(12.0))


@pytest.mark.parametrize("kind", ["observer", "tank"])
def test_the_passivity_controller_dissipates_the_tanks_shortfall(kind):
    """Short of its reserve, the tank's correction is ``Fx -= beta zeta / gain`` and
    ``Fq -= beta Mq q'`` with the ``beta`` whose damping over one sample dissipates the
    shortfall; with its reserve held, the outputs are the hold's."""
    dt = 1e-3
    u = (jnp.array([0.3, -0.2]), jnp.array([0.02, -0.01]), jnp.zeros(2))
    obs = _obs([1e-3, -2e-3], [0.4, -0.3])
    c = passivation.initial(u)._replace(started=jnp.ones((), bool), T=jnp.asarray(-2e-4),
                                        k=jnp.asarray(1e3))

    def supply():  # a port delivering nothing: the tank keeps what it had
        return jnp.asarray(0.0), lambda rate: jnp.asarray(0.0)

    held, nxt = teleop._passivate(u, obs, c, kind, dt, supply, lambda v: None)
    base = passivation.hold(u, c, passivation.uses_midpoint(kind))
    Mqd = obs["Mq"] @ obs["qd"]
    room = jnp.sum(obs["weight"] * obs["zeta"]**2) + obs["rho"] * obs["qd"] @ Mqd
    beta = (passivation.reserve(kind) - float(nxt.T)) / (dt * room)
    assert 0 < beta * dt < passivation.BETA_DT  # the shortfall fits one sample
    np.testing.assert_allclose(held[0], base[0] - beta * Mqd, rtol=1e-12)
    np.testing.assert_allclose(held[1], base[1] - beta * obs["zeta"] / obs["gain"], rtol=1e-12)
    np.testing.assert_allclose(beta * dt * room, passivation.reserve(kind) - nxt.T, rtol=1e-12)
    full = c._replace(T=jnp.asarray(1.0))
    held, _ = teleop._passivate(u, obs, full, kind, dt, supply, lambda v: None)
    for a, b in zip(held, base):
        np.testing.assert_array_equal(a, b)


def test_the_tank_stands_down_on_books_too_noisy_to_act_on():
    """Books whose noise puts the reserve above ``NOISY`` (a rig's differentiated encoders)
    and books not yet measured (the first ``NOISE_SAMPLES``) leave the law's outputs as the
    plain hold gives them: no midpoint extrapolation, no correction; the reserve follows
    the noise."""
    dt = 1e-3
    u = (jnp.array([0.3, -0.2]), jnp.array([0.02, -0.01]), jnp.zeros(2))
    prev = (jnp.array([0.1, 0.0]), jnp.array([0.0, 0.0]), jnp.zeros(2))
    obs = _obs([1e-3, -2e-3], [0.4, -0.3])
    base = passivation.initial(u)._replace(started=jnp.ones((), bool), T=jnp.asarray(-2e-4),
                                           u=prev)

    def supply():
        return jnp.asarray(0.0), lambda rate: jnp.asarray(0.0)

    noisy = (NOISY_RMS := 2 * passivation.NOISY / passivation.NOISE_K) ** 2
    for c in (base._replace(k=jnp.asarray(1e3), noise=jnp.asarray(noisy)),
              base._replace(k=jnp.asarray(3.0))):
        assert passivation.stands_down("tank", c)
        held, _ = teleop._passivate(u, obs, c, "tank", dt, supply, lambda v: None)
        for a, b in zip(held, u):
            np.testing.assert_array_equal(a, b)
    quiet = base._replace(k=jnp.asarray(1e3))
    assert not passivation.stands_down("tank", quiet)
    assert not passivation.stands_down("observer", base._replace(noise=jnp.asarray(noisy)))
    np.testing.assert_allclose(passivation.reserve("tank", noisy),
                               passivation.NOISE_K * NOISY_RMS)
    assert float(passivation.reserve("tank", 0.0)) == passivation.RESERVE


@pytest.mark.slow  # two sampled locked2 loops of 6 s compiled
def test_the_tank_makes_the_2nd_order_law_passive_where_the_plain_hold_is_not():
    """Over one digging cycle at rho = 24 the thesis's plain hold lets the design storage
    W_locked + V rise above its supply (5.10); the tank keeps it within, its energy never
    negative, coordination intact, the physical ledger closed to roundoff and the design's
    books (H + T against the exact supply) closed to the observer's quadrature error."""
    out = {}
    for pas in (None, "tank"):
        c = teleop.Controller(kind="locked2", passivation=pas)
        s = teleop.make_setup(c, rho=24.0)
        tr = compiler.jit(lambda s, c=c: teleop.simulate(c, s, 6.0))(s)
        L = ledger.energy_ledger(tr, c, s)
        rec = ledger.record(tr, c, s, "default", L)
        margin = np.asarray(rec.supply - (rec.storage - rec.storage[0]))
        E = float(jnp.max(jnp.abs(teleop.coordination_error(tr, s))))
        out[pas] = (margin, E, tr, L)
    assert out[None][0].min() < -1e-2  # the finding: -0.08 J over the cycle
    margin, E, tr, L = out["tank"]
    assert margin.min() > -1e-6, margin.min()
    assert float(jnp.min(tr.log["tank"])) >= 0.0
    assert E < 2.0 * out[None][1] + 2.5e-5  # coordination survives (m)
    assert float(jnp.max(jnp.abs(L["residual"]["teleoperator"]))) < 1e-8
    assert float(jnp.max(jnp.abs(L["passivation"]["design_residual"]))) < 1e-4


@pytest.mark.slow  # a verdict of the tank-passivated kinematic loop
def test_cli_verify_names_the_implementation(capsys):
    rc = cli.main(["verify", "--controller", "kinematic", "--rho", "12", "--duration", "0.3",
                   "--json", "--quiet"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["verdict"] == "passive"
    assert out["implementation"] == "sampled+tank" and out["passivation"] == "tank"
    rc = cli.main(["verify", "--controller", "kinematic", "--rho", "12", "--duration", "0.3",
                   "--passivation", "none", "--json", "--quiet"])
    assert json.loads(capsys.readouterr().out)["implementation"] == "sampled"


def test_cli_refuses_a_passivation_of_the_continuous_law(capsys):
    rc = cli.main(["verify", "--controller", "locked2", "--continuous", "--passivation",
                   "tank"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--passivation tank" in err and "\n" not in err, err
