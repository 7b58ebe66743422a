"""Multiple shooting for any model: the user's vector field, parameters, inputs, measured
outputs, an output map and a segment length (docs/identification.md, "Your own model").

The record is cut into K segments of L samples. Segment k starts from a guessed state
(``x0``: measured states, or a rough guess) plus a fitted correction ``state_scale ⊙ e_k``
and is simulated over its L samples (``hydrojax.numerics.integrate.simulate``: RK4, inputs held
over each sample). The residuals are every segment's outputs against the measured ones,
in units of their noise, and the continuity defects ``x_k(L) − x_{k+1}(0)`` in units of
``state_scale``, times a weight w. The Jacobian has multiple shooting's block structure
(shared parameters, each segment's own correction, −w·I on the next segment's) and is
assembled from per-segment forward-mode Jacobians, so its cost grows with the parameter
and state counts, not with K.

Continuity. With a fixed weight the defects are a penalty, and the estimates depend on w
(a weak w lets the segments drift apart to fit noise; measured in docs/identification.md).
``continuity="enforce"`` (the default) removes that choice: a quadratic-penalty
continuation raises w by 100× from 1, each fit warm-started from the last, until the
largest defect is below ``defect_tol`` (in units of ``state_scale``), so the solution is
the continuous trajectory's to that tolerance. The weight is data of one compiled problem,
so the stages do not recompile.

Start states. The corrections ``e_k`` are free, so a segment's fitted start can leave its
guess far behind (a wrong model absorbing its error there, or a bad guess). The result
says how far (``shooting["start_moved"]``), and ``fit`` warns when a start moved more than
``start_tol`` state scales.

Compile once. ``fit`` builds its residual and Jacobian once per problem structure (the
field and output functions, an equal space, K, L, the inputs' and outputs' shapes, dt,
substeps) and passes the record's numbers (starts, inputs, outputs, noise, state scale,
times, weight) as ``core.fit``'s ``data``: a second fit of new data of the same shapes
compiles nothing. The last ``_KEEP`` structures are kept.
"""

import collections
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import RK4
from identification import core

_KEEP = 8  # problem structures kept by ``fit`` (least recently used dropped)
_PROBLEMS = collections.OrderedDict()  # structure -> (space, residual, jacobian)


def _blocks(space, simulate_segment, K, nx):
    """``(residual(z, d), jacobian(z, d))`` over ``z = [z_params, e_0 … e_{K−1}]`` with the
    problem's numbers in ``d = {"w", "starts", "data", "scale"}`` (``segments``)."""
    n = space.size

    def block(zp, e_k, s0_k, d_k, scale):
        r_k, end = simulate_segment(space.to_params(zp), s0_k + scale * e_k, d_k)
        return jnp.ravel(r_k), end / scale

    blocks = jax.vmap(block, in_axes=(None, 0, 0, 0, None))
    jac_blocks = jax.vmap(jax.jacfwd(block, argnums=(0, 1)), in_axes=(None, 0, 0, 0, None))

    def split(z):
        return z[:n], z[n:].reshape(K, nx)

    def residual(z, d):
        zp, e = split(z)
        starts, scale = d["starts"], d["scale"]
        out, end = blocks(zp, e, starts, d["data"], scale)
        start_next = (starts[1:] + scale * e[1:]) / scale
        return jnp.concatenate([jnp.ravel(out), d["w"] * jnp.ravel(end[:-1] - start_next)])

    def jacobian(z, d):
        zp, e = split(z)
        w = d["w"]
        (dout_p, dout_e), (dend_p, dend_e) = jac_blocks(zp, e, d["starts"], d["data"],
                                                        d["scale"])
        m_out = dout_p.shape[1]
        J = jnp.zeros((K * m_out + (K - 1) * nx, n + K * nx))
        for k in range(K):
            r0, c0 = k * m_out, n + k * nx
            J = J.at[r0:r0 + m_out, :n].set(dout_p[k])
            J = J.at[r0:r0 + m_out, c0:c0 + nx].set(dout_e[k])
            if k < K - 1:
                d0 = K * m_out + k * nx
                J = J.at[d0:d0 + nx, :n].set(w * dend_p[k])
                J = J.at[d0:d0 + nx, c0:c0 + nx].set(w * dend_e[k])
                J = J.at[d0:d0 + nx, c0 + nx:c0 + 2 * nx].set(-w * jnp.eye(nx))
        return J

    return residual, jacobian


