"""Discrete adjoint of ``integrate.simulate`` with the linearisations computed across time.

``integrate.simulate(..., adjoint=DiscreteAdjoint())`` and ``teleop.simulate(...,
adjoint=DiscreteAdjoint())`` run the same RK4 forward pass, and their reverse mode is this
module's ``jax.custom_vjp`` instead of JAX's transpose of the scan. The result is the exact
gradient of the same discrete map (the same RK4 steps, the same floating-point operations
forward; the tests compare it with the scan's gradient to 1e-10), computed in a different order:

1. The forward pass keeps the state at every sample (the trajectory it returns anyway).
2. Backwards over chunks of ``CHUNK`` samples (a reverse ``scan`` over the chunks):
   a. the chunk's sub-steps recomputed from its stored sample states, the chunk's samples
      side by side (``vmap``: they are independent given their start states), keeping the
      four points ``z_i`` at which each RK4 sub-step evaluated the field
      (``rk4.rk4_stages``);
   b. the field's Jacobians ``J_i = df/dz`` at all those points at once, one ``jacfwd``
      per leaf of the state (JAX's symbolic zeros keep a leaf's tangents out of the parts
      of the field that do not read it: a valve's spool position never enters the
      backhoe's inertia);
   c. the adjoint recursion, sub-step by sub-step backwards, the only sequential part: the
      stages' cotangents ``mu_i = dL/dk_i`` from the end state's cotangent ``lambda`` (the
      reverse of RK4's tableau), then ``lambda <- lambda + sum_i J_i^T mu_i``
      (``_substep_adjoint``: each ``J_i^T mu_i`` is computed once, and serves both), a
      chain of small mat-vecs. That is ``A^T lambda`` for the sub-step's Jacobian
      ``A = dy'/dy``, which is never formed: building every sub-step's N x N ``A`` from
      the ``J_i`` (three batched N x N products) costs more than the chain's mat-vecs it
      saves. The chain's cost is its kernels' launches, so the loop over a sample's
      sub-steps is unrolled (``_unroll``) and each mat-vec is a multiply and a sum that XLA
      fuses with its neighbours (``_tmv``);
   d. the cotangents of the parameters and inputs, ``sum_i (df/d(args, u))^T mu_i``, one
      ``vjp`` of the field per stage point, all the chunk's points at once, summed.

Why. Only step (c) is sequential, a few kernels per sub-step, where JAX's transpose of the
scan runs every sub-step's whole adjoint one after another; the Jacobians and vjps run as
wide, vectorised batches. The cost is up to N tangents per field evaluation in (b) (N: the
state's size), so it pays for small states. Differentiating the field stage by stage
rather than ``jacfwd`` of the whole RK4 step is what lets (b) use the symbolic zeros (in
a whole step every tangent reaches every stage through ``k_1``). The measurements:
``docs/performance.md``, "The discrete adjoint".

Sampled-data controllers. Given ``control`` (``rk4.sample_loop``: the input held over
sample k is ``u_k = g(y_k)``, computed from the state at the sample instant, as
``teleop.simulate``'s 1 kHz laws are), each sub-step's Jacobian keeps u fixed and the
feedback enters once per sample: after the sample's sub-steps, the stage cotangents give
``dL/du_k = sum_i (df/du)^T mu_i`` and lambda at the sample's start gains
``(dg/dy_k)^T dL/du_k``. So (c) and (d) run sample by sample inside the backward scan
(still mat-vecs: ``df/du`` at every stage point and ``dg/dy`` at every sample start are
computed batched, in (b), and ``df/du`` rides as extra columns of each ``J_i``, so one
product per stage gives both cotangents); the parameters' and inputs' cotangents gain
the controller's ``vjp``, batched over the chunk's samples. A controller with a state of
its own (the ``fd`` filter) is not supported.

Unread leaves. A leaf of the state that neither the field nor the controller reads (the
closed loop's energy ledger, ``teleop.UNREAD``: it only integrates powers) is named in
``Config.unread``. When the loss does not use it either (JAX passes its cotangent as a
symbolic zero: ``defvjp(..., symbolic_zeros=True)``), its cotangent is zero at every
sample and nothing it feeds reaches the loss, so the backward pass drops it: the state
carried is the other leaves (N = 18 of the closed loop's 32), the field's rates of the
dropped leaf are never computed (XLA removes them), and its Jacobians, ``df/du`` and vjps
shrink with it (``docs/performance.md``, "The discrete adjoint"). A loss that uses the
ledger carries every leaf. Naming a leaf that is read gives a wrong gradient
(``tests/test_adjoint.py`` shows it, and checks the closed loop's gradient both ways
against the scan's).

Memory: the trajectory (n x N, returned anyway), one chunk's stage points and Jacobians
(CHUNK x substeps x 4 x N x N), and the chunk's vjp residuals.

Limits. Reverse mode only: ``jax.jvp``/``jacfwd`` through it raise JAX's error for
``custom_vjp`` functions (use ``adjoint=Checkpointed()`` for forward mode). The state's leaves
must be floating point; parameters and inputs may hold integer or boolean leaves (their
cotangents are ``float0`` zeros). Cotangents flow to ``y0``, ``args`` and ``inputs``.
"""

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.flatten_util import ravel_pytree

