"""Command line: ``hydrojax {demo, simulate, verify, sweep, make-log, fit, info, plant}``
(argparse).
``--json`` prints exactly one JSON object on stdout; progress and logs go to stderr."""

import argparse
import gc
import importlib
import json
import math
import os
import sys
import threading
import time

from hydrojax import cli_checks as checks
from hydrojax import cli_plant
from hydrojax.adaptive import RTOL as ADAPTIVE_RTOL
from hydrojax.integrate import SAMPLE_DT, SUBSTEPS

# the demo's locked2 loop at 3 sub-steps per sample: one-sample error 3.5e-7 and 12 s error
# 8.6e-7 of each state's range at rho = 18, against 2e-8 at the library's 10 (docs/results.md)
DEMO_SUBSTEPS = 3


def _log(args, msg):
    if not getattr(args, "quiet", False):
        print(msg, file=sys.stderr)


def _finite_json(obj):
    """JSON has no NaN/inf: non-finite numbers become null (and 'finite' says why)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy / jax scalars and arrays
        return _finite_json(obj.tolist())
    return obj


def _plain(v):
    """A value for people: floats to 4 significant digits, arrays and lists element-wise,
    nested tables one level deep."""
    v = _finite_json(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_plain(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_plain(x)}" for k, x in v.items()) + "}"
    return "n/a" if v is None else str(v)


def _lines(obj):
    """``key: value`` lines of a result (``_plain`` values)."""
    return "\n".join(f"{k}: {_plain(v)}" for k, v in obj.items())


class _Progress:
    """Progress on stderr: a tqdm bar on a terminal; elsewhere (a log file, a pipe) plain
    lines, at most one per ``every`` seconds and always the last, with the ETA."""

    def __init__(self, args, what, total, unit, every=5.0):
        self.what, self.total, self.unit, self.every = what, total, unit, every
        self.quiet = getattr(args, "quiet", False)
        self.t0, self.last, self.bar, self.first = time.perf_counter(), -math.inf, None, None
        if not self.quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=what, unit=unit, file=sys.stderr,
                            dynamic_ncols=True)

    def __call__(self, done, note=""):
        if self.bar is not None:
            self.bar.update(done - self.bar.n)
            if note:
                self.bar.set_postfix_str(note, refresh=False)
            if done >= self.total:
                self.bar.close()
            return
        now = time.perf_counter()
        if self.first is None:  # the first update includes compiling: rates start after it
            self.first = (done, now)
        if self.quiet or (now - self.last < self.every and done < self.total):
            return
        self.last, elapsed = now, now - self.t0
        d0, t0 = self.first
        left = (f"~{(now - t0) / (done - d0) * (self.total - done):.0f} s left" if done > d0
                else "compiling included")
        print(f"{self.what}: {done}/{self.total} {self.unit}, {elapsed:.0f} s elapsed, {left}"
              + (f", {note}" if note else ""), file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _emit(args, obj, human):
    if args.json:
        print(json.dumps(_finite_json(obj)))
    else:
        print(human)


def cmd_info(args):
    from hydrojax.plant_report import report

    plant = cli_plant.from_args(args)
    rep = {**plant.identity, **report(plant.params)}
    _emit(args, rep, _lines(rep))
    return 0


def _run_teleop(kind, model, rhos, alpha_in, duration, plant, derivative="exact", sampled=True,
                rig="ideal", log=None, substeps=SUBSTEPS, method="rk4", rtol=ADAPTIVE_RTOL):
    """Simulate the digging task at each rho: one jitted program of rho, stored between
    runs (``cli_programs``), its runs side by side on the cores (a ``vmap`` over the
    demo's two rho compiled 1.6x slower, and ran 1.5-1.9x slower than two runs side by
    side). ``plant``: a ``cli_plant.Plant``. Returns the controller and, per rho, (rho,
    trajectory, signals, metrics, setup)."""
    import jax
    import jax.numpy as jnp

    from hydrojax import cli_programs, paths, teleop

    ctrl = teleop.Controller(kind=kind, model=model, derivative=derivative, sampled=sampled)
    rig_ = cli_plant.rig_of(rig, plant)
    config = dict(kind=kind, model=model, derivative=derivative, sampled=sampled,
                  plant=paths.fingerprint((plant.params, rig_)), rig=rig,
                  alpha_in=float(alpha_in), duration=float(duration),
                  substeps=int(substeps), method=method, rtol=float(rtol))

    def build():
        import dataclasses

        from hydrojax.params import INCH

        base = teleop.make_setup(ctrl, params=plant.params, alpha=alpha_in * INCH, rig=rig_)

        def one(rho):
            s = base._replace(gains=dataclasses.replace(base.gains, rho=rho))
            traj = teleop.simulate(ctrl, s, duration, substeps=substeps, method=method,
                                   rtol=rtol)
            return traj, teleop.signals(traj, s), teleop.metrics(traj, s), s

        return one

    outs = cli_programs.stored("digging", build, config, log=log).map(
        [(jnp.asarray(rho, dtype=float),) for rho in rhos])
    outs = jax.device_get(outs)  # NumPy from here: slicing jax arrays compiles each slice
    return ctrl, [(rho, *out) for rho, out in zip(rhos, outs)]


def cmd_simulate(args):
    import numpy as np

    from hydrojax import teleop

    t0 = time.perf_counter()
    plant = cli_plant.from_args(args)
    law = "continuous" if args.continuous else "sampled"
    _log(args, f"simulating {args.controller} ({args.model} model, {law} law), rho = "
               f"{args.rho}, {args.duration} s of the {args.scenario} task ...")
    ctrl, runs = _run_teleop(args.controller, args.model, [args.rho], args.alpha,
                             args.duration, plant, sampled=not args.continuous, rig=args.rig,
                             log=lambda m: _log(args, "  " + m), substeps=args.substeps,
                             method=args.method, rtol=args.rtol)
    rho, traj, sig, met, _ = runs[0]
    step = ({"substeps": args.substeps} if args.method == "rk4" else {"rtol": args.rtol})
    summary = {"controller": args.controller, "model": args.model, "rho": rho,
               "law": ctrl.law, "sample_hz": 1.0 / teleop.integrate.SAMPLE_DT,
               "method": args.method, **step, **plant.identity, "rig": args.rig,
               **_run_summary(traj, met), "wall_s": time.perf_counter() - t0}
    if args.out:
        from hydrojax import atomic

        atomic.savez(args.out, t=np.asarray(traj.t), q=np.asarray(traj.y.q),
                     x=np.asarray(traj.y.slave.x), P1=np.asarray(traj.y.slave.P1),
                     P2=np.asarray(traj.y.slave.P2), xv=np.asarray(traj.y.slave.xv),
                     Tq=np.asarray(sig["Tq"]), Fe=np.asarray(sig["Fe"]),
                     E=np.asarray(sig["E"]), ledger=np.asarray(traj.y.ledger))
        summary["out"] = args.out
    _emit(args, summary, _lines(summary))
    if not summary["finite"]:
        print(f"hydrojax simulate: diverged: {summary['reason']}", file=sys.stderr)
    return 0 if summary["finite"] else 1


def _run_summary(traj, met):
    """``teleop.summary`` of a run, with ``status`` (``ok`` or ``diverged``) and, for a
    diverged run, its ``reason``."""
    from hydrojax import teleop

    out = teleop.summary(traj, metrics_=met)
    out["status"] = "ok" if out["finite"] else "diverged"
    if not out["finite"]:
        out["reason"] = teleop.divergence_reason(out["diverged_at_s"])
    return out


def _preload_plotting():
    """Import matplotlib (~0.8 s) in a thread while the simulation, which releases the GIL,
    runs; an import error is left for the plotting call to raise."""
    for name in ("hydrojax.plots", "matplotlib.backends.backend_agg"):
        try:
            importlib.import_module(name)
        except ImportError:
            return


def cmd_demo(args):

    plant = cli_plant.from_args(args)
    os.makedirs(args.out, exist_ok=True)
    _log(args, "hydrojax demo: digging task, 2nd-order locked-system controller "
               "(perfect model), alpha = 5 in/rad, rho = 12 and 18 ...")
    t0 = time.perf_counter()
    plotting = threading.Thread(target=_preload_plotting, daemon=True)
    plotting.start()
    _, runs = _run_teleop("locked2", "perfect", [12.0, 18.0], 5.0, args.duration, plant,
                          rig=args.rig, log=lambda m: _log(args, "  " + m),
                          substeps=args.substeps)
    plotting.join()
    from hydrojax import plots

    rows, figs_in = [], []
    for rho, traj, sig, met, setup in runs:
        rows.append({"rho": rho, **_run_summary(traj, met)})
        figs_in.append((rho, traj, sig, setup))
    figs = plots.digging_figures(figs_in, args.out)
    summary = {"scenario": "digging", "controller": "locked2", "model": "perfect",
               "law": "sampled", "substeps": args.substeps, **plant.identity,
               "rig": args.rig,
               "alpha_in_per_rad": 5.0, "runs": rows, "figures": figs,
               "finite": all(r["finite"] for r in rows), "wall_s": time.perf_counter() - t0}
    from hydrojax import atomic

    atomic.write_json(os.path.join(args.out, "summary.json"), _finite_json(summary), indent=2)
    _emit(args, summary, _lines(summary))
    return 0 if summary["finite"] else 1


def _verify_subsystem(args):
    from hydrojax.passivity import adversary, certificate

    plant = cli_plant.from_args(args)
    cert = certificate.certificate(args.subsystem, n=args.samples, params=plant.params)
    out = {"target": args.subsystem, **plant.identity, "certificate": cert}
    violated = not cert["passive"]
    margin, unit = cert["tolerance"] - cert["max_excess"], "W"
    witness = {"pointwise": cert["witness"]} if violated else None
    if args.subsystem in ("valve", "valve-unpassified") and args.steps > 0:
        _log(args, f"adversary: {args.steps} optax steps on {args.subsystem} ...")
        adv = adversary.adversary(args.subsystem, steps=args.steps, seed=args.seed,
                                  params=plant.params)
        out["adversary"] = {k: adv[k] for k in ("worst", "refined", "tolerance", "violation")}
        margin, unit = adv["refined"] + adv["tolerance"], "J"
        if adv["violation"]:
            violated = True
            witness = dict(witness or {}, trajectory=adv["witness"])
    out.update(verdict="violation" if violated else "passive", margin=margin,
               margin_unit=unit, ledger_residual=None, witness=witness)
    return out


def _verify_controller(args):
    import dataclasses

    from hydrojax import compiler, plots, teleop
    from hydrojax.passivity import ledger, verify

    plant = cli_plant.from_args(args)
    sampled = not args.continuous
    ctrl = teleop.Controller(kind=args.controller, model=args.model, sampled=sampled)
    setup = teleop.make_setup(ctrl, params=plant.params, alpha=args.alpha * 0.0254)
    if args.valve_feedback != 1.0:
        p = setup.params
        setup = setup._replace(params=dataclasses.replace(
            p, valve=dataclasses.replace(p.valve, feedback=args.valve_feedback)))
    _log(args, f"verifying {args.controller} ({args.model}, "
               f"{'sampled 1 kHz' if sampled else 'continuous-time'}), rho = {args.rho}, "
               f"{args.duration} s, step and step/2 ...")
    verdicts, rows = verify.closed_loop(ctrl, setup, args.rho, args.duration,
                                        supply=args.supply)
    runs = [dict(r, **v.to_json()) for r, v in zip(rows, verdicts)]
    order = {"passive": 0, "numerical-leak": 1, "nearly-passive": 2, "violation": 3}
    worst = max(runs, key=lambda r: (order[r["verdict"]], -r["margin"]))
    out = {"target": args.controller, "model": args.model, "law": ctrl.law, **plant.identity,
           "sample_hz": 1.0 / teleop.integrate.SAMPLE_DT, "horizon_s": args.duration,
           "supply": args.supply, "verdict": worst["verdict"], "margin": worst["margin"],
           "margin_unit": "J", "ledger_residual": max(r["ledger_residual"] for r in runs),
           "witness": worst["witness"], "runs": runs}
    if args.plot:

        os.makedirs(args.plot, exist_ok=True)
        s = setup._replace(gains=dataclasses.replace(setup.gains, rho=float(args.rho[0])))
        tr = compiler.jit(lambda s: teleop.simulate(ctrl, s, args.duration))(s)
        led = ledger.energy_ledger(tr, ctrl, s)
        out["figures"] = [
            plots.ledger_figure(led, os.path.join(args.plot, "ledger.png")),
            plots.supply_figure(ledger.record(tr, ctrl, s, args.supply, led),
                                os.path.join(args.plot, "supply.png"))]
    return out


def cmd_verify(args):
    t0 = time.perf_counter()
    out = _verify_subsystem(args) if args.subsystem else _verify_controller(args)
    out["wall_s"] = time.perf_counter() - t0
    human = _lines({k: v for k, v in out.items() if k not in ("runs", "certificate")})
    _emit(args, out, human)
    if out["verdict"] in ("passive", "nearly-passive"):
        return 0
    print(f"hydrojax verify: {_verify_why(out)}", file=sys.stderr)
    return 1


def _verify_why(out):
    """One line: which runs are not passive, and why."""
    bad = [r for r in out.get("runs", []) if r["verdict"] not in ("passive", "nearly-passive")]
    if not bad:
        return (f"{out['target']}: {out['verdict']}: the storage rose above its supply by "
                f"{-out['margin']:.3g} {out['margin_unit']} beyond the tolerance")
    parts = []
    for r in bad:
        where = f"rho = {r['rho']:g}" if "rho" in r else out["target"]
        if r["verdict"] == "diverged" or not r.get("finite", True):
            parts.append(f"{where}: diverged")
        else:
            parts.append(f"{where}: {r['verdict']}, margin {r['margin']:.3g} J")
    return (f"{out['target']} ({out['law']} law) is not passive at {len(bad)} of "
            f"{len(out['runs'])} runs: " + "; ".join(parts))


def cmd_sweep(args):
    from hydrojax import sweep  # touches no JAX backend: initialize_distributed may follow

    if args.coordinator:
        try:
            sweep.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
        except Exception as e:  # JAX's own errors: unreachable host, port in use, ...
            raise ValueError(f"--coordinator: {args.coordinator}: could not join the "
                             f"sweep's processes ({type(e).__name__}: {e})".splitlines()[0]
                             ) from None
    import jax

    from hydrojax import plots, teleop
    from hydrojax.params import INCH

    t0 = time.perf_counter()
    plant = cli_plant.from_args(args)
    sampled = not args.continuous
    ctrl = teleop.Controller(kind=args.controller, model=args.model, sampled=sampled)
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
    _log(args, f"sweep: {args.controller} ({args.model}), {len(design)} points over "
               f"{', '.join(design.names)}, {args.duration} s each, chunks of {args.chunk} "
               f"on {nd} device(s){'' if args.no_passivity else ', with passivity verdicts'}"
               f"; compiling the batched program, then {-(-len(design) // args.chunk)} "
               "chunk(s) ...")
    table = sweep.run(ctrl, design, args.duration, setup=setup, chunk=args.chunk,
                      out=args.out, passivity=not args.no_passivity, devices=devices,
                      progress=_counted(args, len(design)), layout=args.layout,
                      substeps=args.substeps)
    out = {"controller": args.controller, "model": args.model, "law": ctrl.law,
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
        human += "\n" + "\n".join("  ".join(f"{k}={_plain(r.get(k))}" for k in cols if k in r)
                                   for r in table.rows[:50])
    _emit(args, out, human)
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
    shown = _Progress(args, "sweep", total, "points", every=0.0)

    def progress(done, total, elapsed):
        args.points_done = (done, total)
        shown(done)

    return progress


def cmd_make_log(args):
    from hydrojax import logs, synthetic_logs

    t0 = time.perf_counter()
    plant = cli_plant.from_args(args)
    rig = cli_plant.rig_of(args.rig, plant)
    if rig is not None and (args.noise or args.bits):
        raise ValueError(f"--noise/--bits: --rig {args.rig} measures through the rig's "
                         "sensors (their noise and quanta); leave --noise and --bits out")
    sensors = (f"the {args.rig} rig's sensors" if rig is not None
               else f"noise {args.noise}, {args.bits} bits")
    _log(args, f"make-log: {args.scenario}, {sensors}, {args.rate:g} Hz -> {args.out} ...")
    log = synthetic_logs.make(args.scenario, params=plant.params, rig=rig,
                              duration=args.duration, seed=args.seed, noise=args.noise,
                              bits=args.bits, rate=args.rate)
    log.meta.update(plant.identity)
    logs.write(log, args.out)
    out = {"out": args.out, "scenario": args.scenario, **plant.identity, "rig": args.rig,
           "rows": int(log.t.shape[0]),
           "columns": ["t"] + sorted(log.signals), "rate_hz": args.rate,
           "truth": sorted(log.meta["truth"]), "wall_s": time.perf_counter() - t0}
    _emit(args, out, _lines(out))
    return 0


def cmd_fit(args):
    import numpy as np

    from hydrojax import logs, paths, plots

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
    kinds = {"valve-prbs": (valve, ("valve", "actuator")),
             "poses": (inertia, ("inertia", "friction")),
             "digging": (trajectory, ("valve", "actuator", "inertia", "friction"))}
    scenario = log.meta.get("scenario") or ("valve-prbs" if "U1" in log.signals else
                                            "poses" if "FL1_N" in log.signals else
                                            "digging" if "Fx1_Vps" in log.signals else None)
    if scenario not in kinds:
        raise ValueError(f"--log: scenario {scenario!r}: fits exist for the valve PRBS test, "
                         "the poses test and digging logs (multiple shooting)")
    module, allowed = kinds[scenario]
    if groups == ["all"]:
        groups = list(allowed)
    bad = [g for g in groups if g not in allowed]
    if bad:
        raise ValueError(f"--params: {bad[0]!r}: a {scenario} log identifies {allowed}")
    nominal = plant.params
    start = nominal
    if args.start_scale != 1.0:
        for path in parameters.paths_of(groups):
            start = parameters.put(start, path, np.asarray(parameters.get(start, path))
                                   * args.start_scale)

    shown = _Progress(args, "fit", args.steps, "iterations")

    def progress(it, loss):
        shown(it, f"loss {loss:.6g}")

    _log(args, f"fitting {', '.join(groups)} to {args.log} ({scenario}, {len(log.t)} "
               f"samples) by {args.method} ...")
    res = module.fit(log, nominal, start=start, groups=groups, method=args.method,
                     steps=args.steps, checkpoint=args.checkpoint, progress=progress)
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
        meta = {"log": args.log, "log_sha256": _file_sha256(args.log), "scenario": scenario,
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
    _log(args, f"fit: {res.status}: {res.message}")
    _emit(args, out, _lines(out))
    return 0


def _file_sha256(path):
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def build_parser():
    from hydrojax.params import DEFAULT_READING, READINGS

    ap = checks.Parser(prog="hydrojax", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    common.add_argument("--quiet", action="store_true", help="no progress on stderr")
    on = argparse.ArgumentParser(add_help=False)  # the machine a command runs on
    on.add_argument("--plant", default=None, type=checks.in_file(".toml"), metavar="FILE",
                    help="a plant file (hydrojax plant init; docs/your-rig.md); default: the "
                         "thesis's backhoe")
    on.add_argument("--reading", default=None, choices=list(READINGS),
                    help=f"without --plant: the reading of Table 3.2 (default: "
                         f"{DEFAULT_READING}; docs/modelling.md)")
    rig_help = ("sensors and valve: ideal (default), the thesis rig's noise, quantisation "
                "and valve deadband (hydrojax.rig.thesis_rig), or the plant file's [rig]")

    substeps_help = ("RK4 sub-steps per 1 ms sample (default %(default)s). The kinematic "
                     "loop's one-sample error is 3e-7 of each state's range at 10, 6e-6 at "
                     "3, 2e-5 at 2 (docs/results.md, forward_sampled)")

    d = sub.add_parser("demo", parents=[common, on], help="run the main job and write figures")
    d.add_argument("--out", default="hydrojax-demo", type=checks.out_dir,
                   help="output folder (default: %(default)s)")
    d.add_argument("--duration", type=checks.seconds, default=12.0, help="simulated seconds")
    d.add_argument("--rig", default="ideal", choices=["ideal", "thesis", "plant"],
                   help=rig_help)
    d.add_argument("--substeps", type=checks.count(1, checks.LIMITS["substeps"]),
                   default=DEMO_SUBSTEPS,
                   help="RK4 sub-steps per 1 ms sample (default %(default)s: the locked2 "
                        "loop's one-sample error is 3.5e-7 of each state's range at 3, 2e-8 "
                        "at 10; docs/results.md, cold_start)")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", parents=[common, on], help="simulate the teleoperator")
    s.add_argument("--controller", required=True, choices=["kinematic", "locked4", "locked2"])
    s.add_argument("--model", default="perfect", choices=["perfect", "imperfect"])
    s.add_argument("--rho", type=checks.positive, default=12.0, help="power scaling (W/W)")
    s.add_argument("--alpha", type=checks.positive, default=5.0,
                   help="kinematic scaling (in/rad)")
    s.add_argument("--scenario", default="digging", choices=["digging"])
    s.add_argument("--duration", type=checks.seconds, default=12.0, help="simulated seconds")
    s.add_argument("--out", default=None, type=checks.out_file(".npz"),
                   help="write the trajectory to this .npz")
    s.add_argument("--continuous", action="store_true",
                   help="the continuous-time law of the theorems (default: the 1 kHz sampled "
                        "law, as the rig ran it)")
    s.add_argument("--method", default="rk4", choices=["rk4", "adaptive"],
                   help="rk4: --substeps fixed RK4 steps per sample (default); adaptive "
                        "(with --continuous): an error-controlled step, --rtol "
                        "(hydrojax.adaptive)")
    s.add_argument("--rtol", type=checks.fraction, default=ADAPTIVE_RTOL,
                   help="relative tolerance of --method adaptive (default %(default)g)")
    s.add_argument("--rig", default="ideal", choices=["ideal", "thesis", "plant"],
                   help=rig_help)
    s.add_argument("--substeps", type=checks.count(1, checks.LIMITS["substeps"]),
                   default=SUBSTEPS, help=substeps_help)
    s.set_defaults(func=cmd_simulate)

    v = sub.add_parser("verify", parents=[common, on],
                       help="numerical passivity verdict for a controller or a subsystem")
    g = v.add_mutually_exclusive_group(required=True)
    g.add_argument("--controller", choices=["kinematic", "locked4", "locked2"])
    g.add_argument("--subsystem", choices=["joystick", "valve", "valve-unpassified",
                                           "actuator", "backhoe", "slave", "closed-loop",
                                           "closed-loop-locked4", "closed-loop-locked2"])
    v.add_argument("--model", default="perfect", choices=["perfect", "imperfect"])
    v.add_argument("--rho", type=checks.positive, nargs="+", default=[12.0],
                   help="power scaling(s) (W/W), verified in one vmapped batch")
    v.add_argument("--alpha", type=checks.positive, default=5.0,
                   help="kinematic scaling (in/rad)")
    v.add_argument("--duration", type=checks.seconds, default=15.0,
                   help="the verdict's horizon (s); the default, 2.5 digging cycles, gives "
                        "the verdicts of 30 s for every law and rho (docs/passivity.md)")
    v.add_argument("--supply", default="default", choices=["default", "2port"],
                   help="(3.25)/(5.10) (default) or the 2-port (5.26)")
    v.add_argument("--continuous", action="store_true",
                   help="the continuous-time law of the theorems (default: the 1 kHz sampled "
                        "law, as the rig ran it)")
    v.add_argument("--valve-feedback", type=float, default=1.0,
                   help="fraction of the valve's passifying feedback Gamma FL (1 = (3.17), "
                        "0 = unpassified (3.16): a deliberately broken controller)")
    v.add_argument("--samples", type=checks.count(1, checks.LIMITS["samples"]), default=4096,
                   help="certificate samples")
    v.add_argument("--steps", type=checks.count(0, checks.LIMITS["steps"]), default=30,
                   help="adversary optimiser steps")
    v.add_argument("--seed", type=checks.seed, default=0)
    v.add_argument("--plot", default=None, type=checks.out_dir,
                   help="write ledger and supply figures here")
    v.set_defaults(func=cmd_verify)

    w = sub.add_parser("sweep", parents=[common, on],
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
    w.add_argument("--continuous", action="store_true",
                   help="the continuous-time law of the theorems (default: the 1 kHz sampled "
                        "law, as the rig ran it)")
    w.add_argument("--chunk", type=checks.count(0, checks.LIMITS["chunk"]), default=0,
                   help="points per batched call (default: a quarter of the points, at most "
                        f"{_CHUNK_MAX}, so that progress shows)")
    w.add_argument("--layout", default="auto", choices=["auto", "soa", "array"],
                   help="batch layout: soa vectorises across points (faster for chunks of "
                        f"{_SOA_FROM}+); array compiles ~2.5x faster (small sweeps); auto "
                        "(default) picks by the chunk")
    w.add_argument("--substeps", type=checks.count(1, checks.LIMITS["substeps"]),
                   default=SUBSTEPS, help=substeps_help)
    w.add_argument("--out", default=None, type=checks.out_dir,
                   help="folder for chunk files and sweep.csv/json; rerun to resume")
    w.add_argument("--plot", action="store_true", help="write figures into --out")
    w.add_argument("--no-passivity", action="store_true",
                   help="skip the refined run and the passivity verdict (3x faster)")
    w.add_argument("--devices", type=int, default=0, help="use the first N devices (0: all)")
    w.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="multi-process sweep: jax.distributed coordinator address")
    w.add_argument("--num-processes", type=checks.count(1, checks.LIMITS["processes"]),
                   default=1, help="processes of a multi-process sweep (with --coordinator)")
    w.add_argument("--process-id", type=checks.count(0, checks.LIMITS["processes"] - 1),
                   default=0, help="this process's index, from 0 (with --coordinator)")
    w.set_defaults(func=cmd_sweep)

    m = sub.add_parser("make-log", parents=[common, on],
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
    m.set_defaults(func=cmd_make_log)

    f = sub.add_parser("fit", parents=[common, on], help="fit model parameters to a log "
                                                          "(--plant: the nominal plant)")
    f.add_argument("--log", required=True, type=checks.in_file(".csv", ".npz"),
                   help="a .csv or .npz log (docs/identification.md)")
    f.add_argument("--params", required=True,
                   help="comma list of valve, actuator, inertia, friction, all")
    f.add_argument("--method", default="lm", choices=["lm", "gauss-newton", "adam", "lbfgs"])
    f.add_argument("--steps", type=checks.count(1, checks.LIMITS["steps"]), default=50,
                   help="iterations at most")
    f.add_argument("--start-scale", type=checks.at_most("a factor",
                                                         checks.LIMITS["start_scale"]),
                   default=1.0,
                   help="start from the Table 3.1-3.2 values times this factor")
    f.add_argument("--checkpoint", default=None, type=checks.out_file(".npz"),
                   help="checkpoint .npz (resumes if present)")
    f.add_argument("--plot", default=None, type=checks.out_dir,
                   help="write the Bode / force figure here")
    f.add_argument("--out", default=None, type=checks.out_file(".toml"), metavar="FITTED.toml",
                   help="write the nominal plant with the fitted values in place, and the "
                        "fit's standard errors and log hash as metadata")
    f.set_defaults(func=cmd_fit)

    i = sub.add_parser("info", parents=[common, on],
                       help="the plant's physics: holding loads, valve bandwidth, modes")
    i.set_defaults(func=cmd_info)
    cli_plant.add_parser(sub, common).set_defaults(func=cmd_plant)
    return ap


def cmd_plant(args):
    return cli_plant.cmd_plant(args, _emit, _lines, _plain)


# state and logged signals per sample (TeleopState's 32 floats, the signals' ~10), and the
# copies a run holds of them (the scan's stack, the signals, the host copy)
_FLOATS_PER_SAMPLE, _COPIES = 42, 3
_ROW_BYTES = 2048  # one sweep row as Python objects (a dozen named numbers and lists)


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


_CHUNK_MAX = 256  # the batch at which the SoA sweep reaches its per-point speed
_SOA_FROM = 64  # below this chunk, the array layout's faster compile outweighs SoA's speed


def _check_arguments(args):
    """What argparse cannot check alone: durations too short to mean anything, flags that
    would be ignored, axes given twice. ``ValueError`` naming the flag."""
    duration = getattr(args, "duration", None)
    if duration is not None and args.command != "fit":
        verdict = args.command == "verify"
        least = checks.MIN_SAMPLES["verdict" if verdict else "run"]
        if round(duration / SAMPLE_DT) < least:
            raise ValueError(f"--duration: expected at least {least * SAMPLE_DT:g} s ({least} "
                             f"samples of the 1 kHz law{', for a verdict' if verdict else ''})"
                             f", got {duration:g}")
    if args.command == "make-log" and args.noise > checks.LIMITS["noise"]:
        raise ValueError(f"--noise: expected at most {checks.LIMITS['noise']:g} (units of a "
                         f"typical sensor's noise), got {args.noise:g}")
    if args.command == "fit" and not [g for g in args.params.split(",") if g.strip()]:
        raise ValueError("--params: expected a comma list of valve, actuator, inertia, "
                         "friction or all, got an empty one")
    if args.command == "sweep":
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
        from hydrojax import sweep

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


def _check_size(args):
    """Refuse, before any work, a run whose memory the machine does not have."""
    duration = getattr(args, "duration", None) or 0.0
    samples = math.ceil(duration / SAMPLE_DT) + 1
    per_run = samples * _FLOATS_PER_SAMPLE * 8 * _COPIES
    if args.command in ("simulate", "demo"):
        runs = 2 if args.command == "demo" else 1
        checks.check_memory("--duration", per_run * runs)
    elif args.command == "verify" and args.controller:
        checks.check_memory("--duration", per_run * len(args.rho) * 3)  # step and step/2
    elif args.command == "verify":  # a certificate: ~1.9 kB per sample (262144: 0.49 GB)
        checks.check_memory("--samples", args.samples * 2000)
    elif args.command == "sweep":
        points = args.random or math.prod(_axis_points(a) for a in ["rho=" + args.rho]
                                          + list(args.gains))
        args.chunk = args.chunk or min(_CHUNK_MAX, max(1, math.ceil(points / 4)))
        if args.layout == "auto":
            args.layout = "soa" if args.chunk >= _SOA_FROM else "array"
        checks.check_memory("--rho/--gains/--random", points * _ROW_BYTES)
        # one chunk's passivity records: time, supply and storage at two step sizes
        checks.check_memory("--duration/--chunk",
                            min(args.chunk, points) * samples * 8 * 6 * _COPIES)


def main(argv=None):
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help (0) or a bad argument, reported in one line (2)
        return e.code
    if args.command == "simulate" and args.method == "adaptive" and not args.continuous:
        print("hydrojax simulate: --method adaptive: integrates the continuous-time law; add "
              "--continuous (a sampled law holds its output over each sample)", file=sys.stderr)
        return 2
    if args.command == "verify" and not 0.0 <= args.valve_feedback <= 1.0:
        print("hydrojax verify: --valve-feedback: expected a number in [0, 1]", file=sys.stderr)
        return 2
    if args.command == "sweep":
        if args.plot and not args.out:
            print("hydrojax sweep: --plot: needs --out (the figures go there)", file=sys.stderr)
            return 2
        if args.devices and args.coordinator:
            print("hydrojax sweep: --devices: a multi-process sweep uses every process's "
                  "devices", file=sys.stderr)
            return 2
        if args.chunk < 0 or args.random < 0 or args.devices < 0:
            print("hydrojax sweep: --chunk, --random, --devices: expected non-negative "
                  "integers", file=sys.stderr)
            return 2
    try:
        _check_arguments(args)
        _check_size(args)
    except ValueError as e:
        print(f"hydrojax {args.command}: {e}", file=sys.stderr)
        return 2
    import jax

    import hydrojax

    # float64 before any array is made; programs compiled by an earlier command are loaded
    # from the persistent cache (unless the host program chose a cache of its own)
    cache = None if jax.config.jax_compilation_cache_dir else checks.cache_dir()
    hydrojax.configure(compilation_cache=cache)
    try:
        global _RUNNING
        _RUNNING = args
        return args.func(args)
    except ValueError as e:  # bad input: our messages name the field; no traceback
        print(f"hydrojax {args.command}: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file that could not be written or read
        print(f"hydrojax {args.command}: {e.filename or ''}: {e.strerror or e}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(_stopped(args), file=sys.stderr)
        return 130


def _stopped(args):
    """The one line of an interrupted command: how far it got and how to resume."""
    resumable = {"sweep": getattr(args, "out", None), "fit": getattr(args, "checkpoint",
                                                                      None)}.get(args.command)
    done = getattr(args, "points_done", None)
    return (f"hydrojax {args.command}: stopped"
            + (f" after {done[0]} of {done[1]} points" if done else "")
            + (f"; the work so far is in {resumable}: rerun the same command to resume"
               if resumable else ""))


def entry():
    """The ``hydrojax`` console script: ``main`` on the command line's arguments.

    ``gc.freeze()`` before it moves what is imported by then (JAX and hydrojax, ~90k
    objects) out of every later collection's way, and after it moves what the command
    made, so that the interpreter's exit does not traverse it all once more (a full
    collection after a demo: ~0.2 s over ~220k objects). Together ~0.6 s of a stored
    demo's 8 s rerun (docs/results.md, "cold_start"). Only the console script does this:
    ``main`` called from Python leaves the host program's collector alone."""
    gc.freeze()
    _answer_ctrl_c()
    code = main()
    gc.freeze()
    return code


