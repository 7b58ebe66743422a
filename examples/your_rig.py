"""Your rig, end to end: fit, sweep and verify a machine that is not the thesis's.

The machine is ``examples/your_rig.toml``: a larger backhoe on a 2000 psi supply, with its
data-sheet values. The machine itself differs from its data sheets (heavier stick, stiffer
friction, other flow gains): here ``true.toml`` stands in for the hardware, and its logs,
written by ``hydrojax make-log --plant true.toml --rig plant``, carry the rig's sensor
noise, quantisation and the valve's 0.15 V deadband. The script then runs the commands of
docs/your-rig.md, in this process (``hydrojax.cli.main``), and writes into ``--out``:

1. ``fit``: the arm's inertia and friction from the poses test, the valves from the PRBS
   test, then valves, inertia and friction jointly by multiple shooting on a digging log;
   each fit reads the plant file the previous one wrote, and the last writes
   ``fitted.toml``;
2. ``sweep``: rho and the coordination bandwidth wE on ``fitted.toml`` and on ``true.toml``,
   and how well the fitted plant predicts the machine's sweep, point by point;
3. ``verify``: passivity of the 2nd-order locked law on ``fitted.toml``, continuous-time
   and sampled at 1 kHz;
4. ``your_rig.json`` (every number below) and the figures ``fit_errors.png`` and
   ``sweep_prediction.png``.

Run: ``python examples/your_rig.py [--out your_rig_out] [--json]`` (2-4 minutes on
2 cores).
"""

import argparse
import contextlib
import io
import json
import os
import time

import numpy as np

import hydrojax as hj
from hydrojax import cli, plant

HERE = os.path.dirname(os.path.abspath(__file__))
RIG = os.path.join(HERE, "your_rig.toml")

#: the machine against its data sheets: factor per entry (per joint / per link)
TRUTH = {"backhoe.phi": [1.12, 1.2, 1.0], "backhoe.psi": [1.0, 1.18, 1.1],
         "backhoe.coulomb": [1.0, 1.3, 1.25], "backhoe.viscous": [1.0, 0.8, 0.85],
         "valve.KQ": [0.92, 1.06]}
SWEEP = ["--controller", "locked2", "--model", "imperfect", "--rho", "1:24:4",
         "--gains", "wE=60,100,140", "--duration", "6", "--no-passivity"]


