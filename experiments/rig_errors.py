"""The coordination errors of the three 1 kHz sampled laws on the rig (§7.1's sensors and
valve, ``hydrojax.plant.rig.thesis_rig``) beside the thesis's hardware numbers (0.5, 0.1 and
0.01 in), and each imperfection's share: every controller is run ideal, with the whole rig,
and with one imperfection at a time (the others off), imperfect model, rho = 12, one
digging cycle; and with the whole rig scaled by 0.25, 0.5 and 2 (``thesis_rig(scale=...)``),
since the rig's resolutions are read from its parts, not from the thesis. The kinematic
controller runs with both load-force sources: (4.8)'s FL = Fe and the FL of the measured
pressures.

Writes experiments/out/rig_errors.json. Run: ``python -m experiments.rig_errors``.
"""

import dataclasses

import jax
import numpy as np

from experiments._common import OUT, log, write_json
from hydrojax import teleop
from hydrojax.plant import rig

DURATION = 6.0
THESIS_IN = {"kinematic": 0.5, "locked4": 0.1, "locked2": 0.01}
CONTROLLERS = {  # name -> (kind, kinematic load force)
    "kinematic": ("kinematic", "model"),  # (4.8) FL = Fe, the default
    "kinematic_measured_FL": ("kinematic", "measured"),  # FL from the pressures
    "locked4": ("locked4", "model"),
    "locked2": ("locked2", "model"),
}
SCALES = (0.25, 0.5, 2.0)
PARTS = {  # name -> the Rig fields it keeps
    "encoder": ("encoder",),
    "stroke": ("stroke", "stroke_noise"),
    "pressure": ("pressure", "pressure_noise"),
    "spool": ("spool", "spool_noise"),
    "torque": ("torque_noise",),
    "deadband": ("deadband",),
}


def _only(full, keep):
    zero = {f.name: 0.0 for f in dataclasses.fields(full)
            if f.name not in keep + ("width", "seed", "filter_tau")}
    return dataclasses.replace(full, **zero)


def main(out_dir=OUT, duration=DURATION):
    full = rig.thesis_rig()
    cases = {"ideal": _only(full, ()), "rig": full,
             **{k: _only(full, v) for k, v in PARTS.items()},
             **{f"rig_x{s:g}": rig.thesis_rig(scale=s) for s in SCALES}}
    result = {"duration_s": duration, "rho": 12.0, "model": "imperfect",
              "thesis_in": THESIS_IN, "rig": dataclasses.asdict(full), "controllers": {}}
    for name_c, (kind, load) in CONTROLLERS.items():
        ctrl = teleop.Controller(kind=kind, model="imperfect", load=load,
                                   passivation=None)
        run = jax.jit(lambda s, c=ctrl: teleop.metrics(teleop.simulate(c, s, duration), s))
        rows = {}
        for name, r in cases.items():
            log(f"rig_errors: {name_c}, {name} ...")
            m = run(teleop.make_setup(ctrl, rig=r))
            rows[name] = {"max_abs_coordination_error_in":
                          np.asarray(m["max_abs_coordination_error_in"]).tolist(),
                          "rms_coordination_error_in":
                          np.asarray(m["rms_coordination_error_in"]).tolist(),
                          "finite": bool(m["finite"])}
        result["controllers"][name_c] = rows
    write_json("rig_errors", result, out_dir)
    return result


if __name__ == "__main__":
    main()
