"""Benchmark: the RK4 scan integrator on the hydraulic slave, 30 s at 1 kHz.

Prints a table and one JSON line: forward and gradient wall time, and the gradient's
temporary memory (XLA memory analysis) with and without the per-sample checkpoint.
Times are machine-dependent; quote the ratios. Run: ``python experiments/perf/bench_integrator.py``.
"""

import json
import sys

import jax
import jax.numpy as jnp

import hydrojax as hj
from experiments._common import best_of
from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import Checkpointed
from hydrojax.studies import slave_demo


def timed(fn, *a, repeat=3):
    return best_of(fn, *a, repeat=repeat)


def main(seconds=30.0):
    p = hj.default_params()
    n = int(seconds * 1000)
    s0, u = slave_demo.step_inputs(p, n)
    rows = {}
    for ck in (True, False):
        def loss(p, ck=ck):
            ad = Checkpointed(samples=ck, substeps=ck)
            return jnp.sum(hj.simulate(slave_demo.field, s0, p, u, adjoint=ad).y.x ** 2)
        grad = jax.jit(jax.grad(loss))
        mem = grad.lower(p).compile().memory_analysis().temp_size_in_bytes
        rows[ck] = {"grad_temp_MiB": mem / 2**20}
        if ck:
            rows[ck]["forward_s"] = timed(jax.jit(loss), p)
            rows[ck]["grad_s"] = timed(grad, p, repeat=1)
    out = {
        "simulated_s": seconds, "samples": n, "substeps": integrate.SUBSTEPS,
        "forward_s": rows[True]["forward_s"], "grad_s": rows[True]["grad_s"],
        "grad_over_forward": rows[True]["grad_s"] / rows[True]["forward_s"],
        "grad_temp_MiB_checkpoint": rows[True]["grad_temp_MiB"],
        "grad_temp_MiB_no_checkpoint": rows[False]["grad_temp_MiB"],
        "memory_ratio": rows[False]["grad_temp_MiB"] / rows[True]["grad_temp_MiB"],
        "realtime_factor": seconds / rows[True]["forward_s"],
    }
    print(f"{'quantity':<32}{'value':>14}", file=sys.stderr)
    for k, v in out.items():
        print(f"{k:<32}{v:>14.4g}", file=sys.stderr)
    print(json.dumps(out))


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 30.0)
