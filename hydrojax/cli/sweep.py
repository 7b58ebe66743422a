"""``hydrojax sweep``: a batched grid or Latin hypercube over rho, gains, plant parameters and
model mismatch, resumable, with passivity verdicts."""

import math
import os
import sys
import time

from hydrojax.cli import checks, output, runs
from hydrojax.cli import plant as cli_plant
from hydrojax.numerics import runtime
from hydrojax.numerics.solvers import RK4, SUBSTEPS

CHUNK_MAX = 256  # the batch at which the SoA sweep reaches its per-point speed
SOA_FROM = 64  # below this chunk, the array layout's faster compile outweighs SoA's speed
ROW_BYTES = 2048  # one sweep row as Python objects (a dozen named numbers and lists)


def add_parser(sub, parents):
    """``hydrojax sweep``'s arguments."""
    w = sub.add_parser("sweep", parents=parents,
                       help="batched sweep over rho, gains, parameters and model mismatch")
    w.add_argument("--controller", required=True, choices=["kinematic", "locked4", "locked2"])
    w.add_argument("--model", default="perfect", choices=["perfect", "imperfect"])
    w.add_argument("--rho", default="6:18:3", help="START:STOP:N or a comma list (W/W)")
    w.add_argument("--gains", nargs="*", default=[], metavar="NAME=SPEC",
                   help="more axes: a gain (KE[0]=1e4:4e4:4), a plant parameter "
                        "(params.valve.KQ=0.04,0.05) or a model mismatch "
                        "(mismatch.inertia=0.8:1:3); SPEC = START:STOP:N or V1,V2,…")
    w.add_argument("--random", type=checks.count(0, checks.LIMITS["points"]), default=0,
                   metavar="N",
                   help="N Latin-hypercube points over the axes' ranges instead of the grid")
    w.add_argument("--seed", type=checks.seed, default=0)
    w.add_argument("--alpha", type=checks.positive, default=5.0,
                   help="kinematic scaling (in/rad)")
    w.add_argument("--duration", type=checks.seconds, default=3.0,
                   help="simulated seconds per point")
    runs.add_law_arguments(w)
    w.add_argument("--chunk", type=checks.count(0, checks.LIMITS["chunk"]), default=0,
                   help="points per batched call (default: a quarter of the points, at most "
                        f"{CHUNK_MAX}, so that progress shows)")
    w.add_argument("--layout", default="auto", choices=["auto", "soa", "array"],
                   help="batch layout: soa vectorises across points (faster for chunks of "
                        f"{SOA_FROM}+); array compiles faster (small sweeps); auto "
                        "(default) picks by the chunk")
    w.add_argument("--substeps", type=checks.count(1, checks.LIMITS["substeps"]),
                   default=SUBSTEPS, help=runs.SUBSTEPS_HELP)
    w.add_argument("--out", default=None, type=checks.out_dir,
                   help="folder for chunk files and sweep.csv/json; rerun to resume")
    w.add_argument("--plot", action="store_true", help="write figures into --out")
    w.add_argument("--no-passivity", action="store_true",
                   help="skip the refined run and the passivity verdict (a third of "
                        "the work)")
    w.add_argument("--devices", type=int, default=0,
                   help="use the first N devices (0: all; on a CPU, one per core unless "
                        "JAX_NUM_CPU_DEVICES or XLA_FLAGS sets the count)")
    w.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="multi-process sweep: jax.distributed coordinator address")
    w.add_argument("--num-processes", type=checks.count(1, checks.LIMITS["processes"]),
                   default=1, help="processes of a multi-process sweep (with --coordinator)")
    w.add_argument("--process-id", type=checks.count(0, checks.LIMITS["processes"] - 1),
                   default=0, help="this process's index, from 0 (with --coordinator)")
    w.set_defaults(func=run, check=check, start=start)
    return w


def start(args):
    """Before JAX's backend starts: one CPU device per core, which the batch is sharded
    over (``runtime.cpu_devices_per_core``; a process whose backend has started, or whose
    user set the count, keeps its devices)."""
    runtime.cpu_devices_per_core()


def check(args):
    """What argparse cannot check alone (``ValueError`` naming the flag): flags that need
    others, a malformed coordinator, axes given twice, a sweep the machine's memory cannot
    hold. Sets ``args.chunk`` and ``args.layout`` where they were left to choose."""
    runs.passivation_of(args)
    if args.plot and not args.out:
        raise ValueError("--plot: needs --out (the figures go there)")
    if args.devices and args.coordinator:
        raise ValueError("--devices: a multi-process sweep uses every process's devices")
    if args.chunk < 0 or args.random < 0 or args.devices < 0:
        raise ValueError("--chunk, --random, --devices: expected non-negative integers")
    if args.coordinator is None and (args.num_processes != 1 or args.process_id != 0):
        raise ValueError("--num-processes/--process-id: only with --coordinator HOST:PORT "
                         "(a multi-process sweep)")
    if args.coordinator is not None:
        host, sep, port = args.coordinator.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"--coordinator: expected HOST:PORT (e.g. 10.0.0.1:1234), got "
                             f"{args.coordinator!r}")
        if args.process_id >= args.num_processes:
            raise ValueError(f"--process-id: expected 0 to {args.num_processes - 1} (one "
                             f"per process of --num-processes), got {args.process_id}")
    from hydrojax.studies import sweep

    seen = {}
    for flag, text in [("--rho", "rho=" + args.rho)] + [("--gains", g) for g in args.gains]:
        name = sweep.canonical(text.partition("=")[0].strip())
        base = name.split("[")[0]
        clash = [n for n in seen if n == name or n == base or n.split("[")[0] == name]
        if clash:
            raise ValueError(f"{flag}: axis {name!r} given twice (also by "
                             f"{seen[clash[0]]}{' as ' + clash[0] if clash[0] != name else ''})"
                             f"; --rho is the gains.rho axis")
        seen[name] = flag
    points = args.random or math.prod(_axis_points(a) for a in ["rho=" + args.rho]
                                      + list(args.gains))
    args.chunk = args.chunk or min(CHUNK_MAX, max(1, math.ceil(points / 4)))
    if args.layout == "auto":
        args.layout = "soa" if args.chunk >= SOA_FROM else "array"
    checks.check_memory("--rho/--gains/--random", points * ROW_BYTES)
    # one chunk's passivity records: time, supply and storage at two step sizes
    checks.check_memory("--duration/--chunk", min(args.chunk, points)
                        * checks.run_bytes(args.duration, floats=6))


