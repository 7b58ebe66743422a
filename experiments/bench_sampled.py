"""Benchmark: the 30 s digging task under the default 1 kHz sampled law, against what a user
would write instead. Two sections of ``python -m experiments.benchmarks``.

``forward_sampled``: one trajectory of the kinematic controller's sampled law (ch. 4,
exact Lie derivatives at each sample instant, held over the sample).
- hydrojax: ``teleop.simulate`` at the fewest RK4 sub-steps per sample reaching the stated
  ACCURACY against a reference (80 sub-steps, checked against 40).
- diffrax: the same loop, ``lax.scan`` over samples, the controller at each sample
  instant, then ``diffeqsolve`` over the sample with the same fixed-step classical RK4 and
  sub-steps.
- scipy: ``solve_ivp`` restarted at every sample with the held output, as a user would
  write it in Python; the jitted right-hand side (and, for LSODA and Radau, its jitted
  ``jacfwd``) and a jitted controller, all compiled before timing. Each method gets the
  loosest ``rtol`` (atol = rtol x each state's range) reaching the accuracy.
  Its loop costs the same per sample all along, so it is timed on ``windows`` windows
  spread over the task, each restarted from the reference state (the loop restarts every
  sample anyway), and scaled to the task's length (stated in the JSON). Its error is then
  per window, not accumulated over 30 s: a looser test than hydrojax's, so its
  ``speedup_vs_scipy`` is if anything too low.

Accuracy: the max over samples and physical states of |y - y_ref| / range(y_ref), the
range taken over the whole reference (``experiments._accuracy.rel_error``).

``sweep_e2e``: what a sweep user waits for. ``hydrojax sweep`` of 256 points (16 rho x 16
of the model's inertia mismatch) of the 30 s task, compile and I/O included, in a fresh
process with an empty cache, at ``forward_sampled``'s sub-steps (the stated accuracy; and
again at the default ones); against scipy's best method and tolerance from
``forward_sampled`` on 16 of the points (the 16 rho at one mismatch), each over the first
``scipy_seconds`` of the task, in 2 worker processes: each point's run scaled to 256
points of 30 s, plus each process's start and compile once (stated in the JSON).
"""

import json
import multiprocessing
import os
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from experiments._common import alternating, log, run_process
from hydrojax import teleop
from hydrojax.numerics import compiler, integrate, rk4
from hydrojax.numerics.solvers import RK4

ACCURACY = 1e-5  # one-sample (local) error, relative to each state's range
GLOBAL_NOTE = ("error of the whole 30 s run against the reference: not an accuracy test. "
               "Where a link sticks (t ~ 2.9 s, link 2 through zero velocity inside the "
               "friction's smoothing width) the sampled law chatters and the loop amplifies "
               "1e-8 to 1e-2 within 30 ms, for every step size, the reference's own half "
               "step included")
RTOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
METHODS = ("RK45", "LSODA", "Radau")
KIND = "kinematic"


def _problem(kind=KIND, rho=None, inertia=None):
    ctrl = teleop.Controller(kind=kind, passivation=None)
    setup = teleop.make_setup(ctrl)
    if rho is not None or inertia is not None:
        from hydrojax.studies import sweep

        names = (("gains.rho",) if rho is not None else ()) + (
            ("mismatch.inertia",) if inertia is not None else ())
        vals = [v for v in (rho, inertia) if v is not None]
        setup = sweep.apply(setup, names, jnp.asarray(vals, dtype=float))
    return ctrl, setup


