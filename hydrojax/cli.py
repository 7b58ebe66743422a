"""Command line: ``hydrojax {demo, info}`` (argparse). ``--json`` prints exactly one JSON
object on stdout; progress and logs go to stderr."""

import argparse
import json
import os
import sys
import time


def _log(args, msg):
    if not getattr(args, "quiet", False):
        print(msg, file=sys.stderr)


def _emit(args, obj, human):
    if args.json:
        print(json.dumps(obj))
    else:
        print(human)


def cmd_info(args):
    from hydrojax.params import default_params
    from hydrojax.plant_report import report

    rep = report(default_params())
    lines = [f"{k}: {v}" for k, v in rep.items()]
    _emit(args, rep, "\n".join(lines))
    return 0


def cmd_demo(args):
    import numpy as np

    from hydrojax import plots
    from hydrojax.integrate import check_finite
    from hydrojax.params import INCH, default_params
    from hydrojax.slave_demo import run

    os.makedirs(args.out, exist_ok=True)
    _log(args, "hydrojax demo: open-loop hydraulic slave (passified valves, compressible "
               "actuators, boom-locked backhoe). The teleoperation demo (digging task, "
               "locked-system controllers, rho = 12 and 18) arrives with the [teleop] work.")
    t0 = time.perf_counter()
    traj, energy = run(default_params(), duration=args.duration)
    check_finite(traj)
    wall = time.perf_counter() - t0
    fig = os.path.join(args.out, "slave_step_response.png")
    plots.slave_response(traj, energy, fig)
    summary = {
        "scenario": "slave-valve-step",
        "duration_s": args.duration,
        "steps": int(traj.t.shape[0] - 1),
        "finite": bool(traj.finite),
        "final_strokes_in": (np.asarray(traj.y.x[-1]) / INCH).tolist(),
        "storage_change_J": float(energy["storage_change"][-1]),
        "supply_integral_J": float(energy["supply_integral"][-1]),
        "passivity_margin_J": float(np.min(energy["supply_integral"] - energy["storage_change"])),
        "figures": [fig],
        "wall_s": wall,
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    _emit(args, summary, "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 0


def build_parser():
    ap = argparse.ArgumentParser(prog="hydrojax", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    common.add_argument("--quiet", action="store_true", help="no progress on stderr")

    d = sub.add_parser("demo", parents=[common], help="run the main job and write figures")
    d.add_argument("--out", default="hydrojax-demo", help="output folder (default: %(default)s)")
    d.add_argument("--duration", type=float, default=1.0, help="simulated seconds")
    d.set_defaults(func=cmd_demo)

    i = sub.add_parser("info", parents=[common],
                       help="default parameters' physics: holding loads, valve bandwidth, modes")
    i.set_defaults(func=cmd_info)
    return ap


def main(argv=None):
    args = build_parser().parse_args(argv)
    if getattr(args, "duration", 1.0) <= 0:
        print("hydrojax: --duration: expected a positive number of seconds", file=sys.stderr)
        return 2
    import hydrojax  # noqa: F401  (enables float64 before any array is made)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
