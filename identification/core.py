"""The model-agnostic fitting core: any pure JAX ``residual(params) -> array`` with a
parameter pytree, fitted over a ``parameters.Space``.

Methods: ``"lm"`` Levenberg–Marquardt and ``"gauss-newton"`` on the forward-mode Jacobian
(``jax.jacfwd``; for small parameter sets), ``"adam"`` and ``"lbfgs"`` (optax) on the
reverse-mode gradient. The loss is ``½|r|²``. Runs are deterministic (no randomness), show
progress through a callback, and save their progress to a resume file (``resume_file``, an
``.npz``: z, iteration, history, the optimiser's state) every ``save_every`` iterations;
calling ``fit`` again with the same resume file resumes where it stopped.

Every fit says why it stopped (``FitResult.status``: ``converged``, with the criterion in
``message``; ``max_steps``; ``line_search_failed``; ``diverged``; ``not_fitted``). A
resume file carries a fingerprint of its problem (parameter names, residual size, a hash of
the residual at the nominal, so of the data) and is refused by a different one. Passing
the data as ``data=`` (``residual(params, data)``) compiles each problem once: a second fit
of the same residual function and space on new data, or from a new start, reuses the
compiled programs (docs/identification.md has the numbers).

At the optimum:
- standard errors from the Gauss–Newton approximation of the Fisher information,
  ``cov_z = s²(JᵀJ)⁺`` with ``s² = |r|²/(m − n)``, mapped to the parameters by the delta
  method. They are right when the residuals are independent with a common variance;
- ``std_err_robust``: the heteroscedasticity- and autocorrelation-consistent (Newey–West)
  sandwich ``(JᵀJ)⁺ S (JᵀJ)⁺ · m/(m − n)``, with ``S`` the Bartlett-weighted sum of the
  residual-weighted Jacobian's autocovariances along the residual vector's order (time, for
  a time series), its bandwidth by Andrews' AR(1) plug-in. Measured residuals are
  coloured (unmodelled dynamics, filtered sensors): quote these;
- ``whiteness``: the Ljung–Box statistic of the residuals over ``lags`` lags, its p-value
  (small: the residuals are correlated, and ``std_err`` is too optimistic) and the lag-1
  autocorrelation;
- an identifiability report: singular values of J (z is nominally scaled, so they compare
  across units), numerical rank with the tolerance ``σ_max·max(m, n)·ε``, condition
  number, and the parameters that load on the directions the data do not determine.
"""

import dataclasses
import hashlib
import inspect
import numbers
import os
import re
import time
import weakref
from types import SimpleNamespace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from hydrojax.io import atomic
from hydrojax.numerics import compiler, runtime
from identification.parameters import get

METHODS = ("lm", "gauss-newton", "adam", "lbfgs")
STATUSES = ("converged", "max_steps", "line_search_failed", "diverged", "not_fitted")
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
    status: str = "converged"
    message: str = ""
    std_err_robust: dict = None
    whiteness: dict = None
    shooting: dict = None  # multiple shooting's continuation record (identification.shooting)

    def to_json(self):
        return {"params": self.values, "std_err": self.std_err,
                "std_err_robust": self.std_err_robust, "loss": self.loss,
                "iterations": self.iterations, "method": self.method,
                "status": self.status, "message": self.message,
                "whiteness": self.whiteness,
                "whiteness_p": (self.whiteness or {}).get("p_value"),
                "identifiability": self.identifiability, "wall_s": self.wall_s,
                "resumed_from": self.resumed_from,
                **({"shooting": self.shooting} if self.shooting else {})}


def _save(path, z, it, history, extra, fingerprint):
    atomic.savez(path, z=np.asarray(z), iteration=it, history=np.asarray(history, dtype=float),
                 fingerprint=np.asarray(fingerprint),
                 **{f"state_{i}": np.asarray(v) for i, v in enumerate(extra)})


