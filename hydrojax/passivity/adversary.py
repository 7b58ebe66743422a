"""The adversary: bounded, band-limited input histories and initial states, optimised with
optax to minimise the passivity objective; returns the worst value and a replayable witness.

Inputs are sums of ``n_freq`` cosines and sines on ``f_k = k f_max / n_freq`` (k = 1..K)
plus a bias, with coefficients normalised so that ``Σ|c| ≤ 1``: every history stays inside
its bound whatever the optimiser does. Objectives (J, < 0 is a violation):

* ``"extraction"`` — ``min_t ∫₀ᵗ s dτ + c²`` with ``c² = W(0)``: energy taken out beyond
  the initial storage ((2.2));
* ``"dissipation"`` — ``min_t [∫₀ᵗ s dτ − (W(t) − W(0))]``: the dissipation inequality
  (needed where ``W(0)`` is large, e.g. the kinematic controller's charged flywheel).

The objective is the plain minimum over samples; at a passive run it sits at t = 0 with no
gradient, which is why the search starts from the best of several random draws.

A violation is claimed only if the best witness, replayed at a refined step, stays below
``−(integration error + roundoff)`` (the integration error from the two replays).

Targets: ``valve`` / ``valve-unpassified`` (the first-order valve (3.16)/(3.17) driven by a
command and the chamber pressures, supply (3.13)), or a closed loop ``(controller, setup)``
driven by ``environment.Forcing`` on the operator and environment ports and by the
initial coordination error, with ``passivity.ledger.record``'s storage and supply.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from hydrojax import teleop
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler, integrate, paths
from hydrojax.numerics.solvers import RK4
from hydrojax.passivity import ledger
from hydrojax.plant import environment
from hydrojax.plant.models import actuator
from hydrojax.plant.models import valve as vm
from hydrojax.plant.params import default_params

EPS = float(np.finfo(np.float64).eps)
OBJECTIVES = ("extraction", "dissipation")


def _normalise(raw):
    """Coefficients with ``Σ|c| ≤ 1`` along the first axes (per channel)."""
    mass = jnp.sum(jnp.abs(raw), axis=tuple(range(raw.ndim - 1)))
    return raw / jnp.maximum(1.0, mass)


def _series(c, omega, t):
    """c: (1 + 2K, channels) = [bias, cos_1..K, sin_1..K]."""
    wt = omega * t
    basis = jnp.concatenate([jnp.ones(1), jnp.cos(wt), jnp.sin(wt)])
    return basis @ c


def _objective(t, S, W, kind):
    if kind == "extraction":
        return jnp.min(S) + W[0]
    return jnp.min(S - (W - W[0]))


# --- valve block -------------------------------------------------------------------------


def _valve_run(theta, cfg, substeps, p):
    v, a, sm = p.valve, p.actuator, p.smoothing
    omega = 2 * jnp.pi * cfg["f_max"] * jnp.arange(1, cfg["n_freq"] + 1) / cfg["n_freq"]
    c = _normalise(theta["coef"])  # channels: cmd (2), P1 (2), P2 (2)
    Ps = v.Ps
    xv0 = jnp.tanh(theta["x0"])
    passified = cfg["target"] == "valve"

    def inputs(t):
        u = _series(c, omega, t)
        return cfg["bound"] * u[:2], 0.5 * Ps * (1 + u[2:4]), 0.5 * Ps * (1 + u[4:6])

    def field(t, y, _, args):
        xv = y[:2]
        cmd, P1, P2 = inputs(t)
        FL = actuator.load_force(P1, P2, a)
        Q1, Q2 = vm.flows(xv, FL, v, a, sm)
        rate = (vm.spool_rate(xv, cmd, FL, v) if passified
                else vm.spool_rate_unpassified(xv, cmd / v.Omega12, v))
        s = vm.supply(xv, cmd, P1, Q1, P2, Q2, v)
        return jnp.concatenate([rate, s[None]])

    y0 = jnp.concatenate([xv0, jnp.zeros(1)])
    n = int(round(cfg["duration"] / integrate.SAMPLE_DT))
    tr = integrate.simulate(field, y0, None, None, n_steps=n, solver=RK4(substeps))
    xv = tr.y[:, :2]
    W = 0.5 * jnp.sum(v.KQ / v.Gamma * xv**2, axis=1)
    return tr.t, tr.y[:, 2], W, n * substeps


# --- closed loop ----------------------------------------------------------------------------


def _loop_run(theta, cfg, substeps, controller, setup):
    omega = 2 * jnp.pi * cfg["f_max"] * jnp.arange(1, cfg["n_freq"] + 1) / cfg["n_freq"]
    c = _normalise(theta["coef"])  # channels: Tq (2), Fe (2)
    K = cfg["n_freq"]
    bT, bF = cfg["bound"]
    f = environment.Forcing(omega, bT * c[1:K + 1, :2], bT * c[K + 1:, :2],
                            bF * c[1:K + 1, 2:], bF * c[K + 1:, 2:], bT * c[0, :2],
                            bF * c[0, 2:])
    s = paths.put(setup, "scenario.forcing", f)
    E0 = cfg["E0_max"] * jnp.tanh(theta["x0"])
    tr = teleop.simulate(controller, s, cfg["duration"], E0=E0, solver=RK4(substeps))
    r = ledger.record(tr, controller, s)
    n = int(round(cfg["duration"] / integrate.SAMPLE_DT))
    return r.t, r.supply, r.storage, n * substeps


def _closed_loop_target(target):
    return isinstance(target, tuple) and len(target) == 2


def _runner(target, cfg, params=None):
    if _closed_loop_target(target):
        controller, setup = target
        return lambda th, sub: _loop_run(th, cfg, sub, controller, setup)
    if target not in ("valve", "valve-unpassified"):
        raise ValueError("adversary: target: expected 'valve', 'valve-unpassified' or a "
                         f"(Controller, Setup) pair, got {target!r}")
    p = params or default_params()
    return lambda th, sub: _valve_run(th, cfg, sub, p)


def adversary(target, *, seed=0, steps=40, restarts=8, lr=0.2, n_freq=6, f_max=20.0,
              bound=None, duration=0.5, objective="extraction", E0_max=0.05 * INCH,
              substeps=None, progress=None, params=None):
    """Minimise the objective over bounded inputs (module docstring). ``bound``: the
    command bound (V/s) for the valve, ``(Tq bound (N m), Fe bound (N))`` for a closed
    loop. Returns a dict with ``worst`` (J), ``violation`` (bool), ``tolerance`` (J),
    ``history`` (objective per step) and ``witness`` (replay with ``replay``). ``params``:
    the plant of a valve target (default: ``default_params()``)."""
    if objective not in OBJECTIVES:
        raise ValueError(f"adversary: objective: expected one of {OBJECTIVES}, got "
                         f"{objective!r}")
    if not (isinstance(steps, int) and steps >= 0):
        raise ValueError(f"adversary: steps: expected a non-negative integer, got {steps!r}")
    loop = _closed_loop_target(target)
    if bound is None:
        bound = (2.0, 200.0) if loop else 300.0
    if substeps is None:
        substeps = integrate.SUBSTEPS
    cfg = dict(target="closed-loop" if loop else target, n_freq=int(n_freq),
               f_max=float(f_max), bound=bound, duration=float(duration),
               objective=objective, E0_max=float(E0_max), seed=int(seed),
               substeps=int(substeps))
    run = _runner(target, cfg, params)
    channels = 4 if loop else 6
    if not (isinstance(restarts, int) and restarts >= 1):
        raise ValueError(f"adversary: restarts: expected a positive integer, got {restarts!r}")
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    thetas = {"coef": jax.random.normal(k1, (restarts, 1 + 2 * n_freq, channels)),
              "x0": jax.random.normal(k2, (restarts, 2))}

    def J(th):
        t, S, W, _ = run(th, substeps)
        return _objective(t, S, W, objective)

    starts = np.asarray(compiler.jit(jax.vmap(J))(thetas))
    i0 = int(np.nanargmin(np.where(np.isfinite(starts), starts, np.inf)))
    theta = jax.tree_util.tree_map(lambda a: a[i0], thetas)

    vg = compiler.jit(jax.value_and_grad(J))
    opt = optax.adam(lr)
    state = opt.init(theta)
    best, best_theta, history = np.inf, theta, []
    t0 = time.perf_counter()
    for i in range(steps + 1):
        val, g = vg(theta)
        val = float(val)
        history.append(val)
        if np.isfinite(val) and val < best:
            best, best_theta = val, theta
        if progress:
            progress(i, val, best, time.perf_counter() - t0)
        if i == steps or not np.all([np.all(np.isfinite(x)) for x in jax.tree.leaves(g)]):
            break
        upd, state = opt.update(g, state, theta)
        theta = optax.apply_updates(theta, upd)
    witness = dict(cfg, theta=jax.tree_util.tree_map(lambda a: np.asarray(a).tolist(),
                                                     best_theta))
    check = _confirm(run, best_theta, cfg)
    return dict(worst=best, history=history, starts=starts.tolist(), witness=witness, **check)


def _confirm(run, theta, cfg):
    sub = cfg["substeps"]
    out = []
    for s in (sub, 2 * sub):
        t, S, W, n = compiler.jit(lambda th, s=s: run(th, s))(theta)
        out.append((float(_objective(t, S, W, cfg["objective"])),
                    float(jnp.max(jnp.abs(S)) + jnp.max(jnp.abs(W))), n))
    (j0, sc, n), (j1, _, _) = out
    tol = abs(j0 - j1) / 15.0 + 2 * n * EPS * sc
    return dict(refined=j1, tolerance=tol, violation=bool(j1 < -tol))


def replay(witness, target=None):
    """The objective of a witness, recomputed (``target``: the (Controller, Setup) pair for
    a closed-loop witness)."""
    cfg = {k: v for k, v in witness.items() if k != "theta"}
    if cfg["target"] == "closed-loop":
        if target is None:
            raise ValueError("replay: target: a closed-loop witness needs its "
                             "(Controller, Setup) pair")
        cfg["bound"] = tuple(cfg["bound"])
    run = _runner(target if cfg["target"] == "closed-loop" else cfg["target"], cfg)
    theta = jax.tree_util.tree_map(jnp.asarray, witness["theta"],
                                   is_leaf=lambda x: isinstance(x, list))
    t, S, W, _ = compiler.jit(lambda th: run(th, cfg["substeps"]))(theta)
    return float(_objective(t, S, W, cfg["objective"]))


def broken(setup):
    """A deliberately broken controller: the same setup with the valve's passifying
    pressure feedback ``Γ FL`` left out of the command (``ValveParams.feedback = 0``:
    the unpassified valve (3.16) driven by ``Ω12 U = Fx``)."""
    return paths.put(setup, "params.valve.feedback", 0.0)
