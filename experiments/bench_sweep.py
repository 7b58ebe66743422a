"""Benchmark: batched sweep throughput, side by side in one process.

``batch``: time per closed-loop trajectory (2nd-order locked controller sampled at 1 kHz,
digging task, ``seconds`` simulated) for batch sizes 1 … 256, one jitted vmapped call per
size in the sweep's structure-of-arrays layout, against the faster single trajectory of the
two layouts; ``per_traj_speedup_at_256`` is the goal's ratio (≥ 30); the array layout at
256 beside it.
Each run returns the final state only, so XLA drops the energy-ledger integrands (they feed
nothing else): this times the closed-loop dynamics.
``devices``: the same 256-point batch sharded over 2 CPU devices vs 1 (run in a
subprocess with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``, both in that one
process); ``scaling_1_to_2`` (goal ≥ 1.7).
``kind``: the controller (default the locked 2nd-order one; ``benchmarks --quick`` passes
"kinematic", whose loop compiles ~10x faster, so that the quick run is not all compilation).

Prints a table (stderr) and one JSON object (stdout). Quote the ratios, not the times.
Run: ``python experiments/bench_sweep.py [seconds] [--quick]``.
"""

import functools
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp

from experiments._common import alternating, best_of
from hydrojax import teleop
from hydrojax.numerics import compiler
from hydrojax.studies import sweep

KIND = "locked2"


def _one(seconds, layout="soa", kind=KIND):
    """``one(v)``, not jitted: the closed loop's final state at rho = v[0] (``layout``: as
    ``teleop.simulate``; ``kind``: the controller). The one program every benchmark of the
    sweep times, each jitting it with its own batching and compiler options."""
    ctrl = teleop.Controller(kind=kind, passivation=None)
    setup = teleop.make_setup(ctrl)

    def one(v):
        s = sweep.apply(setup, ("gains.rho",), v)
        return teleop.simulate(ctrl, s, seconds, layout=layout).y.slave.x[-1]

    return one


@functools.lru_cache  # the flops section times the batch section's compiled program
def _batched(seconds, devices=None, layout="soa", kind=KIND):
    """``fn(values)``: ``_one`` at each rho of ``values``, vmapped and jitted (``devices``:
    sharded over them, as a sweep runs; ``layout``: a sweep's "soa" by default)."""
    one = _one(seconds, layout, kind)
    if devices is not None:
        return sweep.sharded(one, devices)
    return jax.jit(jax.vmap(one), compiler_options=compiler.options(batched=layout == "soa"))


def batch_section(seconds, sizes=(1, 4, 16, 64, 256), kind=KIND, quick=False,
                  layout="soa"):
    """Rows: ``layout`` (the sweep's "soa" by default) per batch size, against the faster of the two
    layouts' single trajectories (batches of one); the array layout at the largest batch
    beside it (what a plain ``vmap`` of ``teleop.simulate`` gets); ``rounds_at_largest``:
    the ratio at the largest batch in three alternating rounds of the faster single run
    and the batch (the spread of the best-of ratio in ``rows``). ``quick``: neither the
    SoA single run nor the array layout's batch (two compilations fewer). ``benchmarks
    --quick`` passes ``layout="array"``: the SoA program takes ~40 s to trace and compile
    even for the kinematic loop, the array one ~12 s."""
    def single(layout):  # a batch of one (not re-jitted: the batched program is top-level)
        return lambda r: _batched(seconds, layout=layout, kind=kind)(jnp.reshape(r, (1, 1)))

    singles = {lay: best_of(single(lay), jnp.asarray(12.0))
               for lay in (("array",) if quick else ("array", "soa"))}
    t1 = min(singles.values())
    rows = []
    for b in sizes:
        vals = jnp.linspace(6.0, 18.0, b).reshape(b, 1)
        tb = best_of(_batched(seconds, layout=layout, kind=kind), vals)
        rows.append({"batch": b, "s_per_trajectory": tb / b, "speedup": t1 / (tb / b)})
    b = sizes[-1]
    vals = jnp.linspace(6.0, 18.0, b).reshape(b, 1)
    ta = None if quick else best_of(_batched(seconds, layout="array", kind=kind), vals) / b
    # the spread: the faster single run and the largest batch in alternating rounds
    fast = single(min(singles, key=singles.get))
    times = alternating({"single": lambda: fast(jnp.asarray(12.0)),
                         "batch": lambda: _batched(seconds, layout=layout, kind=kind)(vals)},
                        rounds=3)
    return {"seconds": seconds, "controller": kind, "single_s": t1,
            "single_s_by_layout": singles,
            "layout": layout, "rows": rows,
            "rounds_at_largest": [s / (t / b) for s, t in zip(times["single"], times["batch"])],
            "array_layout": None if ta is None else {"batch": b, "s_per_trajectory": ta,
                                                     "speedup": t1 / ta},
            "per_traj_speedup_at_256": next((r["speedup"] for r in rows if r["batch"] == 256),
                                            None)}