def _load(path, fingerprint, n):
    try:
        with np.load(path, allow_pickle=False) as f:
            got = str(f["fingerprint"]) if "fingerprint" in f.files else None
            extra = [f[k] for k in sorted((k for k in f.files if k.startswith("state_")),
                                          key=lambda k: int(k.split("_")[1]))]
            z, it, history = jnp.asarray(f["z"]), int(f["iteration"]), f["history"].tolist()
    except Exception as e:  # truncated, not an npz, missing fields
        raise ValueError(f"fit: resume_file {path}: not a readable fit resume file "
                         f"({type(e).__name__}); delete it to start afresh") from None
    if got != fingerprint or z.shape != (n,):
        raise ValueError(f"fit: resume_file {path}: written by a different problem (its "
                         "parameters, residual or data differ); delete it or give another "
                         "path")
    return z, it, history, extra


def _fingerprint(space, n_extra, r0):
    """Names, sizes and the residual at the nominal (so the data): what a resume file must
    match to be resumed."""
    r0 = np.asarray(r0, dtype=float)
    scale = float(np.max(np.abs(r0))) if r0.size and np.all(np.isfinite(r0)) else 1.0
    h = hashlib.sha256(np.round(r0 / (scale or 1.0), 9).tobytes()).hexdigest()[:16]
    return f"{','.join(space.names())}|{n_extra}|{r0.size}|{h}"


_COMPILED = weakref.WeakKeyDictionary()  # residual -> {structure: (space, programs)}


def _programs(residual, space, base, n_extra, raw, jacobian, with_data):
    """The jitted residual, Jacobian and loss of one problem, built once per residual
    function, space and base: a later fit on new data or from a new start reuses them."""
    key = (id(space), id(base), n_extra, raw, jacobian, with_data)
    try:
        per = _COMPILED.setdefault(residual, {})
        # the programs refer to the residual weakly, or the entry would keep its own key
        # (and the data its closure holds) alive for ever
        ref = weakref.ref(residual)
    except TypeError:  # not weak-referenceable: build afresh each time
        per, ref = {}, (lambda: residual)
    if key in per and per[key][0][0] is space and per[key][0][1] is base:
        return per[key][1]
    lead = ("z",) if raw else ("params", "extra") if n_extra else ("params",)
    tail = ("data",) if with_data else ()
    why = {"residual": "raw=True: the whole vector z" if raw else
           f"n_extra={n_extra}: the extra unknowns second" if n_extra else "",
           "jacobian": "the whole vector z"}
    for name, fn, args in (("residual", residual, lead + tail),
                           ("jacobian", jacobian, ("z",) + tail)):
        try:
            sig = None if fn is None else inspect.signature(fn)
        except (TypeError, ValueError):  # a builtin or C callable: called unchecked
            sig = None
        if sig is None:
            continue
        try:
            sig.bind(*args)
        except TypeError:
            said = "; ".join(filter(None, [why[name], "data= given: the data last" if
                                           with_data else "no data="]))
            raise ValueError(f"fit: {name}: expected {name}({', '.join(args)}) ({said}), "
                             f"got a function of {sig}") from None
    n = space.size

    def r_of(z, data):
        args = () if data is None else (data,)
        fn = ref()
        if raw:
            return jnp.ravel(fn(z, *args))
        p = space.to_params(z[:n], base)
        return jnp.ravel(fn(p, z[n:], *args) if n_extra else fn(p, *args))

    if jacobian is None:
        # the residual rides along as jacfwd's aux: one primal pass, not two
        def rj_of(z, data):
            def both(z):
                r = r_of(z, data)
                return r, r
            J, r = jax.jacfwd(both, has_aux=True)(z)
            return r, J
    else:
        def rj_of(z, data):
            return r_of(z, data), jacobian(z) if data is None else jacobian(z, data)

    def loss_of(z, data):
        r = r_of(z, data)
        return 0.5 * r @ r

    progs = SimpleNamespace(r=compiler.jit(r_of), loss=compiler.jit(loss_of),
                            rj=compiler.jit(rj_of),
                            loss_of=loss_of, G=compiler.jit(_leaves_jacobian(space)),
                            steps={})
    per[key] = ((space, base), progs)
    return progs


