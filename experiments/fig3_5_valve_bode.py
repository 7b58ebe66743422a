"""Fig. 3.5: frequency response of the proportional valve U -> xv, data against the fitted
first-order model (3.17) xv' = -Omega1 xv + Omega12 U.

The thesis's measured valve response is not available; the "data" is a synthetic PRBS test
of the model at realistic sensor noise (``synthetic_logs``), identified from 30 % off by
output error and by Levy's frequency-domain fit. That checks the identification pipeline
and shows the model's Bode plot; it is not a validation against the Vickers valve (for
measured hydraulic data see ``experiments/real_data.py``). Writes
experiments/out/fig3_5_valve_bode.{json,png}. Run: ``python -m experiments.fig3_5_valve_bode``.
"""

import os

import numpy as np

import hydrojax as hj
from experiments._common import OUT, log, scaled, write_json
from hydrojax.cli import plots
from hydrojax.studies import synthetic_logs
from identification import valve

THESIS_BANDWIDTH_HZ = 50.0  # §7.1: "a valve command to spool position bandwidth of about 50 Hz"


def main(duration=12.0, out_dir=OUT):
    log(f"fig3_5_valve_bode: PRBS valve test, {duration:g} s, fitting from 30 % off ...")
    p = hj.default_params()
    data = synthetic_logs.make("valve-prbs", duration=duration, noise=1.0, seed=3)
    v = p.valve
    start = scaled(p, valve={"KQ": 1.3, "Omega1": 0.7, "Omega12": 1.3})
    res = valve.fit(data, p, start=start, groups=("valve",), steps=30)
    links = []
    os.makedirs(out_dir, exist_ok=True)
    for link in (1, 2):
        om, H, fits = valve.bode(data, res.values, link)
        i = link - 1
        w1, w12 = res.values[f"valve.Omega1[{i}]"], res.values[f"valve.Omega12[{i}]"]
        truth = (float(np.asarray(v.Omega1)[i]), float(np.asarray(v.Omega12)[i]))
        model = fits["output-error fit"]
        links.append({
            "link": plots.LINKS[i], "Omega1_fit": w1, "Omega12_fit": w12,
            "Omega1_true": truth[0], "Omega12_true": truth[1],
            "Omega1_rel_error": abs(w1 - truth[0]) / truth[0],
            "bandwidth_hz": w1 / (2 * np.pi), "dc_gain": w12 / w1,
            "frequency_domain_fit": valve.frequency_fit(data, link),
            "max_abs_dB_misfit": float(np.max(np.abs(20 * np.log10(np.abs(H / model))))),
            "points": len(om)})
        plots.bode_figure(om, H, fits, os.path.join(out_dir, f"fig3_5_{plots.LINKS[i]}.png"),
                          title=f"{plots.LINKS[i]} valve U → xv (cf. Fig. 3.5)")
    out = {"duration_s": duration, "noise": 1.0, "iterations": res.iterations,
           "thesis_bandwidth_hz": THESIS_BANDWIDTH_HZ, "links": links,
           "figures": [f"fig3_5_{n}.png" for n in plots.LINKS], "data": "synthetic PRBS"}
    write_json("fig3_5_valve_bode", out, out_dir)
    return out


if __name__ == "__main__":
    main()