_KERNEL = ("import sys, time, numpy as np\n"
           "a = np.random.default_rng(0).random(32768)\n"  # 256 KB: L2-resident
           "t = time.perf_counter()\n"
           "for _ in range(int(sys.argv[1])):\n"
           "    b = np.exp(a) / (1.0 + a)\n"
           "print(time.perf_counter() - t)\n")


def parallel_ceiling(rounds=2, repeats=8000):
    """What the machine itself gives two independent single-threaded processes: a fixed
    NumPy kernel alone, then two copies at once; ``2 * alone / slower`` (2.0 for two
    independent cores; shared caches, memory bandwidth, host hyper-threads or clock limits
    lower it). No JAX: a bound the 2-device scaling cannot beat on this machine.
    ``repeats``: of the kernel (8000: ~1.5 s alone)."""
    def run(k):
        ps = [subprocess.Popen([sys.executable, "-c", _KERNEL, str(repeats)],
                               stdout=subprocess.PIPE, text=True) for _ in range(k)]
        return [float(p.communicate()[0]) for p in ps]
    alone = min(run(1)[0] for _ in range(rounds))
    both = min(max(run(2)) for _ in range(rounds))
    return {"kernel": f"numpy exp/divide over 32768 float64, {repeats} times", "alone_s": alone,
            "two_at_once_s": both, "ceiling_1_to_2": 2 * alone / both}


def two_cpu_devices():
    """Ask for two CPU devices in this process: only possible before JAX starts its
    backend, and not over a device count the user set (``devices_section`` then uses a
    subprocess)."""
    if "device_count" not in os.environ.get("XLA_FLAGS", ""):
        try:
            jax.config.update("jax_num_cpu_devices", 2)
        except RuntimeError:  # the backend has started
            pass


def as_a_sweep_runs_s(seconds, batch=256, kind=KIND, layout="soa"):
    """The best time of ``batch`` points sharded over one CPU device per core, as
    ``hydrojax sweep`` runs them (``runtime.cpu_devices_per_core``): in place where this
    process has that many devices, else in a subprocess that asks for them (the count is
    fixed at JAX's start). Returns ``(seconds, devices, where)``."""
    cores = len(os.sched_getaffinity(0))
    if len(jax.devices()) >= cores:
        return _sharded_s(seconds, batch, kind, layout, cores), cores, "in place"
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    code = ("from hydrojax.numerics import runtime; runtime.cpu_devices_per_core(); "
            "import json, experiments.bench_sweep as b; print(json.dumps("
            f"b._sharded_s({seconds!r}, {batch!r}, {kind!r}, {layout!r}, {cores!r})))")
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       cwd=os.path.dirname(os.path.dirname(__file__)))
    if p.returncode:
        raise RuntimeError(p.stderr[-2000:])
    return json.loads(p.stdout.splitlines()[-1]), cores, f"a subprocess with {cores} CPU devices"


