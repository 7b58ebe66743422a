"""Wall time of the identification fits (docs/identification.md), one process, from 30 %
off with realistic sensor noise, beside the time to simulate the same logs; the worst
identifiable parameter's error (goal: within 1 %). Prints a table (stderr) and one JSON
object (stdout).

Run: ``python experiments/bench_fit.py [--quick]`` (``--quick``: shorter logs).
"""

import json
import sys
import time

import numpy as np

import hydrojax as hj
from experiments._common import scaled
from hydrojax.studies import synthetic_logs
from identification import inertia, trajectory, valve


def _worst(res, log):
    errs = []
    for name, v in res.values.items():
        if res.std_err[name] == np.inf:
            continue
        path, _, i = name.partition("[")
        t = np.asarray(log.meta["truth"][path]).ravel()[int(i[:-1]) if i else 0]
        errs.append(abs(v - t) / abs(t))
    return max(errs)


def fit_section(quick=False):
    """One row per fit: wall time, iterations, worst identifiable parameter's error."""
    p = hj.default_params()
    cases = [
        ("inertia+friction (poses, LM)", "poses", 10.0 if quick else 60.0, inertia,
         ("inertia", "friction"),
         scaled(p, backhoe={"phi": 1.3, "psi": 0.7, "coulomb": 1.3, "viscous": 0.7})),
        ("valve (PRBS, output error, LM)", "valve-prbs", 2.0 if quick else 12.0, valve,
         ("valve",), scaled(p, valve={"KQ": 1.3, "Omega1": 0.7, "Omega12": 1.3})),
        ("valve (digging, multiple shooting, LM)", "digging", 1.0 if quick else 2.0,
         trajectory, ("valve.KQ", "valve.Omega1"), scaled(p, valve={"KQ": 1.3, "Omega1": 0.7})),
    ][:1 if quick else 3]  # quick: the poses fit only (the PRBS output-error fit compiles
    # for ~30 s, the digging log's closed loop for ~1 min)
    rows = []
    for label, scenario, T, module, groups, start in cases:
        t0 = time.perf_counter()
        log = synthetic_logs.make(scenario, duration=T, noise=1.0, seed=1)
        forward = time.perf_counter() - t0  # simulating the log, compile included
        t0 = time.perf_counter()
        r = module.fit(log, p, start=start, groups=groups, steps=30)
        wall = time.perf_counter() - t0
        rows.append({"case": label, "log_s": T, "parameters": len(r.values),
                     "unknowns": r.identifiability.get("unknowns", len(r.values)),
                     "iterations": r.iterations, "status": r.status, "wall_s": wall,
                     "forward_s": forward, "wall_over_forward": wall / forward,
                     "wall_per_iteration_s": wall / max(r.iterations, 1),
                     "worst_identifiable_rel_error": _worst(r, log)})
    return {"rows": rows, "total_wall_s": sum(r["wall_s"] for r in rows),
            "worst_fit_over_simulation": max(r["wall_over_forward"] for r in rows),
            "total_forward_s": sum(r["forward_s"] for r in rows),
            "worst_identifiable_rel_error": max(r["worst_identifiable_rel_error"]
                                                for r in rows),
            "how": "synthetic logs of the default (calibrated) plant, realistic sensor noise "
                   "(noise=1), every fit from 30 % off; forward_s: simulating the log "
                   "(synthetic_logs.make), wall_s: the fit, each with its compile"}


def main(quick=False):
    rows = fit_section(quick)["rows"]
    print(f"{'case':<42}{'log s':>6}{'unknowns':>9}{'iter':>6}{'wall s':>8}{'worst err':>11}",
          file=sys.stderr)
    for r in rows:
        print(f"{r['case']:<42}{r['log_s']:>6.0f}{r['unknowns']:>9}{r['iterations']:>6}"
              f"{r['wall_s']:>8.1f}{r['worst_identifiable_rel_error']:>11.1e}", file=sys.stderr)
    print(json.dumps({"fit": rows}))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
