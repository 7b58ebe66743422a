"""``hydrojax fit``: fit the model's parameters to a log; ``--out`` writes the fitted plant
file."""

import os
import sys
import time

from hydrojax.cli import checks, output
from hydrojax.cli import plant as cli_plant


def add_parser(sub, parents):
    """``hydrojax fit``'s arguments."""
    f = sub.add_parser("fit", parents=parents, help="fit model parameters to a log "
                                                          "(--plant: the nominal plant)")
    f.add_argument("--log", required=True, type=checks.in_file(".csv", ".npz"),
                   help="a .csv or .npz log (docs/identification.md)")
    f.add_argument("--params", required=True,
                   help="comma list of valve, actuator, fluid (the entrained-air fraction, "
                        "from a plant with air: --fluid air), inertia, friction, all")
    f.add_argument("--method", default="lm", choices=["lm", "gauss-newton", "adam", "lbfgs"])
    f.add_argument("--steps", type=checks.count(1, checks.LIMITS["steps"]), default=50,
                   help="iterations at most")
    f.add_argument("--start-scale", type=checks.at_most("a factor",
                                                         checks.LIMITS["start_scale"]),
                   default=1.0,
                   help="start from the Table 3.1-3.2 values times this factor")
    f.add_argument("--resume", default=None, type=checks.out_file(".npz"), metavar="FILE",
                   help="save the fit's progress to FILE (.npz) and resume from it if "
                        "present")
    f.add_argument("--plot", default=None, type=checks.out_dir,
                   help="write the Bode / force figure here")
    f.add_argument("--out", default=None, type=checks.out_file(".toml"), metavar="FITTED.toml",
                   help="write the nominal plant with the fitted values in place, and the "
                        "fit's standard errors and log hash as metadata")
    f.set_defaults(func=run, check=check)
    return f


def check(args):
    """Refuse an empty ``--params`` before any work (``ValueError`` naming the flag)."""
    if not [g for g in args.params.split(",") if g.strip()]:
        raise ValueError("--params: expected a comma list of valve, actuator, inertia, "
                         "friction or all, got an empty one")


def run(args):
    """Fit; exit status 0 (the fit's ``status`` says why it stopped)."""
    import numpy as np

    from hydrojax.cli import plots
    from hydrojax.io import logs
    from hydrojax.numerics import paths

    try:
        from identification import inertia, parameters, trajectory, valve
    except ImportError:
        print("hydrojax fit: the identification package is not importable; run from the "
              "repository (pip install -e .)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    plant = cli_plant.from_args(args)
    log = logs.read(args.log)
    groups = [g.strip() for g in args.params.split(",") if g.strip()]
    kinds = {"valve-prbs": (valve, ("valve", "actuator", "fluid")),
             "poses": (inertia, ("inertia", "friction")),
             "digging": (trajectory, ("valve", "actuator", "fluid", "inertia", "friction"))}
    scenario = log.meta.get("scenario") or ("valve-prbs" if "U1" in log.signals else
                                            "poses" if "FL1_N" in log.signals else
                                            "digging" if "Fx1_Vps" in log.signals else None)
    if scenario not in kinds:
        raise ValueError(f"--log: scenario {scenario!r}: fits exist for the valve PRBS test, "
                         "the poses test and digging logs (multiple shooting)")
    module, allowed = kinds[scenario]
    if groups == ["all"]:  # the fluid's air is fitted only when asked for (from a positive start)
        groups = [g for g in allowed if g != "fluid"]
    bad = [g for g in groups if g not in allowed]
    if bad:
        raise ValueError(f"--params: {bad[0]!r}: a {scenario} log identifies {allowed}")
    nominal = plant.params
    start = nominal
    if args.start_scale != 1.0:
        for path in parameters.paths_of(groups):
            start = parameters.put(start, path, np.asarray(parameters.get(start, path))
                                   * args.start_scale)

    shown = output.Progress(args, "fit", args.steps, "iterations")

    def progress(it, loss):
        shown(it, f"loss {loss:.6g}")

    output.log(args, f"fitting {', '.join(groups)} to {args.log} ({scenario}, {len(log.t)} "
               f"samples) by {args.method} ...")
    res = module.fit(log, nominal, start=start, groups=groups, method=args.method,
                     steps=args.steps, resume_file=args.resume, progress=progress)
    shown.close()
    out = {**plant.identity, "log": args.log, **res.to_json()}
    out["wall_s"] = time.perf_counter() - t0
    truth = log.meta.get("truth")
    unidentified = list(res.identifiability.get("unidentifiable", []))
    out["unidentified"] = unidentified
    if truth:  # over the entries the log determines (the others are listed as unidentified)
        rel = {}
        for name, v in res.values.items():
            if name in unidentified:
                continue
            path, _, i = name.partition("[")
            tv = np.asarray(truth[path], dtype=float).ravel()[int(i[:-1]) if i else 0]
            rel[name] = abs(v - tv) / abs(tv) if tv != 0 else abs(v)
        out["truth_rel_error"] = rel
    if args.plot and module is not trajectory:
        os.makedirs(args.plot, exist_ok=True)
        if module is valve:
            om, H, fits = valve.bode(log, res.values)
            out["figures"] = [plots.bode_figure(om, H, fits, os.path.join(args.plot,
                                                                           "valve_bode.png"))]
        else:
            import jax

            x, xd, xdd, FL = inertia.signals(log)
            model = jax.vmap(lambda a, b, c: inertia.load_force(res.params, a, b, c))(x, xd,
                                                                                      xdd)
            out["figures"] = [plots.forces_figure(np.arange(len(FL)) * log.dt, FL,
                                                  np.asarray(model),
                                                  os.path.join(args.plot, "forces.png"))]
    if args.out:
        # the nominal plant with the identified entries in place: the fit's own settings
        # (the PRBS test's open valve, feedback = 0) and the entries the log does not
        # determine keep their nominal values
        fitted = nominal
        for name, v in res.values.items():
            if name not in unidentified:
                fitted = paths.put(fitted, name, v)
        meta = {"log": args.log, "log_sha256": output.file_sha256(args.log), "scenario": scenario,
                "groups": groups, "method": args.method, "status": res.status,
                "nominal_plant": plant.identity["plant"] or f"reading {plant.identity['reading']}",
                "nominal_plant_sha256": plant.identity["plant_sha256"] or "",
                "values": {k: v for k, v in res.values.items() if k not in unidentified},
                "std_err": res.std_err, "std_err_robust": res.std_err_robust or {},
                "unidentified": unidentified}
        from hydrojax import plant as plant_file

        plant_file.save(fitted, args.out, plant.rig, base=plant.identity["reading"],
                        description=f"fitted to {args.log} ({', '.join(groups)})", fit=meta)
        out["out"] = args.out
        out["out_sha256"] = plant_file.read(args.out).sha256
    output.log(args, f"fit: {res.status}: {res.message}")
    output.emit(args, out, output.lines(out))
    return 0
