"""Everything measured side by side in one process: ``python -m experiments.benchmarks
[--json] [--quick] [--only SECTION ...]``.

Sections (each a function returning a JSON-ready dict):

``forward_sampled``  the 30 s digging task under the kinematic controller's 1 kHz sampled
             law: hydrojax at the fewest sub-steps reaching a one-sample error of 1e-5,
             diffrax's RK4 in the same sample loop, scipy ``solve_ivp`` restarted at
             every sample (``experiments/bench_sampled.py``).
``sweep_e2e``  ``hydrojax sweep`` of 256 points of that task in a fresh process, against
             scipy's best method from forward_sampled on 16 points in 2 processes, scaled;
             the sweep process's peak resident memory (``experiments/bench_sampled.py``).
``forward``  the full closed loop (kinematic controller of ch. 4, the continuous-time
             teleoperator: joystick, flywheel, valves, compressible actuators, backhoe,
             operator, soil and box; 30 s of digging logged at 1 kHz) with hydrojax's RK4
             at the fewest sub-steps per sample reaching the stated ACCURACY, against
             scipy ``solve_ivp`` (RK45, LSODA, Radau; the jitted right-hand side — and
             for the implicit ones its jitted ``jacfwd`` — called from scipy, tolerances
             scaled per state component) and diffrax (the same fixed-step classical RK4,
             ``SaveAt`` the samples). Accuracy: the max over samples and state components
             of the error relative to each component's range, against a reference
             (hydrojax RK4 at 80 sub-steps, checked against 40); each scipy method is
             given the loosest ``rtol`` in 1e-3 ... 1e-10 that reaches the same accuracy.
``batch``    time per trajectory for batch 1 ... 256 (``bench_sweep.batch_section``).
``devices``  1 -> 2 CPU devices at batch 256 (``bench_sweep.devices_section``).
``grad``     gradient of a 30 s output-error loss of the hydraulic slave (valve commands
             in, strokes and pressures out) w.r.t. every parameter leaf over the forward
             run: ``adjoint=DiscreteAdjoint()`` (the discrete adjoint across time,
             hydrojax/numerics/adjoint.py; the goal's number) beside the scan's checkpointed
             reverse mode (the default); the forward-mode Jacobian of the residuals; XLA's
             buffer sizes (arguments + outputs + temporaries) for the adjoint, with and
             without the scan's checkpointing.
``grad_closed_loop``  gradient of a 30 s closed-loop output-error loss (the kinematic
             controller's 1 kHz sampled law on the calibrated plant: strokes and chamber
             pressures against a log) w.r.t. every plant parameter leaf, by
             ``teleop.simulate(adjoint=DiscreteAdjoint())`` (the discrete adjoint through the
             held law), over the forward run alone, alternating rounds; XLA's buffer sizes
             of the gradient program.
``cold_start``  ``hydrojax demo`` from a fresh process with an empty cache folder, then
             the identical command again (the compiled program loaded): per round, in
             alternating processes (``experiments.perf.cli_rerun``; quick: a 0.1 s
             ``simulate``).
``fit``      wall time of the identification fits, and the valve PRBS fit against scipy
             ``least_squares`` over ``solve_ivp`` (``bench_fit.fit_section``).
``flops``    XLA's cost analysis of one 1 kHz sample of the batch-256 closed loop (the
             controller plus each RK4 sub-step: XLA counts a loop body once) times the
             samples, over the measured batch time, against this machine's FP64 peak:
             measured (``measured_fp64_peak_gflops``, a float64 matrix product; the
             goal's) and the data sheet's estimate beside it.
``accelerator``  only when named: the batched sweep at 256 ... 65,536 points and one
             trajectory on JAX's first device, against the committed CPU numbers
             (``experiments/bench_accelerator.py``; ``--quick``: small sizes, CPU).

``--quick``: CI-sized checks that every section runs, not the goals' numbers, with as
few compilations as each section allows (compilation, not running, is what they cost):
forward_sampled 0.5 s (sub-steps from 8, one scipy tolerance on one 10-sample window),
sweep_e2e 16 points of 50 ms in the array layout (scipy: 4 points of 10 ms),
forward and grad 0.5 s (one reference, the setup as constants throughout, one scipy
tolerance with scipy's own finite-difference Jacobian; of the gradients the adjoint's
only), the batched sections 50 ms of the kinematic controller (its loop compiles
several times faster than the locked 2nd-order one's) in the array layout (the SoA
program's trace and compile alone take ~30 s), at batch 256 only (devices: 64,
in this process, which asks for two CPU devices before JAX starts; one short round of the
machine's ceiling), the poses fit, the flops count read off the batch program; its
sections run in two worker processes (``--jobs``, ``QUICK_GROUPS``). Its JSON says which
controller and layout each section timed. Quote ratios, not times: the
machines are shared (docs/performance.md, "--quick").
"""

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import hydrojax as hj
from experiments import bench_accelerator, bench_fit, bench_sampled, bench_sweep
from experiments._accuracy import diffrax_rk4, rel_error
from experiments._common import OUT, alternating, best_of, log
from hydrojax import teleop
from hydrojax.io import units
from hydrojax.numerics import adaptive, compiler, integrate, solvers
from hydrojax.numerics.solvers import RK4, Adaptive, Checkpointed, DiscreteAdjoint
from hydrojax.studies import slave_demo, sweep

