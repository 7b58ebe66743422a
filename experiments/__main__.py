"""``python -m experiments [--skip NAME ...]``: every figure script (experiments/out/*.json,
*.png), then the claims table into docs/results.md. The benchmarks run
separately (``python -m experiments.benchmarks``): they want a quiet machine."""

import argparse
import importlib
import time

from experiments import claims
from experiments._common import log

SCRIPTS = ("fig3_5_valve_bode", "fig3_7_pose_forces", "fig7_3_kinematic", "fig7_5_locked4",
           "fig7_7_locked2", "rho_sweep", "real_data", "readings", "rig_errors",
           "flexible_boom", "sampled_passivity", "passive_sampled")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m experiments", description=__doc__)
    ap.add_argument("--skip", nargs="*", default=[], choices=SCRIPTS)
    a = ap.parse_args(argv)
    for name in SCRIPTS:
        if name in a.skip:
            continue
        t0 = time.perf_counter()
        importlib.import_module(f"experiments.{name}").main()
        log(f"{name}: {time.perf_counter() - t0:.0f} s")
    return claims.main([])


if __name__ == "__main__":
    raise SystemExit(main())
