"""Fixed-step classical RK4 with sub-steps, in ``jax.lax.scan``, logged at the sample rate.

``simulate(field, y0, args, inputs, dt=1e-3, substeps=...)`` integrates
``dy/dt = field(t, y, u_k, args)`` where ``u_k`` is sample k of ``inputs`` held constant
over ``[t_k, t_k + dt)`` (a zero-order hold, as the thesis's 1 kHz xPC loop applies its
commands), with ``substeps`` RK4 steps of ``dt / substeps`` per sample. States, inputs and
args are arbitrary pytrees. The result is jittable, vmappable, and differentiable in
forward and reverse mode.

Memory and speed of reverse mode. A scan's backward pass stores every step's residuals.
With ``checkpoint=True`` (default) each sample is wrapped in ``jax.checkpoint`` and so is
each RK4 sub-step inside it: the backward pass stores one state per sample, recomputes the
sample's sub-steps storing one state per sub-step, and differentiates each RK4 step as
straight-line code — a 30 s, 1 kHz trajectory needs O(30000 x state) memory (measured in
the tests with XLA's memory analysis). Checkpointing the sub-steps too is also what makes
it fast: without it the inner loop's backward pass stacks every intermediate of 40 field
evaluations into per-sub-step buffers, ~3x slower (``experiments/benchmarks.py``, grad).
``checkpoint="substep"`` checkpoints only the sub-steps (O(30000 x substeps x state)
memory, a further ~1.4x faster); ``checkpoint=False`` stores everything.
``checkpoint="adjoint"`` replaces the scan's reverse mode by the discrete adjoint computed
across time (``hydrojax/adjoint.py``: the same gradient to rounding, ~5x faster than
``True`` on the 30 s slave, O(samples x state) memory; reverse mode only, so not for
``jacfwd`` and the Levenberg-Marquardt fits).

Code size. ``rk4_step(stage_loop=True)`` evaluates the field once inside a four-stage
loop instead of four inlined copies (the same arithmetic): XLA CPU executes one small
compiled step faster than four large ones for the big closed-loop field, while small
fields, batched structure-of-arrays runs and reverse mode are faster inlined — so it is
an option, and ``teleop.simulate``'s array layout is its user.

Stiffness. With hose-sized volumes the hydraulic-mechanical modes sit at a few hundred
Hz (``hydrojax info``); RK4 is stable for ``|lambda| h < 2.78``, so the 1 kHz sample
needs sub-steps; the default ``SUBSTEPS`` keeps ``|lambda| h`` near 0.4 for the fastest
default mode, and ``tests/test_integrate.py`` measures the convergence.
"""

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from hydrojax import adjoint, runtime
from hydrojax.rk4 import (  # noqa: F401  (the scheme, re-exported: integrate.rk4_step ...)
    RK4_A,
    RK4_B,
    advance,
    floating,
    rk4_stages,
    rk4_step,
    sample_loop,
    tie,
)

SAMPLE_DT = 1e-3  # s, the thesis's 1 kHz loop
SUBSTEPS = 10


class Trajectory(NamedTuple):
    t: jax.Array  # (n + 1,) sample times
    y: Any  # state pytree, leaves with leading axis n + 1 (y[0] = y0)
    finite: jax.Array  # bool: every logged state finite


def check_checkpoint(checkpoint, where="simulate", adjoint=False):
    allowed = (True, False, "substep") + (("adjoint",) if adjoint else ())
    if checkpoint not in allowed:
        names = ", ".join(repr(a) for a in allowed)
        raise ValueError(f"{where}: checkpoint: expected one of {names}, got {checkpoint!r}")
    return checkpoint is not False, checkpoint is True  # (sub-steps, samples)


def _n_samples(inputs, n_steps):
    leaves = jax.tree_util.tree_leaves(inputs)
    if not leaves:
        if n_steps is None:
            raise ValueError("simulate: n_steps is required when inputs is None")
        return int(n_steps)
    lengths = {int(jnp.shape(leaf)[0]) if jnp.ndim(leaf) else -1 for leaf in leaves}
    if len(lengths) != 1 or -1 in lengths:
        raise ValueError(
            "simulate: inputs: expected every leaf to have the same leading (sample) axis, "
            f"got leading lengths {sorted(lengths)}")
    n = lengths.pop()
    if n_steps is not None and int(n_steps) != n:
        raise ValueError(f"simulate: n_steps={n_steps} but inputs have {n} samples")
    return n


def simulate(field: Callable, y0, args=None, inputs=None, *, dt: float = SAMPLE_DT,
             substeps: int = SUBSTEPS, n_steps: int | None = None, t0: float = 0.0,
             checkpoint: bool | str = True, control: Callable | None = None) -> Trajectory:
    """Integrate ``field(t, y, u, args)`` from y0 over len(inputs) samples of length dt
    (``checkpoint``: True, "substep", False or "adjoint", the module docstring).
    ``control(k, t, y, u_k, c, args) -> (u, c)``: a sampled-data controller whose output,
    computed from the state at each sample instant, is the ``u`` held over the sample (its
    ``c`` is None here: ``rk4.sample_loop`` carries controller states)."""
    runtime.require_x64("hydrojax.integrate.simulate")
    check_step(dt, substeps)
    ck_sub, ck_sample = check_checkpoint(checkpoint, adjoint=True)
    n = _n_samples(inputs, n_steps)
    if checkpoint == "adjoint":
        ys = adjoint.trajectory(field, y0, args, inputs,
                                adjoint.Config(n, float(dt), substeps, float(t0)), control)
    else:
        ys = sample_loop(field, y0, args, inputs, n, dt, substeps, t0, ck_sub, ck_sample,
                         control=control)
    ys = stack_with_initial(y0, ys)
    return Trajectory(t0 + dt * jnp.arange(n + 1), ys, all_finite(ys))


def check_step(dt, substeps, where="simulate"):
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"{where}: substeps: expected an integer >= 1, got {substeps!r}")
    if not dt > 0:
        raise ValueError(f"{where}: dt: expected a positive sample period (s), got {dt!r}")


def stack_with_initial(y0, ys):
    """Prepend y0 to a scan's stacked outputs."""
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], b]), y0, ys)


def all_finite(tree):
    return jnp.all(jnp.array([jnp.all(jnp.isfinite(leaf))
                              for leaf in jax.tree_util.tree_leaves(tree)]))


class SimulationError(ValueError):
    """A simulation produced non-finite values."""


def check_finite(traj: Trajectory, names=None) -> Trajectory:
    """Raise ``SimulationError`` naming the first non-finite sample and state field."""
    if bool(traj.finite):
        return traj
    leaves, _ = jax.tree_util.tree_flatten(traj.y)
    names = names or getattr(traj.y, "_fields", None) or [f"leaf{i}" for i in range(len(leaves))]
    first = None
    for name, leaf in zip(names, leaves):
        bad = ~jnp.isfinite(jnp.reshape(leaf, (leaf.shape[0], -1))).all(axis=1)
        if bool(bad.any()):
            k = int(jnp.argmax(bad))
            if first is None or k < first[0]:
                first = (k, name)
    k, name = first
    raise SimulationError(
        f"simulation became non-finite at sample {k} (t = {float(traj.t[k]):.6g} s) in state "
        f"field '{name}'; reduce dt or increase substeps, or check the parameters")