def _leaves_jacobian(space):
    """z -> d(fitted leaves)/dz, for the delta method (zero on any extra unknowns)."""
    n = space.size

    def flat(z):
        p = space.to_params(z[:n])
        return jnp.concatenate([jnp.ravel(jnp.asarray(get(p, q), dtype=float))
                                for q in space.paths])

    return jax.jacfwd(flat)


def fit(residual, space, *, base=None, z0=None, start=None, data=None, method="lm",
        steps=100, lr=1e-2, tol=1e-8, resume_file=None, save_every=1, progress=None,
        n_extra=0, extra0=None, raw=False, jacobian=None):
    """Minimise ``½|residual(params)|²`` over ``space`` (module docstring).

    Args:
        residual: a pure JAX function ``residual(params[, data]) -> array`` (any shape,
            raveled), or see ``n_extra`` and ``raw``.
        space: the fitted parameters (``parameters.Space``: paths, bounds, scales).
        base: the pytree the frozen parameters come from (default: the space's nominal).
        z0, start: the start, as the unconstrained vector (``space.to_z``) or as a
            parameter pytree; not both (default: the nominal).
        data: a pytree of arrays given to the residual as its last argument, so the
            compiled programs are reused across data sets. They are traced: what must
            be a Python value (a sample period ``dt``, a length) belongs in the
            residual's closure, not here.
        method: ``"lm"``, ``"gauss-newton"`` (forward-mode Jacobian), ``"adam"`` or
            ``"lbfgs"`` (optax, reverse-mode gradient).
        steps: iterations at most (an integer >= 0; 0 returns the start).
        lr: Adam's learning rate.
        tol: the relative loss decrease below which the fit has converged: the decrease
            of the last step, or (LM, Gauss–Newton) the one the next Gauss–Newton step
            predicts, ``½ gᵀ(JᵀJ)⁺g``; 0: to the rounding floor. The default is scipy
            ``least_squares``'s ``ftol``.
        resume_file: an ``.npz`` path: the fit's progress is saved there every
            ``save_every`` iterations, and a later call with the same problem resumes
            from it.
        progress: ``progress(iteration, loss)`` after each iteration.
        n_extra, extra0: with ``n_extra > 0`` the residual is ``residual(params, extra[,
            data])`` and ``extra`` (a vector, from ``extra0`` or zeros) is fitted too —
            multiple shooting's segment states; the parameters' standard errors account
            for them.
        raw: ``residual`` takes the whole vector z = [z_params, extra] instead.
        jacobian: ``jacobian(z[, data])``, a structured Jacobian to use instead of
            ``jax.jacfwd`` (multiple shooting's block structure).

    Returns:
        A ``FitResult``: values, standard errors (white and robust), loss, status and
        message, history, identifiability and whiteness.

    Raises:
        ValueError: an unknown method, a bad ``steps``, ``z0`` or ``extra0``, a residual
            or jacobian that does not take the arguments it is given (``residual(params,
            extra, data)`` with ``n_extra`` and ``data``, …), a ``data`` leaf the residual
            needs as a Python value, a residual not finite at the start, or a resume
            file that is unreadable or written by another problem.
        RuntimeError: float64 is off (``hydrojax.configure()``).
    """
    runtime.require_x64("identification.core.fit")
    if method not in METHODS:
        raise ValueError(f"fit: method: expected one of {METHODS}, got {method!r}")
    if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 0:
        raise ValueError(f"fit: steps: expected a non-negative integer, got {steps!r}")
    steps = int(steps)
    base = space.nominal if base is None else base
    n = space.size
    z = _start(space, z0, start)
    e = jnp.zeros(n_extra) if extra0 is None else jnp.asarray(extra0, dtype=float)
    if e.shape != (n_extra,):
        raise ValueError(f"fit: extra0: expected {n_extra} numbers, got shape {e.shape}")
    z = jnp.concatenate([z, e])
    progs = _programs(residual, space, base, n_extra, raw, jacobian, data is not None)
    least_squares = method in ("lm", "gauss-newton")
    rj = None
    try:
        if least_squares:  # the Jacobian is needed at the start anyway
            rj = progs.rj(z, data)
            r0 = np.asarray(rj[0])
        else:
            r0 = np.asarray(progs.r(z, data))
    except TypeError as e:  # JAX's concretisation errors are TypeErrors
        leaf = re.search(r"depends on the value of the argument (data(?:\[[^\]]*\])*)",
                         str(e))
        if leaf is None:
            raise
        raise ValueError(
            f"fit: data: {leaf.group(1)} is used where a Python value is needed (a sample "
            "period such as dt, a length, a shape, an if), but data= is traced so that one "
            "compiled program serves every data set: expected arrays the residual computes "
            f"with; give {leaf.group(1)} to the residual another way (a closure or "
            "functools.partial)") from e
    if not np.all(np.isfinite(r0)):
        raise ValueError(f"fit: the residual is not finite at the start "
                         f"({int(np.sum(~np.isfinite(r0)))} of {r0.size} entries NaN or inf)")
    fingerprint = resume_file and _fingerprint(space, n_extra, progs.r(
        jnp.zeros(n + n_extra), data))
    it, history, extra = 0, [], None
    if resume_file and os.path.exists(resume_file):
        z, it, history, extra = _load(resume_file, fingerprint, n + n_extra)
        rj = None
    resumed_from = it
    t0 = time.perf_counter()
    if least_squares:
        z, it, history, status, message, rj = _least_squares(
            progs, z, data, it, history, extra, method, steps, tol, resume_file, save_every,
            progress, fingerprint, rj)
    else:
        z, it, history, status, message = _optax(progs, z, data, it, history, extra, method,
                                                 steps, lr, tol, resume_file, save_every,
                                                 progress, fingerprint)
        rj = progs.rj(z, data)
    r, J = (np.asarray(a) for a in rj)
    G = np.asarray(progs.G(z))
    std, robust, ident, white = _uncertainty(space, r, J, G)
    return FitResult(values=space.values(z[:n]), std_err=std, loss=float(0.5 * r @ r),
                     iterations=it, history=history, z=z[:n],
                     params=space.to_params(z[:n], base), identifiability=ident,
                     method=method, wall_s=time.perf_counter() - t0,
                     resumed_from=resumed_from, extra=z[n:], status=status, message=message,
                     std_err_robust=robust, whiteness=white)


