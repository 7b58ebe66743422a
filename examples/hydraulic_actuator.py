"""Measured hydraulic data: the robot-arm actuator set, by the thesis's chain, physics plus
a learned residual, and two black-box baselines.

Data: ``identification/data/hydraulic_actuator.mat`` (Sjöberg, Zhang, Ljung et al.,
"Nonlinear black-box modeling in system identification: a unified overview", Automatica
31, 1995): valve opening ``u`` → oil pressure ``p`` of a hydraulic crane arm, 1024 scaled
samples. Estimation on samples 0–511, validation (free run, the fitted model driven by
the measured input alone) on 512–1023.

Models (``identification/real_data.py`` has the equations):

* ``grey_box``: valve (3.16), the orifice law (3.3)–(3.4) with direction-dependent flow
  gains (single-rod cylinder), flow into a compressible chamber with leakage (3.18), the
  arm with viscous friction
  (3.23); named constants, seven fitted by output error (LM through the RK4 simulation),
  in two stages (the linear chain first);
* ``hybrid``: the grey box plus a 6-unit tanh network in the pressure and arm equations
  (``identification.hybrid``), weights and constants fitted together with a ridge prior;
  ``hybrid_physics_alone`` is its constants run with the network off, so the split
  between physics and residual is read off;
* ``arx``: ARX(3, 2, 1) by least squares; ``narx``: a 10-unit tanh NARX on the same
  regressors by one-step prediction error. Black boxes are baselines here.

Published (validation, free run): one-hidden-layer sigmoid NARX, 0.328 (Sjöberg et al.
1995).

Run ``python examples/hydraulic_actuator.py [--json] [--plot FILE.png]`` (about 3 min on
2 cores).
"""

import argparse
import json
import os
import sys

import numpy as np

import hydrojax
from hydrojax.cli.output import finite_json

PUBLISHED = {"sigmoid NARX (Sjöberg et al. 1995)": 0.328}
MODELS = ("grey_box", "hybrid", "arx", "narx")


def run(path=None, steps=200, hybrid_steps=80):
    """The worked example's JSON-ready result and its series (``real_data.worked_example``)."""
    from identification import real_data

    out = real_data.worked_example(path or real_data.DATA, steps=steps,
                                   hybrid_steps=hybrid_steps)
    series = out.pop("series")
    gb, hy = out["grey_box"], out["hybrid"]
    out.update(status={"grey_box": gb["status"], "hybrid": hy["status"],
                       "narx": out["narx"]["status"]},
               params={"grey_box": gb["params"], "hybrid": hy["params"]},
               std_err={"grey_box": gb["std_err"], "hybrid": hy["std_err"]},
               std_err_robust={"grey_box": gb["std_err_robust"],
                               "hybrid": hy["std_err_robust"]},
               whiteness_p={"grey_box": gb["whiteness_p"], "hybrid": hy["whiteness_p"]},
               published_validation_rms=PUBLISHED)
    return out, series


def table(out):
    v, e = out["validation_rms"], out["estimation_rms"]
    lines = [f"hydraulic actuator ({out['data']}): free-run RMS (scaled pressure; "
             f"signal std on validation {out['rms_of_signal_validation']:.3f})",
             f"  {'model':<22} {'estimation':>10} {'validation':>10}"]
    for k in MODELS:
        lines.append(f"  {k:<22} {e[k]:>10.3f} {v[k]:>10.3f}")
    lines.append(f"  {'hybrid, physics alone':<22} {'':>10} {v['hybrid_physics_alone']:>10.3f}")
    for k, r in out["published_validation_rms"].items():
        lines.append(f"  {k:<40} {r:.3f} (published)")
    lines.append("grey box (value, std err, robust std err):")
    for k, val in out["params"]["grey_box"].items():
        lines.append(f"  {k:<7} {val:>10.4g} {out['std_err']['grey_box'][k]:>9.2g} "
                     f"{out['std_err_robust']['grey_box'][k]:>9.2g}")
    return "\n".join(lines)


def plot(path, out, series):
    import matplotlib.pyplot as plt

    p = np.asarray(series["p"])
    k = np.arange(len(p))
    n = out["split"][1]
    fig, axes = plt.subplots(len(MODELS), 1, figsize=(9, 8), sharex=True)
    for ax, name in zip(axes, MODELS):
        ax.plot(k[n:], p[n:], "k", lw=0.8, label="measured")
        ax.plot(k[n:], np.asarray(series[name])[n:], lw=1.0,
                label=f"{name} (validation RMS {out['validation_rms'][name]:.3f})")
        ax.set_ylabel("p (scaled)")
        ax.legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("sample (validation half: free run)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--plot", metavar="FILE.png", help="save each model's validation run")
    ap.add_argument("--steps", type=int, default=200, help="grey box LM iterations at most")
    ap.add_argument("--hybrid-steps", type=int, default=80,
                    help="hybrid LM iterations at most")
    ap.add_argument("--data", default=None, help="the data set's .mat file")
    args = ap.parse_args(argv)
    if args.data is not None and not os.path.exists(args.data):
        ap.error(f"--data: {args.data}: no such file")
    hydrojax.configure()
    out, series = run(args.data, steps=args.steps, hybrid_steps=args.hybrid_steps)
    if args.plot:
        plot(args.plot, out, series)
    if args.json:
        json.dump(finite_json(out), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(table(out))
    return out


if __name__ == "__main__":
    main()
