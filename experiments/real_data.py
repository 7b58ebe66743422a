"""The identification tools on measured hydraulic data (docs/identification.md): grey-box
valve-chamber-arm model vs ARX on the hydraulic actuator set. Writes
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

import hydrojax  # noqa: E402,F401  (float64)
from identification import real_data  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "out")


def main(out_dir=OUT):
    os.makedirs(out_dir, exist_ok=True)
    res = real_data.worked_example()
    s = res.pop("series")
    n = len(s["p"]) // 2
    k = np.arange(len(s["p"]))
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(k, s["p"], "k", lw=0.8, label="measured p")
    ax.plot(k, s["grey_box"], lw=1.0,
            label=f"grey box (validation RMS {res['grey_box']['rms_validation']:.3f})")
    ax.plot(k, s["arx"], lw=1.0, alpha=0.8,
            label=f"ARX(3,2,1) (validation RMS {res['arx']['rms_validation']:.3f})")
    ax.axvline(n, color="grey", ls=":")
    ax.set_xlabel("sample (estimation | validation)")
    ax.set_ylabel("oil pressure (scaled)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "real_data.png"), dpi=120)
    with open(os.path.join(out_dir, "real_data.json"), "w") as f:
        json.dump(res, f, indent=2)
    for name in ("grey_box", "arx"):
        print(f"{name:<9} estimation RMS {res[name]['rms_estimation']:.3f}   validation RMS "
              f"{res[name]['rms_validation']:.3f}", file=sys.stderr)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