from hydrojax.numerics import rk4

CHUNK = 100  # samples per backward chunk: wide enough batches, small enough buffers


class Config(NamedTuple):
    n: int  # samples
    dt: float
    substeps: int
    t0: float
    # the state's leaves that neither the field nor the controller reads, as a pytree of
    # bools shaped like the state (None: every leaf is read); see "Unread leaves" above
    unread: Any = None
    # the forward pass as ``rk4.sample_loop``'s ``stage_loop`` and ``flat`` (for the large
    # closed-loop field; teleop.simulate sets them)
    stage_loop: bool = False
    flat: bool = False


def _with(leaves, idx, new):
    out = list(leaves)
    for i, x in zip(idx, new):
        out[i] = x
    return out


def _cotangent(leaves, treedef, idx, cts):
    """``cts`` for the floating leaves at ``idx``, float0 zeros for the others."""
    zeros = [np.zeros(np.shape(x), jax.dtypes.float0) for x in leaves]
    return jax.tree_util.tree_unflatten(treedef, _with(zeros, idx, cts))


def _unread_leaves(y0, unread):
    if unread is None:
        return [False] * len(jax.tree_util.tree_leaves(y0))
    if jax.tree_util.tree_structure(unread) != jax.tree_util.tree_structure(y0):
        raise ValueError(f"adjoint.Config: unread: expected a pytree of bools shaped like "
                         f"the state {jax.tree_util.tree_structure(y0)}, got "
                         f"{jax.tree_util.tree_structure(unread)}")
    return [bool(b) for b in jax.tree_util.tree_leaves(unread)]


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 4, 5))
def trajectory(field, y0, args, inputs, cfg: Config, control=None):
    """``rk4.sample_loop`` (no checkpoints: nothing differentiates through it) with
    the reverse mode described in the module docstring; ``control``: a sampled-data
    controller as in ``rk4.sample_loop`` without a state of its own (``c`` is None)."""
    _unread_leaves(y0, cfg.unread)
    return _forward(field, y0, args, inputs, cfg, control)


def _forward(field, y0, args, inputs, cfg, control):
    return rk4.sample_loop(field, y0, args, inputs, cfg.n, cfg.dt, cfg.substeps, cfg.t0,
                           control=control, stage_loop=cfg.stage_loop, flat=cfg.flat,
                           unread=cfg.unread)


def _fwd(field, y0, args, inputs, cfg, control):
    # symbolic_zeros: the primals arrive wrapped (CustomVJPPrimal), the cotangents of
    # outputs nothing uses as SymbolicZero
    y0, args, inputs = jax.tree_util.tree_map(lambda p: p.value, (y0, args, inputs))
    ys = _forward(field, y0, args, inputs, cfg, control)
    return ys, (y0, args, inputs, ys)


