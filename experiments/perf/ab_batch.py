"""Compare two checkouts of hydrojax on the batched-sweep program (old vs new code).

Two versions of a package cannot share a process, so each measurement runs in its own
process, alternating A, B, A, B … so that both see the same machine load. Each process
times one trajectory and a vmapped batch (2nd-order locked controller sampled at 1 kHz,
ρ swept), best of 5, and prints one JSON line; the summary gives per-checkout medians
and the ratios. Quote ratios, not times.

Run: ``python experiments/perf/ab_batch.py CHECKOUT_A CHECKOUT_B [--rounds 2] [--seconds 0.2]
[--batch 256]`` (e.g. ``git worktree add ../old <commit>`` for A and ``.`` for B).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

_CHILD = r"""
import sys, time, json
sys.path.insert(0, sys.argv[1])
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import hydrojax
assert hydrojax.__file__.startswith(sys.argv[1]), hydrojax.__file__
from hydrojax import teleop
from hydrojax.studies import sweep
seconds, batch = float(sys.argv[2]), int(sys.argv[3])
ctrl = teleop.Controller(kind="locked2", passivation=None)
setup = teleop.make_setup(ctrl)
def one(v):
    return teleop.simulate(ctrl, sweep.apply(setup, ("gains.rho",), v), seconds).y.slave.x[-1]
fb, f1 = jax.jit(jax.vmap(one)), jax.jit(one)
a, a1 = jnp.linspace(6.0, 18.0, batch).reshape(batch, 1), jnp.array([12.0])
jax.block_until_ready(fb(a)); jax.block_until_ready(f1(a1))
tb = t1 = float("inf")
for _ in range(5):
    t0 = time.perf_counter(); jax.block_until_ready(fb(a)); tb = min(tb, time.perf_counter() - t0)
    t0 = time.perf_counter(); jax.block_until_ready(f1(a1)); t1 = min(t1, time.perf_counter() - t0)
print(json.dumps({"single_s": t1, "batch_per_trajectory_s": tb / batch}))
"""


def measure(checkout, seconds, batch):
    p = subprocess.run([sys.executable, "-c", _CHILD, os.path.abspath(checkout), str(seconds),
                        str(batch)], capture_output=True, text=True)
    if p.returncode:
        raise RuntimeError(f"{checkout}: {p.stderr[-2000:]}")
    return json.loads(p.stdout.splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python experiments/perf/ab_batch.py", description=__doc__)
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=0.2)
    ap.add_argument("--batch", type=int, default=256)
    o = ap.parse_args(argv)
    runs = {o.a: [], o.b: []}
    for _ in range(o.rounds):
        for c in (o.a, o.b):
            runs[c].append(measure(c, o.seconds, o.batch))
            print(c, json.dumps(runs[c][-1]), file=sys.stderr)
    med = {c: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for c, rs in runs.items()}
    out = {"seconds": o.seconds, "batch": o.batch, "runs": runs, "median": med,
           "b_over_a_single": med[o.b]["single_s"] / med[o.a]["single_s"],
           "b_over_a_batch": (med[o.b]["batch_per_trajectory_s"]
                              / med[o.a]["batch_per_trajectory_s"]),
           "speedup_at_batch": {c: m["single_s"] / m["batch_per_trajectory_s"]
                                for c, m in med.items()}}
    print(f"time B/A: single {out['b_over_a_single']:.2f}, batched {out['b_over_a_batch']:.2f}; "
          "per-trajectory speedup at batch: "
          + ", ".join(f"{c}: {v:.1f}x" for c, v in out["speedup_at_batch"].items()),
          file=sys.stderr)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
