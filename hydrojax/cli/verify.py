"""``hydrojax verify``: the numerical passivity verdict of a controller or a subsystem."""

import os
import sys
import time

from hydrojax.cli import checks, output, runs
from hydrojax.cli import plant as cli_plant
from hydrojax.numerics import paths


def add_parser(sub, parents):
    """``hydrojax verify``'s arguments."""
    v = sub.add_parser("verify", parents=parents,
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
    runs.add_law_arguments(v)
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
    v.set_defaults(func=run, check=check)
    return v


def check(args):
    """Refuse, before any work, a bad ``--valve-feedback`` and a verdict the machine's memory
    cannot hold (``ValueError`` naming the flag)."""
    if not 0.0 <= args.valve_feedback <= 1.0:
        raise ValueError(f"--valve-feedback: expected a number in [0, 1], got "
                         f"{args.valve_feedback:g}")
    runs.passivation_of(args)
    if args.controller:  # each rho at the step and at step/2
        checks.check_memory("--duration", checks.run_bytes(args.duration) * len(args.rho) * 3)
    else:  # a certificate: ~1.9 kB per sample (262144: 0.49 GB)
        checks.check_memory("--samples", args.samples * 2000)


def _verify_subsystem(args):
    from hydrojax.passivity import adversary, certificate

    plant = cli_plant.from_args(args)
    cert = certificate.certificate(args.subsystem, n=args.samples, params=plant.params)
    out = {"target": args.subsystem, **plant.identity, "certificate": cert}
    violated = not cert["passive"]
    margin, unit = cert["tolerance"] - cert["max_excess"], "W"
    witness = {"pointwise": cert["witness"]} if violated else None
    if args.subsystem in ("valve", "valve-unpassified") and args.steps > 0:
        output.log(args, f"adversary: {args.steps} optax steps on {args.subsystem} ...")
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

    from hydrojax import teleop
    from hydrojax.cli import plots
    from hydrojax.numerics import compiler
    from hydrojax.passivity import ledger, verify

    plant = cli_plant.from_args(args)
    sampled = not args.continuous
    ctrl = teleop.Controller(kind=args.controller, model=args.model, sampled=sampled,
                             passivation=runs.passivation_of(args))
    setup = teleop.make_setup(ctrl, params=plant.params, alpha=args.alpha * 0.0254)
    if args.valve_feedback != 1.0:
        setup = paths.put(setup, "params.valve.feedback", args.valve_feedback)
    output.log(args, f"verifying {args.controller} ({args.model}, {ctrl.implementation}), "
               f"rho = {args.rho}, "
               f"{args.duration} s, step and step/2 ...")
    verdicts, rows = verify.closed_loop(ctrl, setup, args.rho, args.duration,
                                        supply=args.supply)
    per_rho = [dict(r, **v.to_json()) for r, v in zip(rows, verdicts)]
    order = {"passive": 0, "numerical-leak": 1, "nearly-passive": 2, "violation": 3}
    worst = max(per_rho, key=lambda r: (order[r["verdict"]], -r["margin"]))
    out = {"target": args.controller, "model": args.model, "law": ctrl.law,
           "passivation": ctrl.passivation, "implementation": ctrl.implementation,
           **plant.identity,
           "sample_hz": 1.0 / teleop.integrate.SAMPLE_DT, "horizon_s": args.duration,
           "supply": args.supply, "verdict": worst["verdict"], "margin": worst["margin"],
           "margin_unit": "J", "ledger_residual": max(r["ledger_residual"] for r in per_rho),
           "witness": worst["witness"], "runs": per_rho}
    if args.plot:

        os.makedirs(args.plot, exist_ok=True)
        s = paths.put(setup, "gains.rho", float(args.rho[0]))
        tr = compiler.jit(lambda s: teleop.simulate(ctrl, s, args.duration))(s)
        led = ledger.energy_ledger(tr, ctrl, s)
        out["figures"] = [
            plots.ledger_figure(led, os.path.join(args.plot, "ledger.png")),
            plots.supply_figure(ledger.record(tr, ctrl, s, args.supply, led),
                                os.path.join(args.plot, "supply.png"))]
    return out


def run(args):
    t0 = time.perf_counter()
    out = _verify_subsystem(args) if args.subsystem else _verify_controller(args)
    out["wall_s"] = time.perf_counter() - t0
    human = output.lines({k: v for k, v in out.items() if k not in ("runs", "certificate")})
    output.emit(args, out, human)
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
    law = out.get("implementation", out["law"])
    return (f"{out['target']} ({law} law) is not passive at {len(bad)} of "
            f"{len(out['runs'])} runs: " + "; ".join(parts))