def _start(space, z0, start):
    n = space.size
    if z0 is not None and start is not None:
        raise ValueError("fit: give the start as start= (parameters) or z0= (the vector), "
                         "not both")
    if start is not None:
        return space.to_z(start)
    if z0 is None:
        return jnp.zeros(n)
    if not isinstance(z0, (np.ndarray, jax.Array, list, tuple)) or isinstance(z0, tuple) \
            and hasattr(z0, "_fields"):
        raise ValueError(f"fit: z0: expected the unconstrained vector of {n} numbers "
                         f"(space.to_z(params)), got a {type(z0).__name__}; give a parameter "
                         "pytree as start=")
    v = np.asarray(z0, dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"fit: z0: expected {n} finite numbers (one per name in "
                         f"space.names()), got shape {v.shape}")
    return jnp.asarray(v)


def _least_squares(progs, z, data, it, history, extra, method, steps, tol, resume,
                   every, progress, fingerprint, rj=None):
    """LM or Gauss–Newton from z; returns (z, it, history, status, message, (r, J) at z)."""
    lm = method == "lm"
    lam = float(extra[0]) if extra else 1e-3
    r, J = progs.rj(z, data) if rj is None else rj
    loss = float(0.5 * r @ r)
    if not history:
        history = [loss]
    status, message = ("not_fitted", "steps=0: the start, not fitted") if steps == 0 else \
        ("max_steps", f"stopped at the step limit ({steps}) before the tolerance")
    while it < steps:
        g, H = J.T @ r, J.T @ J
        predicted = float(-0.5 * g @ jnp.linalg.lstsq(H, -g)[0])  # Gauss–Newton's
        if predicted <= tol * max(loss, EPS):
            status, message = "converged", (f"the next Gauss–Newton step's predicted relative "
                                            f"decrease {predicted / max(loss, EPS):.3g} <= tol "
                                            f"{tol:g}")
            break
        accepted, first, trial = False, None, None
        for attempt in range(30):
            A = H + lam * jnp.diag(jnp.diag(H) + 1e-12) if lm else H
            dz = -jnp.linalg.lstsq(A, g)[0]
            first = float(jnp.abs(g @ dz)) if first is None else first
            if attempt == 0:  # most first tries are taken, and need the Jacobian there next
                trial = progs.rj(z + dz, data)
                new = float(0.5 * trial[0] @ trial[0])
            else:
                trial, new = None, float(progs.loss(z + dz, data))
            if np.isfinite(new) and new <= loss:
                accepted = True
                break
            if lm:
                lam *= 4.0
            else:
                g = g * 0.5  # Gauss-Newton: halve the step
        if not accepted:
            if first <= 1e3 * EPS * max(loss, EPS):  # the first step's predicted decrease
                status, message = "converged", "no step lowers the loss: at its rounding floor"
            else:
                status, message = "line_search_failed", ("no step lowered the loss in 30 "
                                                         f"tries (damping {lam:.3g})")
            break
        z = z + dz
        it += 1
        rel = (loss - new) / max(loss, EPS)
        loss = new
        history.append(loss)
        lam = max(lam / 3.0, 1e-12)
        r, J = progs.rj(z, data) if trial is None else trial
        if progress:
            progress(it, loss)
        if resume and it % every == 0:
            _save(resume, z, it, history, [lam], fingerprint)
        if rel <= tol:
            status, message = "converged", f"relative loss decrease {rel:.3g} <= tol {tol:g}"
            break
    if resume:
        _save(resume, z, it, history, [lam], fingerprint)
    return z, it, history, status, message, (r, J)