class _Kept:
    """The state's leaves the backward pass carries, as one flat vector: all of them, or
    without the unread leaves whose cotangents are symbolically zero (their cotangent
    stays zero: nothing they feed reaches the loss, and nothing reads them)."""

    def __init__(self, y0, keep):
        self.leaves, self.treedef = jax.tree_util.tree_flatten(y0)
        self.keep = keep
        self.sizes = [int(np.size(self.leaves[i])) for i in keep]
        self.dtype = jnp.result_type(*[self.leaves[i] for i in keep])
        self.size = sum(self.sizes)

    def pack(self, tree):
        lv = jax.tree_util.tree_leaves(tree)
        return jnp.concatenate([jnp.ravel(lv[i]).astype(self.dtype) for i in self.keep])

    def unpack(self, flat):  # the dropped leaves as zeros: nothing reads them
        out = [jnp.zeros(np.shape(x), jnp.result_type(x)) for x in self.leaves]
        parts = jnp.split(flat, np.cumsum(self.sizes)[:-1])
        for i, part in zip(self.keep, parts):
            out[i] = part.reshape(np.shape(self.leaves[i])).astype(jnp.result_type(self.leaves[i]))
        return jax.tree_util.tree_unflatten(self.treedef, out)

    def jacobian(self, fn, zf):
        """d fn(state) / d zf, one ``jacfwd`` per kept leaf: JAX's symbolic zeros keep each
        leaf's tangents out of the parts of ``fn`` that do not depend on it."""
        z = jax.tree_util.tree_leaves(self.unpack(zf))
        cols = []
        for j in self.keep:
            g = lambda leaf, j=j: fn(jax.tree_util.tree_unflatten(  # noqa: E731
                self.treedef, _with(z, [j], [leaf])))
            cols.append(jax.jacfwd(g)(z[j]).reshape(-1, np.size(z[j])))
        return jnp.concatenate(cols, axis=1)


