"""Benchmark: libm sine/cosine against ``hydrojax.numerics.trig``, and 256- against 512-bit vectors,
on the sweep's locked2 closed loop, in one process (``docs/sweep.md``, "Vectorised trigonometry").

Variants: ``libm`` (``trig.sincos``, which the models call, swapped for ``jnp.sin``/``jnp.cos``
while tracing), ``trig`` (as shipped) and, for the batch only, ``trig`` with 256-bit
vectors. Every program is compiled first, then all are timed in alternating rounds (best
of ``rounds``), so machine drift hits each alike. Rows: the single trajectory (array
layout, as the batch benchmark's baseline) and the batch of 256 (structure of arrays) per
trajectory. Prints a table (stderr) and one JSON object (stdout). Quote ratios.
Run: ``python -m experiments.perf.bench_trig [seconds] [rounds]``.
"""

import json
import sys
import time

import jax
import jax.numpy as jnp

from experiments import bench_sweep
from hydrojax.numerics import compiler, trig


def _libm(x):
    return jnp.sin(x), jnp.cos(x)


def _programs(seconds, use_trig, batched_opts):
    saved = trig.sincos  # trig.sin and trig.cos call it too
    if not use_trig:
        trig.sincos = _libm
    try:
        single = jax.jit(jax.vmap(bench_sweep._one(seconds, layout="array")))
        batch = jax.jit(jax.vmap(bench_sweep._one(seconds)), compiler_options=batched_opts)
        args = jnp.full((1, 1), 12.0), jnp.linspace(6.0, 18.0, 256).reshape(256, 1)
        jax.block_until_ready(single(args[0]))  # trace and compile under the swap
        jax.block_until_ready(batch(args[1]))
    finally:
        trig.sincos = saved
    return (single, args[0]), (batch, args[1])


def main(seconds=0.2, rounds=4):
    narrow = {k: v for k, v in compiler.options(batched=True).items() if k != compiler.WIDTH}
    progs = {"libm": _programs(seconds, False, compiler.options(batched=True)),
             "trig": _programs(seconds, True, compiler.options(batched=True))}
    if compiler.WIDTH in compiler.options(batched=True):
        progs["trig, 256-bit"] = (None, _programs(seconds, True, narrow)[1])
    best = {(v, i): float("inf") for v in progs for i in (0, 1)}
    for _ in range(rounds):
        for v, pair in progs.items():
            for i, prog in enumerate(pair):
                if prog is not None:
                    t0 = time.perf_counter()
                    jax.block_until_ready(prog[0](prog[1]))
                    best[v, i] = min(best[v, i], time.perf_counter() - t0)
    rows = {v: {"single_s": best[v, 0] if progs[v][0] else None,
                "batch256_per_traj_s": best[v, 1] / 256} for v in progs}
    out = {"seconds": seconds, "rounds": rounds, "batched_options": compiler.options(batched=True),
           "rows": rows,
           "batch_speedup_trig_over_libm": rows["libm"]["batch256_per_traj_s"]
           / rows["trig"]["batch256_per_traj_s"],
           "single_speedup_trig_over_libm": rows["libm"]["single_s"] / rows["trig"]["single_s"]}
    if "trig, 256-bit" in rows:
        out["batch_speedup_512_over_256"] = (rows["trig, 256-bit"]["batch256_per_traj_s"]
                                             / rows["trig"]["batch256_per_traj_s"])
    print(f"{'variant':15s} {'single (ms)':>12s} {'batch 256 (ms/traj)':>20s}", file=sys.stderr)
    for v, r in rows.items():
        s = f"{1e3 * r['single_s']:12.1f}" if r["single_s"] else f"{'':12s}"
        print(f"{v:15s} {s} {1e3 * r['batch256_per_traj_s']:20.2f}", file=sys.stderr)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    a = sys.argv[1:]
    main(float(a[0]) if a else 0.2, int(a[1]) if len(a) > 1 else 4)