def _optax(progs, z, data, it, history, extra, method, steps, lr, tol, resume, every,
           progress, fingerprint):
    opt = optax.adam(lr) if method == "adam" else optax.lbfgs()
    state = opt.init(z)
    if extra:
        leaves, tree = jax.tree_util.tree_flatten(state)
        state = jax.tree_util.tree_unflatten(tree, [jnp.asarray(v) for v in extra])
    step = progs.steps.get((method, lr))
    if step is None:
        loss_of = progs.loss_of
        vg = optax.value_and_grad_from_state(loss_of) if method == "lbfgs" else \
            jax.value_and_grad(loss_of)

        @compiler.jit
        def step(z, state, data):
            if method == "lbfgs":
                val, g = vg(z, data, state=state)
                upd, state = opt.update(g, state, z, value=val, grad=g,
                                        value_fn=lambda z: loss_of(z, data))
            else:
                val, g = vg(z, data)
                upd, state = opt.update(g, state, z)
            return optax.apply_updates(z, upd), state, val

        progs.steps[(method, lr)] = step
    status, message = ("not_fitted", "steps=0: the start, not fitted") if steps == 0 else \
        ("max_steps", f"stopped at the step limit ({steps}) before the tolerance")
    prev = history[-1] if history else np.inf
    while it < steps:
        new_z, state, val = step(z, state, data)
        val = float(val)
        if not np.isfinite(val):
            status, message = "diverged", f"the loss became {val} at iteration {it + 1}"
            break
        z = new_z
        it += 1
        history.append(val)
        if progress:
            progress(it, val)
        if resume and it % every == 0:
            _save(resume, z, it, history, jax.tree_util.tree_leaves(state), fingerprint)
        if abs(prev - val) <= tol * max(abs(val), EPS):
            status, message = "converged", f"relative loss change <= tol {tol:g}"
            break
        prev = val
    if resume:
        _save(resume, z, it, history, jax.tree_util.tree_leaves(state), fingerprint)
    return z, it, history, status, message