def segments(space, simulate_segment, starts, segment_data, state_scale):
    """``(residual(z, w), jacobian(z, w))`` of a multiple-shooting problem over
    ``z = [z_params, e_0 … e_{K−1}]`` with continuity weight ``w``.

    ``simulate_segment(params, s0, d_k) -> (r_k, end)``: segment k's output residual block
    (a vector, in noise units) and its end state, from start state ``s0`` with its data
    ``d_k``; ``starts``: (K, nx) the guessed starts; ``segment_data``: a pytree whose leaves
    have a leading axis K; ``state_scale``: (nx,) the scale of the corrections and defects.
    The residual's rows: the K output blocks in segment order, then the K − 1 defects.
    """
    starts = jnp.asarray(starts, dtype=float)
    K, nx = starts.shape
    scale = jnp.broadcast_to(jnp.asarray(state_scale, dtype=float), (nx,))
    residual, jacobian = _blocks(space, simulate_segment, K, nx)

    def bind(w):
        return {"w": w, "starts": starts, "data": segment_data, "scale": scale}

    return (lambda z, w: residual(z, bind(w))), (lambda z, w: jacobian(z, bind(w)))


def defects(residual, z, K, nx):
    """The largest continuity defect at z, in units of ``state_scale`` (weight 1)."""
    r = np.asarray(residual(z, 1.0))
    return float(np.max(np.abs(r[r.size - (K - 1) * nx:]))) if K > 1 else 0.0


def solve(space, residual, jacobian, K, nx, *, continuity="enforce", defect_tol=1e-8,
          start=None, extra0=None, method="lm", steps=50, max_weight=1e8, **fit_kw):
    """Fit a ``segments`` problem (module docstring, "Continuity"); returns the last
    stage's ``core.FitResult`` with ``iterations`` and ``wall_s`` the totals over the
    stages and ``shooting`` added: the weights used, the largest defect, each stage's
    record (``stages``) and how far the starts moved (``start_moved``, per state, in units
    of ``state_scale``). A ``resume_file`` is one per stage (``run.npz`` ->
    ``run.stage0.npz``, …): a rerun resumes the stage it stopped in."""
    return _continuation(space, residual, jacobian, K, nx, jnp.asarray,
                         continuity=continuity, defect_tol=defect_tol, start=start,
                         extra0=extra0, method=method, steps=steps, max_weight=max_weight,
                         **fit_kw)


def _continuation(space, residual, jacobian, K, nx, data_of, *, continuity="enforce",
                  defect_tol=1e-8, start=None, extra0=None, method="lm", steps=50,
                  max_weight=1e8, **fit_kw):
    """``solve`` on ``core.fit(residual, data=data_of(w))``, one fit per weight w."""
    if not (continuity == "enforce" or isinstance(continuity, (int, float))
            and not isinstance(continuity, bool) and continuity > 0):
        raise ValueError("multiple shooting: continuity: expected 'enforce' or a positive "
                         f"weight, got {continuity!r}")
    weights = [1.0] if continuity == "enforce" else [float(continuity)]
    z0 = None if start is None else space.to_z(start)
    base = fit_kw.get("base")
    # each stage is its own problem (the weight is in its data, so in its fingerprint):
    # each gets its own resume file, and a resumed continuation replays the finished ones
    # from theirs
    resume = fit_kw.pop("resume_file", None)
    if continuity == "enforce":  # defects of defect_tol need each stage converged far
        fit_kw.setdefault("tol", 1e-12)  # past a statistical tolerance
    # the fit's own jitted residual (weight 1 is data too), for the defects: no compile
    r_of = core._programs(residual, space, space.nominal if base is None else base,
                          K * nx, True, jacobian, True).r
    stages = []
    while True:
        w = weights[-1]
        res = core.fit(residual, space, z0=z0, extra0=extra0, data=data_of(w),
                       method=method, steps=steps, n_extra=K * nx, raw=True,
                       jacobian=jacobian, resume_file=_stage_file(resume, len(stages)),
                       **fit_kw)
        r = np.asarray(r_of(jnp.concatenate([res.z, res.extra]), data_of(1.0)))
        worst = float(np.max(np.abs(r[r.size - (K - 1) * nx:]))) if K > 1 else 0.0
        stages.append({"weight": w, "iterations": res.iterations, "wall_s": res.wall_s,
                       "status": res.status, "max_defect": worst})
        if continuity != "enforce" or worst <= defect_tol or w * 100 > max_weight:
            break
        weights.append(w * 100.0)
        z0, extra0 = res.z, res.extra
    e = np.abs(np.asarray(res.extra).reshape(K, nx))
    res.iterations = int(sum(s["iterations"] for s in stages))
    res.wall_s = float(sum(s["wall_s"] for s in stages))
    res.shooting = {"weights": weights, "max_defect": worst, "defect_tol": defect_tol,
                    "enforced": continuity == "enforce" and worst <= defect_tol,
                    "iterations_total": res.iterations, "stages": stages,
                    "start_moved": np.max(e, axis=0).tolist(),
                    "start_moved_segment": np.argmax(e, axis=0).tolist()}
    return res


