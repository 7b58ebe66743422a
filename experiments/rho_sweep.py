"""The power scaling rho swept over 1 ... 24 (the thesis runs 12 and 18): per point, the
coordination error, the locked-system force range, the peak pressures and the passivity
verdict of ``hydrojax.passivity`` (base and step/2 runs) — ``hydrojax.studies.sweep`` over four
cases of the digging task:

* the 2nd-order locked system as the thesis ran it, sampled at 1 kHz, perfect and
  imperfect (5.39) models;
* the two continuous-time designs whose passivity the thesis proves: the kinematic
  controller (ch. 4) and the 2nd-order locked system (theorem 4; shorter runs and fewer
  points: the law is evaluated at every RK4 stage).

Writes experiments/out/rho_sweep.json and rho_sweep_<case>_*.png (``plots.sweep_figures``).
Run: ``python -m experiments.rho_sweep``.
"""

import os

import numpy as np

from experiments._common import OUT, log, write_json
from hydrojax import teleop
from hydrojax.cli import plots
from hydrojax.studies import sweep

RHO = np.linspace(1.0, 24.0, 12)
CASES = (  # name, kind, model, sampled, duration (s), points
    ("locked2_sampled_perfect", "locked2", "perfect", True, 3.0, RHO),
    ("locked2_sampled_imperfect", "locked2", "imperfect", True, 3.0, RHO),
    ("kinematic_continuous", "kinematic", "perfect", False, 3.0, RHO),
    ("locked2_continuous", "locked2", "perfect", False, 0.2, RHO[::2]),
)


def main(out_dir=OUT, cases=CASES):
    os.makedirs(out_dir, exist_ok=True)
    result = {"cases": {}, "figures": []}
    for name, kind, model, sampled, duration, rhos in cases:
        design = sweep.grid({"rho": tuple(float(r) for r in rhos)})
        log(f"rho_sweep: {name}, {len(design)} points, {duration:g} s each ...")
        ctrl = teleop.Controller(kind=kind, model=model, sampled=sampled,
                                   passivation=None if sampled else "default")
        table = sweep.run(ctrl, design, duration, progress=True)
        result["cases"][name] = {"controller": kind, "model": model,
                                 "law": ctrl.law, "duration_s": duration,
                                 "rho": design.values[:, 0].tolist(), "rows": table.rows}
        result["figures"] += [os.path.basename(p) for p in plots.sweep_figures(
            table, design, out_dir, prefix=f"rho_sweep_{name}_sweep")]
    write_json("rho_sweep", result, out_dir)
    return result


if __name__ == "__main__":
    main()
