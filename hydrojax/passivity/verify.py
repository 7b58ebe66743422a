"""Closed-loop verification end to end: simulate (batched over ρ in one vmap) at the base
and a refined step, build each run's ``Record`` and energy ledger, and return a verdict per
member (``hydrojax verify``)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax import teleop
from hydrojax.numerics import compiler, integrate, paths
from hydrojax.numerics.solvers import RK4
from hydrojax.passivity import ledger, verdict


def _with_rho(setup, rho):
    return paths.put(setup, "gains.rho", rho)


def member(controller, setup, duration, *, substeps=integrate.SUBSTEPS, E0=(0.0, 0.0),
           supply="default", layout="array", dt=integrate.SAMPLE_DT):
    """One closed-loop run for the verdict (jittable, vmappable): ``(trajectory, Record,
    ledger residual)``, the residual being the teleoperator's energy-ledger closure (J).
    ``layout``: as ``teleop.simulate`` ("soa" when batched: sweeps); ``dt`` the sample
    period of a sampled law."""
    tr = teleop.simulate(controller, setup, duration, dt=dt, E0=E0, layout=layout,
                         solver=RK4(substeps))
    L = ledger.energy_ledger(tr, controller, setup)
    res = jnp.max(jnp.abs(L["residual"]["teleoperator"]))
    return tr, ledger.record(tr, controller, setup, supply, L), res


def judge(records, i, *, steps, refine=2, eps=None, witness=None):
    """The verdict on member ``i`` of batched records: ``records(level, e)`` returns the
    batch's ``Record`` at step level ``level`` (0: base, 1: step / refine)."""
    def run(level, e):
        return jax.tree_util.tree_map(lambda a: a[i], records(level, e))

    return verdict.assess(run, steps=steps, refine=refine, eps=eps, witness=witness)


def closed_loop(controller, setup, rhos, duration, *, substeps=integrate.SUBSTEPS, refine=2,
                supply="default", E0=(0.0, 0.0), eps=None, family=None):
    """Verdicts for the closed loop at each ρ in ``rhos`` (one vmapped simulation per step
    level).

    Args:
        controller: the law (``teleop.Controller``), as ``teleop.simulate`` runs it.
        setup: the setup whose ``gains.rho`` each ρ replaces.
        rhos: the power scalings (W/W), a number or a 1-D sequence.
        duration: the verdict's horizon (s).
        substeps: RK4 sub-steps per sample of the coarse run; the refined run has
            ``substeps * refine``.
        refine: the step refinement of the error budget.
        supply: ``"default"`` ((3.25)/(5.10)) or ``"2port"`` ((5.26)).
        E0: the initial coordination error (m).
        eps, family: ``family(setup, eps) -> setup`` with ``eps`` (largest first) gives
            the parameter a nearly-passive deficit should shrink with (e.g. the model
            error).

    Returns:
        ``(verdicts, ledgers)``: one ``Verdict`` and one ledger summary (a dict) per ρ.

    Raises:
        ValueError: ``eps`` without ``family``.
    """
    rhos = jnp.asarray(rhos, dtype=float).reshape(-1)
    if family is None and eps is not None:
        raise ValueError("closed_loop: eps: given without a family(setup, eps) function")
    cache = {}

    def batch(level, e):
        key = (level, e)
        if key not in cache:
            base = setup if e is None else family(setup, e)

            def one(rho):
                tr, rec, res = member(controller, _with_rho(base, rho), duration,
                                      substeps=substeps * refine**level, E0=E0,
                                      supply=supply)
                return rec, res, tr.finite

            cache[key] = compiler.jit(jax.vmap(one))(rhos)
        return cache[key]

    steps = int(round(duration / integrate.SAMPLE_DT)) * substeps
    e0 = None if eps is None else eps[0]
    out, summaries = [], []
    for i in range(rhos.shape[0]):
        rec0, res0, fin0 = batch(0, e0)
        if not bool(fin0[i]):
            raise ValueError(f"closed_loop: the simulation at rho = {float(rhos[i])} is not "
                             "finite; shorten the step or check the parameters")
        v = judge(lambda level, e: batch(level, e)[0], i, steps=steps, refine=refine,
                  eps=eps, witness={"controller": dataclasses.asdict(controller),
                                    "rho": float(rhos[i]), "duration": float(duration),
                                    "substeps": int(substeps), "E0": list(map(float, E0))})
        out.append(v)
        summaries.append({"rho": float(rhos[i]), "ledger_residual": float(res0[i]),
                          "supply_integral_min": float(np.min(np.asarray(rec0.supply[i]))),
                          "initial_storage": float(rec0.storage[i][0])})
    return out, summaries


def joystick(rhos, duration, *, dt=integrate.SAMPLE_DT, substeps=integrate.SUBSTEPS,
             refine=2, operator=None):
    """Verdicts for the master joystick (3.1)–(3.2) as the operator's port sees it —
    storage ``ρ ½q̇ᵀMq q̇``, supply ``ρq̇ᵀTq`` (Fq = 0) — driven by the operator impedance
    on the digging reference, batched over ρ. The joystick is lossless, so at a coarse
    ``dt`` the integrator's energy error is all the deficit there is (``numerical-leak``)."""
    from hydrojax.plant import environment
    from hydrojax.plant.models import joystick as js
    from hydrojax.plant.params import default_params

    p = default_params().joystick
    op = operator or environment.Operator()
    rhos = jnp.asarray(rhos, dtype=float).reshape(-1)
    n = int(round(duration / dt))

    def field(t, y, _, args):
        q, qd = y[:2], y[2:4]
        Tq = environment.operator_torque(q, qd, t, op)
        qdd = js.acceleration(q, qd, jnp.zeros(2), Tq, p)
        return jnp.concatenate([qd, qdd, (qd @ Tq)[None]])

    q0, _ = environment.reference(jnp.asarray(0.0), op)
    y0 = jnp.concatenate([q0, jnp.zeros(2), jnp.zeros(1)])
    cache = {}

    def batch(level):
        if level not in cache:
            tr = compiler.jit(lambda: integrate.simulate(field, y0, None, None, dt=dt, n_steps=n,
                                                         solver=RK4(substeps * refine ** level)))()
            W1 = jax.vmap(lambda y: js.storage(y[:2], y[2:4], p))(tr.y)
            # the rho-weighted port: one simulation serves every rho
            cache[level] = jax.vmap(lambda r: ledger.Record(tr.t, r * tr.y[:, 4], r * W1))(rhos)
        return cache[level]

    return [judge(lambda level, e: batch(level), i, steps=n * substeps, refine=refine,
                  witness={"target": "joystick", "rho": float(rhos[i]), "dt": dt,
                           "substeps": substeps})
            for i in range(rhos.shape[0])]
