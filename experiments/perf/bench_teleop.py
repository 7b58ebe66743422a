"""Benchmark: cost of the closed-loop teleoperator per simulated second, side by side in
one process: kinematic vs 2nd-order locked (sampled at 1 kHz, exact and FD derivatives)
vs 2nd-order locked in continuous time, and a vmapped batch over rho.

Prints a table (stderr) and one JSON line (stdout). Quote the ratios, not the times.
Run: ``python experiments/perf/bench_teleop.py [seconds]``.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp

from hydrojax import teleop
from hydrojax.numerics import paths


def timed(fn, *a):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*a))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*a))
    return first - (time.perf_counter() - t0), time.perf_counter() - t0


def main(seconds=2.0):
    cases = {
        "kinematic": teleop.Controller(kind="kinematic", sampled=False),
        "locked2_sampled_exact": teleop.Controller(kind="locked2", passivation=None),
        "locked2_sampled_fd": teleop.Controller(kind="locked2", derivative="fd", passivation=None),
        "locked2_continuous": teleop.Controller(kind="locked2", sampled=False),
    }
    rows = {}
    for name, c in cases.items():
        s = teleop.make_setup(c)
        T = seconds / 4 if name.endswith("continuous") else seconds
        compile_s, run_s = timed(jax.jit(lambda s, c=c, T=T: teleop.simulate(c, s, T).y.q), s)
        rows[name] = {"compile_s": compile_s, "s_per_simulated_s": run_s / T}
    c = cases["locked2_sampled_exact"]
    s = teleop.make_setup(c)

    def one(rho):
        return teleop.simulate(c, paths.put(s, "gains.rho", rho),
                               seconds).y.q

    rhos = jnp.linspace(1.0, 24.0, 8)
    _, run_s = timed(jax.jit(jax.vmap(one)), rhos)
    rows["locked2_sampled_exact_vmap8"] = {"compile_s": None,
                                           "s_per_simulated_s": run_s / seconds / len(rhos)}
    base = rows["locked2_sampled_exact"]["s_per_simulated_s"]
    for r in rows.values():
        r["ratio_to_locked2_sampled_exact"] = r["s_per_simulated_s"] / base
    print(f"{'case':<30}{'s per sim s':>13}{'ratio':>9}", file=sys.stderr)
    for k, r in rows.items():
        print(f"{k:<30}{r['s_per_simulated_s']:>13.3f}{r['ratio_to_locked2_sampled_exact']:>9.2f}",
              file=sys.stderr)
    print(json.dumps({"seconds": seconds, "rows": rows}))


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)
