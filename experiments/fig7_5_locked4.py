"""Figs. 7.5-7.6: 4th-order locked system (5.51)-(5.52), ρ = 12 and 18, the 1 kHz sampled
law as the rig ran it.

Digging task, perfect model; writes experiments/out/fig7_5_locked4.json, fig7_5.png and
fig7_6.png.
Run: ``python -m experiments.fig7_5_locked4 [duration_s]``.
"""

import sys

from experiments import _digging
from experiments._common import OUT, log, write_json

DURATION = 12.0  # two digging cycles


def main(duration=DURATION, out_dir=OUT):
    log("fig7_5_locked4: simulating locked4 at rho = (12.0, 18.0) for %g s ..." % duration)
    res = _digging.experiment("locked4", (12.0, 18.0), duration, ("fig7_5.png", "fig7_6.png"),
                              ("7.5", "7.6"), "locked_force", out_dir)
    write_json("fig7_5_locked4", res, out_dir)
    return res


if __name__ == "__main__":
    main(*(float(a) for a in sys.argv[1:2]))
