"""Max coordination error of the three controllers in the digging task, beside the
thesis's experimental values (ch. 7: kinematic ~0.5 in, 4th-order ~0.1 in, 2nd-order
~0.01 in). Prints a table (stderr) and one JSON line (stdout).

Run: ``python experiments/coordination_errors.py [duration_s] [locked4_duration_s]``.
The 4th-order locked system runs in continuous time (docs/teleoperation.md, finding 1),
~10x slower than real time, so it gets a shorter run by default.
"""

import json
import sys
import time

import jax
import numpy as np

from hydrojax import teleop
from hydrojax.params import INCH

THESIS_IN = {"kinematic": 0.5, "locked4": 0.1, "locked2": 0.01}


def main(duration=12.0, duration4=3.0):
    rows = []
    for kind in ("kinematic", "locked4", "locked2"):
        for model in ("perfect", "imperfect"):
            c = teleop.Controller(kind=kind, model=model, sampled=(kind != "locked4"))
            s = teleop.make_setup(c, rho=12.0)
            T = duration4 if kind == "locked4" else duration
            t0 = time.perf_counter()
            tr = jax.jit(lambda s, c=c, T=T: teleop.simulate(c, s, T))(s)
            E = np.asarray(teleop.coordination_error(tr, s)) / INCH
            rows.append({"controller": kind, "model": model, "duration_s": T,
                         "finite": bool(tr.finite),
                         "max_abs_E_in": float(np.nanmax(np.abs(E))),
                         "thesis_in": THESIS_IN[kind], "wall_s": time.perf_counter() - t0})
    print(f"{'controller':<11}{'model':<11}{'T (s)':>7}{'max|E| (in)':>14}{'thesis (in)':>13}",
          file=sys.stderr)
    for r in rows:
        print(f"{r['controller']:<11}{r['model']:<11}{r['duration_s']:>7.1f}"
              f"{r['max_abs_E_in']:>14.2e}{r['thesis_in']:>13.2f}", file=sys.stderr)
    print(json.dumps({"rho": 12.0, "alpha_in_per_rad": 5.0, "rows": rows}))


if __name__ == "__main__":
    a = [float(v) for v in sys.argv[1:]]
    main(*a)
