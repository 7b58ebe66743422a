"""Pointwise passivity certificate: the maximum of ``dW/dt − s`` over vmapped random
(state, input) samples, with its argmax, for a subsystem or the closed loop.

``dW/dt`` is the exact derivative of the storage along the model's vector field
(``jax.jvp``), so the certificate has no integration error: a positive maximum beyond
roundoff (``EPS ×`` the sampled power scale) is a counterexample to the dissipation
inequality at that (state, input), returned as the witness. Targets (``TARGETS``):

* ``joystick`` — (3.1)–(3.2), supply ``q̇ᵀ(Fq + Tq)``;
* ``valve`` — passified (3.17), storage ``½(KQ/Γ)xv²``, supply (3.13);
* ``valve-unpassified`` — (3.16) with ``Fx = Ω12 U``: not passive;
* ``actuator`` — (3.18)/(3.20) with the plant's fluid (entrained air: pressures sampled
  down to the cavitation pressure), supply (3.19);
* ``backhoe`` — (3.23), kinetic + gravitational storage, supply (3.24);
* ``slave`` — valve + actuator + backhoe, supply ``(KQ/Γ)Fxᵀxv − ẋᵀFe``;
* ``closed-loop`` — the kinematic controller's closed loop (ch. 4) with external Tq, Fe:
  storage ``W_tele + W_flywheel``, supply (3.25);
* ``closed-loop-locked4`` / ``closed-loop-locked2`` — the continuous-time locked-system
  loops (perfect model): storage ``W_locked + V`` (5.23)/(5.36) + (5.25), supply (5.10).
  Theorem 2's ``Ω4 ≤ 0`` makes the 4th-order loop passive pointwise; the 2nd-order loop is
  not — (5.37) leaves ``q̇LᵀΨ⁻ᵀz1``, bounded only once integrated (theorem 4).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax import teleop
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler
from hydrojax.passivity import ledger
from hydrojax.plant.models import actuator, backhoe, joystick, slave, valve
from hydrojax.plant.params import default_params

TARGETS = ("joystick", "valve", "valve-unpassified", "actuator", "backhoe", "slave",
           "closed-loop", "closed-loop-locked4", "closed-loop-locked2")
EPS = float(np.finfo(np.float64).eps)


def _u(key, shape, lo, hi):
    return jax.random.uniform(key, shape, minval=lo, maxval=hi)


def _pressure(key, p):
    """Gauge chamber pressures (2,) (Pa) from cavitation to the supply: uniform over that
    range, and for a fluid with entrained air, half of them within ``1e-8..0.1`` of the
    pressure above cavitation at gauge 0 (log-uniform), where its storage is steepest."""
    a = p.actuator
    Ps = float(np.max(p.valve.Ps))
    floor = float(a.p_cav - a.p_atm)
    k1, k2, k3 = jax.random.split(key, 3)
    P = _u(k1, (2,), floor, Ps)
    if np.any(np.asarray(a.air) > 0):
        near = floor - floor * 10.0 ** _u(k2, (2,), -8.0, -1.0)
        P = jnp.where(jax.random.bernoulli(k3, 0.5, (2,)), near, P)
    return P


def _slave_state(k, p):
    ks = jax.random.split(k, 5)
    return slave.SlaveState(_u(ks[0], (2,), 0.0, 8 * INCH), _u(ks[1], (2,), -0.2, 0.2),
                            _pressure(ks[2], p), _pressure(ks[3], p),
                            _u(ks[4], (2,), -1.0, 1.0))


def _excess_fn(target, p):
    """(sample(key) -> sample, excess(sample) -> (dW/dt - s, |power| scale))."""
    v, a, sm = p.valve, p.actuator, p.smoothing
    if target == "joystick":
        def sample(k):
            ks = jax.random.split(k, 3)
            return (_u(ks[0], (2,), 0.0, 1.5), _u(ks[1], (2,), -2, 2), _u(ks[2], (2,), -5, 5))

        def excess(z):
            q, qd, F = z
            qdd = joystick.acceleration(q, qd, F, jnp.zeros(2), p.joystick)
            dW = jax.jvp(lambda q, qd: joystick.storage(q, qd, p.joystick), (q, qd),
                         (qd, qdd))[1]
            s = joystick.supply(qd, F, jnp.zeros(2))
            return dW - s, jnp.abs(s)
    elif target in ("valve", "valve-unpassified"):
        passified = target == "valve"

        def sample(k):
            ks = jax.random.split(k, 4)
            Ps = float(np.max(v.Ps))
            return (_u(ks[0], (2,), -1.0, 1.0), _u(ks[1], (2,), -300.0, 300.0),
                    _u(ks[2], (2,), 0.0, Ps), _u(ks[3], (2,), 0.0, Ps))

        def excess(z):
            xv, cmd, P1, P2 = z  # cmd: Fx (passified) or Omega12 U (unpassified), V/s
            FL = actuator.load_force(P1, P2, a)
            Q1, Q2 = valve.flows(xv, FL, v, a, sm)
            rate = (valve.spool_rate(xv, cmd, FL, v) if passified
                    else valve.spool_rate_unpassified(xv, cmd / v.Omega12, v))
            dW = jax.jvp(lambda x: valve.storage(x, v), (xv,), (rate,))[1]
            s = valve.supply(xv, cmd, P1, Q1, P2, Q2, v)
            return dW - s, jnp.abs(s) + jnp.sum(jnp.abs(P1 * Q1) + jnp.abs(P2 * Q2))
    elif target == "actuator":
        def sample(k):
            ks = jax.random.split(k, 5)
            return (_pressure(ks[0], p), _pressure(ks[1], p),
                    _u(ks[2], (2,), -1e-4, 1e-4), _u(ks[3], (2,), -1e-4, 1e-4),
                    _u(ks[4], (2,), -0.2, 0.2))

        def excess(z):
            P1, P2, Q1, Q2, xd = z
            dP1, dP2 = actuator.pressure_rates(P1, P2, Q1, Q2, xd, a)
            dW = jax.jvp(lambda P1, P2: actuator.storage(P1, P2, a), (P1, P2), (dP1, dP2))[1]
            s = actuator.supply(P1, Q1, P2, Q2, actuator.load_force(P1, P2, a), xd)
            return dW - s, jnp.sum(jnp.abs(P1 * Q1) + jnp.abs(P2 * Q2))
    elif target == "backhoe":
        def sample(k):
            ks = jax.random.split(k, 4)
            return (_u(ks[0], (2,), 0.0, 8 * INCH), _u(ks[1], (2,), -0.2, 0.2),
                    _u(ks[2], (2,), -2e3, 2e3), _u(ks[3], (2,), -2e3, 2e3))

        def excess(z):
            x, xd, FL, Fe = z
            xdd = backhoe.acceleration(x, xd, FL, Fe, p.backhoe, sm)
            dW = jax.jvp(lambda x, xd: backhoe.storage(x, xd, p.backhoe), (x, xd),
                         (xd, xdd))[1]
            s = backhoe.supply(xd, FL, Fe)
            return dW - s, jnp.abs(xd) @ (jnp.abs(FL) + jnp.abs(Fe))
    elif target == "slave":
        def sample(k):
            ks = jax.random.split(k, 3)
            return (_slave_state(ks[0], p), _u(ks[1], (2,), -300.0, 300.0),
                    _u(ks[2], (2,), -2e3, 2e3))

        def excess(z):
            st, Fx, Fe = z
            rate = slave.vector_field(st, Fx, Fe, p)
            dW = jax.jvp(lambda y: slave.storage(y, p), (st,), (rate,))[1]
            s = slave.supply(st, Fx, Fe, p)
            return dW - s, jnp.abs(s) + slave.dissipation(st, p)
    elif target == "closed-loop":
        return _closed_loop_fn(p)
    else:
        return _closed_loop_fn(p, target.removeprefix("closed-loop-"))
    return sample, excess


def _closed_loop_fn(p, kind="kinematic"):
    c = teleop.Controller(kind=kind, sampled=False)
    base = teleop.make_setup(c, params=p)
    a = float(base.gains.alpha)

    def sample(k):
        ks = jax.random.split(k, 6)
        st = _slave_state(ks[0], p)
        q = _u(ks[1], (2,), 0.3, 1.2)
        st = st._replace(x=a * q + _u(ks[2], (2,), -0.5 * INCH, 0.5 * INCH))
        fly = _u(ks[3], (2,), 0.5, 30.0)
        X = teleop.TeleopState(q, _u(ks[4], (2,), -1.0, 1.0), st, fly,
                               jnp.zeros(len(teleop.LEDGER)), jnp.zeros(2))
        kk = jax.random.split(ks[5])
        return X, _u(kk[0], (2,), -3.0, 3.0), _u(kk[1], (2,), -2e3, 2e3)

    def excess(z):
        X, Tq, Fe = z
        setup = dataclasses.replace(base, scenario=teleop.ports_scenario(Tq, Fe))
        t = jnp.asarray(0.0)
        rate = teleop.field(t, X, None, (c, setup))

        if kind == "kinematic":
            def W(Y):
                return teleop.storage(Y, setup)
            s = setup.gains.rho * X.qd @ Tq - X.slave.xd @ Fe
        else:
            def W(Y):
                return sum(ledger.locked_storages(Y, t, c, setup).values())
            s = rate.ledger[teleop.LEDGER.index("locked_supply")]
        dW = jax.jvp(W, (X,), (rate,))[1]
        return dW - s, jnp.abs(s) + jnp.sum(jnp.abs(rate.ledger[:3]))
    return sample, excess


def certificate(target, key=None, n=2048, params=None):
    """``max dW/dt − s`` over ``n`` random samples of ``target`` (``TARGETS``) and its
    argmax. Returns a dict: ``max_excess`` (W), ``tolerance`` (W, roundoff: EPS × 64 ×
    the largest sampled power), ``passive`` (max_excess <= tolerance), ``witness`` (the
    argmax sample, as lists) and ``n``."""
    if target not in TARGETS:
        raise ValueError(f"certificate: target: expected one of {TARGETS}, got {target!r}")
    if not (isinstance(n, int) and n > 0):
        raise ValueError(f"certificate: n: expected a positive integer, got {n!r}")
    p = params or default_params()
    key = jax.random.PRNGKey(0) if key is None else key
    sample, excess = _excess_fn(target, p)
    z = jax.vmap(sample)(jax.random.split(key, n))
    ex, scale = compiler.jit(jax.vmap(excess), batched=True)(z)
    ex, scale = np.asarray(ex), np.asarray(scale)
    i = int(np.argmax(ex))
    tol = 64 * EPS * float(np.max(scale))
    wit = jax.tree_util.tree_map(lambda a: np.asarray(a[i]).tolist(), z)
    return {"target": target, "max_excess": float(ex[i]), "tolerance": tol,
            "passive": bool(ex[i] <= tol), "witness": wit, "n": n}