class ScipyLoop:
    """``solve_ivp`` restarted at every 1 ms sample with the controller's output held: the
    Python loop a user would write around hydrojax's jitted right-hand side. The setup is
    an argument (flattened to one vector, so a call passes three arrays), compiled once for
    every point of a sweep; ``use(setup)`` switches to another point."""

    def __init__(self, ctrl, setup):
        X0 = teleop.initial_state(setup)
        y0, unravel = ravel_pytree(X0)
        law = teleop.sampled_control(ctrl)
        u0 = law(0, 0.0, X0, None, None, setup)[0]
        _, unravel_u = ravel_pytree(u0)
        _, unravel_s = ravel_pytree(setup)
        self.unravel = unravel

        def rhs(t, y, u, p):
            return ravel_pytree(teleop.field(t, unravel(y), unravel_u(u),
                                             (ctrl, unravel_s(p))))[0]

        def control(k, t, y, p):
            return ravel_pytree(law(k, t, unravel(y), None, None, unravel_s(p))[0])[0]

        self.rhs = compiler.jit(rhs)
        self.jac = compiler.jit(jax.jacfwd(rhs, argnums=1))
        self.control = compiler.jit(control)
        self.use(setup)
        f64 = np.float64(0.0)  # scipy passes numpy float64 times: the one program compiled
        u = np.asarray(self.control(np.int64(0), f64, self.y0, self.p))
        self.rhs(f64, self.y0, u, self.p).block_until_ready()
        self.jac(f64, self.y0, u, self.p).block_until_ready()

    def use(self, setup):
        self.p = np.asarray(ravel_pytree(setup)[0])
        self.y0 = np.asarray(ravel_pytree(teleop.initial_state(setup))[0])
        return self

    def run(self, y0, k0, n, method, rtol, atol, starts=None):
        """States after each of n samples from sample k0, and the right-hand-side calls.
        ``starts``: each sample's start state (n of them: the local error's test), else
        each sample starts where the last ended."""
        from scipy.integrate import solve_ivp

        dt, p = integrate.SAMPLE_DT, self.p
        y = np.asarray(y0 if starts is None else starts[0], dtype=float)
        out, calls = np.empty((n, y.size)), 0
        for i in range(n):
            k = k0 + i
            t = k * dt
            if starts is not None:
                y = starts[i]
            u = np.asarray(self.control(np.int64(k), np.float64(t), y, p))
            fun = lambda t, y, u=u: np.asarray(self.rhs(np.float64(t), y, u, p))  # noqa: E731
            kw = {} if method == "RK45" else {
                "jac": lambda t, y, u=u: np.asarray(self.jac(np.float64(t), y, u, p))}
            sol = solve_ivp(fun, (t, t + dt), y, method=method, rtol=rtol, atol=atol,
                            t_eval=(t + dt,), **kw)
            if sol.status != 0:
                raise FloatingPointError(f"solve_ivp {method}: {sol.message}")
            y = sol.y[:, -1]
            out[i], calls = y, calls + sol.nfev
        return out, calls


def _diffrax_loop(ctrl, seconds, substeps):
    import diffrax as dfx

    from experiments._accuracy import diffrax_rk4

    n = int(round(seconds / integrate.SAMPLE_DT))
    dt = integrate.SAMPLE_DT
    law = teleop.sampled_control(ctrl)
    solver = diffrax_rk4()

    def run(setup):
        term = dfx.ODETerm(lambda t, y, u: teleop.field(t, y, u, (ctrl, setup)))

        def sample(X, k):
            t = k * dt
            u = law(k, t, X, None, None, setup)[0]
            sol = dfx.diffeqsolve(term, solver, t0=t, t1=t + dt, dt0=dt / substeps, y0=X,
                                  args=u, saveat=dfx.SaveAt(t1=True),
                                  stepsize_controller=dfx.ConstantStepSize(),
                                  max_steps=substeps + 2)
            Xn = jax.tree_util.tree_map(lambda a: a[0], sol.ys)
            return Xn, Xn

        X0 = teleop.initial_state(setup)
        return integrate.stack_with_initial(X0, jax.lax.scan(sample, X0, jnp.arange(n))[1])

    return run