CHECKPOINTED = Checkpointed()
STORED = Checkpointed(samples=False, substeps=False)  # no checkpointing

SECTIONS = ("forward_sampled", "forward", "sweep_e2e", "grad_closed_loop", "batch", "devices",
            "fit", "cold_start", "grad", "flops")
#: run only when named (``--only accelerator``): at its full sizes it is a GPU's job
ON_REQUEST = ("accelerator",)
RTOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
QUICK_RTOLS = (1e-7,)  # --quick: one try per scipy method, no pilot run
AD_RTOLS = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9)  # hydrojax's adaptive step, loose to tight
QUICK_AD_RTOLS = (1e-6,)


# --- forward ---------------------------------------------------------------------------------


class _Timeout(Exception):
    pass


def _scipy_runs(ctrl, setup, seconds, target, cap_s, start=None, rtols=RTOLS, jac=True):
    """Each method at the loosest of ``rtols`` reaching the target accuracy (trying them
    from ``start[method]`` on, tighter each time); a run past ``cap_s`` stops the search.
    ``jac``: LSODA and Radau get the jitted ``jacfwd`` (else scipy's finite differences;
    ``--quick``, which saves its ~11 s compilation)."""
    from scipy.integrate import solve_ivp

    X0 = teleop.initial_state(setup)
    y0, unravel = ravel_pytree(X0)
    ctx = (ctrl, setup)
    flat = compiler.jit(lambda t, y: ravel_pytree(teleop.field(t, unravel(y), None, ctx))[0])
    jacobian = compiler.jit(jax.jacfwd(lambda t, y: ravel_pytree(
        teleop.field(t, unravel(y), None, ctx))[0], argnums=1))
    n = int(round(seconds / integrate.SAMPLE_DT))
    ts = np.arange(n + 1) * integrate.SAMPLE_DT
    # scipy passes t as a Python float or a numpy float64 (weak/strong types: two compiled
    # programs); every call casts to float64, so the warm-up compiles the one program used
    flat(np.float64(0.0), np.asarray(y0)).block_until_ready()
    if jac:
        jacobian(np.float64(0.0), np.asarray(y0)).block_until_ready()
    unravel_batch = jax.vmap(unravel)
    ref = jax.tree_util.tree_map(lambda a: a[:n + 1], target["ref"])
    # per-component scale for atol: each state's range along the reference (a careful
    # user's choice, and a generous one to scipy)
    scale = np.asarray(ravel_pytree(jax.tree_util.tree_map(
        lambda a: jnp.maximum(jnp.ptp(a, axis=0), 1e-9 + 1e-6 * jnp.max(jnp.abs(a), axis=0)),
        ref))[0])
    rows = {}
    for method in ("RK45", "LSODA", "Radau"):
        tried = []
        first = rtols.index((start or {}).get(method, rtols[0]))
        for rtol in rtols[first:]:
            deadline = time.perf_counter() + cap_s
            calls = [0]

            def fun(t, y, calls=calls, deadline=deadline):
                calls[0] += 1
                if time.perf_counter() > deadline:
                    raise _Timeout
                return np.asarray(flat(np.float64(t), y))

            def jfun(t, y):
                return np.asarray(jacobian(np.float64(t), y))

            t0 = time.perf_counter()
            try:
                kw = {"jac": jfun} if jac and method != "RK45" else {}
                sol = solve_ivp(fun, (0.0, ts[-1]), np.asarray(y0), method=method, t_eval=ts,
                                rtol=rtol, atol=rtol * scale, **kw)
                wall = time.perf_counter() - t0
                ok = sol.status == 0 and sol.y.shape[1] == len(ts)
                err = rel_error(unravel_batch(jnp.asarray(sol.y.T)), ref) if ok else np.inf
            except _Timeout:
                wall, err = np.inf, np.inf
            tried.append({"rtol": rtol, "s": wall, "rel_error": err, "rhs_calls": calls[0]})
            if not np.isfinite(wall) or err <= target["rel_error"]:
                break
        good = [r for r in tried if r["rel_error"] <= target["rel_error"]]
        rows[method] = {"s": good[0]["s"] if good else None, "tried": tried,
                        "reached_accuracy": bool(good), "cap_s": cap_s,
                        "jacobian": None if method == "RK45" else (
                            "jitted jacfwd" if jac else "scipy finite differences")}
    return rows


def _diffrax_fn(ctrl, setup, seconds, substeps):
    import diffrax as dfx

    n = int(round(seconds / integrate.SAMPLE_DT))
    ts = jnp.arange(n + 1) * integrate.SAMPLE_DT
    ctx = (ctrl, setup)
    term = dfx.ODETerm(lambda t, y, args: teleop.field(t, y, None, ctx))
    solver = diffrax_rk4()

    def run(X0):
        sol = dfx.diffeqsolve(term, solver, t0=0.0, t1=ts[-1],
                              dt0=integrate.SAMPLE_DT / substeps, y0=X0,
                              saveat=dfx.SaveAt(ts=ts),
                              stepsize_controller=dfx.ConstantStepSize(),
                              max_steps=n * substeps + 16)
        return sol.ys

    return compiler.jit(run)