def run(*argv):
    """``hydrojax ARGV --json --quiet`` in this process; its JSON output."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main([*argv, "--json", "--quiet"])
    if rc != 0:
        raise SystemExit(f"hydrojax {' '.join(argv)}: exit {rc}")
    return json.loads(buf.getvalue())


def true_machine(out):
    """``true.toml``: the data-sheet plant with the factors of ``TRUTH``."""
    pf = plant.read(RIG)
    edits = [(k, (np.asarray(plant.entries(pf.params)[k][0]) * f).tolist())
             for k, f in TRUTH.items()]
    edits.append(("valve.Gamma", pf.params.valve.Gamma.tolist()))  # the same valve cards
    params, rig = plant.with_entries(pf.params, pf.rig, edits)
    return plant.save(params, os.path.join(out, "true.toml"), rig,
                      description="the tutorial's machine itself (stands in for the hardware)")


def fits(out, f):
    """The three fits, each on the plant file the previous one wrote."""
    logs = {}
    for scenario, extra in (("poses", []), ("valve-prbs", []), ("digging", ["--duration", "2"])):
        logs[scenario] = f(f"{scenario}.npz")
        run("make-log", "--plant", f("true.toml"), "--rig", "plant", "--scenario", scenario,
            "--out", logs[scenario], "--seed", "3", *extra)
    steps = [("poses", "inertia,friction", RIG, f("step1.toml")),
             ("valve-prbs", "valve", f("step1.toml"), f("step2.toml")),
             ("digging", "valve,inertia,friction", f("step2.toml"), f("fitted.toml"))]
    results = []
    for scenario, groups, nominal, written in steps:
        r = run("fit", "--plant", nominal, "--log", logs[scenario], "--params", groups,
                "--out", written)
        results.append({"log": scenario, "params": groups, "plant": nominal, "out": written,
                        "iterations": r["iterations"], "status": r["status"],
                        "wall_s": r["wall_s"], "truth_rel_error": r["truth_rel_error"],
                        "unidentified": r["unidentified"]})
    return results


def errors_against_truth(pf, truth):
    """Relative error of every element ``TRUTH`` moves."""
    a, b = plant.entries(pf.params), plant.entries(truth.params)
    return {f"{k}[{i}]": float(abs(a[k][0][i] - b[k][0][i]) / abs(b[k][0][i]))
            for k, factors in TRUTH.items() for i, x in enumerate(factors) if x != 1.0}


def sweep_prediction(f):
    """The same sweep on the fitted plant and on the machine, point by point."""
    rows = {}
    for name in ("fitted", "true"):
        rows[name] = run("sweep", "--plant", f(f"{name}.toml"), *SWEEP)["rows"]
    points = []
    for a, b in zip(rows["fitted"], rows["true"], strict=True):
        ea, eb = (np.asarray(r["max_abs_coordination_error_in"]) for r in (a, b))
        fa, fb = (np.asarray(r["locked_force_range_Nm"]) for r in (a, b))
        points.append({"rho": b["gains.rho"], "wE": b["gains.wE"],
                       "status": [a["status"], b["status"]],
                       "max_E_in": {"fitted": ea.tolist(), "true": eb.tolist()},
                       "locked_force_range_Nm": {"fitted": fa.tolist(), "true": fb.tolist()},
                       "E_rel_error": float(np.max(np.abs(ea - eb) / eb)),
                       "force_range_rel_error": float(np.max(np.abs(fa - fb) / fb))})
    return points


def figures(out, fitted_errors, data_sheet_errors, unidentified, points):
    from matplotlib.figure import Figure

    names = list(fitted_errors)
    fig = Figure(figsize=(8, 3.2))
    ax = fig.subplots()
    y = np.arange(len(names))
    ax.barh(y + 0.2, [100 * data_sheet_errors[n] for n in names], 0.4, label="data sheet")
    ax.barh(y - 0.2, [100 * fitted_errors[n] for n in names], 0.4, label="fitted.toml")
    ax.set_yticks(y, [n + (" (not identified)" if n in unidentified else "") for n in names],
                  fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("error against the machine (%)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths = [os.path.join(out, "fit_errors.png")]
    fig.savefig(paths[0], dpi=120)

    fig = Figure(figsize=(8, 5))
    ax = fig.subplots(2, 1, sharex=True)
    for wE in sorted({p["wE"] for p in points}):
        sel = [p for p in points if p["wE"] == wE]
        rho = [p["rho"] for p in sel]
        line, = ax[0].plot(rho, [p["max_E_in"]["true"][0] for p in sel], "o-", ms=4,
                           label=f"machine, wE = {wE:g} rad/s")
        ax[0].plot(rho, [p["max_E_in"]["fitted"][0] for p in sel], "x--",
                   color=line.get_color(), label=f"fitted.toml, wE = {wE:g} rad/s")
        ax[1].plot(rho, [100 * p["E_rel_error"] for p in sel], "o-", ms=4,
                   color=line.get_color(), label=f"max |E|, wE = {wE:g} rad/s")
        ax[1].plot(rho, [100 * p["force_range_rel_error"] for p in sel], "s:", ms=4,
                   color=line.get_color(), label=f"locked-force range, wE = {wE:g} rad/s")
    ax[0].set_ylabel("max |E|, stick (in)")
    ax[1].set_ylabel("fitted vs machine (%)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=6, ncol=2)
    ax[1].set_xlabel("rho (W/W)")
    fig.tight_layout()
    paths.append(os.path.join(out, "sweep_prediction.png"))
    fig.savefig(paths[1], dpi=120)
    return paths


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="your_rig_out", help="folder for files and figures")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = ap.parse_args(argv)
    hj.configure()
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()

    def f(name):
        return os.path.join(args.out, name)

    check = run("plant", "check", RIG)
    true_machine(args.out)
    fit_steps = fits(args.out, f)
    truth = plant.read(f("true.toml"))
    fitted_err = errors_against_truth(plant.read(f("fitted.toml")), truth)
    sheet_err = errors_against_truth(plant.read(RIG), truth)
    unidentified = sorted({k for s in fit_steps for k in s["unidentified"]}
                          - {k for s in fit_steps for k in s["truth_rel_error"]})
    points = sweep_prediction(f)
    verdicts = {law: run("verify", "--plant", f("fitted.toml"), "--controller", "locked2",
                         "--rho", "12", "--duration", "3", *flag)
                for law, flag in (("continuous", ["--continuous"]), ("sampled", []))}
    summary = {
        "plant": RIG, "plant_sha256": check["plant_sha256"],
        "holding_pressure_psi": check["holding_pressure_psi"],
        "reflected_mass_kg": check["reflected_mass_kg"],
        "fits": fit_steps,
        "fitted_rel_error": fitted_err, "data_sheet_rel_error": sheet_err,
        "unidentified": unidentified,
        "sweep": points,
        "sweep_worst_E_rel_error": max(p["E_rel_error"] for p in points),
        "sweep_worst_force_range_rel_error": max(p["force_range_rel_error"] for p in points),
        "verify": {k: {"verdict": v["verdict"], "margin_J": v["margin"],
                       "plant": v["plant"], "plant_sha256": v["plant_sha256"]}
                   for k, v in verdicts.items()},
        "figures": figures(args.out, fitted_err, sheet_err, unidentified, points),
        "wall_s": time.perf_counter() - t0,
    }
    with open(f("your_rig.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"plant {RIG}: holding pressure {check['holding_pressure_psi']} psi, reflected "
          f"masses {check['reflected_mass_kg']} kg")
    for s in fit_steps:
        worst = max(s["truth_rel_error"].values())
        print(f"fit {s['params']:<24} on {s['log']:<10} -> {os.path.basename(s['out'])}: "
              f"{s['status']}, {s['iterations']} iterations, worst error {100 * worst:.2f} %")
    worst = max(fitted_err[k] for k in fitted_err if k not in unidentified)
    print(f"fitted.toml against the machine: worst {100 * worst:.2f} % over the identified "
          f"entries (data sheet: {100 * max(sheet_err.values()):.1f} %); not identified by "
          f"these logs, kept as the data sheet has them: {', '.join(unidentified)}")
    print(f"sweep of {len(points)} points predicted within "
          f"{100 * summary['sweep_worst_E_rel_error']:.1f} % (max |E|) and "
          f"{100 * summary['sweep_worst_force_range_rel_error']:.1f} % (locked-force range)")
    for k, v in summary["verify"].items():
        print(f"verify locked2 on fitted.toml, {k}: {v['verdict']} (margin {v['margin_J']:.3g} J)")
    print(f"written to {args.out} in {summary['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
