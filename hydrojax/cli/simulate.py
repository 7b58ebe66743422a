"""``hydrojax simulate``: one run of the digging task, its summary and, with ``--out``, its
trajectory."""

import sys
import time

from hydrojax.cli import checks, output, runs
from hydrojax.cli import plant as cli_plant
from hydrojax.numerics.solvers import RTOL, SUBSTEPS


def add_parser(sub, parents):
    """``hydrojax simulate``'s arguments."""
    s = sub.add_parser("simulate", parents=parents, help="simulate the teleoperator")
    s.add_argument("--controller", required=True, choices=["kinematic", "locked4", "locked2"])
    s.add_argument("--model", default="perfect", choices=["perfect", "imperfect"])
    s.add_argument("--rho", type=checks.positive, default=12.0, help="power scaling (W/W)")
    s.add_argument("--alpha", type=checks.positive, default=5.0,
                   help="kinematic scaling (in/rad)")
    s.add_argument("--scenario", default="digging", choices=["digging", "human-arm"],
                   help="the task: digging (chapter 7's, a stiff operator) or human-arm (the "
                        "operator a human arm's impedance; docs/teleoperation.md, finding 5)")
    s.add_argument("--duration", type=checks.seconds, default=12.0, help="simulated seconds")
    s.add_argument("--out", default=None, type=checks.out_file(".npz"),
                   help="write the trajectory to this .npz")
    runs.add_law_arguments(s)
    s.add_argument("--method", default="rk4", choices=["rk4", "adaptive"],
                   help="rk4: --substeps fixed RK4 steps per sample (default); adaptive "
                        "(with --continuous): an error-controlled step, --rtol "
                        "(hydrojax.numerics.adaptive)")
    s.add_argument("--rtol", type=checks.fraction, default=RTOL,
                   help="relative tolerance of --method adaptive (default %(default)g)")
    s.add_argument("--rig", default="ideal", choices=["ideal", "thesis", "plant"],
                   help=runs.RIG_HELP)
    s.add_argument("--substeps", type=checks.count(1, checks.LIMITS["substeps"]),
                   default=SUBSTEPS, help=runs.SUBSTEPS_HELP)
    s.set_defaults(func=run, check=check)
    return s


def check(args):
    """Refuse, before any work, flags that do not go together and a run the machine's memory
    cannot hold (``ValueError`` naming the flag)."""
    if args.method == "adaptive" and not args.continuous:
        raise ValueError("--method adaptive: integrates the continuous-time law; add "
                         "--continuous (a sampled law holds its output over each sample)")
    runs.passivation_of(args)
    checks.check_memory("--duration", checks.run_bytes(args.duration))


def below_vacuum(summary, params):
    """Whether a chamber's gauge pressure went below the vacuum's, ``-p_atm`` (None for a
    diverged run)."""
    import numpy as np

    low = summary.get("min_pressure_psi")
    if low is None:
        return None
    from hydrojax.io.units import PSI

    return bool(min(low) * PSI < -float(np.max(params.actuator.p_atm)))


def haptic_torque(ctrl, traj, setup):
    """Fq (N m), (n + 1, 2): the torque applied to the joystick over the sample from each
    t (the passivity observer's log of what was held; the last sample's repeated at the
    end), or, without an observer, the law's value at each sample (``haptic_torque``)."""
    import numpy as np

    from hydrojax import teleop

    if traj.log is not None and "Fq" in traj.log:
        Fq = np.asarray(traj.log["Fq"])
        return np.concatenate([Fq, Fq[-1:]])
    return np.asarray(teleop.haptic_torque(traj, ctrl, setup))


def run(args):
    """Simulate; exit status 0, or 1 when the run diverged."""
    import numpy as np

    from hydrojax import teleop

    t0 = time.perf_counter()
    plant = cli_plant.from_args(args)
    law = "continuous" if args.continuous else "sampled"
    output.log(args, f"simulating {args.controller} ({args.model} model, {law} law), rho = "
               f"{args.rho}, {args.duration} s of the {args.scenario} task ...")
    ctrl, results = runs.run_teleop(args.controller, args.model, [args.rho], args.alpha,
                                    args.duration, plant, sampled=not args.continuous,
                                    rig=args.rig, log=lambda m: output.log(args, "  " + m),
                                    solver=runs.solver_of(args),
                                    passivation=runs.passivation_of(args),
                                    scenario=args.scenario)
    rho, traj, sig, met, setup = results[0]
    step = ({"substeps": args.substeps} if args.method == "rk4" else {"rtol": args.rtol})
    summary = {"controller": args.controller, "model": args.model, "scenario": args.scenario,
               "rho": rho,
               "law": ctrl.law, "passivation": ctrl.passivation,
               "implementation": ctrl.implementation, "sample_hz": 1.0 / teleop.integrate.SAMPLE_DT,
               "method": args.method, **step, **plant.identity, "rig": args.rig,
               **runs.run_summary(traj, met), "wall_s": time.perf_counter() - t0}
    summary["below_vacuum"] = below_vacuum(summary, plant.params)
    if summary["below_vacuum"]:
        output.log(args, "  note: a chamber went below vacuum (min "
                   f"{min(summary['min_pressure_psi']):.1f} psi gauge): the constant-beta "
                   "fluid cannot cavitate; --fluid air bounds the pressures "
                   "(docs/modelling.md, 'The fluid')")
    if args.out:
        from hydrojax.io import atomic

        atomic.savez(args.out, t=np.asarray(traj.t), q=np.asarray(traj.y.q),
                     Fq=haptic_torque(ctrl, traj, setup),
                     x=np.asarray(traj.y.slave.x), P1=np.asarray(traj.y.slave.P1),
                     P2=np.asarray(traj.y.slave.P2), xv=np.asarray(traj.y.slave.xv),
                     Tq=np.asarray(sig["Tq"]), Fe=np.asarray(sig["Fe"]),
                     E=np.asarray(sig["E"]), ledger=np.asarray(traj.y.ledger))
        summary["out"] = args.out
    output.emit(args, summary, output.lines(summary))
    if not summary["finite"]:
        print(f"hydrojax simulate: diverged: {summary['reason']}", file=sys.stderr)
    return 0 if summary["finite"] else 1
