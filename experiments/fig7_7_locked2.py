"""Figs. 7.7-7.8: 2nd-order locked system (5.68)-(5.69), ρ = 12 and 18.

Digging task, perfect model; writes experiments/out/fig7_7_locked2.json, fig7_7.png and
fig7_8.png.
Run: ``python -m experiments.fig7_7_locked2 [duration_s]``.
"""

import sys

from experiments import _digging
from experiments._common import OUT, log, write_json

DURATION = 12.0  # two digging cycles


def main(duration=DURATION, out_dir=OUT):
    log("fig7_7_locked2: simulating locked2 at rho = (12.0, 18.0) for %g s ..." % duration)
    res = _digging.experiment("locked2", (12.0, 18.0), duration, ("fig7_7.png", "fig7_8.png"),
                              ("7.7", "7.8"), "locked_force", out_dir)
    write_json("fig7_7_locked2", res, out_dir)
    return res


if __name__ == "__main__":
    main(*(float(a) for a in sys.argv[1:2]))