def _stage_file(path, k):
    """Stage k's resume file: ``run.npz`` -> ``run.stage0.npz``, ``run.stage1.npz``, …"""
    if path is None:
        return None
    root, ext = os.path.splitext(os.fspath(path))
    return f"{root}.stage{k}{ext or '.npz'}"


def _space_key(space):
    """A hashable key equal for equal spaces (paths, transforms, bounds, scales and the
    nominal's values: all ``to_params`` reads), or the space's identity where its nominal
    has leaves that are not numbers (an unregistered dataclass)."""
    leaves, tree = jax.tree_util.tree_flatten(space.nominal)
    try:
        vals = []
        for leaf in leaves:
            a = np.asarray(leaf)
            if a.dtype.kind not in "biuf":
                raise TypeError
            vals.append((a.shape, a.dtype.str, a.tobytes()))
        key = (space.paths, space.transforms, space.bounds, space.sizes,
               tuple(np.asarray(s, dtype=float).tobytes() for s in space.scales), tree,
               tuple(vals))
        hash(key)
    except TypeError:
        return ("id", id(space))
    return key


def _problem(field, output, space, K, L, nx, inputs, ny, dt, substeps):
    """``(space, residual(z, d), jacobian(z, d))`` of ``fit``'s problem structure, built
    once and kept (``_KEEP``); ``space`` is the first equal space seen, whose compiled
    programs ``core.fit`` keeps."""
    shapes = tuple((np.shape(a), np.asarray(a).dtype.str)
                   for a in jax.tree_util.tree_leaves(inputs))
    key = (field, output, _space_key(space), K, L, nx, ny,
           jax.tree_util.tree_structure(inputs), shapes, float(dt), int(substeps))
    hit = _PROBLEMS.get(key)
    if hit is not None:
        _PROBLEMS.move_to_end(key)
        return hit
    solver = RK4(substeps)

    def simulate_segment(p, s0, d):
        u_k, y_k, t_k, sigma = d
        tr = integrate.simulate(field, s0, p, u_k, dt=dt, t0=t_k, solver=solver)
        y_sim = jax.vmap(lambda x: output(x, p))(tr.y[:-1])
        return (y_sim - y_k) / sigma, tr.y[-1]

    hit = (space, *_blocks(space, simulate_segment, K, nx))
    _PROBLEMS[key] = hit
    while len(_PROBLEMS) > _KEEP:
        _PROBLEMS.popitem(last=False)
    return hit


