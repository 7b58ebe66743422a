"""The identification tools on measured hydraulic data (docs/identification.md): the
grey-box valve-chamber-arm model, the hybrid (grey box plus a learned residual), ARX and
NARX on the hydraulic actuator set. Writes
experiments/out/real_data.{png,json}; prints the table (stderr) and the JSON (stdout).

Run: ``python experiments/real_data.py``.
"""

import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import hydrojax  # noqa: E402
from hydrojax.cli.output import finite_json  # noqa: E402
from identification import real_data  # noqa: E402

MODELS = ("grey_box", "hybrid", "arx", "narx")

OUT = os.path.join(os.path.dirname(__file__), "out")


def main(out_dir=OUT):
    hydrojax.configure()
    os.makedirs(out_dir, exist_ok=True)
    res = real_data.worked_example()
    s = res.pop("series")
    n = res["split"][1]
    k = np.arange(len(s["p"]))
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(k, s["p"], "k", lw=0.8, label="measured p")
    for name in MODELS:
        ax.plot(k, s[name], lw=0.9, alpha=0.85,
                label=f"{name} (validation RMS {res['validation_rms'][name]:.3f})")
    ax.axvline(n, color="grey", ls=":")
    ax.set_xlabel("sample (estimation | validation)")
    ax.set_ylabel("oil pressure (scaled)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "real_data.png"), dpi=120)
    res = finite_json(res)
    with open(os.path.join(out_dir, "real_data.json"), "w") as f:
        json.dump(res, f, indent=2)
    for name in MODELS:
        print(f"{name:<9} estimation RMS {res['estimation_rms'][name]:.3f}   validation RMS "
              f"{res['validation_rms'][name]:.3f}", file=sys.stderr)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
