"""Benchmark: the batched sweep and one trajectory on whatever device JAX sees first (a GPU
when there is one), against this machine's committed CPU numbers.

``accelerator``: the sweep's closed loop (``bench_sweep``: the locked 2nd-order law at
1 kHz, digging task, ``seconds`` simulated, final state only) vmapped over rho for batches
of 256 to 65,536 points, one jitted call per size, each timed best of ``repeat`` after a
compile call; and a batch of one (one trajectory). A size that does not fit in the
device's memory says so in its row, and the larger ones are not tried. The CPU numbers it
compares with are those of ``experiments/out/benchmarks.json``'s ``batch`` section, where
it has the same controller and length: the per-trajectory time at 256 and the single run.

On a CPU (``--quick``) it runs small sizes of the kinematic law, to check that the command
works; those numbers are not an accelerator's. On a GPU the array layout is used: the
structure-of-arrays layout and its compiler options are the CPU's vectorisation
(docs/performance.md).

Run: ``python -m experiments.benchmarks --only accelerator [--quick] [--json]``.
"""

import json
import os

import jax
import jax.numpy as jnp

from experiments import bench_sweep
from experiments._common import OUT, best_of, log

SIZES = (256, 1024, 4096, 16384, 65536)
CPU_JSON = os.path.join(OUT, "benchmarks.json")  # the committed full run on this machine
QUICK_SIZES = (4, 16)


def _cpu_reference(seconds, kind, path=CPU_JSON):
    """The committed CPU run's batch numbers, if they were taken on the same problem."""
    try:
        with open(path) as f:
            b = json.load(f).get("batch") or {}
    except (OSError, ValueError):
        return None
    if b.get("seconds") != seconds or b.get("controller") != kind or b.get("quick"):
        return None
    at256 = next((r["s_per_trajectory"] for r in b.get("rows", []) if r["batch"] == 256),
                 None)
    return {"single_s": b.get("single_s"), "s_per_trajectory_at_256": at256,
            "layout": b.get("layout"), "commit": b.get("commit"), "file": os.path.relpath(
                path, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))}


def accelerator_section(quick=False, seconds=None, sizes=None, kind=None, repeat=None):
    """Rows per batch size (``s_per_trajectory``, ``trajectories_per_s``, or ``error``), the
    single trajectory, and the ratios to the committed CPU numbers where they compare."""
    dev = jax.devices()[0]
    seconds = seconds if seconds is not None else 0.05 if quick else 1.0
    kind = kind or ("kinematic" if quick else bench_sweep.KIND)
    sizes = tuple(sizes or (QUICK_SIZES if quick else SIZES))
    repeat = repeat or (1 if quick else 3)
    layout = "soa" if dev.platform == "cpu" and not quick else "array"
    fn = bench_sweep._batched(seconds, layout=layout, kind=kind)
    single = best_of(fn, jnp.full((1, 1), 12.0), repeat=repeat)
    rows = []
    for b in sizes:
        vals = jnp.linspace(6.0, 18.0, b).reshape(b, 1)
        try:
            t = best_of(fn, vals, repeat=repeat)
        except Exception as e:  # out of device memory: say so, try no larger size
            rows.append({"batch": b, "error": f"{type(e).__name__}: {str(e)[:200]}"})
            log(f"accelerator: batch {b} failed ({type(e).__name__}); larger sizes skipped")
            break
        rows.append({"batch": b, "s": t, "s_per_trajectory": t / b,
                     "trajectories_per_s": b / t, "speedup_vs_single": single / (t / b)})
        log(f"accelerator: batch {b}: {t / b * 1e3:.3g} ms per trajectory")
    cpu = _cpu_reference(seconds, kind)
    out = {"device": str(dev), "platform": dev.platform,
           "device_kind": getattr(dev, "device_kind", None), "controller": kind,
           "seconds": seconds, "layout": layout, "repeat": repeat, "single_s": single,
           "rows": rows, "cpu_reference": cpu}
    ok = [r for r in rows if "s" in r]
    if cpu and cpu["s_per_trajectory_at_256"]:
        best = min(r["s_per_trajectory"] for r in ok) if ok else None
        out["per_trajectory_vs_cpu_at_256"] = (None if best is None
                                               else cpu["s_per_trajectory_at_256"] / best)
        out["single_vs_cpu"] = cpu["single_s"] / single if cpu["single_s"] else None
    return out