ACCURACY = 1e-4  # stated accuracy of the forward comparison (relative to each state's range)


def forward_section(seconds=30.0, cap_s=600.0, accuracy=ACCURACY, quick=False):
    """``quick``: one reference (40 sub-steps, not checked at 20), the sub-step search from
    8 on (0.5 s of the transient needs 8), every program with the setup as constants (no
    traced timing), scipy at ``QUICK_RTOLS`` without the pilot run."""
    ctrl = teleop.Controller(kind="kinematic", sampled=False)  # the continuous-time law
    setup = teleop.make_setup(ctrl)

    def sim(substeps):
        return compiler.jit(lambda s: teleop.simulate(ctrl, s, seconds, solver=RK4(substeps)).y)

    def sim_constants(substeps):
        f = compiler.jit(lambda: teleop.simulate(ctrl, setup, seconds, solver=RK4(substeps)).y)
        return lambda s: f()

    R = (4 if quick else 8) * integrate.SUBSTEPS
    log(f"forward: {seconds:g} s closed loop, reference at {R} sub-steps"
        + ("" if quick else f", checked at {R // 2}") + " ...")
    # quick: every program with the setup as constants, no check of the reference, no
    # traced-setup timing (each is one more compilation; quick numbers are not the goals')
    ref = jax.block_until_ready((sim_constants if quick else sim)(R)(setup))
    ref_check = None if quick else rel_error(sim(R // 2)(setup), ref)
    # the fewest sub-steps per 1 ms sample that reach the stated accuracy
    for S in (8, 10, 16, 20) if quick else (2, 3, 4, 5, 6, 8, 10, 16, 20):
        run = (sim_constants if quick else sim)(S)
        hj_err = rel_error(run(setup), ref)
        if hj_err <= accuracy:
            break
    # hydrojax's adaptive step (teleop.simulate(solver=Adaptive(rtol)), the library's atol):
    # the loosest rtol reaching the accuracy, from loose to tight, one compile each (a
    # tolerance is static); its step count from one more program (not in quick mode)
    def ad(r):
        return compiler.jit(lambda s: teleop.simulate(ctrl, s, seconds,
                                                      solver=Adaptive(rtol=r)).y)(setup)

    ad_tried = []
    for rtol in QUICK_AD_RTOLS if quick else AD_RTOLS:
        ad_tried.append({"rtol": rtol, "rel_error": rel_error(ad(rtol), ref)})
        if ad_tried[-1]["rel_error"] <= accuracy:
            break
    ad_rtol = ad_tried[-1]["rtol"]
    ad_ok = ad_tried[-1]["rel_error"] <= accuracy
    steps = None if quick else int(compiler.jit(lambda s: adaptive.sample_states(
        lambda t, X, u, s: teleop.field(t, X, u, (ctrl, s)), teleop.initial_state(s),
        s, int(round(seconds / integrate.SAMPLE_DT)), integrate.SAMPLE_DT,
        solver=Adaptive(rtol=ad_rtol))[1])(setup))
    # Every engine compiles the setup as constants, as a user running one simulation would
    # (diffrax's and scipy's right-hand sides close over it): XLA then folds every
    # parameter-only expression. ``hydrojax_traced_s``: the setup as a traced pytree, as
    # sweeps and fits run it (measured ~1.5x slower for this loop).
    if quick:
        hj_traced_s = None
    else:
        hj_traced_s = best_of(run, setup)
        run = sim_constants(S)
    log(f"forward: hydrojax RK4 at {S} sub-steps (setup traced: "
        + ("not timed" if hj_traced_s is None else f"{hj_traced_s:.3f} s")
        + f"), rel error {hj_err:.2e}; adaptive at rtol {ad_rtol:g}, "
          f"rel error {ad_tried[-1]['rel_error']:.2e}, steps {steps}; diffrax ...")
    progs = {"hydrojax_rk4": lambda: run(setup), "hydrojax_adaptive": lambda: ad(ad_rtol)}
    try:
        dfx_run = _diffrax_fn(ctrl, setup, seconds, S)
        X0 = teleop.initial_state(setup)
        dfx_err = rel_error(dfx_run(X0), ref)
        progs["diffrax"] = lambda: dfx_run(X0)
    except ImportError:
        dfx_err = None
    rounds = alternating(progs, rounds=1 if quick else 3)
    hj_rk4_s, ad_s = min(rounds["hydrojax_rk4"]), min(rounds["hydrojax_adaptive"])
    dfx_s = min(rounds["diffrax"]) if "diffrax" in rounds else None
    hj_s, hj_method = (ad_s, "adaptive") if ad_ok and ad_s < hj_rk4_s else (hj_rk4_s, "rk4")
    target = {"ref": ref, "rel_error": max(hj_err, accuracy)}
    log(f"forward: scipy solve_ivp (RK45, LSODA, Radau), {seconds:g} s")
    if quick:
        sp = _scipy_runs(ctrl, setup, seconds, target, cap_s, rtols=QUICK_RTOLS, jac=False)
    else:
        pilot = max(seconds / 20, 0.1)  # the loosest adequate rtol, found on a short run first
        start = {k: v["tried"][-1]["rtol"] for k, v in _scipy_runs(
            ctrl, setup, pilot, target, cap_s / 10).items()}
        sp = _scipy_runs(ctrl, setup, seconds, target, cap_s, start)
    times = [r["s"] for r in sp.values() if r["s"] is not None]
    best = min(times) if times else None
    return {"seconds": seconds, "samples_hz": 1 / integrate.SAMPLE_DT, "substeps": S,
            "stated_accuracy": accuracy,
            "controller": "kinematic (continuous-time closed loop)",
            "accuracy": "max |y - y_ref| / range(y_ref) over samples and physical states",
            "reference": f"hydrojax RK4, {R} sub-steps", "reference_check": ref_check,
            "hydrojax_s": hj_s, "hydrojax_method": hj_method,
            "hydrojax_rk4_s": hj_rk4_s, "hydrojax_traced_s": hj_traced_s,
            "hydrojax_rel_error": hj_err,
            "adaptive": {"how": "teleop.simulate(solver=Adaptive(rtol)): diffrax Tsit5, PI "
                                "step control, atol the library's "
                                f"{solvers.ATOL:g}; the loosest rtol reaching the accuracy",
                         "rtol": ad_rtol, "reached_accuracy": ad_ok, "s": ad_s,
                         "rel_error": ad_tried[-1]["rel_error"], "steps": steps,
                         "tried": ad_tried},
            "rounds_s": rounds,
            "compiled_with": "the setup as constants in every engine (hydrojax_traced_s: as "
                             "a traced pytree)",
            "diffrax_s": dfx_s, "diffrax_rel_error": dfx_err,
            "scipy": sp, "scipy_best_s": best,
            "scipy_best_method": min((k for k in sp if sp[k]["s"] is not None),
                                     key=lambda k: sp[k]["s"], default=None),
            "speedup_vs_scipy": None if best is None else best / hj_s,
            "speedup_vs_scipy_is_lower_bound": not all(r["reached_accuracy"]
                                                       for r in sp.values()),
            "ratio_vs_diffrax": None if dfx_s is None else hj_rk4_s / dfx_s,
            "ratio_vs_diffrax_is": "hydrojax's RK4 over diffrax's, the same scheme and steps"}


# --- grad --------------------------------------------------------------------------------------


def _buffers_gib(compiled):
    m = compiled.memory_analysis()
    total = (m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes
             - m.alias_size_in_bytes)
    return total / 2**30


def grad_section(seconds=30.0, quick=False):
    p = hj.default_params()
    n = int(round(seconds / integrate.SAMPLE_DT))
    s0, u = slave_demo.step_inputs(p, n)

    def outputs(params, ck=CHECKPOINTED):
        y = hj.simulate(slave_demo.field, s0, params, u, adjoint=ck).y
        return jnp.concatenate([y.x / units.INCH, y.P1 / units.PSI,
                                y.P2 / units.PSI], axis=1)

    data = compiler.jit(outputs)(p) * 1.01  # any log: the cost does not depend on it

    def loss(params, ck=CHECKPOINTED):
        return 0.5 * jnp.mean((outputs(params, ck) - data) ** 2)

    leaves = [x for x in jax.tree_util.tree_leaves(p) if jnp.issubdtype(
        jnp.asarray(x).dtype, jnp.floating)]
    n_params = int(sum(np.size(x) for x in leaves))
    log(f"grad: {seconds:g} s slave, {n_params} parameters: forward, reverse, jacfwd ...")
    def compiled(f):  # one compilation serves the timing and XLA's memory analysis
        return compiler.jit(f).lower(p).compile()

    # the goal's reverse mode: the discrete adjoint computed across time
    # (hydrojax/numerics/adjoint.py);
    # beside it the scan's own reverse mode, checkpointed (the default; quick: not timed)
    progs = {"forward": compiled(loss), "adjoint": compiled(jax.grad(lambda q: loss(q,
                                                                                    DiscreteAdjoint())))}
    if not quick:
        progs["scan"] = compiled(jax.grad(loss))
    times = alternating(progs, p, rounds=1 if quick else 4)
    t_fwd, t_adj = min(times["forward"]), min(times["adjoint"])
    t_rev = min(times["scan"]) if "scan" in times else None
    adj, rev = progs["adjoint"], progs.get("scan")
    resid = lambda params: jnp.ravel(outputs(params) - data)  # noqa: E731
    # quick: neither the forward-mode Jacobian nor the uncheckpointed gradient (compiles)
    t_jf = None if quick else best_of(compiled(jax.jacfwd(resid)), p, repeat=1)
    mem = {"adjoint": _buffers_gib(adj), True: None if quick else _buffers_gib(rev),
           False: None if quick else _buffers_gib(compiled(jax.grad(lambda q: loss(q, STORED))))}
    g = adj(p)
    ratio = (lambda t: None if t is None else t / t_fwd)  # noqa: E731
    return {"seconds": seconds, "samples": n, "parameters": n_params,
            "forward_s": t_fwd, "reverse_mode": "adjoint=DiscreteAdjoint()", "rounds_s": times,
            "reverse_over_forward_per_round": [a / f for a, f in zip(times["adjoint"],
                                                                     times["forward"])],
            "reverse_s": t_adj, "reverse_over_forward": t_adj / t_fwd,
            "reverse_scan_s": t_rev, "reverse_scan_over_forward": ratio(t_rev),
            "jacfwd_s": t_jf, "jacfwd_over_forward": ratio(t_jf),
            "peak_mem_gib_adjoint": mem["adjoint"],
            "peak_mem_gib_checkpoint": mem[True], "peak_mem_gib_no_checkpoint": mem[False],
            "gradient_finite": bool(all(np.all(np.isfinite(x))
                                        for x in jax.tree_util.tree_leaves(g)))}


def grad_closed_loop_section(seconds=30.0, quick=False):
    ctrl = teleop.Controller(kind="kinematic", passivation=None)
    setup = teleop.make_setup(ctrl)
    p = setup.params
    scale = jnp.array([units.INCH, units.PSI, units.PSI])

    def outputs(params, ck=CHECKPOINTED):
        y = teleop.simulate(ctrl, dataclasses.replace(setup, params=params), seconds, adjoint=ck).y
        return jnp.concatenate([y.slave.x / scale[0], y.slave.P1 / scale[1],
                                y.slave.P2 / scale[2]], axis=1)

    def loss(params, data, ck=CHECKPOINTED):
        y = outputs(params, ck)
        return 0.5 * jnp.mean((y - data) ** 2), y

    n_params = int(sum(np.size(x) for x in jax.tree_util.tree_leaves(p)
                       if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)))
    log(f"grad_closed_loop: {seconds:g} s closed loop, {n_params} plant parameters ...")
    shape = jax.eval_shape(outputs, p)
    zeros = jnp.zeros(shape.shape, shape.dtype)
    progs = {"forward": compiler.jit(loss).lower(p, zeros).compile(),
             "adjoint": compiler.jit(jax.grad(lambda q, d: loss(q, d, DiscreteAdjoint())[0])).lower(
                 p, zeros).compile()}
    # the log: the model's own outputs, 1 % off (the cost does not depend on it), from the
    # timed forward program itself (it returns them: one compilation fewer)
    data = progs["forward"](p, zeros)[1] * 1.01
    # five rounds: a ratio of two minima, each steadier over more rounds on a noisy machine
    times = alternating(progs, p, data, rounds=1 if quick else 5)
    ratios = [a / f for a, f in zip(times["adjoint"], times["forward"])]
    g = progs["adjoint"](p, data)
    return {"seconds": seconds, "controller": "kinematic (1 kHz sampled law)",
            "parameters": n_params, "reverse_mode": "teleop.simulate(adjoint=DiscreteAdjoint())",
            "rounds_s": times, "forward_s": min(times["forward"]),
            "reverse_s": min(times["adjoint"]),
            "reverse_over_forward": min(times["adjoint"]) / min(times["forward"]),
            "reverse_over_forward_per_round": ratios,
            "peak_mem_gib": _buffers_gib(progs["adjoint"]),
            "peak_mem_gib_forward": _buffers_gib(progs["forward"]),
            "gradient_finite": bool(all(np.all(np.isfinite(x))
                                        for x in jax.tree_util.tree_leaves(g)))}


def cold_start_section(quick=False):
    import tempfile

    from experiments.perf import cli_rerun

    with tempfile.TemporaryDirectory() as d:
        # quick: a 0.1 s simulate, whose program compiles in seconds, not the demo's
        argv = (["simulate", "--controller", "kinematic", "--duration", "0.1", "--json"]
                if quick else ["demo", "--out", d, "--json", "--quiet"])
        res = cli_rerun.measure(1 if quick else 3, argv)
    return {"command": "hydrojax " + " ".join(a if a != d else "DIR" for a in argv),
            "rounds": res["rounds"], "rerun_over_first": res["ratio_median"],
            "rerun_over_first_max": res["ratio_max"],
            "how": "per round: an empty HYDROJAX_CACHE_DIR, the first run, the rerun; "
                   "each a fresh process"}


# --- flops -------------------------------------------------------------------------------------


def fp64_peak_gflops(fma_units=2):
    """cores x GHz x FP64 lanes (8 with AVX-512, 4 with AVX2) x 2 (FMA) x FMA units per core
    (2 on most Xeon Scalable parts: an assumption, stated in the output)."""
    flags = open("/proc/cpuinfo").read() if os.path.exists("/proc/cpuinfo") else ""
    lanes = 8 if "avx512f" in flags else 4 if "avx2" in flags else 2
    mhz = [float(line.split(":")[1]) for line in flags.splitlines() if line.startswith("cpu MHz")]
    ghz = (max(mhz) if mhz else 2000.0) / 1000
    cores = os.cpu_count() or 1
    return {"cores": cores, "ghz": ghz, "fp64_lanes": lanes, "fma_units_assumed": fma_units,
            "peak_gflops": cores * ghz * lanes * 2 * fma_units}


def measured_fp64_peak_gflops(n=2048, repeats=5):
    """The float64 rate this machine reaches on the kernel that comes closest to its peak:
    an n x n matrix product (2 n^3 flops), the best of ``repeats`` runs through NumPy's
    BLAS and through XLA (``jnp.dot``), on every core. A measured ceiling, not the data
    sheet's: no AVX-512 assumed, turbo and the shared machine's load included."""
    import numpy as np

    a = np.random.default_rng(0).standard_normal((n, n))
    b = np.random.default_rng(1).standard_normal((n, n))
    dot = jax.jit(jnp.dot)
    ja, jb = jnp.asarray(a), jnp.asarray(b)
    dot(ja, jb).block_until_ready()
    rates = {}
    for name, fn in (("numpy", lambda: a @ b), ("xla", lambda: dot(ja, jb).block_until_ready())):
        best = min(_timed(fn) for _ in range(repeats))
        rates[name] = 2.0 * n**3 / best / 1e9
    return {"measured_peak_gflops": max(rates.values()), "measured_peak_by": rates,
            "measured_peak_how": f"float64 {n}x{n} matrix product, best of {repeats}, "
                                 "NumPy's BLAS and XLA; the larger"}


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def flops_section(seconds=1.0, batch=256, kind=bench_sweep.KIND, quick=False, layout="soa"):
    """XLA's cost analysis counts a loop's body once, whatever its trip count, so one
    sample's FLOPs are assembled: the sampled controller's evaluation (exact Lie
    derivatives; none for a continuous controller) plus ``SUBSTEPS`` RK4 sub-steps, each
    counted from a program with a single sub-step (a one-trip loop, which XLA removes).
    ``quick``: the sub-step is not compiled on its own (~20 s) but read off the timed batch
    program, whose count holds each loop body once — one sub-step plus the rest of a
    sample's body, so ``SUBSTEPS`` times it over-counts that rest (an upper bound).

    The rate is the batch's as ``hydrojax sweep`` runs it, sharded over one CPU device per
    core (``bench_sweep.as_a_sweep_runs_s``), against a peak measured on every core;
    ``one_device_s`` and ``fraction_of_measured_peak_one_device`` are the batch on one."""
    ctrl = teleop.Controller(kind=kind, passivation=None)
    setup = teleop.make_setup(ctrl)
    vals = jnp.linspace(6.0, 18.0, batch)
    S = integrate.SUBSTEPS

    def flops_of(compiled):
        c = compiled.cost_analysis()
        return float((c[0] if isinstance(c, list) else c).get("flops", 0.0))  # none: all folded

    def cost(fn):
        return flops_of(compiler.jit(jax.vmap(fn)).lower(vals).compile())

    def state(rho):
        s = sweep.apply(setup, ("gains.rho",), rho[None])
        return s, teleop.initial_state(s)

    def controller(rho):  # the initial state and, if sampled, the controller at it
        s, X0 = state(rho)
        return X0 if ctrl.continuous else teleop.control(X0, 0.0, ctrl, s)

    def one_substep(rho):  # the same, then one RK4 sub-step of the sample's length / S
        s, X0 = state(rho)
        h = integrate.SAMPLE_DT / S
        return teleop.simulate(ctrl, s, h, dt=h, solver=RK4(1), adjoint=STORED).y

    batched = bench_sweep._batched(seconds, layout=layout, kind=kind)  # the batch section's
    c_ctrl = cost(controller)
    if quick:
        c_sub = flops_of(batched.lower(vals.reshape(batch, 1)).compile()) - c_ctrl  # cached
    else:
        c_sub = cost(one_substep) - c_ctrl
    per_sample = c_ctrl + S * c_sub
    n = int(round(seconds / integrate.SAMPLE_DT))
    t1 = best_of(batched, vals.reshape(batch, 1))
    t, devices, where = bench_sweep.as_a_sweep_runs_s(seconds, batch, kind, layout)
    flops = per_sample * n
    peak = fp64_peak_gflops()
    measured = measured_fp64_peak_gflops(1024 if quick else 2048)
    return {"batch": batch, "controller": kind, "layout": layout, "seconds": seconds,
            "substeps": S, "devices": devices, "timed_in": where,
            "timed_how": "the batch sharded over one CPU device per core, as hydrojax sweep "
                         "runs it (the peak is measured on every core too)",
            "one_device_s": t1,
            "fraction_of_measured_peak_one_device": flops / t1 / 1e9
            / measured["measured_peak_gflops"],
            "flops_controller_batch": c_ctrl, "flops_per_substep_batch": c_sub,
            "flops_per_sample_batch": per_sample,
            "substep_counted_from": ("the batch program (quick: an upper bound)" if quick
                                     else "a one-sub-step program"),
            "flops": flops, "s": t, "achieved_gflops": flops / t / 1e9, **peak,
            "fraction_of_peak": flops / t / 1e9 / peak["peak_gflops"], **measured,
            "fraction_of_measured_peak": flops / t / 1e9 / measured["measured_peak_gflops"],
            "note": "per sample: controller + substeps x one RK4 sub-step, each from XLA's "
                    "cost analysis (which counts a loop body once); the initial-state "
                    "construction is included in the controller's count (small); XLA counts "
                    "a transcendental as one flop"}


# --- driver ------------------------------------------------------------------------------------


def _commit():
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                              text=True, cwd=os.path.dirname(__file__), timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def run(sections=SECTIONS, quick=False):
    if quick and "devices" in sections:  # the devices section then runs in this process:
        bench_sweep.two_cpu_devices()      # no second interpreter, JAX and set-up to start
    from hydrojax.plant.params import DEFAULT_READING

    out = {"quick": quick, "jax": jax.__version__, "reading": DEFAULT_READING,
           "jax_devices": [str(d) for d in jax.devices()]}
    T = 0.5 if quick else 30.0
    for name in sections:
        t0 = time.perf_counter()
        try:
            out[name] = _LAST[name] = dict(_section(name, T, quick), quick=quick)
        except Exception as e:  # a broken section must not lose the others' numbers
            log(f"{name}: FAILED: {e!r}")
            out[name] = {"error": repr(e)}
        out[name]["section_wall_s"] = time.perf_counter() - t0
        out[name]["commit"] = _commit()  # partial reruns merge: each section says what it timed
        out[name]["reading"] = DEFAULT_READING  # ... and on which plant
        log(f"{name}: done in {out[name]['section_wall_s']:.1f} s")
    return out


def _section(name, T, quick):
    """One section; full runs are 30 s (forward, grad) or 1 s (the batched sections, the
    locked 2nd-order controller). Quick runs: module docstring."""
    t1, kind, layout = (0.05, "kinematic", "array") if quick else (1.0, bench_sweep.KIND, "soa")
    return {
        "forward_sampled": lambda: bench_sampled.forward_sampled_section(T, quick=quick),
        "sweep_e2e": lambda: _sweep_e2e(quick),
        "forward": lambda: forward_section(T, cap_s=10.0 if quick else 900.0, quick=quick),
        "batch": lambda: bench_sweep.batch_section(
            t1, (256,) if quick else (1, 4, 16, 64, 256), kind, quick, layout),
        "devices": lambda: bench_sweep.devices_section(
            t1, 64 if quick else 256, kind, layout, weak=not quick,
            rounds=1 if quick else 2, repeats=2000 if quick else 8000),
        "grad": lambda: grad_section(0.5 if quick else 30.0, quick),
        "grad_closed_loop": lambda: grad_closed_loop_section(0.5 if quick else 30.0, quick),
        "cold_start": lambda: cold_start_section(quick),
        "fit": lambda: bench_fit.fit_section(quick),
        "flops": lambda: flops_section(t1, kind=kind, quick=quick, layout=layout),
        "accelerator": lambda: bench_accelerator.accelerator_section(quick),
    }[name]()


def _sweep_e2e(quick):
    """scipy's side of the sweep uses ``forward_sampled``'s best method, tolerance and atol
    scale: from this run, else from the last full run's JSON, else RK45 at 1e-6 and the
    reference's ranges."""
    prev = _LAST.get("forward_sampled")
    if prev is None and not quick and os.path.exists(os.path.join(OUT, "benchmarks.json")):
        with open(os.path.join(OUT, "benchmarks.json")) as f:
            prev = json.load(f).get("forward_sampled")
    kw = {}
    if prev and prev.get("scipy_best_method") and prev.get("quick", quick) == quick:
        kw = dict(method=prev["scipy_best_method"], rtol=prev["scipy_best_rtol"],
                  scale=prev["scipy_atol_scale"], substeps=prev["substeps"])
    if quick:
        return bench_sampled.sweep_e2e_section(0.05, (4, 4), scipy_points=4,
                                               scipy_seconds=0.01, layout="array",
                                               default_too=False, rounds=1, **kw)
    return bench_sampled.sweep_e2e_section(30.0, **kw)


QUICK_NOTE = ("--quick: CI-sized checks that every section runs (short runs, one round, "
              "few tolerances); these numbers are not the goals' numbers")
_LAST = {}  # this run's sections so far (sweep_e2e reads forward_sampled's)

GOALS = [("forward_sampled", "speedup_vs_scipy", ">=", 30),
         ("forward_sampled", "realtime_factor", ">=", 100),
         ("forward_sampled", "ratio_vs_diffrax", "<=", 0.2),
         ("forward", "speedup_vs_scipy", ">=", 1),
         ("sweep_e2e", "speedup_vs_scipy", ">=", 300),
         ("sweep_e2e", "peak_rss_gib", "<=", 2),
         ("grad_closed_loop", "reverse_over_forward", "<=", 3),
         ("grad_closed_loop", "peak_mem_gib", "<=", 1),
         ("batch", "per_traj_speedup_at_256", ">=", 30), ("devices", "scaling_1_to_2", ">=", 1.7),
         ("fit", "worst_identifiable_rel_error", "<=", 0.01),
         ("fit", "worst_fit_over_simulation", "<=", 10),
         ("fit", "speedup_vs_scipy", ">=", 20),
         ("flops", "fraction_of_measured_peak", ">=", 0.25),
         ("cold_start", "rerun_over_first", "<=", 0.2)]


def _derived(sec, key, d):
    """A goal's number that an older run's JSON holds in other words."""
    if sec == "forward_sampled" and key == "realtime_factor" and d.get("hydrojax_s"):
        return d["seconds"] / d["hydrojax_s"]
    if sec == "fit" and key == "worst_fit_over_simulation" and d.get("rows"):
        return max(r["wall_s"] / r["forward_s"] for r in d["rows"])
    return None


def goals(out):
    rows = []
    for sec, key, op, goal in GOALS:
        d = out.get(sec, {})
        v = d.get(key, _derived(sec, key, d))
        v = None if v is None else float(v)
        met = None if v is None else bool(v >= goal if op == ">=" else v <= goal)
        rows.append({"section": sec, "quantity": key, "value": v, "goal": f"{op} {goal}",
                     "met": met})
    return rows


def table(out):
    lines = [f"{'section':<17}{'quantity':<28}{'value':>12}  goal      met"]
    for r in goals(out):
        v = "—" if r["value"] is None else f"{r['value']:.3g}"
        lines.append(f"{r['section']:<17}{r['quantity']:<28}{v:>12}  {r['goal']:<9} "
                     f"{'—' if r['met'] is None else 'yes' if r['met'] else 'NO'}")
    if "fit" in out:
        ft = out["fit"]
        fwd = ft.get("total_forward_s")
        lines.append(f"{'fit':<17}{'total_wall_s':<28}{ft['total_wall_s']:>12.3g}"
                     + ("" if fwd is None else f"  (simulating the logs: {fwd:.3g} s)"))
    if "flops" in out:
        f = out["flops"]
        lines.append(f"{'flops':<17}{'achieved_gflops':<28}{f['achieved_gflops']:>12.3g}  "
                     f"of {f['measured_peak_gflops']:.0f} measured peak "
                     f"({100 * f['fraction_of_measured_peak']:.2f} %; data-sheet estimate "
                     f"{f['peak_gflops']:.0f})")
    return "\n".join(lines)


def _plain(obj):
    """NumPy and JAX scalars and arrays as JSON."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"benchmarks: {type(obj).__name__} is not JSON")


# ``--quick --jobs 2``: sections that share a process's programs or results stay together
# (sweep_e2e reads forward_sampled's method; flops reads the batch program), the groups
# balanced by their quick run times on 2 cores (docs/performance.md, "--quick")
QUICK_GROUPS = (("grad_closed_loop", "devices", "grad", "fit", "batch", "flops"),
                ("forward_sampled", "sweep_e2e", "forward", "cold_start"))


def run_jobs(sections, quick, jobs, folder):
    """``run`` split over ``jobs`` worker processes (``python -m experiments.benchmarks
    --only GROUP``), merged: for ``--quick``, whose sections are each mostly one core's
    compilation. Each worker writes its JSON under ``folder``; a worker that fails loses
    only its own sections (each then says so)."""
    groups = [[n for n in g if n in sections] for g in QUICK_GROUPS]
    groups += [[n for n in sections if not any(n in g for g in QUICK_GROUPS)]]
    groups = [g for g in groups if g]
    while len(groups) > jobs:  # fewer workers: join the two smallest groups
        groups.sort(key=len)
        groups = [groups[0] + groups[1]] + groups[2:]
    procs = []
    for i, g in enumerate(groups):
        d = os.path.join(folder, f"job{i}")
        cmd = [sys.executable, "-m", "experiments.benchmarks", "--jobs", "1", "--out", d,
               "--only", *g] + (["--quick"] if quick else [])
        procs.append((g, d, subprocess.Popen(cmd, cwd=os.path.dirname(os.path.dirname(
            os.path.abspath(__file__))), stdout=subprocess.DEVNULL)))
    out = {}
    for g, d, p in procs:
        p.wait()
        name = "benchmarks_quick.json" if quick else "benchmarks.json"
        try:
            with open(os.path.join(d, name)) as f:
                part = json.load(f)
        except (OSError, ValueError) as e:
            part = {n: {"error": f"worker exited {p.returncode}: {e!r}"} for n in g}
        if "devices" in g or not out:
            out.update({k: part[k] for k in ("quick", "jax", "reading", "jax_devices")
                        if k in part})
        out.update({n: part.get(n, {"error": f"worker exited {p.returncode}"}) for n in g})
    out["jobs"] = [g for g, _, _ in procs]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m experiments.benchmarks",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    ap.add_argument("--quick", action="store_true",
                    help="CI-sized runs, two sections at a time; not the goals' numbers")
    ap.add_argument("--only", nargs="+", choices=SECTIONS + ON_REQUEST,
                    default=list(SECTIONS))
    ap.add_argument("--out", default=OUT, help="folder for benchmarks[_quick].json")
    ap.add_argument("--jobs", type=int, choices=(1, 2), default=None,
                    help="worker processes (default 2 with --quick, else 1: full runs are "
                         "timings, and two at once would share the cores)")
    a = ap.parse_args(argv)
    path = os.path.join(a.out, "benchmarks_quick.json" if a.quick else "benchmarks.json")
    jobs = a.jobs or (2 if a.quick else 1)
    if jobs > 1 and len(a.only) > 1:
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            out = run_jobs(a.only, a.quick, jobs, d)
    else:
        out = run(a.only, a.quick)
    if set(a.only) != set(SECTIONS) and os.path.exists(path):
        with open(path) as f:  # a partial rerun updates its sections, keeps the others
            out = dict(json.load(f), **out)
    out["goals"] = goals(out)
    if a.quick:
        out["note"] = QUICK_NOTE
    os.makedirs(a.out, exist_ok=True)
    text = json.dumps(out, indent=2, default=_plain)  # all or nothing: never a torn file
    with open(path + ".tmp", "w") as f:
        f.write(text)
    os.replace(path + ".tmp", path)
    print(table(out), file=sys.stderr)
    if a.quick:
        print(QUICK_NOTE, file=sys.stderr)
    if a.json:
        print(json.dumps(out, default=_plain))
    return out


if __name__ == "__main__":
    main()
