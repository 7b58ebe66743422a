"""Where one trajectory's time goes, per 1 ms sample: the kinematic controller's sampled law
on the calibrated plant, ``teleop.simulate``'s array layout (one run, as ``simulate`` and
``forward_sampled`` time it), the setup as constants.

From a ``jax.profiler`` trace of a short run: the XLA kernels (thunks) executed per sample
and the fused kernels in the compiled program; the untraced run's time per sample over
the kernels it runs (the mean cost of one kernel, runtime overhead included); and the
traced kernels' time attributed to the model functions (``profile_batch.attribute``:
shares only, since tracing costs each kernel more than the kernel itself and XLA runs
independent kernels on two threads). From XLA's cost analysis: the FLOPs per sample (controller
plus ``substeps`` RK4 sub-steps, as ``benchmarks.flops_section`` counts them) and the
achieved rate against one core's FP64 peak. Prints a table (stderr) and JSON (stdout).

Run: ``python -m experiments.perf.profile_sample [substeps] [seconds]``.
"""

import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

import jax

from experiments.perf.profile_batch import attribute
from hydrojax import teleop
from hydrojax.numerics import compiler, integrate, rk4
from hydrojax.numerics.solvers import RK4


def _flops(compiled):
    c = compiled.cost_analysis()
    return float((c[0] if isinstance(c, list) else c).get("flops", 0.0))


def profile(substeps=integrate.SUBSTEPS, seconds=0.05, kind="kinematic", depth=2):
    jax.config.update("jax_enable_x64", True)
    from experiments.benchmarks import fp64_peak_gflops

    ctrl = teleop.Controller(kind=kind, passivation=None)
    setup = teleop.make_setup(ctrl)
    n = round(seconds / integrate.SAMPLE_DT)
    compiled = compiler.jit(lambda: teleop.simulate(ctrl, setup, seconds,
                                                    solver=RK4(substeps)).y).lower().compile()
    hlo = compiled.as_text()
    jax.block_until_ready(compiled())
    t0 = time.perf_counter()
    for _ in range(3):
        jax.block_until_ready(compiled())
    wall = (time.perf_counter() - t0) / 3
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled())
            traced = time.perf_counter() - t0
        path = glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)[0]
        events = json.load(gzip.open(path))["traceEvents"]
    totals, runs = collections.Counter(), collections.Counter()
    for e in events:
        # loops and conditionals are containers: their kernels are counted on their own
        if e.get("ph") == "X" and not e["name"].startswith(("$", "Thunk", "while",
                                                              "conditional", "call")):
            totals[e["name"]] += e.get("dur", 0.0)
            runs[e["name"]] += 1
    per = attribute(hlo, {k: (totals[k], runs[k]) for k in totals}, depth)
    kernel_us = sum(totals.values())
    launches = sum(runs.values())

    # FLOPs of one sample: the controller once, one inlined RK4 step ``substeps`` times
    # (XLA's cost analysis counts a loop body once whatever its trip count, so the stage
    # loop's step would count one stage); the state an argument, else XLA folds it all
    X0 = teleop.initial_state(setup)
    law = teleop.sampled_control(ctrl)
    u = compiler.jit(lambda X: law(0, 0.0, X, None, None, setup)[0])
    u0 = u(X0)
    h = integrate.SAMPLE_DT / substeps
    sub = compiler.jit(lambda X: rk4.rk4_step(
        lambda t, y, v, s: teleop.field(t, y, v, (ctrl, s)), 0.0, X, u0, setup, h))
    c_ctrl = _flops(u.lower(X0).compile())
    c_sub = _flops(sub.lower(X0).compile())
    per_sample_flops = c_ctrl + substeps * c_sub
    peak1 = fp64_peak_gflops()
    peak1 = {**peak1, "peak_gflops": peak1["peak_gflops"] / peak1["cores"], "cores": 1}
    us_sample = wall / n * 1e6
    rows = [{"per": {n: "sample", substeps * n: "sub-step",
                     4 * substeps * n: "RK4 stage"}.get(r, f"{r} runs"),
             "owner": k, "share": us / kernel_us}
            for (r, k), us in per.most_common()]
    return {"controller": f"{kind} (1 kHz sampled law)", "layout": "array", "seconds": seconds,
            "substeps": substeps, "us_per_sample": us_sample,
            "fusions_in_program": len(re.findall(r"= \S+ fusion\(", hlo)),
            "instructions_in_program": len(re.findall(r"\n\s+%?[\w.-]+ = ", hlo)),
            "kernels_per_sample": launches / n, "distinct_kernels": len(totals),
            "us_per_kernel": us_sample / (launches / n),
            "kernels_per_rk4_stage": launches / n / (4 * substeps),
            "traced_over_untraced": traced / wall,
            "flops_per_sample": per_sample_flops, "flops_controller": c_ctrl,
            "flops_per_substep": c_sub,
            "achieved_gflops": per_sample_flops / us_sample / 1e3,
            "one_core_peak": peak1,
            "fraction_of_one_core_peak": per_sample_flops / us_sample / 1e3
            / peak1["peak_gflops"],
            "rows": rows}


def main(argv):
    args = [float(a) for a in argv]
    out = profile(int(args[0]) if args else integrate.SUBSTEPS,
                  args[1] if len(args) > 1 else 0.05)
    print(f"{out['us_per_sample']:.0f} us a sample: {out['kernels_per_sample']:.0f} kernels, "
          f"{1e3 * out['us_per_kernel']:.0f} ns each (untraced; traced "
          f"{out['traced_over_untraced']:.1f}x slower); {out['flops_per_sample']:.0f} flops, "
          f"{out['achieved_gflops']:.2f} GFLOP/s = {100 * out['fraction_of_one_core_peak']:.2f}"
          f" % of one core's peak", file=sys.stderr)
    print(f"{'share':>6}  {'per':>9}  owner (of the traced kernels' time)", file=sys.stderr)
    for r in out["rows"]:
        if r["share"] >= 0.01:
            print(f"{100 * r['share']:5.1f}%  {r['per']:>9}  {r['owner']}", file=sys.stderr)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