def _scale(ref):
    """Per-component range of the reference (atol = rtol x this), as a flat vector."""
    return np.asarray(ravel_pytree(jax.tree_util.tree_map(
        lambda a: jnp.maximum(jnp.ptp(a, axis=0), 1e-9 + 1e-6 * jnp.max(jnp.abs(a), axis=0)),
        ref))[0])


def _local_error(loop, ref, windows, n_win, method, rtol, atol):
    """The loop over each window, every sample restarted from the reference state: the
    worst one-sample error (``local_error``), the seconds and the right-hand-side calls."""
    flat_ref = np.asarray(jax.vmap(lambda X: ravel_pytree(X)[0])(ref))
    unravel_batch = jax.vmap(loop.unravel)
    wall, calls, ends = 0.0, 0, []
    for k0 in windows:
        t0 = time.perf_counter()
        ys, c = loop.run(None, k0, n_win, method, rtol, atol, starts=flat_ref[k0:k0 + n_win])
        wall += time.perf_counter() - t0
        calls += c
        ends.append(ys)
    ks = np.concatenate([np.arange(k0, k0 + n_win) for k0 in windows])
    return local_error(unravel_batch(jnp.asarray(np.concatenate(ends))), ref, ks), wall, calls


def local_error(ends, ref, ks):
    """max over samples k in ``ks`` and physical states of |end_k - ref_{k+1}| / range(ref),
    ``end_k``: one sample from ``ref_k``."""
    from experiments._accuracy import rel_error_scaled

    nxt = jax.tree_util.tree_map(lambda a: a[np.asarray(ks) + 1], ref)
    return rel_error_scaled(ends, nxt, ref)


def one_sample(ctrl, S):
    """``f(setup, states, ks)``: one sample of the sampled law and S RK4 sub-steps from
    each state (vmapped): hydrojax's local error."""
    dt = integrate.SAMPLE_DT
    law = teleop.sampled_control(ctrl)

    def plant(t, X, u, s):
        return teleop.field(t, X, u, (ctrl, s))

    def one(setup, X, k):
        t = k * dt
        u = law(k, t, X, None, None, setup)[0]
        return rk4.advance(plant, t, X, u, setup, dt, S, False, True)

    return compiler.jit(jax.vmap(one, in_axes=(None, 0, 0)))


def scipy_search(loop, ref, accuracy, windows, n_win, rtols=RTOLS, cap_s=300.0):
    """Per method, the loosest rtol (from loose to tight) whose windows reach ``accuracy``;
    a try past ``cap_s`` of windows ends the method's search."""
    scale = _scale(ref)
    rows = {}
    flat0 = np.asarray(ravel_pytree(jax.tree_util.tree_map(lambda a: a[0], ref))[0])
    for method in METHODS:
        loop.run(flat0, 0, 2, method, rtols[0], rtols[0] * scale)  # scipy's first-call costs
        tried = []
        for rtol in rtols:
            try:
                err, wall, calls = _local_error(loop, ref, windows, n_win, method, rtol,
                                                   rtol * scale)
            except FloatingPointError as e:
                tried.append({"rtol": rtol, "failed": str(e)})
                continue
            tried.append({"rtol": rtol, "windows_s": wall, "rel_error": err,
                          "rhs_calls": calls})
            if err <= accuracy or wall > cap_s:
                break
        good = [r for r in tried if r.get("rel_error", np.inf) <= accuracy]
        rows[method] = {"tried": tried, "reached_accuracy": bool(good),
                        "rtol": good[0]["rtol"] if good else None,
                        "windows_s": good[0]["windows_s"] if good else None,
                        "jacobian": None if method == "RK45" else "jitted jacfwd"}
        log(f"forward_sampled: scipy {method}: " + ", ".join(
            f"rtol {r['rtol']:g}: " + (f"{r['windows_s']:.2f} s, err {r['rel_error']:.1e}"
                                       if "windows_s" in r else "failed") for r in tried))
    return rows


