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

from hydrojax import runtime

SAMPLE_DT = 1e-3  # s, the thesis's 1 kHz loop
SUBSTEPS = 10


class Trajectory(NamedTuple):
    t: jax.Array  # (n + 1,) sample times
    y: Any  # state pytree, leaves with leading axis n + 1 (y[0] = y0)
    finite: jax.Array  # bool: every logged state finite


def floating(x):
    """Whether a leaf is floating point (what is differentiated and tied)."""
    return jnp.issubdtype(jnp.result_type(x), jnp.floating)


def tie(init, *refs):
    """``init`` with the same values, made to depend on the floating leaves of ``refs``.

    A loop carry that starts independent of the parameters but is updated from them is
    traced twice by each of JAX's scan rules — ``vmap`` (is the carry batched?), ``jvp``
    (does it have a tangent?), partial evaluation (is it known?) — once to find out, once
    more with the answer; nested loops multiply the passes. Tied to the parameters it
    will depend on, the first pass is the last: a vmapped closed loop traces ~2x faster.
    Each floating leaf gains ``+ z``, where ``z = where(False, sum(refs), -0.0)``:
    ``x + (-0.0)`` is ``x`` bit for bit (NaN, inf and -0.0 included), ``z`` is batched
    whenever a ref is, and its derivative is exactly zero whatever the refs hold. For a
    simulation's initial carry, evaluated once: inside a hot loop (the RK4 stage loop's
    accumulator) the same tie made the batched kinematic loop 2x slower to run."""
    leaves = [x for x in jax.tree_util.tree_leaves(refs) if floating(x)]
    if not leaves:
        return init
    z = jnp.where(False, sum(jnp.sum(x) for x in leaves), -0.0)
    return jax.tree_util.tree_map(lambda x: x + z.astype(x.dtype) if floating(x) else x, init)


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


# classical RK4's tableau: z_{i+1} = y + RK4_A[i] h k_i at t + RK4_A[i] h, and
# y' = y + h sum_i RK4_B[i] k_i (rk4_stages; adjoint.py differentiates it stage by stage)
RK4_A = (0.5, 0.5, 1.0)
RK4_B = (1 / 6, 1 / 3, 1 / 3, 1 / 6)


def rk4_stages(field, t, y, u, args, h):
    """``rk4_step``'s inlined stages: the next state and the four points ``(t_i, z_i)`` at
    which the field was evaluated, ``k_i = field(t_i, z_i)``. With ``z_1 = y``,
    ``z_2 = y + h/2 k_1``, ``z_3 = y + h/2 k_2``, ``z_4 = y + h k_3`` and
    ``y' = y + h/6 (k_1 + 2 k_2 + 2 k_3 + k_4)`` (``RK4_A``, ``RK4_B``)."""
    z, k, ts = [y], [field(t, y, u, args)], [t]
    for a in RK4_A:
        ts.append(t + a * h)
        z.append(_axpy(a * h, k[-1], y))
        k.append(field(ts[-1], z[-1], u, args))
    y1 = jax.tree_util.tree_map(
        lambda yi, a, b, c, d: yi + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d), y, *k)
    return y1, tuple(zip(ts, z))


def rk4_step(field, t, y, u, args, h, stage_loop=False):
    """One classical Runge-Kutta step of size h.

    ``stage_loop=True`` runs the four stages as a loop over one evaluation of ``field``
    (``lax.fori_loop``; the tableau's coefficients picked from the stage index with
    ``where``, so that ``soa.evaluate`` runs it too) instead of four inlined copies, with
    the same operations in the same order (equal to rounding, 1e-14 in the tests). The
    compiled step is then a quarter of the code: for the large closed-loop field run one
    trajectory at a time that is ~1.5x faster on XLA CPU; for small fields, batched
    structure-of-arrays runs and reverse mode the inlined stages are faster
    (``docs/results.md``)."""
    if not stage_loop:
        return rk4_stages(field, t, y, u, args, h)[0]

    def stage(i, carry):
        yi, acc = carry
        node = jnp.where(i == 0, 0.0, jnp.where(i == 3, h, 0.5 * h))  # 0, h/2, h/2, h
        k = field(t + node, yi, u, args)
        w = jnp.where((i == 0) | (i == 3), 1.0, 2.0)  # ((k1 + 2 k2) + 2 k3) + k4, 0 + k1 = k1
        return _axpy(jnp.where(i == 2, h, 0.5 * h), k, y), _axpy(w, k, acc)

    zero = jax.tree_util.tree_map(jnp.zeros_like, y)
    _, acc = jax.lax.fori_loop(0, 4, stage, (y, zero))
    return jax.tree_util.tree_map(lambda yi, s: yi + (h / 6.0) * s, y, acc)


def advance(field, t, y, u, args, dt, substeps, checkpoint=False, stage_loop=False):
    """Integrate one sample of length dt with ``substeps`` RK4 steps, u held
    (``checkpoint``: each RK4 step under ``jax.checkpoint``, module docstring;
    ``stage_loop``: as ``rk4_step``)."""
    h = dt / substeps

    def sub(i, yi):
        return rk4_step(field, t + i * h, yi, u, args, h, stage_loop)

    return jax.lax.fori_loop(0, substeps, jax.checkpoint(sub) if checkpoint else sub, y)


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
             checkpoint: bool | str = True) -> Trajectory:
    """Integrate ``field(t, y, u, args)`` from y0 over len(inputs) samples of length dt
    (``checkpoint``: True, "substep", False or "adjoint", the module docstring)."""
    runtime.require_x64("hydrojax.integrate.simulate")
    check_step(dt, substeps)
    ck_sub, ck_sample = check_checkpoint(checkpoint, adjoint=True)
    n = _n_samples(inputs, n_steps)
    if checkpoint == "adjoint":
        from hydrojax import adjoint  # here: adjoint builds on this module
        ys = adjoint.trajectory(field, y0, args, inputs,
                                adjoint.Config(n, float(dt), substeps, float(t0)))
    else:
        ys = sample_loop(field, y0, args, inputs, n, dt, substeps, t0, ck_sub, ck_sample)
    ys = stack_with_initial(y0, ys)
    return Trajectory(t0 + dt * jnp.arange(n + 1), ys, all_finite(ys))


def sample_loop(field, y0, args, inputs, n, dt, substeps, t0, ck_sub=False, ck_sample=False):
    """The states after each of the n samples (leading axis n): ``simulate``'s scan."""
    def sample(y, k_u):
        k, u = k_u
        return advance(field, t0 + k * dt, y, u, args, dt, substeps, ck_sub)

    if ck_sample:
        sample = jax.checkpoint(sample)

    def body(y, k_u):
        y1 = sample(y, k_u)
        return y1, y1

    _, ys = jax.lax.scan(body, tie(y0, args, inputs), (jnp.arange(n), inputs))
    return ys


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
