"""``hydrojax make-log``: a synthetic log with its generating parameters as truth."""

import time

from hydrojax.cli import checks, output
from hydrojax.cli import plant as cli_plant


def add_parser(sub, parents):
    """``hydrojax make-log``'s arguments."""
    m = sub.add_parser("make-log", parents=parents,
                       help="write a synthetic log with its generating parameters as truth")
    m.add_argument("--scenario", required=True, choices=["valve-prbs", "poses", "digging"])
    m.add_argument("--out", required=True, type=checks.out_file(".csv", ".npz"),
                   help="a .csv or .npz path")
    m.add_argument("--noise", type=checks.nonnegative, default=0.0,  # bounded in main
                   help="sensor noise, in units of a typical sensor's (1 = realistic)")
    m.add_argument("--bits", type=checks.count(0, checks.LIMITS["bits"]), default=0,
                   help="quantisation bits (0: none)")
    m.add_argument("--rate", type=checks.positive, default=1000.0,
                   help="sample rate (Hz), a divisor of 1000")
    m.add_argument("--duration", type=checks.seconds, default=None, help="simulated seconds")
    m.add_argument("--seed", type=checks.seed, default=0)
    m.add_argument("--rig", default="ideal", choices=["ideal", "thesis", "plant"],
                   help="ideal: the --noise/--bits measurement model (default); thesis or "
                        "plant: each channel read through that rig's sensors (noise, quanta)")
    m.set_defaults(func=run, check=check)
    return m


def check(args):
    """Refuse an unbounded ``--noise`` before any work (``ValueError`` naming the flag)."""
    if args.noise > checks.LIMITS["noise"]:
        raise ValueError(f"--noise: expected at most {checks.LIMITS['noise']:g} (units of a "
                         f"typical sensor's noise), got {args.noise:g}")


def run(args):
    """Write the log; exit status 0."""
    from hydrojax.io import logs
    from hydrojax.studies import synthetic_logs

    t0 = time.perf_counter()
    plant = cli_plant.from_args(args)
    rig = cli_plant.rig_of(args.rig, plant)
    if rig is not None and (args.noise or args.bits):
        raise ValueError(f"--noise/--bits: --rig {args.rig} measures through the rig's "
                         "sensors (their noise and quanta); leave --noise and --bits out")
    sensors = (f"the {args.rig} rig's sensors" if rig is not None
               else f"noise {args.noise}, {args.bits} bits")
    output.log(args, f"make-log: {args.scenario}, {sensors}, {args.rate:g} Hz -> {args.out} ...")
    log = synthetic_logs.make(args.scenario, params=plant.params, rig=rig,
                              duration=args.duration, seed=args.seed, noise=args.noise,
                              bits=args.bits, rate=args.rate)
    log.meta.update(plant.identity)
    logs.write(log, args.out)
    out = {"out": args.out, "scenario": args.scenario, **plant.identity, "rig": args.rig,
           "rows": int(log.t.shape[0]),
           "columns": ["t"] + sorted(log.signals), "rate_hz": args.rate,
           "truth": sorted(log.meta["truth"]), "wall_s": time.perf_counter() - t0}
    output.emit(args, out, output.lines(out))
    return 0
