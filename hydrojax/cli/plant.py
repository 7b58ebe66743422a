"""``hydrojax plant {init, check, diff}``: write, validate and compare plant files
(``hydrojax.plant``), and ``--plant FILE``'s reading for every other command."""

import argparse
import dataclasses
import json
import math
import sys

from hydrojax.cli import checks as checks


@dataclasses.dataclass(frozen=True)
class Plant:
    """What a command runs on: ``params``, the plant file's ``rig`` (or None) and
    ``identity``, the fields that every JSON output carries (``plant``, ``plant_sha256``,
    ``reading``)."""

    params: object
    rig: object
    identity: dict


def from_args(args):
    """The ``Plant`` of ``--plant FILE`` or ``--reading NAME`` (default: the calibrated
    reading of the thesis's backhoe), with ``--fluid`` replacing its fluid when given.
    ``ValueError`` for a bad file or both flags."""
    from hydrojax import plant
    from hydrojax.plant.params import DEFAULT_READING, default_params, with_fluid

    path, reading = getattr(args, "plant", None), getattr(args, "reading", None)
    if path and reading:
        raise ValueError("--reading: a plant file names its own base reading; give --plant "
                         "or --reading, not both")
    fluid = getattr(args, "fluid", None)
    if path:
        pf = plant.read(path)
        params, rig, identity = pf.params, pf.rig, {**pf.identity(), "reading": pf.base}
    else:
        reading = reading or DEFAULT_READING
        params, rig = default_params(reading), None
        identity = {"plant": None, "plant_sha256": None, "reading": reading}
    if fluid is not None:
        params = with_fluid(params, fluid)
    return Plant(params, rig, {**identity, **fluid_of(params)})


def fluid_of(params):
    """``{"fluid": "constant" | "air", "air": [...]}``: the plant's fluid, for the JSON."""
    import numpy as np

    air = np.broadcast_to(np.asarray(params.actuator.air, dtype=float),
                          np.shape(params.actuator.A1))
    return {"fluid": "air" if np.any(air > 0) else "constant", "air": air.tolist()}


def rig_of(name, plant_):
    """The ``--rig`` choice as a ``hydrojax.plant.rig.Rig`` (None: ideal sensors)."""
    if name == "ideal":
        return None
    if name == "plant":
        if plant_.rig is None:
            where = plant_.identity["plant"] or "the thesis's plant"
            raise ValueError(f"--rig plant: {where} has no [rig] table; add one (hydrojax "
                             "plant init --rig) or use --rig thesis")
        return plant_.rig
    from hydrojax.plant import rig

    return rig.thesis_rig()


def assignment(text):
    """``KEY=VALUE`` with VALUE a number or a comma list of numbers (SI)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. valve.Ps=13.79e6), got "
                                         f"{text!r}")
    try:
        vals = [float(v) for v in value.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key.strip()}: expected a number or a comma list "
                                         f"of numbers (SI), got {value!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{key.strip()}: expected finite numbers, got "
                                         f"{value!r}")
    return key.strip(), vals[0] if len(vals) == 1 else vals


def _check_json(pf):
    import dataclasses as dc

    import numpy as np

    from hydrojax.cli.plant_report import report
    from hydrojax.controllers import bondgraph

    g = dc.replace(bondgraph.BondgraphGains(), rho=12.0)
    KE, BE = bondgraph.coordination_gains(pf.params, g)
    out = {**pf.identity(), "base": pf.base, "description": pf.description, "valid": True,
           "given": list(pf.given), "from_base": list(pf.from_base),
           "rig": pf.rig is not None, **report(pf.params),
           "coordination_gains_rho_12": {"KE_N_per_m": np.asarray(KE).tolist(),
                                         "BE_Ns_per_m": np.asarray(BE).tolist()}}
    if pf.params.boom is not None:
        from hydrojax.plant.models import boom

        m = pf.params.boom
        out["boom_mode"] = {"stiffness_Nm_per_rad": float(m.stiffness),
                            "damping_Nms_per_rad": float(m.damping),
                            "frequency_hz": boom.frequency(pf.params, m)}
    if pf.fit:
        out["fit"] = pf.fit
    return out


def cmd_plant(args, emit, lines, plain):
    """The ``plant`` command; ``emit``, ``lines`` and ``plain`` are the CLI's output helpers."""
    from hydrojax import plant
    from hydrojax.plant.params import default_params

    if args.action == "init":
        from hydrojax.plant import rig as rig_

        params = default_params(args.reading)
        rig = rig_.thesis_rig() if args.rig else None
        params, rig = plant.with_entries(params, rig, args.set)
        plant.save(params, args.out, rig, base=args.reading, description=args.description)
        pf = plant.read(args.out)
        out = {"out": args.out, **pf.identity(), "base": args.reading,
               "set": [k for k, _ in args.set], "rig": rig is not None}
        emit(args, out, lines(out))
        return 0
    if args.action == "check":
        out = _check_json(plant.read(args.file))
        emit(args, out, lines({k: v for k, v in out.items()
                               if k not in ("given", "description")}))
        return 0
    a, b = plant.read(args.a), plant.read(args.b)
    rows = plant.diff(a, b)
    out = {"a": a.identity(), "b": b.identity(), "differences": rows}
    if args.json:
        print(json.dumps(out))
    elif not rows:
        print(f"{args.a} and {args.b}: no entry differs")
    else:
        width = max(len(r["key"]) for r in rows)
        for r in rows:
            rel = "" if r["rel"] is None else f"  ({r['rel']:+.3g} relative)".replace("+", "")
            print(f"{r['key']:<{width}}  {plain(r['a'])} -> {plain(r['b'])} {r['unit']}{rel}",
                  file=sys.stdout)
    return 0


def add_parser(sub, common):
    """The ``plant`` subcommand and its three actions."""
    from hydrojax.plant.params import DEFAULT_READING, READINGS

    p = sub.add_parser("plant", help="write, check and compare plant files (a machine as "
                                     "TOML: docs/your-rig.md)")
    acts = p.add_subparsers(dest="action", required=True)
    i = acts.add_parser("init", parents=[common], help="write a complete, commented file")
    i.add_argument("--out", required=True, type=checks.out_file(".toml"),
                   help="the .toml file to write")
    i.add_argument("--reading", default=DEFAULT_READING, choices=list(READINGS),
                   help="the reading of Table 3.2 to start from (default: %(default)s)")
    i.add_argument("--set", action="append", default=[], type=assignment,
                   metavar="KEY=VALUE",
                   help="an entry in SI, e.g. valve.Ps=13.79e6, actuator.A1[0]=0.0031, "
                        "rig.deadband=0.2 (repeatable; a single value sets every link)")
    i.add_argument("--rig", action="store_true",
                   help="add a [rig] table (the thesis rig's sensors, section 7.1)")
    i.add_argument("--description", default="", help="a line saying what machine this is")
    c = acts.add_parser("check", parents=[common],
                        help="validate a file and print its physics (as hydrojax info)")
    c.add_argument("file", type=checks.in_file(".toml"))
    d = acts.add_parser("diff", parents=[common], help="the entries that differ, with units")
    d.add_argument("a", type=checks.in_file(".toml"))
    d.add_argument("b", type=checks.in_file(".toml"))
    return p