def _bwd(field, cfg, control, res, ct_ys):
    y0, args, inputs, ys = res
    n, S, dt = cfg.n, cfg.substeps, cfg.dt
    h = dt / S
    ct_leaves = jax.tree_util.tree_leaves(ct_ys)
    zero = [isinstance(c, SymbolicZero) for c in ct_leaves]
    unread = _unread_leaves(y0, cfg.unread)
    kept = _Kept(y0, [i for i, (u, z) in enumerate(zip(unread, zero)) if not (u and z)]
                 or list(range(len(zero))))  # every leaf dropped: its zeros, the long way
    N = kept.size
    ysf = jax.vmap(kept.pack)(ys)
    y_leaves = jax.tree_util.tree_leaves(ys)
    ct_ys = jax.tree_util.tree_unflatten(kept.treedef, [
        jnp.zeros(np.shape(y), jnp.result_type(y)) if z else c
        for c, z, y in zip(ct_leaves, zero, y_leaves)])
    ctf = jax.vmap(kept.pack)(ct_ys).astype(ysf.dtype)
    y0f = kept.pack(y0)
    a_leaves, a_def = jax.tree_util.tree_flatten(args)
    u_leaves, u_def = jax.tree_util.tree_flatten(inputs)
    ai = [i for i, x in enumerate(a_leaves) if rk4.floating(x)]
    ui = [i for i, x in enumerate(u_leaves) if rk4.floating(x)]
    a_f = [a_leaves[i] for i in ai]

    def args_of(af):
        return jax.tree_util.tree_unflatten(a_def, _with(a_leaves, ai, af))

    def inputs_of(ul):
        return jax.tree_util.tree_unflatten(u_def, ul)

    if control is None:  # the field's u: the input sample's leaves
        unpack_u = inputs_of
    else:  # the field's u: the controller's output, one flat vector
        u_shape = jax.eval_shape(lambda: control(
            jnp.asarray(0), cfg.t0, y0, jax.tree_util.tree_map(lambda a: a[0], inputs), None,
            args)[0])
        unravel_held = ravel_pytree(jax.tree_util.tree_map(
            lambda a: jnp.zeros(a.shape, a.dtype), u_shape))[1]

        def unpack_u(ul):
            return unravel_held(ul[0])

    def unpack(ul, af):
        return unpack_u(ul), args_of(af)

    def stages(yf, ul, t):  # one RK4 sub-step on flat states: next state, stage points
        u_k, args_k = unpack(ul, a_f)
        y1, pts = rk4.rk4_stages(field, t, kept.unpack(yf), u_k, args_k, h)
        return (kept.pack(y1), jnp.stack([ti for ti, _ in pts]),
                jnp.stack([kept.pack(z) for _, z in pts]))

    def field_flat(z, ul, af, t):
        u_k, args_k = unpack(ul, af)
        return kept.pack(field(t, z, u_k, args_k))

    def jacobian(zf, ul, t):  # d field / d z
        return kept.jacobian(lambda z: field_flat(z, ul, a_f, t), zf)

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

    def held(yf, ul, k, af):  # the sample's held input: the controller's output, flat
        u, _ = control(k, cfg.t0 + k.astype(float) * dt, kept.unpack(yf), inputs_of(ul), None,
                       args_of(af))
        return ravel_pytree(u)[0]

    def one_chunk(carry, xc):
        lam, g_args = carry
        st, uin, ctc, kc = xc
        tk = cfg.t0 + kc * dt  # as rk4.advance: t = t0 + k dt, then t + i h
        if control is None:
            uc = uin
        else:  # u_k = control(y_k), and G_k = du_k/dy_k at each sample start
            def held_twice(yf, ul, k, af):  # the output as jacfwd's aux: one evaluation
                u = held(yf, ul, k, af)
                return u, u

            # one jacfwd of the flat state: per leaf, as the field's, runs no faster and
            # compiles longer
            G, u_flat = jax.vmap(jax.jacfwd(held_twice, has_aux=True), (0, 0, 0, None))(
                st, uin, kc, a_f)  # (C, nu, N), (C, nu)
            uc = [u_flat]

        def sample_stages(y, uk, t):  # the S sub-steps' stage times and points, one sample
            def sub(yy, i):
                y1, ti, zi = stages(yy, uk, t + i * h)
                return y1, (ti, zi)
            return jax.lax.scan(sub, y, jnp.arange(S))[1]

        T, Z = jax.vmap(sample_stages)(st, uc, tk)  # (C, S, 4), (C, S, 4, N)
        M = C * S * 4  # stage points
        U4 = [jnp.broadcast_to(x[:, None, None], (C, S, 4) + x.shape[1:]).reshape(
            (M,) + x.shape[1:]) for x in uc]
        Tf, Zf = T.reshape(M), Z.reshape(M, N)
        J = jax.vmap(jacobian)(Zf, U4, Tf).reshape(C * S, 4, N, N)
        if control is None:
            ct_sub = jnp.zeros((C, S, N), ctc.dtype).at[:, -1].set(ctc).reshape(C * S, N)

            def back(l, j_c):
                Jk, ck = j_c
                mu, w = _substep_adjoint(l + ck, Jk, h)
                return l + ck + w, mu

            lam, mu = jax.lax.scan(back, lam, (J, ct_sub), reverse=True, unroll=_unroll(S))
            mu = mu.reshape(M, N)
        else:
            # the held input reads the sample's start state: after each sample's sub-steps,
            # lambda gains G^T (df/du)^T mu, so the recursion runs sample by sample
            B = jax.vmap(lambda z, u, t: jax.jacfwd(  # d field / d u at every stage point
                lambda uu: field_flat(kept.unpack(z), [uu], a_f, t))(u))(Zf, U4[0], Tf)
            # [J_i | B_i]: each stage's one product gives J_i^T mu_i and (df/du)^T mu_i
            JB = jnp.concatenate([J.reshape(C, S, 4, N, N), B.reshape(C, S, 4, N, -1)], -1)
            nu = JB.shape[-1] - N

            def back_sample(l, x):
                JBk, Gk, ck = x

                def sub(carry, JBs):
                    ll, cu = carry
                    mu_s, w = _substep_adjoint(ll, JBs, h)
                    return (ll + w[:N], cu + w[N:]), mu_s

                (l, ct_u), mu_k = jax.lax.scan(sub, (l + ck, jnp.zeros(nu, l.dtype)), JBk,
                                               reverse=True, unroll=_unroll(S))  # (S, 4, N)
                return l + _tmv(Gk, ct_u), (mu_k, ct_u)

            lam, (mu, ct_u) = jax.lax.scan(back_sample, lam, (JB, G, ctc), reverse=True)
            mu = mu.reshape(M, N)

        def vjp_au(z, ul, t, m):  # (d field / d(args, u))^T mu at one stage point
            uf = [ul[i] for i in ui]
            return jax.vjp(lambda af, uf: field_flat(kept.unpack(z), _with(ul, ui, uf), af, t),
                           a_f, uf)[1](m)

        if control is None:
            ga, gu = jax.vmap(vjp_au)(Zf, U4, Tf, mu)
            gu = [d.reshape((C, S * 4) + d.shape[1:]).sum(1) for d in gu]
        else:
            ga = jax.vmap(lambda z, u, t, m: jax.vjp(
                lambda af: field_flat(kept.unpack(z), [u], af, t), a_f)[1](m)[0])(Zf, U4[0], Tf, mu)

            def vjp_held(yf, ul, k, c):  # (du_k/d(args, inputs))^T ct_u
                uf = [ul[i] for i in ui]
                return jax.vjp(lambda af, uf: held(yf, _with(ul, ui, uf), k, af),
                               a_f, uf)[1](c)

            gh, gu = jax.vmap(vjp_held, (0, 0, 0, 0))(st, uin, kc, ct_u)
            g_args = [g + d.sum(0) for g, d in zip(g_args, gh)]
        g_args = [g + d.sum(0) for g, d in zip(g_args, ga)]
        return (lam, g_args), gu

    init = (jnp.zeros(N, ysf.dtype), [jnp.zeros_like(x) for x in a_f])
    (lam0, g_args), gu = jax.lax.scan(one_chunk, init, xs, reverse=True)
    gu = [d.reshape((nc * C,) + d.shape[2:])[:n] for d in gu]
    return (kept.unpack(lam0), _cotangent(a_leaves, a_def, ai, g_args),
            _cotangent(u_leaves, u_def, ui, gu))


