"""Benchmark: XLA CPU's two fusion emitters on the closed loop, side by side in one process.

For each controller, the single trajectory (array layout, as ``teleop.simulate`` runs it)
and the sweep's batched program (structure-of-arrays layout, batch 256) are compiled twice,
with ``compiler_options={"xla_cpu_use_fusion_emitters": True | False}`` per program (so
both settings share the process and the machine's load): compile time, then run time
(best of 3). ``hydrojax.numerics.compiler`` picks from this table — classic emitters process-wide,
the fusion emitters for the batched sweep program. Prints a table (stderr) and JSON
(stdout). Quote the ratios. Run: ``python -m experiments.perf.bench_compiler [seconds]``.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp

from experiments._common import best_of
from experiments.bench_sweep import _one
from hydrojax.numerics import compiler

BATCH = 256


def _program(kind, seconds, batch, fusion):
    one = _one(seconds, "soa" if batch > 1 else "array", kind)
    fn = jax.vmap(one) if batch > 1 else lambda v: one(v[0])
    arg = jnp.linspace(6.0, 18.0, batch).reshape(batch, 1)
    t0 = time.perf_counter()
    compiled = jax.jit(fn, compiler_options={compiler.FLAG: fusion}).lower(arg).compile()
    return time.perf_counter() - t0, best_of(compiled, arg) / batch


def main(seconds=0.2, kinds=("kinematic", "locked2")):
    rows = []
    for kind in kinds:
        for batch in (1, BATCH):
            r = {"controller": kind, "batch": batch}
            for fusion in (True, False):
                c, t = _program(kind, seconds, batch, fusion)
                key = "fusion" if fusion else "classic"
                r[f"{key}_compile_s"], r[f"{key}_s_per_trajectory"] = c, t
            r["compile_fusion_over_classic"] = r["fusion_compile_s"] / r["classic_compile_s"]
            r["run_fusion_over_classic"] = (r["fusion_s_per_trajectory"]
                                            / r["classic_s_per_trajectory"])
            rows.append(r)
            print(f"{kind:10s} batch {batch:4d}: compile fusion/classic "
                  f"{r['compile_fusion_over_classic']:.2f} ({r['fusion_compile_s']:.1f} / "
                  f"{r['classic_compile_s']:.1f} s), run fusion/classic "
                  f"{r['run_fusion_over_classic']:.2f}", file=sys.stderr, flush=True)
    out = {"seconds": seconds, "rows": rows}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 0.2)
