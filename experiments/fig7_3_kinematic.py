"""Figs. 7.3-7.4: kinematic teleoperation (ch. 4), α = 5 in/rad, ρ = 12.

Digging task, perfect model; writes experiments/out/fig7_3_kinematic.json,
fig7_3.png and fig7_4.png.
Run: ``python -m experiments.fig7_3_kinematic [duration_s]``.
"""

import sys

from experiments import _digging
from experiments._common import OUT, log, write_json

DURATION = 12.0  # two digging cycles


def main(duration=DURATION, out_dir=OUT):
    log("fig7_3_kinematic: simulating kinematic at rho = (12.0,) for %g s ..." % duration)
    res = _digging.experiment("kinematic", (12.0,), duration, ("fig7_3.png", "fig7_4.png"),
                              ("7.3", "7.4"), "Fq", out_dir)
    write_json("fig7_3_kinematic", res, out_dir)
    return res


if __name__ == "__main__":
    main(*(float(a) for a in sys.argv[1:2]))