def _sharded_s(seconds, batch, kind, layout, n):
    vals = jnp.linspace(6.0, 18.0, batch).reshape(batch, 1)
    return best_of(_batched(seconds, tuple(jax.devices()[:n]), layout, kind), vals)


def devices_section(seconds, batch=256, kind=KIND, layout="soa", weak=False, rounds=2,
                    repeats=8000):
    """Runs in a 2-device subprocess (the device count is fixed at JAX's start);
    ``layout``: the sweep's "soa", or "array" (compiles faster). ``scaling_1_to_2`` is
    strong scaling: the same ``batch`` on one device and split over two, so each of the two
    runs half the batch, at a smaller batch's per-trajectory efficiency (see the batch
    section). ``weak``: also ``weak_scaling_1_to_2``, the throughput of ``2 * batch`` points
    on two devices over ``batch`` on one (the same per-device batch; one more compile).
    ``rounds``, ``repeats``: of the machine's ceiling (``parallel_ceiling``). In a process
    that already has two devices (``two_cpu_devices``, as ``benchmarks --quick`` asks) it
    runs in place."""
    if len(jax.devices()) < 2:
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
        code = (f"import json, experiments.bench_sweep as b; print(json.dumps("
                f"b._devices({seconds!r}, {batch!r}, {kind!r}, {layout!r}, {weak!r})))")
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
        if p.returncode:
            raise RuntimeError(p.stderr[-2000:])
        out, where = json.loads(p.stdout.splitlines()[-1]), "a subprocess with 2 CPU devices"
    else:
        out, where = _devices(seconds, batch, kind, layout, weak), "in place (2 CPU devices)"
    return dict(out, machine=parallel_ceiling(rounds, repeats), process=where)


def _devices(seconds, batch, kind, layout, weak):
    vals = jnp.linspace(6.0, 18.0, batch).reshape(batch, 1)
    one = _batched(seconds, tuple(jax.devices()[:1]), layout, kind)
    t1 = best_of(one, vals)
    t2 = best_of(_batched(seconds, tuple(jax.devices()[:2]), layout, kind), vals)
    w, c = time.perf_counter(), time.process_time()  # XLA CPU runs one device's kernels
    jax.block_until_ready(one(vals))  # on several threads: how many cores it keeps busy
    busy = (time.process_time() - c) / (time.perf_counter() - w)
    out = {"batch": batch, "controller": kind, "layout": layout, "one_device_s": t1,
           "two_devices_s": t2, "scaling_1_to_2": t1 / t2, "one_device_cores_busy": busy}
    if weak:  # the same per-device batch: twice the points on two devices
        v2 = jnp.linspace(6.0, 18.0, 2 * batch).reshape(2 * batch, 1)
        t2w = best_of(_batched(seconds, tuple(jax.devices()[:2]), layout, kind), v2)
        out.update(two_devices_double_batch_s=t2w, weak_scaling_1_to_2=2 * t1 / t2w)
    return out


def main(seconds=1.0, quick=False):
    sizes = (1, 16, 256) if quick else (1, 4, 16, 64, 256)
    out = {"batch": batch_section(seconds, sizes), "devices": devices_section(seconds)}
    print(f"{'batch':>6}{'s/trajectory':>14}{'speedup':>9}", file=sys.stderr)
    for r in out["batch"]["rows"]:
        print(f"{r['batch']:>6}{r['s_per_trajectory']:>14.4f}{r['speedup']:>9.1f}",
              file=sys.stderr)
    a = out["batch"]["array_layout"]
    print(f"{a['batch']:>6}{a['s_per_trajectory']:>14.4f}{a['speedup']:>9.1f}  (array layout)",
          file=sys.stderr)
    d = out["devices"]
    print(f"1 -> 2 devices at batch {d['batch']}: {d['scaling_1_to_2']:.2f}x", file=sys.stderr)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    main(float(args[0]) if args else 1.0, quick="--quick" in sys.argv)
