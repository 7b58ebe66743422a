"""Fixed-step classical RK4 with sub-steps, in ``jax.lax.scan``, logged at the sample rate.

``simulate(field, y0, args, inputs, dt=1e-3, solver=RK4(substeps))`` integrates
``dy/dt = field(t, y, u_k, args)`` where ``u_k`` is sample k of ``inputs`` held constant
over ``[t_k, t_k + dt)`` (a zero-order hold, as the thesis's 1 kHz xPC loop applies its
commands), with ``substeps`` RK4 steps of ``dt / substeps`` per sample. States, inputs and
args are arbitrary pytrees. The result is jittable, vmappable, and differentiable in
forward and reverse mode; ``adjoint=`` chooses how reverse mode runs
(``hydrojax.numerics.solvers``; their costs: ``docs/performance.md``, "Reverse mode").

Stiffness. With hose-sized volumes the hydraulic-mechanical modes sit at a few hundred
Hz (``hydrojax info``); RK4 is stable for ``|lambda| h < 2.78``, so the 1 kHz sample
needs sub-steps; the default ``SUBSTEPS`` keeps ``|lambda| h`` near 0.4 for the fastest
default mode, and ``tests/test_integrate.py`` measures the convergence.
"""

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from hydrojax.numerics import adjoint as adjoint_
from hydrojax.numerics import runtime, solvers
from hydrojax.numerics.rk4 import (  # noqa: F401  (the scheme, re-exported: integrate.rk4_step ...)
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
SUBSTEPS = solvers.SUBSTEPS


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A simulation's result, logged at the sample rate."""

    t: jax.Array  # (n + 1,) sample times (s)
    y: Any  # state pytree, leaves with leading axis n + 1 (y[0] = y0)
    finite: jax.Array  # bool: every logged state finite
    log: Any = None  # a sampled controller's own signals, leading axis n (None: none)


def checkpoint_flags(adjoint: solvers.Checkpointed) -> tuple[bool, bool]:
    """``(substeps, samples)``: which of ``rk4.sample_loop``'s loops ``adjoint`` checkpoints."""
    return adjoint.substeps, adjoint.samples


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


def simulate(field: Callable, y0: Any, args: Any = None, inputs: Any = None, *,
             dt: float = SAMPLE_DT, solver: solvers.RK4 = solvers.RK4(),
             adjoint: solvers.Checkpointed | solvers.DiscreteAdjoint = solvers.Checkpointed(),
             n_steps: int | None = None, t0: float = 0.0,
             control: Callable | None = None) -> Trajectory:
    """Integrate ``dy/dt = field(t, y, u, args)`` from ``y0`` over the samples of ``inputs``.

    Args:
        field: ``field(t, y, u, args) -> dy/dt``, a pytree shaped like ``y``.
        y0: the initial state, any pytree of float arrays.
        args: parameters passed to ``field`` (a pytree; differentiable).
        inputs: a pytree whose leaves share a leading sample axis n; sample k is the ``u``
            held over ``[t0 + k dt, t0 + (k+1) dt)``. None: ``n_steps`` samples of None.
        dt: the sample period (s), > 0.
        solver: ``RK4(substeps)``: ``substeps`` RK4 steps per sample.
        adjoint: how reverse mode runs (``hydrojax.numerics.solvers``).
        n_steps: the number of samples, when ``inputs`` is None (else it must agree).
        t0: the time of the first sample (s).
        control: ``control(k, t, y, u_k, c, args) -> (u, c)``, a sampled-data controller
            whose output, computed from the state at each sample instant, is the ``u`` held
            over the sample (``c`` is None here: ``rk4.sample_loop`` carries controller
            states).

    Returns:
        A ``Trajectory``: ``t`` (n + 1,), ``y`` with leaves (n + 1, ...) (``y[0] = y0``), and
        ``finite``.

    Raises:
        TypeError: ``solver`` or ``adjoint`` is not one this function runs (it runs ``RK4``
            only; ``teleop.simulate`` also runs ``Adaptive``).
        ValueError: a non-positive ``dt``, or inputs whose leaves disagree in length.
        RuntimeError: float64 is off (``hydrojax.configure()``).
    """
    runtime.require_x64("hydrojax.numerics.integrate.simulate")
    solvers.check(solver, adjoint, "integrate.simulate")
    if not isinstance(solver, solvers.RK4):
        raise TypeError(f"integrate.simulate: solver: expected hydrojax.RK4(substeps), got "
                        f"{solver!r} (the adaptive step runs in teleop.simulate)")
    check_step(dt)
    n = _n_samples(inputs, n_steps)
    if isinstance(adjoint, solvers.DiscreteAdjoint):
        ys = adjoint_.trajectory(field, y0, args, inputs,
                                 adjoint_.Config(n, float(dt), solver.substeps, float(t0)),
                                 control)
    else:
        ck_sub, ck_sample = checkpoint_flags(adjoint)
        ys = sample_loop(field, y0, args, inputs, n, dt, solver.substeps, t0, ck_sub,
                         ck_sample, control=control)
    ys = stack_with_initial(y0, ys)
    return Trajectory(t0 + dt * jnp.arange(n + 1, dtype=float), ys, all_finite(ys))


def check_step(dt: float, where: str = "simulate") -> None:
    """Raise ``ValueError`` naming ``where`` unless the sample period ``dt`` (s) is > 0."""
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
