"""Readings of Table 3.2 side by side against the thesis's quantitative anchors
(docs/modelling.md, "Reading Table 3.2"): one scale factor on every inertial, gravitational
and frictional entry (psi, phi, delta) of the US-customary reading, from the literal 1 to
300, and for each

- the reflected masses, the holding pressures at the demo pose and the modes
  (``hydrojax info``);
- whether the 4th-order law sampled at 1 kHz stays finite;
- each controller's maximum coordination error (1 kHz sampled laws, imperfect model,
  rho = 12, one digging cycle, ideal sensors; thesis: kinematic within 0.5 in, 4th-order
  within 0.1 in, 2nd-order within 0.01 in);
- the locked-force ranges (thesis: Fig. 7.6 about +-15 N, Fig. 7.8 about +-1.5 N) and the
  kinematic haptic torque's range (Fig. 7.4: about 0 to 1.5 N m).

The locked laws' coordination gains are placed from each scale's own ME(rho)
(``bondgraph.coordination_gains``; docs/teleoperation.md, "Coordination gains"), so a
column is that arm under its own design, not the calibrated arm's gains on another arm.

Writes experiments/out/readings.json. Run: ``python -m experiments.readings``.
"""

import dataclasses

import jax
import numpy as np

from experiments._common import OUT, log, write_json
from hydrojax import teleop
from hydrojax.cli import plant_report
from hydrojax.controllers import bondgraph
from hydrojax.plant.params import READINGS, default_params

SCALES = (1.0, 10.0, 30.0, READINGS["calibrated"], 300.0)
DURATION = 6.0


def scaled_plant(k):
    p = default_params("literal")
    b = p.backhoe
    return dataclasses.replace(p, backhoe=dataclasses.replace(
        b, psi=b.psi * k, phi=b.phi * k, coulomb=b.coulomb * k, viscous=b.viscous * k))


def placed_gains(p):
    """BondgraphGains with KE, BE placed for plant ``p``'s ME(rho)."""
    s = teleop.make_setup(teleop.Controller(kind="locked2", passivation=None), params=p)
    return bondgraph.place(s.gains, p)


def main(out_dir=OUT, scales=SCALES, duration=DURATION):
    rows = {f"{k:g}": {"scale": k, **plant_report.report(scaled_plant(k)),
                       "KE": np.asarray(placed_gains(scaled_plant(k)).KE).tolist()}
            for k in scales}
    for kind in ("kinematic", "locked4", "locked2"):
        ctrl = teleop.Controller(kind=kind, model="imperfect", passivation=None)

        @jax.jit
        def run(p, g, ctrl=ctrl):
            s = teleop.make_setup(ctrl, params=p, gains=g)
            tr = teleop.simulate(ctrl, s, duration)
            Fq = teleop.haptic_torque(tr, ctrl, s)
            return teleop.metrics(tr, s), Fq.min(axis=0), Fq.max(axis=0)

        for k in scales:
            log(f"readings: {kind}, scale {k:g} ...")
            p = scaled_plant(k)
            m, lo, hi = run(p, None if kind == "kinematic" else placed_gains(p))
            finite = bool(m["finite"])
            rows[f"{k:g}"][kind] = {
                "finite": finite,
                "max_abs_coordination_error_in":
                    np.asarray(m["max_abs_coordination_error_in"]).tolist() if finite else None,
                "locked_force_range_Nm":
                    np.asarray(m["locked_force_range_Nm"]).tolist() if finite else None,
                "haptic_torque_Nm": [np.asarray(lo).tolist(), np.asarray(hi).tolist()]
                if finite else None}
    out = {"duration_s": duration, "rho": 12.0, "model": "imperfect", "law": "sampled",
           "readings": rows}
    write_json("readings", out, out_dir)
    return out


if __name__ == "__main__":
    main()
