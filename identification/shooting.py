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
so the stages do not recompile. A number gives one fit with that fixed weight.
"""

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import RK4
from identification import core


def segments(space, simulate_segment, starts, segment_data, state_scale):
    """``(residual(z, w), jacobian(z, w))`` of a multiple-shooting problem over
    ``z = [z_params, e_0 … e_{K−1}]`` with continuity weight ``w``.

    ``simulate_segment(params, s0, d_k) -> (r_k, end)``: segment k's output residual block
    (a vector, in noise units) and its end state, from start state ``s0`` with its data
    ``d_k``; ``starts``: (K, nx) the guessed starts; ``segment_data``: a pytree whose leaves
    have a leading axis K; ``state_scale``: (nx,) the scale of the corrections and defects.
    """
    starts = jnp.asarray(starts, dtype=float)
    K, nx = starts.shape
    n = space.size
    scale = jnp.broadcast_to(jnp.asarray(state_scale, dtype=float), (nx,))

    def block(zp, e_k, s0_k, d_k):
        r_k, end = simulate_segment(space.to_params(zp), s0_k + scale * e_k, d_k)
        return jnp.ravel(r_k), end / scale

    blocks = jax.vmap(block, in_axes=(None, 0, 0, 0))

    def split(z):
        return z[:n], z[n:].reshape(K, nx)

    def residual(z, w):
        zp, e = split(z)
        out, end = blocks(zp, e, starts, segment_data)
        start_next = (starts[1:] + scale * e[1:]) / scale
        return jnp.concatenate([jnp.ravel(out), w * jnp.ravel(end[:-1] - start_next)])

    def jacobian(z, w):
        zp, e = split(z)
        jb = jax.vmap(jax.jacfwd(block, argnums=(0, 1)), in_axes=(None, 0, 0, 0))
        (dout_p, dout_e), (dend_p, dend_e) = jb(zp, e, starts, segment_data)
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


def defects(residual, z, K, nx):
    """The largest continuity defect at z, in units of ``state_scale`` (weight 1)."""
    r = np.asarray(residual(z, 1.0))
    return float(np.max(np.abs(r[r.size - (K - 1) * nx:]))) if K > 1 else 0.0


def solve(space, residual, jacobian, K, nx, *, continuity="enforce", defect_tol=1e-8,
          start=None, extra0=None, method="lm", steps=50, max_weight=1e8, **fit_kw):
    """Fit a ``segments`` problem (module docstring, "Continuity"); returns the last
    ``core.FitResult`` with ``shooting`` added: the weights used, the largest defect, the
    total iterations."""
    if not (continuity == "enforce" or isinstance(continuity, (int, float))
            and continuity > 0):
        raise ValueError("multiple shooting: continuity: expected 'enforce' or a positive "
                         f"weight, got {continuity!r}")
    weights = [1.0] if continuity == "enforce" else [float(continuity)]
    z0 = None if start is None else space.to_z(start)
    res, total = None, 0
    while True:
        w = weights[-1]
        res = core.fit(residual, space, z0=z0, extra0=extra0, data=jnp.asarray(w),
                       method=method, steps=steps, n_extra=K * nx, raw=True,
                       jacobian=jacobian, **fit_kw)
        total += res.iterations
        z = jnp.concatenate([res.z, res.extra])
        worst = defects(residual, z, K, nx)
        if continuity != "enforce" or worst <= defect_tol or w * 100 > max_weight:
            break
        weights.append(w * 100.0)
        z0, extra0 = res.z, res.extra
    res.shooting = {"weights": weights, "max_defect": worst, "defect_tol": defect_tol,
                    "enforced": continuity == "enforce" and worst <= defect_tol,
                    "iterations_total": total}
    return res


def fit(field, space, inputs, outputs, output, *, segment, x0, dt, substeps=4, noise=1.0,
        state_scale=1.0, continuity="enforce", defect_tol=1e-8, t0=0.0, **fit_kw):
    """Fit ``space``'s parameters of ``dx/dt = field(t, x, u, params)`` to measured outputs
    by multiple shooting.

    ``inputs``: a pytree of arrays with N samples on the leading axis, each held over its
    sample (``hydrojax.numerics.integrate.simulate``); ``outputs``: (N, ny), measured at the
    sample instants; ``output(x, params) -> y`` (ny,); ``segment``: samples per segment
    (K = N // segment segments; a remainder is dropped); ``x0``: (N, nx) state guesses at
    every sample (measured states) or (K, nx) at the segment starts; ``noise``: output
    noise scale, scalar or (ny,); ``state_scale``: scalar or (nx,), the size of the
    start-state corrections; ``continuity``, ``defect_tol``: module docstring. Other
    keywords go to ``core.fit`` (``method``, ``steps``, ``start``, ``progress``, …).
    Returns the ``core.FitResult``: ``extra`` holds the start corrections, ``shooting``
    the continuation's record."""
    outputs = jnp.asarray(outputs, dtype=float)
    N = outputs.shape[0]
    L = int(segment)
    if L < 1 or N // L < 1:
        raise ValueError(f"multiple shooting: segment: expected 1 to {N} samples, got "
                         f"{segment!r}")
    K = N // L
    x0 = jnp.asarray(x0, dtype=float)
    if x0.ndim != 2 or x0.shape[0] not in (N, K):
        raise ValueError(f"multiple shooting: x0: expected ({N}, nx) or ({K}, nx) states, "
                         f"got shape {x0.shape}")
    starts = x0[::L][:K] if x0.shape[0] == N else x0
    nx = starts.shape[1]
    cut = lambda a: jnp.reshape(jnp.asarray(a)[:K * L], (K, L) + jnp.shape(a)[1:])  # noqa: E731
    seg_inputs = jax.tree_util.tree_map(cut, inputs)
    seg_y = cut(outputs)
    sigma = jnp.asarray(noise, dtype=float)

    def simulate_segment(p, s0, d):
        u_k, y_k, k = d
        tr = integrate.simulate(field, s0, p, u_k, dt=dt, t0=t0 + k * L * dt, solver=RK4(substeps))
        y_sim = jax.vmap(lambda x: output(x, p))(tr.y[:-1])
        return (y_sim - y_k) / sigma, tr.y[-1]

    residual, jacobian = segments(space, simulate_segment, starts,
                                  (seg_inputs, seg_y, jnp.arange(K, dtype=float)),
                                  state_scale)
    res = solve(space, residual, jacobian, K, nx, continuity=continuity,
                defect_tol=defect_tol, **fit_kw)
    res.shooting.update(segments=K, samples_per_segment=L,
                        starts=np.asarray(starts + jnp.broadcast_to(
                            jnp.asarray(state_scale, dtype=float), (nx,))
                            * res.extra.reshape(K, nx)).tolist())
    return res