def fit(field, space, inputs, outputs, output, *, segment, x0, dt, substeps=4, noise=1.0,
        state_scale=1.0, continuity="enforce", defect_tol=1e-8, t0=0.0, start_tol=10.0,
        **fit_kw):
    """Fit ``space``'s parameters of ``dx/dt = field(t, x, u, params)`` to measured outputs
    by multiple shooting.

    ``inputs``: a pytree of arrays with N samples on the leading axis, each held over its
    sample (``hydrojax.numerics.integrate.simulate``); ``outputs``: (N, ny), measured at the
    sample instants; ``output(x, params) -> y`` (ny,); ``segment``: samples per segment
    (K = N // segment segments; a remainder is dropped); ``x0``: (N, nx) state guesses at
    every sample (measured states) or (K, nx) at the segment starts; ``dt``: the sample
    period (s, a number > 0); ``noise``: output noise scale, scalar or (ny,);
    ``state_scale``: scalar or (nx,), the size of the start-state corrections;
    ``continuity``, ``defect_tol``: module docstring; ``start_tol``: a fitted start
    further than this many ``state_scale`` from its ``x0`` in any state warns
    (``UserWarning`` naming the segment and state; None: never). Other keywords go to
    ``core.fit`` (``method``, ``steps``, ``start``, ``progress``, ``tol``: 1e-12 when
    enforced, each stage converged far enough for its defects to reach ``defect_tol``, …).

    A second fit with the same field and output functions, an equal space and data of the
    same shapes (and the same segment, dt, substeps) reuses the compiled programs.

    Returns the last continuation stage's ``core.FitResult`` (its ``history``, ``status``
    and standard errors), with ``iterations`` and ``wall_s`` the totals over the stages;
    ``extra`` holds the start corrections (in units of ``state_scale``), ``shooting`` the
    continuation's record: ``weights``, ``max_defect``, ``enforced``, ``stages`` (weight,
    iterations, wall_s, status, max_defect per fit), ``segments``,
    ``samples_per_segment``, ``starts`` (the fitted start states, (K, nx)),
    ``start_moved`` (per state, the largest |correction| over the segments in units of
    ``state_scale``), ``start_moved_segment`` (the segment where it is) and ``start_tol``.

    Raises:
        ValueError: a bad ``segment``, ``x0``, ``dt`` or ``continuity``, or inputs that
            are not N samples long.
    """
    outputs = np.asarray(outputs, dtype=float)
    if outputs.ndim != 2:
        raise ValueError(f"multiple shooting: outputs: expected (N, ny) measurements, got "
                         f"shape {outputs.shape}")
    N, ny = outputs.shape
    L = int(segment)
    if L < 1 or N // L < 1:
        raise ValueError(f"multiple shooting: segment: expected 1 to {N} samples, got "
                         f"{segment!r}")
    K = N // L
    try:
        step = float(dt)
    except (TypeError, ValueError, jax.errors.ConcretizationTypeError):
        step = float("nan")
    if isinstance(dt, bool) or not (np.isfinite(step) and step > 0):
        raise ValueError(f"multiple shooting: dt: expected a positive sample period (s), a "
                         f"number, got {dt!r}")
    x0 = np.asarray(x0, dtype=float)
    if x0.ndim != 2 or x0.shape[0] not in (N, K):
        raise ValueError(f"multiple shooting: x0: expected ({N}, nx) or ({K}, nx) states, "
                         f"got shape {x0.shape}")
    starts = x0[::L][:K] if x0.shape[0] == N else x0
    nx = starts.shape[1]
    leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(inputs)]
    if any(a.ndim < 1 or a.shape[0] != N for a in leaves):
        raise ValueError(f"multiple shooting: inputs: expected leaves of {N} samples on "
                         f"their leading axis, got shapes {[a.shape for a in leaves]}")
    cut = lambda a: np.reshape(np.asarray(a)[:K * L], (K, L) + np.shape(a)[1:])  # noqa: E731
    seg_inputs = jax.tree_util.tree_map(cut, inputs)
    scale = np.broadcast_to(np.asarray(state_scale, dtype=float), (nx,)).copy()
    sigma = np.broadcast_to(np.asarray(noise, dtype=float), (K, ny)).copy()
    times = float(t0) + np.arange(K) * (L * step)
    space, residual, jacobian = _problem(field, output, space, K, L, nx, seg_inputs, ny,
                                         step, int(substeps))
    numbers = {"starts": starts, "data": (seg_inputs, cut(outputs), times, sigma),
               "scale": scale}

    def data_of(w):
        return {**numbers, "w": np.asarray(w, dtype=float)}

    res = _continuation(space, residual, jacobian, K, nx, data_of, continuity=continuity,
                        defect_tol=defect_tol, **fit_kw)
    e = np.asarray(res.extra).reshape(K, nx)
    res.shooting.update(segments=K, samples_per_segment=L, start_tol=start_tol,
                        starts=(starts + scale * e).tolist())
    if start_tol is not None:
        for i, (moved, k) in enumerate(zip(res.shooting["start_moved"],
                                           res.shooting["start_moved_segment"])):
            if moved > start_tol:
                warnings.warn(
                    f"multiple shooting: segment {k}'s fitted start (sample {k * L}) moved "
                    f"{moved:.3g} state scales from x0 in state {i} ({starts[k, i]:.6g} -> "
                    f"{starts[k, i] + scale[i] * e[k, i]:.6g}), more than start_tol = "
                    f"{start_tol:g}: the model fits there only from a start away from the "
                    "given state (check x0 there; if x0 is only a rough guess, raise "
                    "state_scale or start_tol)", UserWarning, stacklevel=2)
    return res