def _unroll(S):
    """The backward chain's loops unrolled by a sample's sub-steps (up to 16): the chain is
    the backward pass's only sequential part, and a loop trip costs more than its few
    small mat-vecs."""
    return max(1, min(S, 16))


def _tmv(A, v):
    """``A^T v`` as a multiply and a sum: XLA fuses it with the slice of ``A`` it reads
    and with the elementwise work around it, where a ``dot`` is a kernel of its own beside
    a copy of its operand (``docs/performance.md``, "The discrete adjoint")."""
    return jnp.sum(A * v[:, None], axis=0)


def _substep_adjoint(lam_end, J, h):
    """One RK4 sub-step backwards, the reverse of ``rk4.rk4_stages``: from the cotangent
    ``lam_end`` (N,) of its end state and its stage Jacobians ``J`` (4, N, M), the
    stages' cotangents ``mu_i = dL/dk_i = b_i h lambda + a_i h J_{i+1}^T mu_{i+1}`` (4, N)
    and ``w = sum_i J_i^T mu_i`` (M,). The start state's cotangent is ``lam_end +
    w[:N]`` (= A^T lam_end for the sub-step's Jacobian A, which is never formed); columns
    of ``J`` past N (the held input's ``df/du``) give the input's cotangent, ``w[N:]``.
    Each ``J_i^T mu_i`` is computed once: it is both a term of ``w`` and what
    ``mu_{i-1}`` needs."""
    N = lam_end.shape[0]
    mu = [(rk4.RK4_B[3] * h) * lam_end]
    p = _tmv(J[3], mu[0])
    w = p
    for i in (2, 1, 0):
        mu.insert(0, (rk4.RK4_B[i] * h) * lam_end + (rk4.RK4_A[i] * h) * p[:N])
        p = _tmv(J[i], mu[0])
        w = w + p
    return jnp.stack(mu), w


trajectory.defvjp(_fwd, _bwd, symbolic_zeros=True)