def run(args):
    """Run the sweep; exit status 0, or 1 when a point diverged."""
    from hydrojax.studies import sweep  # touches no JAX backend: initialize_distributed may follow

    if args.coordinator:
        try:
            sweep.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
        except Exception as e:  # JAX's own errors: unreachable host, port in use, ...
            raise ValueError(f"--coordinator: {args.coordinator}: could not join the "
                             f"sweep's processes ({type(e).__name__}: {e})".splitlines()[0]
                             ) from None
    import jax

    from hydrojax import teleop
    from hydrojax.cli import plots
    from hydrojax.io.units import INCH

    t0 = time.perf_counter()
    plant = cli_plant.from_args(args)
    sampled = not args.continuous
    ctrl = teleop.Controller(kind=args.controller, model=args.model, sampled=sampled,
                             passivation=runs.passivation_of(args))
    setup = teleop.make_setup(ctrl, params=plant.params, alpha=args.alpha * INCH)
    axes = dict([sweep.parse_axis("rho=" + args.rho)] + [sweep.parse_axis(g)
                                                          for g in args.gains])
    if args.random:
        design = sweep.random(args.random, {k: (v.min(), v.max()) for k, v in axes.items()},
                              seed=args.seed)
    else:
        design = sweep.grid(axes)
    devices = jax.devices()[:args.devices] if args.devices else None
    nd = len(devices or jax.devices())
    output.log(args, f"sweep: {args.controller} ({args.model}), {len(design)} points over "
               f"{', '.join(design.names)}, {args.duration} s each, chunks of {args.chunk} "
               f"on {nd} device(s){'' if args.no_passivity else ', with passivity verdicts'}"
               f"; compiling the batched program, then {-(-len(design) // args.chunk)} "
               "chunk(s) ...")
    table = sweep.run(ctrl, design, args.duration, setup=setup, chunk=args.chunk,
                      out=args.out, passivity=not args.no_passivity, devices=devices,
                      progress=_counted(args, len(design)), layout=args.layout,
                      solver=RK4(args.substeps))
    out = {"controller": args.controller, "model": args.model, "law": ctrl.law,
           "passivation": ctrl.passivation, "implementation": ctrl.implementation,
           **plant.identity,
           "axes": list(design.names), "points": len(design), "batch": args.chunk,
           "layout": args.layout, "substeps": args.substeps,
           "devices": nd, "processes": jax.process_count(), "rows": table.rows}
    if args.out:
        out["files"] = [os.path.join(args.out, f) for f in ("sweep.csv", "sweep.json")]
        if args.plot and jax.process_index() == 0:
            out["figures"] = plots.sweep_figures(table, design, args.out)
    out["wall_s"] = time.perf_counter() - t0
    bad = [r for r in table.rows if not r["finite"]]
    human = (f"{len(design)} points in {out['wall_s']:.1f} s"
             + (f"; written to {args.out}" if args.out else "")
             + (f"; {len(bad)} not finite" if bad else ""))
    if not args.json:
        cols = list(design.names) + ["status", "max_abs_coordination_error_in", "margin",
                                     "verdict"]
        human += "\n" + "\n".join("  ".join(f"{k}={output.plain(r.get(k))}" for k in cols if k in r)
                                   for r in table.rows[:50])
    output.emit(args, out, human)
    if bad:
        names = list(design.names)
        pts = ", ".join("(" + ", ".join(f"{n.removeprefix('gains.')}={r[n]:.4g}" for n in names)
                        + ")" for r in bad[:8]) + (", ..." if len(bad) > 8 else "")
        why = bad[0].get("reason", "the state went non-finite")
        print(f"hydrojax sweep: {len(bad)} of {len(design)} points diverged: {pts}; {why}",
              file=sys.stderr)
    return 0 if not bad else 1


def _counted(args, total):
    """The sweep's progress callback: a bar or a line per chunk (unless --quiet), and the
    count kept for the message of an interrupted run."""
    args.points_done = (0, total)
    shown = output.Progress(args, "sweep", total, "points", every=0.0)

    def progress(done, total, elapsed):
        args.points_done = (done, total)
        shown(done)

    return progress


def _axis_points(spec):
    """The number of values of a sweep axis ``START:STOP:N`` or ``V1,V2,...`` (before
    ``sweep.parse_axis`` allocates them)."""
    spec = spec.split("=", 1)[-1]
    parts = spec.split(":")
    if len(parts) == 3:
        try:
            return max(int(float(parts[2])), 0)
        except ValueError:
            return 1  # parse_axis names the error
    return spec.count(",") + 1
