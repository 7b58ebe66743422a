"""Fig. 3.7: modelled against measured load forces of the backhoe over sinusoidal motions
about several poses, (3.23) solved for FL = Mx x'' + Cx x' + Gr - Ff.

As for Fig. 3.5, the measured forces are a synthetic poses test (four poses, pressure
transducer noise); the inertias and frictions are identified from 30 % off and the model's
forces are compared with the "measured" ones per pose. The thesis's boom oscillation
(structural, unmodelled) has no counterpart: the boom is locked here (MODEL_NOTES).
Writes experiments/out/fig3_7_pose_forces.{json,png}.
Run: ``python -m experiments.fig3_7_pose_forces``.
"""

import os

import jax
import numpy as np

import hydrojax as hj
from experiments._common import OUT, log, scaled, write_json
from hydrojax.cli import plots
from hydrojax.io import units
from hydrojax.studies import synthetic_logs
from identification import inertia


def main(duration=40.0, out_dir=OUT):
    log(f"fig3_7_pose_forces: poses test, {duration:g} s, fitting inertia + friction ...")
    p = hj.default_params()
    data = synthetic_logs.make("poses", duration=duration, noise=1.0, seed=2)
    start = scaled(p, backhoe={"phi": 1.3, "psi": 0.7, "coulomb": 1.3, "viscous": 0.7})
    res = inertia.fit(data, p, start=start, groups=("inertia", "friction"), steps=30)
    x, xd, xdd, FL = inertia.signals(data)
    model = np.asarray(jax.vmap(lambda a, c, d: inertia.load_force(res.params, a, c, d))(
        x, xd, xdd))
    resid = FL - model
    os.makedirs(out_dir, exist_ok=True)
    path = plots.forces_figure(np.arange(len(FL)) * data.dt, FL, model,
                               os.path.join(out_dir, "fig3_7.png"))
    truth = data.meta["truth"]
    rel = {}
    for name, v in res.values.items():
        key, _, i = name.partition("[")
        t = np.asarray(truth[key], float).ravel()[int(i[:-1]) if i else 0]
        rel[name] = abs(v - t) / abs(t)
    out = {"duration_s": duration, "noise": 1.0, "poses_strokes_in": (np.asarray(
               data.meta["poses"]["strokes_m"]) / units.INCH).tolist(),
           "iterations": res.iterations, "rel_error": rel,
           "std_err": res.std_err,
           "r2": (1 - np.var(resid, axis=0) / np.var(FL, axis=0)).tolist(),
           "rms_residual_N": np.sqrt(np.mean(resid**2, axis=0)).tolist(),
           "rms_force_N": np.sqrt(np.mean(FL**2, axis=0)).tolist(),
           "force_noise_N": synthetic_logs.SENSOR_NOISE["force"] * 1.0,
           "figures": [os.path.basename(path)], "data": "synthetic poses test"}
    write_json("fig3_7_pose_forces", out, out_dir)
    return out


if __name__ == "__main__":
    main()
