"""Benchmark: one trajectory with XLA's threads on every core against pinned to one core.

XLA CPU runs a program's independent kernels concurrently on its thread pool. A single
trajectory's kernels are tiny (2-element and scalar loops), so handing them between
threads can cost more than it gives (docs/performance.md, "Threads"). Each variant runs in its
own process — the pool is created with the backend, so the affinity must be set before
JAX starts — alternating, ``pairs`` times: ``free`` (every core) and ``pinned``
(``os.sched_setaffinity`` to the first allowed core, which is what ``taskset -c 0`` does).
The program: ``seconds`` of the kinematic closed loop, 4 sub-steps, setup as constants
(the forward section's program), best of 3 runs after its compile. Prints a table (stderr)
and one JSON object (stdout), written to ``experiments/out/bench_threads.json``. Quote the
ratio. Run: ``python -m experiments.perf.bench_threads [seconds] [pairs]``.
"""

import json
import os
import subprocess
import sys

from experiments._common import write_json

_CHILD = """
import os, sys, time
if sys.argv[1] == "pinned":
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
import jax
jax.config.update("jax_enable_x64", True)
from hydrojax import RK4, teleop
ctrl = teleop.Controller(kind="kinematic", sampled=False)  # the continuous-time loop
setup = teleop.make_setup(ctrl)
f = jax.jit(lambda: teleop.simulate(ctrl, setup, float(sys.argv[2]), solver=RK4(4)).y)
jax.block_until_ready(f())
best = float("inf")
for _ in range(3):
    t = time.perf_counter()
    jax.block_until_ready(f())
    best = min(best, time.perf_counter() - t)
print(best)
"""


def _run(variant, seconds):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-c", _CHILD, variant, str(seconds)], cwd=root,
                       capture_output=True, text=True, check=True)
    return float(p.stdout.split()[-1])


def main(seconds=2.0, pairs=3):
    runs = {"free": [], "pinned": []}
    for _ in range(pairs):
        for v in runs:
            runs[v].append(_run(v, seconds))
    best = {v: min(t) for v, t in runs.items()}
    out = {"seconds": seconds, "pairs": pairs, "cores": len(os.sched_getaffinity(0)),
           "program": "kinematic closed loop, 4 sub-steps, setup as constants",
           "runs_s": runs, "best_s": best, "free_over_pinned": best["free"] / best["pinned"]}
    print(f"{'variant':<8}{'best s':>9}   runs", file=sys.stderr)
    for v, t in runs.items():
        print(f"{v:<8}{best[v]:>9.3f}   " + " ".join(f"{x:.3f}" for x in t), file=sys.stderr)
    print(f"free / pinned: {out['free_over_pinned']:.2f}", file=sys.stderr)
    write_json("bench_threads", out)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    args = [float(a) for a in sys.argv[1:]]
    main(args[0] if args else 2.0, int(args[1]) if len(args) > 1 else 3)