_WAKEUP = None
_RUNNING = None  # the command ``main`` runs: what an interrupt reports
_STOPPING = threading.Lock()


def _stop_now(code=130):
    """Print the interrupted command's line and end the process at once. Unwinding a
    KeyboardInterrupt through XLA's threads can abort the process (SIGABRT); files are
    written whole or not at all (``hydrojax.atomic``), so ending it loses nothing half-done."""
    if not _STOPPING.acquire(blocking=False):
        return
    if _RUNNING is not None:
        line = _stopped(_RUNNING)
    else:
        line = f"hydrojax {sys.argv[1] if len(sys.argv) > 1 else ''}: stopped".replace("  ", " ")
    print(line, file=sys.stderr, flush=True)
    os._exit(code)


def _answer_ctrl_c():
    """Ctrl-C ends the console script within a moment, even inside a compiled computation.

    Python runs its SIGINT handler only between bytecodes, so not while XLA runs a long
    simulation; the C-level handler also writes to a wakeup socket, and a watcher thread
    (XLA releases the GIL) reads it. Whichever runs first prints the one-line message and
    exits with 130 (``_stop_now``)."""
    import signal
    import socket

    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        return  # not the main thread, or the caller ignores or handles SIGINT itself
    global _WAKEUP
    r, w = _WAKEUP = socket.socketpair()  # kept: a collected socket would close the fd
    w.setblocking(False)
    signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
    signal.signal(signal.SIGINT, lambda signum, frame: _stop_now())

    def watch():
        while r.recv(1) != bytes([signal.SIGINT]):
            pass
        _stop_now()

    threading.Thread(target=watch, name="hydrojax-ctrl-c", daemon=True).start()


if __name__ == "__main__":
    sys.exit(entry())
