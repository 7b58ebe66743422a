"""The model-agnostic fitting core: any pure JAX ``residual(params) -> array`` with a
parameter pytree, fitted over a ``parameters.Space``.

Methods: ``"lm"`` Levenberg–Marquardt and ``"gauss-newton"`` on the forward-mode Jacobian
(``jax.jacfwd``; for small parameter sets), ``"adam"`` and ``"lbfgs"`` (optax) on the
reverse-mode gradient. The loss is ``½|r|²``. Runs are deterministic (no randomness), show
progress through a callback, and checkpoint to an ``.npz`` (z, iteration, history, the
optimiser's state) every ``checkpoint_every`` iterations; calling ``fit`` again with the same
checkpoint resumes where it stopped.

At the optimum: standard errors from the Gauss–Newton approximation of the Fisher
information, ``cov_z = s²(JᵀJ)⁺`` with ``s² = |r|²/(m − n)``, mapped to the parameters by
the delta method; and an identifiability report: singular values of J (z is nominally
scaled, so they compare across units), numerical rank with the tolerance
``σ_max·max(m, n)·ε``, condition number, and the parameters that load on the directions
the data do not determine.
"""

import dataclasses
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from hydrojax import runtime
from identification.parameters import get

METHODS = ("lm", "gauss-newton", "adam", "lbfgs")
EPS = float(np.finfo(np.float64).eps)


@dataclasses.dataclass
class FitResult:
    values: dict
    std_err: dict
    loss: float
    iterations: int
    history: list
    z: Any
    params: Any
    identifiability: dict
    method: str
    wall_s: float
    resumed_from: int = 0
    extra: Any = None

    def to_json(self):
        return {"params": self.values, "std_err": self.std_err, "loss": self.loss,
                "iterations": self.iterations, "method": self.method,
                "identifiability": self.identifiability, "wall_s": self.wall_s,
                "resumed_from": self.resumed_from}


def _save(path, z, it, history, extra):
    tmp = path + ".tmp.npz"
    np.savez(tmp, z=np.asarray(z), iteration=it, history=np.asarray(history, dtype=float),
             **{f"state_{i}": np.asarray(v) for i, v in enumerate(extra)})
    os.replace(tmp, path)  # never a half-written checkpoint


def _load(path):
    with np.load(path, allow_pickle=False) as f:
        extra = [f[k] for k in sorted((k for k in f.files if k.startswith("state_")),
                                      key=lambda k: int(k.split("_")[1]))]
        return jnp.asarray(f["z"]), int(f["iteration"]), f["history"].tolist(), extra


def fit(residual, space, *, base=None, z0=None, method="lm", steps=100, lr=1e-2,
        tol=1e-12, checkpoint=None, checkpoint_every=1, progress=None, n_extra=0,
        extra0=None, raw=False, jacobian=None):
    """Minimise ``½|residual(params)|²`` over ``space`` (module docstring); ``base``: the
    pytree the frozen parameters come from (default: the space's nominal). With
    ``n_extra > 0`` the residual is ``residual(params, extra)`` and ``extra`` (a vector,
    from ``extra0`` or zeros) is fitted too — multiple shooting's segment states; the
    standard errors of the parameters then account for them. ``raw=True``: ``residual``
    takes the whole vector z = [z_params, extra] instead; ``jacobian(z)``: a structured
    Jacobian to use instead of ``jax.jacfwd`` (multiple shooting's block structure)."""
    runtime.require_x64("identification.core.fit")
    if method not in METHODS:
        raise ValueError(f"fit: method: expected one of {METHODS}, got {method!r}")
    if not (isinstance(steps, int) and steps >= 0):
        raise ValueError(f"fit: steps: expected a non-negative integer, got {steps!r}")
    base = space.nominal if base is None else base
    n = space.size

    def r_of(z):
        if raw:
            return jnp.ravel(residual(z))
        p = space.to_params(z[:n], base)
        return jnp.ravel(residual(p, z[n:]) if n_extra else residual(p))

    jac_of = jacobian or jax.jacfwd(r_of)

    def loss_of(z):
        r = r_of(z)
        return 0.5 * r @ r

    z = jnp.zeros(n) if z0 is None else jnp.asarray(z0, dtype=float)
    e = jnp.zeros(n_extra) if extra0 is None else jnp.asarray(extra0, dtype=float)
    z = jnp.concatenate([z, e])
    it, history, extra = 0, [], None
    if checkpoint and os.path.exists(checkpoint):
        z, it, history, extra = _load(checkpoint)
    resumed_from = it
    t0 = time.perf_counter()
    if method in ("lm", "gauss-newton"):
        z, it, history = _least_squares(r_of, jac_of, z, it, history, extra, method, steps,
                                        tol, checkpoint, checkpoint_every, progress)
    else:
        z, it, history = _optax(loss_of, z, it, history, extra, method, steps, lr, tol,
                                checkpoint, checkpoint_every, progress)
    r = r_of(z)
    J = jax.jit(jac_of)(z)
    std, ident = _uncertainty(space, z, np.asarray(r), np.asarray(J))
    loss = float(0.5 * r @ r)
    return FitResult(space.values(z[:n]), std, loss, it, history, z[:n],
                     space.to_params(z[:n], base), ident, method, time.perf_counter() - t0,
                     resumed_from, z[n:])


