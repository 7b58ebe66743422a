"""Discrete adjoint of ``integrate.simulate`` with the linearisations computed across time.

``integrate.simulate(..., checkpoint="adjoint")`` runs the same RK4 forward pass, and its
reverse mode is this module's ``jax.custom_vjp`` instead of JAX's transpose of the scan.
The result is the exact gradient of the same discrete map (the same RK4 steps, the same
floating-point operations forward; the tests compare it with the scan's gradient to
1e-10), computed in a different order:

1. The forward pass keeps the state at every sample (the trajectory it returns anyway).
2. Backwards over chunks of ``CHUNK`` samples (a reverse ``scan`` over the chunks):
   a. the chunk's sub-step states, recomputed from its stored sample states, the chunk's
      samples side by side (``vmap``: they are independent given their start states);
   b. every sub-step's Jacobian ``A = dy'/dy`` (``jacfwd`` of one RK4 step), all the
      chunk's sub-steps at once;
   c. the adjoint recursion ``lambda <- A^T (lambda + dL/dy_k)``, the only sequential part:
      a chain of small mat-vecs;
   d. the cotangents of the parameters and inputs, ``(dy'/d(args, u))^T lambda``, one
      ``vjp`` per sub-step, all the chunk's sub-steps at once, summed.

Why. XLA CPU executes a small model's field as many tiny kernels whose cost is their
launch, not their arithmetic. JAX's transpose of the scan runs the adjoint of every
sub-step one after another: a backward body ~5x the forward's kernels, each launched
300,000 times for 30 s at 10 sub-steps (docs/results.md, "grad"). Here only step (c) is
sequential and it is a few kernels per sub-step; the Jacobians and vjps run as wide,
vectorised batches (the batched simulation's throughput advantage, ``docs/sweep.md``).
The cost is N tangents per sub-step in (b) (N: the state's size), so it pays for small
states; ``experiments/benchmarks.py`` (grad) measures it against the scan's gradient.

Memory: the trajectory (n x N, returned anyway), one chunk's sub-step states and
Jacobians (CHUNK x substeps x N x N), and the chunk's vjp residuals.

Limits. Reverse mode only: ``jax.jvp``/``jacfwd`` through it raise JAX's error for
``custom_vjp`` functions (use ``checkpoint=True`` for forward mode). The state's leaves
must be floating point; parameters and inputs may hold integer or boolean leaves (their
cotangents are ``float0`` zeros). Cotangents flow to ``y0``, ``args`` and ``inputs``.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from hydrojax import integrate

CHUNK = 100  # samples per backward chunk: wide enough batches, small enough buffers


class Config(NamedTuple):
    n: int  # samples
    dt: float
    substeps: int
    t0: float


def _with(leaves, idx, new):
    out = list(leaves)
    for i, x in zip(idx, new):
        out[i] = x
    return out


def _cotangent(leaves, treedef, idx, cts):
    """``cts`` for the floating leaves at ``idx``, float0 zeros for the others."""
    zeros = [np.zeros(np.shape(x), jax.dtypes.float0) for x in leaves]
    return jax.tree_util.tree_unflatten(treedef, _with(zeros, idx, cts))


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 4))
def trajectory(field, y0, args, inputs, cfg: Config):
    """``integrate.sample_loop`` (no checkpoints: nothing differentiates through it) with
    the reverse mode described in the module docstring."""
    return _forward(field, y0, args, inputs, cfg)


def _forward(field, y0, args, inputs, cfg):
    return integrate.sample_loop(field, y0, args, inputs, cfg.n, cfg.dt, cfg.substeps, cfg.t0)


def _fwd(field, y0, args, inputs, cfg):
    ys = _forward(field, y0, args, inputs, cfg)
    return ys, (y0, args, inputs, ys)


def _bwd(field, cfg, res, ct_ys):
    y0, args, inputs, ys = res
    n, S, dt = cfg.n, cfg.substeps, cfg.dt
    h = dt / S
    y0f, unravel = ravel_pytree(y0)
    N = y0f.size
    ravel = lambda tree: ravel_pytree(tree)[0]  # noqa: E731
    ysf = jax.vmap(ravel)(ys)
    ctf = jax.vmap(ravel)(ct_ys).astype(ysf.dtype)
    a_leaves, a_def = jax.tree_util.tree_flatten(args)
    u_leaves, u_def = jax.tree_util.tree_flatten(inputs)
    ai = [i for i, x in enumerate(a_leaves) if integrate.floating(x)]
    ui = [i for i, x in enumerate(u_leaves) if integrate.floating(x)]
    a_f = [a_leaves[i] for i in ai]

    def step(yf, ul, af, t):  # one RK4 sub-step on flat states; ul: one sample's inputs
        args_k = jax.tree_util.tree_unflatten(a_def, _with(a_leaves, ai, af))
        y1 = integrate.rk4_step(field, t, unravel(yf), jax.tree_util.tree_unflatten(u_def, ul),
                                args_k, h)
        return ravel(y1)

    # chunks of C samples; padding at the end repeats the last sample with zero cotangent,
    # so lambda stays zero through it and its contributions vanish
    C = max(1, min(CHUNK, n))
    nc = -(-n // C)
    pad = nc * C - n

    def chunked(a):
        a = jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]) if pad else a
        return a.reshape((nc, C) + a.shape[1:])

    starts = jnp.concatenate([y0f[None], ysf[:-1]])[:n]
    ks = jnp.arange(n)
    cts = jnp.concatenate([ctf, jnp.zeros((pad, N), ctf.dtype)]) if pad else ctf
    xs = (chunked(starts), [chunked(x) for x in u_leaves], cts.reshape(nc, C, N), chunked(ks))

    def one_chunk(carry, xc):
        lam, g_args = carry
        st, uc, ctc, kc = xc
        tk = cfg.t0 + kc * dt  # as integrate.advance: t = t0 + k dt, then t + i h

        def substates(y, uk, t):  # the S sub-step start states of one sample
            def sub(yy, i):
                return step(yy, uk, a_f, t + i * h), yy
            return jax.lax.scan(sub, y, jnp.arange(S))[1]

        Y = jax.vmap(substates)(st, uc, tk)  # (C, S, N)
        T = tk[:, None] + jnp.arange(S)[None] * h
        U = [jnp.broadcast_to(x[:, None], (C, S) + x.shape[1:]) for x in uc]
        flat = lambda a: a.reshape((C * S,) + a.shape[2:])  # noqa: E731
        Yf, Tf, Uf = flat(Y), flat(T), [flat(x) for x in U]
        A = jax.vmap(lambda y, uk, t: jax.jacfwd(step)(y, uk, a_f, t))(Yf, Uf, Tf)
        ct_sub = jnp.zeros((C, S, N), ctc.dtype).at[:, -1].set(ctc).reshape(C * S, N)

        def back(l, a_c):
            Ak, ck = a_c
            l = l + ck  # lambda at the end of this sub-step
            return Ak.T @ l, l

        lam, lam_end = jax.lax.scan(back, lam, (A, ct_sub), reverse=True)

        def vjp_au(y, ul, t, l):
            uf = [ul[i] for i in ui]
            return jax.vjp(lambda af, uf: step(y, _with(ul, ui, uf), af, t), a_f, uf)[1](l)

        ga, gu = jax.vmap(vjp_au)(Yf, Uf, Tf, lam_end)
        g_args = [g + d.sum(0) for g, d in zip(g_args, ga)]
        gu = [d.reshape((C, S) + d.shape[1:]).sum(1) for d in gu]
        return (lam, g_args), gu

    init = (jnp.zeros(N, ysf.dtype), [jnp.zeros_like(x) for x in a_f])
    (lam0, g_args), gu = jax.lax.scan(one_chunk, init, xs, reverse=True)
    gu = [d.reshape((nc * C,) + d.shape[2:])[:n] for d in gu]
    return (unravel(lam0), _cotangent(a_leaves, a_def, ai, g_args),
            _cotangent(u_leaves, u_def, ui, gu))


trajectory.defvjp(_fwd, _bwd)