def ljung_box(r, lags=None):
    """Whiteness of a residual sequence: the Ljung–Box statistic
    ``Q = m(m+2) Σ_{k≤h} ρ_k²/(m−k)`` over ``h = lags`` (default ``min(20, m // 5)``, at
    least 1), its p-value under white residuals (χ² with h degrees of freedom) and ρ_1.
    ``ρ_k = Σ_t d_t d_{t+k} / Σ_t d_t²`` with ``d = r − mean(r)``, the convention of
    statsmodels' ``acorr_ljungbox``."""
    r = np.asarray(r, dtype=float).ravel()
    m = r.size
    h = int(lags or max(1, min(20, m // 5)))
    d = r - r.mean()
    c0 = float(d @ d)
    if m < 3 or c0 == 0.0:
        return {"statistic": 0.0, "lags": h, "p_value": 1.0, "lag1_autocorrelation": 0.0}
    rho = np.array([float(d[:-k] @ d[k:]) / c0 for k in range(1, h + 1)])
    q = m * (m + 2) * float(np.sum(rho**2 / (m - np.arange(1, h + 1))))
    p = float(jax.scipy.special.gammaincc(h / 2.0, q / 2.0))
    return {"statistic": q, "lags": h, "p_value": p, "lag1_autocorrelation": float(rho[0])}


def newey_west_bandwidth(r):
    """Andrews' (1991) AR(1) plug-in bandwidth for the Bartlett kernel, as a lag count:
    ``ceil(1.1447 (α m)^(1/3))``, ``α = 4ρ²/((1−ρ)²(1+ρ)²)``, at most ``m // 4`` (0 for
    m < 4). ``ρ`` is the no-intercept least-squares AR(1) coefficient of ``r``, clipped to
    ±0.97."""
    r = np.asarray(r, dtype=float).ravel()
    m = r.size
    if m < 4:
        return 0
    rho = float(np.clip(r[:-1] @ r[1:] / max(float(r[:-1] @ r[:-1]), 1e-300), -0.97, 0.97))
    alpha = 4 * rho**2 / ((1 - rho) ** 2 * (1 + rho) ** 2)
    return int(min(m // 4, np.ceil(1.1447 * (alpha * m) ** (1 / 3))))


def bartlett_sum(u, L):
    """Newey and West's (1987) Bartlett-weighted sum of the series ``u`` (rows in time
    order, shape (m, n)) at lag truncation ``L``: ``Σ_{|l|≤L} (1 − |l|/(L+1)) C_l`` with the
    unnormalised ``C_l = Σ_t u_t u_{t−l}ᵀ`` (``C_{−l} = C_lᵀ``), an (n, n) matrix. No
    demeaning and no division by m (statsmodels' ``S_hac_simple(u, nlags=L)``)."""
    S = u.T @ u
    for lag in range(1, L + 1):
        C = u[lag:].T @ u[:-lag]
        S += (1.0 - lag / (L + 1.0)) * (C + C.T)
    return S


def long_run_covariance(v):
    """``Var(Σ_t v_t) ≈ m Σ_l E[v_t v_{t−l}ᵀ]`` of the score series ``v`` (shape (m, n),
    rows in time order), an (n, n) matrix: Andrews and Monahan's (1992) prewhitened
    Newey–West estimator. A VAR(1) ``v_t = A v_{t−1} + u_t`` (least squares, no intercept;
    only when m > 2n + 2) takes out most of the correlation, ``bartlett_sum(u, L)`` with
    ``L = newey_west_bandwidth`` of u's row means estimates the rest (scaled by
    m/len(u) for the row the VAR loses), and ``(I − A)⁻¹`` recolours it. Without the
    prewhitening, Newey–West undercovers badly on strongly coloured residuals
    (docs/identification.md)."""
    m, n = v.shape
    A = np.zeros((n, n))
    if m > 2 * n + 2:
        A = np.linalg.lstsq(v[:-1], v[1:], rcond=None)[0].T
        # a near-unit root would blow the recolouring up: shrink A inside the unit circle
        rad = np.max(np.abs(np.linalg.eigvals(A))) if n else 0.0
        A = A * (0.97 / rad) if rad > 0.97 else A
    u = v[1:] - v[:-1] @ A.T if np.any(A) else v
    L = newey_west_bandwidth(np.mean(u, axis=1) if n > 1 else u[:, 0])
    S = bartlett_sum(u, L) * (m / u.shape[0])
    B = np.linalg.inv(np.eye(n) - A)
    return B @ S @ B.T


def _uncertainty(space, r, J, G, s2=None):
    m, n = J.shape
    names = space.names()
    npar = space.size
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r)) and np.all(np.isfinite(G))):
        # a derivative that is infinite at the optimum (a square root at 0, a kink): no
        # Fisher information to speak of, and the SVD would not converge
        inf = dict.fromkeys(names, float("inf"))
        ident = {"rank": 0, "parameters": npar, "unknowns": n, "residuals": m,
                 "singular_values": [], "condition": float("inf"), "rank_tolerance": None,
                 "unidentifiable": list(names),
                 "note": "the Jacobian at the optimum is not finite "
                         f"({int(np.sum(~np.isfinite(J)))} entries)"}
        return inf, (None if s2 is not None else dict(inf)), ident, \
            (ljung_box(r) if s2 is None and np.all(np.isfinite(r)) else None)
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    tol = (sv[0] if sv.size else 0.0) * max(m, n) * EPS
    rank = int(np.sum(sv > tol))
    white = s2 is None
    s2 = float(r @ r) / max(m - n, 1) if s2 is None else s2
    inv = np.zeros((n, n))
    for i in range(rank):
        inv += np.outer(Vt[i], Vt[i]) / sv[i] ** 2
    cov_z = s2 * inv
    std = np.sqrt(np.maximum(np.diag(G @ cov_z @ G.T), 0.0))
    null = Vt[rank:]
    weak = [names[j] for j in range(npar)
            if null.size and np.max(np.abs(null[:, j])) > 0.5]
    robust = None
    if white:  # the sandwich, for residuals that are not white
        cov_r = inv @ long_run_covariance(J * r[:, None]) @ inv * (m / max(m - n, 1))
        robust = np.sqrt(np.maximum(np.diag(G @ cov_r @ G.T), 0.0))
    if weak:
        idx = [names.index(w) for w in weak]
        std[idx] = np.inf  # not determined by these data
        if robust is not None:
            robust[idx] = np.inf
    ident = {"rank": rank, "parameters": npar, "unknowns": n, "residuals": m,
             "singular_values": sv.tolist(),
             "condition": float(sv[0] / sv[rank - 1]) if rank else float("inf"),
             "rank_tolerance": float(tol), "unidentifiable": weak}
    return (dict(zip(names, std.tolist())),
            None if robust is None else dict(zip(names, robust.tolist())), ident,
            ljung_box(r) if white else None)


def cramer_rao(jacobian, space, z=None, *, n_extra=0, target=0.01):
    """What an experiment can identify, before fitting: the Cramér–Rao bound
    ``cov_z = (JᵀJ)⁺`` of residuals already in units of their noise (σ = 1), at ``z``
    (default: the nominal, with ``n_extra`` extra unknowns at 0), as relative standard
    deviations per parameter. ``poorly_identified``: parameters whose bound exceeds
    ``target`` (relative) — no unbiased estimator recovers them to that precision from
    these data; ``unidentifiable``: those on the Jacobian's null space."""
    z = jnp.zeros(space.size + n_extra) if z is None else jnp.asarray(z)
    J = np.asarray(compiler.jit(jacobian)(z))
    G = np.asarray(_leaves_jacobian(space)(z))
    std, _, ident, _ = _uncertainty(space, np.zeros(J.shape[0]), J, G, s2=1.0)
    vals = space.values(z[:space.size])
    rel = {k: (std[k] / abs(vals[k]) if vals[k] else float("inf")) for k in std}
    return {"relative_std": rel, "target": target,
            "poorly_identified": [k for k, v in rel.items() if not v <= target],
            **{k: ident[k] for k in ("rank", "parameters", "condition", "unidentifiable")}}