def _least_squares(r_of, jac_of, z, it, history, extra, method, steps, tol, ckpt, every,
                   progress):
    lm = method == "lm"
    lam = float(extra[0]) if extra else 1e-3
    rj = jax.jit(lambda z: (r_of(z), jac_of(z)))
    loss_j = jax.jit(lambda z: 0.5 * jnp.sum(r_of(z) ** 2))
    r, J = rj(z)
    loss = float(0.5 * r @ r)
    if not history:
        history = [loss]
    while it < steps:
        g, H = J.T @ r, J.T @ J
        accepted = False
        for _ in range(30):
            A = H + lam * jnp.diag(jnp.diag(H) + 1e-12) if lm else H
            dz = -jnp.linalg.lstsq(A, g)[0]
            new = float(loss_j(z + dz))
            if np.isfinite(new) and new <= loss:
                accepted = True
                break
            if lm:
                lam *= 4.0
            else:
                g = g * 0.5  # Gauss-Newton: halve the step
        if not accepted:
            break
        z = z + dz
        it += 1
        rel = (loss - new) / max(loss, EPS)
        loss = new
        history.append(loss)
        lam = max(lam / 3.0, 1e-12)
        r, J = rj(z)
        if progress:
            progress(it, loss)
        if ckpt and it % every == 0:
            _save(ckpt, z, it, history, [lam])
        if rel < tol:
            break
    if ckpt:
        _save(ckpt, z, it, history, [lam])
    return z, it, history


def _optax(loss_of, z, it, history, extra, method, steps, lr, tol, ckpt, every, progress):
    opt = optax.adam(lr) if method == "adam" else optax.lbfgs()
    state = opt.init(z)
    if extra:
        leaves, tree = jax.tree_util.tree_flatten(state)
        state = jax.tree_util.tree_unflatten(tree, [jnp.asarray(v) for v in extra])
    vg = optax.value_and_grad_from_state(loss_of) if method == "lbfgs" else \
        jax.value_and_grad(loss_of)

    @jax.jit
    def step(z, state):
        if method == "lbfgs":
            val, g = vg(z, state=state)
            upd, state = opt.update(g, state, z, value=val, grad=g, value_fn=loss_of)
        else:
            val, g = vg(z)
            upd, state = opt.update(g, state, z)
        return optax.apply_updates(z, upd), state, val

    prev = history[-1] if history else np.inf
    while it < steps:
        z, state, val = step(z, state)
        it += 1
        val = float(val)
        history.append(val)
        if progress:
            progress(it, val)
        if ckpt and it % every == 0:
            _save(ckpt, z, it, history, jax.tree_util.tree_leaves(state))
        if abs(prev - val) <= tol * max(abs(val), EPS):
            break
        prev = val
    if ckpt:
        _save(ckpt, z, it, history, jax.tree_util.tree_leaves(state))
    return z, it, history


def _uncertainty(space, z, r, J, s2=None):
    m, n = J.shape
    names = space.names()
    npar = space.size
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    tol = (sv[0] if sv.size else 0.0) * max(m, n) * EPS
    rank = int(np.sum(sv > tol))
    s2 = float(r @ r) / max(m - n, 1) if s2 is None else s2
    inv = np.zeros((n, n))
    for i in range(rank):
        inv += np.outer(Vt[i], Vt[i]) / sv[i] ** 2
    cov_z = s2 * inv

    def flat(z):
        p = space.to_params(z[:npar])
        return jnp.concatenate([jnp.ravel(jnp.asarray(get(p, q), dtype=float))
                                for q in space.paths])

    G = np.asarray(jax.jacfwd(flat)(jnp.asarray(z)))  # zero on the extra variables
    std = np.sqrt(np.maximum(np.diag(G @ cov_z @ G.T), 0.0))
    null = Vt[rank:]
    weak = [names[j] for j in range(npar)
            if null.size and np.max(np.abs(null[:, j])) > 0.5]
    if weak:
        std[[names.index(w) for w in weak]] = np.inf  # not determined by these data
    ident = {"rank": rank, "parameters": npar, "unknowns": n, "residuals": m,
             "singular_values": sv.tolist(),
             "condition": float(sv[0] / sv[rank - 1]) if rank else float("inf"),
             "rank_tolerance": float(tol), "unidentifiable": weak}
    return dict(zip(names, std.tolist())), ident


def cramer_rao(jacobian, space, z=None, *, n_extra=0, target=0.01):
    """What an experiment can identify, before fitting: the Cramér–Rao bound
    ``cov_z = (JᵀJ)⁺`` of residuals already in units of their noise (σ = 1), at ``z``
    (default: the nominal, with ``n_extra`` extra unknowns at 0), as relative standard
    deviations per parameter. ``poorly_identified``: parameters whose bound exceeds
    ``target`` (relative) — no unbiased estimator recovers them to that precision from
    these data; ``unidentifiable``: those on the Jacobian's null space."""
    z = jnp.zeros(space.size + n_extra) if z is None else jnp.asarray(z)
    J = np.asarray(jax.jit(jacobian)(z))
    std, ident = _uncertainty(space, z, np.zeros(J.shape[0]), J, s2=1.0)
    vals = space.values(z[:space.size])
    rel = {k: (std[k] / abs(vals[k]) if vals[k] else float("inf")) for k in std}
    return {"relative_std": rel, "target": target,
            "poorly_identified": [k for k, v in rel.items() if not v <= target],
            **{k: ident[k] for k in ("rank", "parameters", "condition", "unidentifiable")}}
