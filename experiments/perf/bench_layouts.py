"""The two batch layouts of the closed loop side by side (docs/sweep.md, "Which layout"):
compile time, program size and time per trajectory at batch 1, 64 and 256, each program
compiled on its own and then timed (best of 3), in one process. Prints JSON.

Run: ``python -m experiments.perf.bench_layouts [kind] [seconds]`` (default kinematic 0.5).
"""

import json
import sys
import time

import jax
import jax.numpy as jnp

from experiments._common import best_of
from hydrojax import teleop
from hydrojax.numerics import compiler
from hydrojax.numerics.solvers import Checkpointed
from hydrojax.studies import sweep


def main(kind="kinematic", seconds=0.5, sizes=(1, 64, 256)):
    ctrl = teleop.Controller(kind=kind, passivation=None)
    setup = teleop.make_setup(ctrl)
    rows = []
    for layout in ("array", "soa"):
        def one(v, layout=layout):
            s = sweep.apply(setup, ("gains.rho",), v)
            return teleop.simulate(ctrl, s, seconds, layout=layout,
                                   adjoint=Checkpointed(samples=False,
                                                        substeps=False)).y.slave.x[-1]

        for b in sizes:
            vals = jnp.linspace(6.0, 18.0, b)[:, None]
            f = jax.jit(jax.vmap(one), compiler_options=compiler.options(batched=b > 1))
            t0 = time.perf_counter()
            compiled = f.lower(vals).compile()
            rows.append(dict(layout=layout, batch=b, compile_s=time.perf_counter() - t0,
                             stablehlo_lines=len(f.lower(vals).as_text().splitlines()),
                             per_trajectory_s=best_of(compiled, vals) / b))
    single = min(r["per_trajectory_s"] for r in rows if r["batch"] == 1)
    for r in rows:
        r["speedup_vs_faster_single"] = single / r["per_trajectory_s"]
    out = {"kind": kind, "seconds": seconds, "rows": rows}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(*(sys.argv[1:2] or ["kinematic"]), *[float(a) for a in sys.argv[2:3]])