def forward_sampled_section(seconds=30.0, accuracy=ACCURACY, quick=False):
    """``quick``: 0.5 s, the reference unchecked, sub-steps from 8, one scipy tolerance on one
    10-sample window, one timing round."""
    ctrl, setup = _problem()
    n = int(round(seconds / integrate.SAMPLE_DT))

    def sim(S):  # the setup as constants, as a user's one run (and diffrax's and scipy's)
        f = compiler.jit(lambda: teleop.simulate(ctrl, setup, seconds, solver=RK4(S)).y)
        return lambda s=None: f()

    from experiments._accuracy import rel_error

    R = 8 * integrate.SUBSTEPS
    log(f"forward_sampled: {seconds:g} s, {ctrl.kind} sampled law; reference at {R} "
        "sub-steps ...")
    ref = jax.block_until_ready(sim(R)())
    ks = np.arange(n)
    starts = jax.tree_util.tree_map(lambda a: a[:-1], ref)

    def local(S):
        return local_error(one_sample(ctrl, S)(setup, starts, ks), ref, ks)

    ref_check = None if quick else local(R // 2)
    for S in (8, 10, 16) if quick else (2, 3, 4, 5, 6, 8, 10, 16):
        hj_err = local(S)
        if hj_err <= accuracy:
            break
    run = sim(S)
    dfx_run = compiler.jit(_diffrax_loop(ctrl, seconds, S))
    glob = {"hydrojax": rel_error(run(), ref), "diffrax": rel_error(dfx_run(setup), ref),
            "reference_at_half_the_substeps": None if quick else rel_error(sim(R // 2)(), ref)}
    progs = {"hydrojax": run, "diffrax": lambda: dfx_run(setup)}
    if S != integrate.SUBSTEPS and not quick:  # the A/B of the sub-steps, same rounds
        progs["hydrojax_default_substeps"] = sim(integrate.SUBSTEPS)
    times = alternating(progs, rounds=1 if quick else 3)
    hj_s, dfx_s = min(times["hydrojax"]), min(times["diffrax"])
    default_s = min(times.get("hydrojax_default_substeps", times["hydrojax"]))
    log(f"forward_sampled: hydrojax {hj_s:.3f} s at {S} sub-steps (local err {hj_err:.1e}), "
        f"diffrax {dfx_s:.3f} s; scipy restarted each sample ...")
    n_win = 10 if quick else max(1, n // 30)  # 1 s windows of the 30 s task
    windows = [0] if quick else [0, n // 3, 2 * n // 3]
    loop = ScipyLoop(ctrl, setup)
    sp = scipy_search(loop, ref, max(accuracy, hj_err), windows, n_win,
                      rtols=(1e-7,) if quick else RTOLS)
    factor = n / (len(windows) * n_win)
    for r in sp.values():
        r["s"] = None if r["windows_s"] is None else r["windows_s"] * factor
    best = min((k for k in sp if sp[k]["s"] is not None), key=lambda k: sp[k]["s"],
               default=None)
    best_s = None if best is None else sp[best]["s"]
    return {"seconds": seconds, "controller": f"{ctrl.kind} (1 kHz sampled law, exact "
                                              "derivatives)",
            "stated_accuracy": accuracy,
            "accuracy": "one-sample (local) error: max over samples k and physical states "
                        "of |y_{k+1} - ref_{k+1}| / range(ref), y_{k+1} one sample from "
                        "ref_k",
            "reference": f"hydrojax RK4, {R} sub-steps", "reference_check": ref_check,
            "substeps": S, "hydrojax_s": hj_s, "hydrojax_local_error": hj_err,
            "default_substeps": integrate.SUBSTEPS, "hydrojax_default_substeps_s": default_s,
            "fewer_substeps_speedup": default_s / hj_s,
            "global_error": glob,
            "global_error_note": GLOBAL_NOTE,
            "diffrax_s": dfx_s, "diffrax_local_error": "hydrojax's (the same scheme and steps)",
            "diffrax": f"lax.scan over samples of diffeqsolve, classical RK4, {S} fixed steps",
            "rounds_s": times,
            "ratio_vs_diffrax": hj_s / dfx_s,
            "realtime_factor": seconds / hj_s,  # simulated seconds per wall second
            "ratio_vs_diffrax_per_round": [a / b for a, b in zip(times["hydrojax"],
                                                                 times["diffrax"])],
            "scipy": sp, "scipy_best_method": best, "scipy_best_s": best_s,
            "scipy_best_rtol": None if best is None else sp[best]["rtol"],
            "scipy_atol_scale": _scale(ref).tolist(),
            "scipy_timed": {"windows_start_sample": windows, "window_samples": n_win,
                            "scaled_by": factor,
                            "how": "solve_ivp restarted at each sample of each window from "
                                   "the reference state; time scaled to the task"},
            "speedup_vs_scipy": None if best_s is None else best_s / hj_s,
            "speedup_vs_scipy_is_lower_bound": True,
            "compiled_with": "hydrojax and diffrax: the setup as constants; scipy: the "
                             "setup as one flat argument (one program for every point of "
                             "a sweep; its calls cost solve_ivp's overhead far more)"}


# --- sweep_e2e -------------------------------------------------------------------------------


_WORKER = {}


def _scipy_point(job):
    """A worker: one point over the first ``seconds`` (the process's first call compiles)."""
    rho, inertia, seconds, method, rtol, scale = job
    jax.config.update("jax_enable_x64", True)
    ctrl, setup = _problem(rho=rho, inertia=inertia)
    if "loop" not in _WORKER:
        _WORKER["loop"] = ScipyLoop(ctrl, setup)
    loop = _WORKER["loop"].use(setup)
    n = int(round(seconds / integrate.SAMPLE_DT))
    t0 = time.perf_counter()
    loop.run(loop.y0, 0, n, method, rtol, rtol * np.asarray(scale))
    return time.perf_counter() - t0


def reference_scale(seconds):
    """Each state's range along the nominal point's trajectory (hydrojax at 80 sub-steps):
    scipy's atol per component is rtol times this, as in ``forward_sampled``."""
    ctrl, setup = _problem()
    f = compiler.jit(lambda: teleop.simulate(ctrl, setup, seconds,
                                             solver=RK4(8 * integrate.SUBSTEPS)).y)
    return _scale(f()).tolist()


def sweep_e2e_section(seconds=30.0, points=(16, 16), method="RK45", rtol=1e-6, scale=None,
                      substeps=integrate.SUBSTEPS, scipy_points=16, scipy_seconds=1.0,
                      layout="auto", default_too=True, rounds=3):
    """``method``, ``rtol``, ``scale``, ``substeps``: scipy's best method, its tolerance and
    atol scale, and hydrojax's sub-steps, all at the stated accuracy, from
    ``forward_sampled`` (the driver passes them; ``scale`` default: ``reference_scale``).
    ``default_too``: also time the sweep at the default sub-steps. ``rounds``: hydrojax's
    sweep and scipy's points alternate this many times (the best of each is quoted)."""
    scale = reference_scale(seconds) if scale is None else list(scale)
    nr, ng = points
    rho = f"1:24:{nr}"
    gains = f"mismatch.inertia=0.8:1.2:{ng}"

    def hydrojax_sweep(S):
        with tempfile.TemporaryDirectory() as d:
            argv = [sys.executable, "-m", "hydrojax.cli", "sweep", "--controller", KIND,
                    "--model", "imperfect", "--rho", rho, "--gains", gains,
                    "--duration", str(seconds), "--no-passivity", "--json", "--layout", layout,
                    "--substeps", str(S), "--out", os.path.join(d, "sweep")]
            env = {**os.environ, "HYDROJAX_CACHE_DIR": os.path.join(d, "cache")}
            log(f"sweep_e2e: hydrojax sweep, {nr * ng} points of {seconds:g} s, {S} "
                "sub-steps ...")
            t0 = time.perf_counter()
            code, out, err, peak = run_process(argv, env)
            wall = time.perf_counter() - t0
            if code != 0:
                raise RuntimeError(f"hydrojax sweep failed: {err.strip()[-400:]}")
            peaks.append(peak)
            return wall, json.loads(out), argv

    def scipy_points_run():
        rhos = np.linspace(1.0, 24.0, scipy_points)
        jobs = [(float(r), 1.0, scipy_seconds, method, rtol, scale) for r in rhos]
        log(f"sweep_e2e: scipy {method} rtol {rtol:g}, {scipy_points} points x "
            f"{scipy_seconds:g} s in 2 processes ...")
        t0 = time.perf_counter()
        with multiprocessing.get_context("spawn").Pool(2) as pool:
            point_s = pool.map(_scipy_point, jobs, chunksize=1)
        return time.perf_counter() - t0, point_s

    # rounds alternate the two engines; the default sub-steps' sweep runs once
    hj_rounds, sp_rounds, peaks = [], [], []
    for _ in range(rounds):
        hj_s, rows, argv = hydrojax_sweep(substeps)
        hj_rounds.append(hj_s)
        sp_rounds.append(scipy_points_run())
    default_s = (min(hj_rounds) if substeps == integrate.SUBSTEPS else
                 hydrojax_sweep(integrate.SUBSTEPS)[0] if default_too else None)
    n_ok = sum(bool(r["finite"]) for r in rows["rows"])
    factor = (nr * ng / scipy_points) * (seconds / scipy_seconds)

    def scaled(wall, point_s):
        work = sum(point_s) / 2  # the points' own runs, per process
        once = max(0.0, wall - work)  # spawning, importing, compiling: once per process
        return work * factor + once, once

    sp_scaled = [scaled(w, p) for w, p in sp_rounds]
    sp_s = min(x for x, _ in sp_scaled)
    hj_s = min(hj_rounds)
    sp_wall, point_s = min(sp_rounds, key=lambda r: r[0])
    once = min(o for _, o in sp_scaled)
    return {"command": "hydrojax " + " ".join(argv[3:-2]) + " --out DIR",
            "points": nr * ng, "seconds": seconds, "hydrojax_s": hj_s,
            "hydrojax_substeps": substeps,
            "hydrojax_default_substeps_s": default_s,
            "hydrojax_default_substeps": integrate.SUBSTEPS,
            "hydrojax_points_finite": n_ok,
            "hydrojax_chunk": rows["batch"], "hydrojax_layout": rows["layout"],
            "hydrojax_includes": "process start, import, trace, compile, run, I/O "
                                 "(empty cache)",
            "peak_rss_gib": None if None in peaks else max(peaks),
            "peak_rss_how": "the sweep process's peak resident memory (wait4's ru_maxrss), "
                            "the largest over its runs",
            "scipy_method": method, "scipy_rtol": rtol, "scipy_points_timed": scipy_points,
            "scipy_seconds_timed": scipy_seconds, "scipy_wall_s": sp_wall,
            "scipy_point_s": point_s, "scipy_scaled_by": factor,
            "scipy_once_per_process_s": once, "scipy_s": sp_s,
            "scipy_how": "solve_ivp restarted each sample, 2 spawned processes; each "
                         "point's run (sum / 2) scaled to every point and the whole task, "
                         "plus process start and compile once",
            "speedup_vs_scipy": sp_s / hj_s,
            "rounds_s": {"hydrojax": hj_rounds, "scipy_scaled": [x for x, _ in sp_scaled]},
            "speedup_vs_scipy_per_round": [x / h for (x, _), h in zip(sp_scaled, hj_rounds)],
            "speedup_vs_scipy_default_substeps": None if default_s is None
            else sp_s / default_s}
