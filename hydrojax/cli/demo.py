"""``hydrojax demo``: chapter 7's digging task at rho = 12 and 18, its figures and
``summary.json``."""

import os
import threading
import time

from hydrojax.cli import checks, output, runs
from hydrojax.cli import plant as cli_plant
from hydrojax.numerics.solvers import RK4

# the demo's locked2 loop at 3 sub-steps per sample: one-sample error 3.5e-7 and 12 s error
# 8.6e-7 of each state's range at rho = 18, against 2e-8 at the library's 10
# (docs/performance.md, "cold_start")
DEMO_SUBSTEPS = 3


def add_parser(sub, parents):
    """``hydrojax demo``'s arguments."""
    d = sub.add_parser("demo", parents=parents, help="run the main job and write figures")
    d.add_argument("--out", default="hydrojax-demo", type=checks.out_dir,
                   help="output folder (default: %(default)s)")
    d.add_argument("--duration", type=checks.seconds, default=12.0, help="simulated seconds")
    d.add_argument("--rig", default="ideal", choices=["ideal", "thesis", "plant"],
                   help=runs.RIG_HELP)
    d.add_argument("--substeps", type=checks.count(1, checks.LIMITS["substeps"]),
                   default=DEMO_SUBSTEPS,
                   help="RK4 sub-steps per 1 ms sample (default %(default)s: the locked2 "
                        "loop's one-sample error is 3.5e-7 of each state's range at 3, 2e-8 "
                        "at 10; docs/performance.md, cold_start)")
    d.set_defaults(func=run, check=check)
    return d


def check(args):
    """Refuse, before any work, a demo whose two runs the machine's memory cannot hold."""
    checks.check_memory("--duration", 2 * checks.run_bytes(args.duration))


def run(args):
    """Run the demo; exit status 0, or 1 when a run diverged."""
    plant = cli_plant.from_args(args)
    os.makedirs(args.out, exist_ok=True)
    output.log(args, "hydrojax demo: digging task, 2nd-order locked-system controller "
               "(perfect model), alpha = 5 in/rad, rho = 12 and 18 ...")
    t0 = time.perf_counter()
    plotting = threading.Thread(target=runs.preload_plotting, daemon=True)
    plotting.start()
    ctrl, results = runs.run_teleop("locked2", "perfect", [12.0, 18.0], 5.0, args.duration,
                                 plant, rig=args.rig, log=lambda m: output.log(args, "  " + m),
                                 solver=RK4(args.substeps))
    plotting.join()
    from hydrojax.cli import plots

    rows, figs_in = [], []
    for rho, traj, sig, met, setup in results:
        rows.append({"rho": rho, **runs.run_summary(traj, met)})
        figs_in.append((rho, traj, sig, setup))
    figs = plots.digging_figures(figs_in, args.out)
    summary = {"scenario": "digging", "controller": "locked2", "model": "perfect",
               "law": "sampled", "implementation": ctrl.implementation,
               "substeps": args.substeps, **plant.identity,
               "rig": args.rig,
               "alpha_in_per_rad": 5.0, "runs": rows, "figures": figs,
               "finite": all(r["finite"] for r in rows), "wall_s": time.perf_counter() - t0}
    from hydrojax.io import atomic

    atomic.write_json(os.path.join(args.out, "summary.json"), output.finite_json(summary),
                      indent=2)
    output.emit(args, summary, output.lines(summary))
    return 0 if summary["finite"] else 1
