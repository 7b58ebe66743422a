"""Passivity of the chapter-6 cascades (``hydrojax.controllers.cascade``): a run as a
``Record`` w.r.t. (6.13) (storage W_L + V) or the locked supply (storage W_L), and its
verdict at two step sizes (``verdict.assess``)."""

import functools

import jax

from hydrojax.passivity.ledger import Record
from hydrojax.passivity.verdict import assess


def record(ctl, traj, args, supply="teleop"):
    """A run of ``ctl`` as a passivity ``Record``: supply 'teleop' ((6.13), storage W_L + V) or
    'locked' (e⊥ᵀ(T1 + T2), storage W_L)."""
    if supply not in ("teleop", "locked"):
        raise ValueError(f"passivity.cascade.record: supply: expected 'teleop' or 'locked', got "
                         f"{supply!r}")
    st = jax.vmap(lambda t, X: ctl.storage(t, X, args))(traj.t, traj.y)
    if supply == "teleop":
        return Record(traj.t, traj.y.ledger[:, 0], st["total"])
    return Record(traj.t, traj.y.ledger[:, 1], st["locked"])

def verify(ctl, args, state0, n_steps, *, dt=1e-2, substeps=2, refine=2,
           supply="teleop"):
    """``verdict.assess`` of the closed loop of ``ctl`` (a ``controllers.cascade.Cascade``)
    from ``state0`` over ``n_steps`` samples, at the base step and at step/refine."""
    if supply not in ("teleop", "locked"):
        raise ValueError(f"passivity.cascade.verify: supply: expected 'teleop' or 'locked', got "
                         f"{supply!r}")
    fn = _records_jit(ctl, int(n_steps), float(dt))

    def run(level, eps):
        return fn(args, state0, substeps * refine**level)[supply]

    return assess(run, steps=n_steps * substeps, refine=refine)


@functools.lru_cache(maxsize=64)
def _records_jit(ctl, n_steps, dt):
    """One compiled run -> both Records, per (controller, horizon, step); the matrices
    travel in ``args``, so one program serves every parameter set of a structure."""

    def fn(args, state0, substeps):
        tr = ctl.simulate(args, state0, n_steps, dt=dt, substeps=substeps)
        return {k: record(ctl, tr, args, k) for k in ("teleop", "locked")}

    return jax.jit(fn, static_argnums=2)
