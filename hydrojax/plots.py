"""Figures (matplotlib, Agg backend: files only, no display needed)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hydrojax.params import INCH, PSI  # noqa: E402

LINKS = ("stick", "bucket")


def slave_response(traj, energy, path):
    """Strokes, pressures, spool signals and the energy balance of an open-loop slave run."""
    t = np.asarray(traj.t)
    y = traj.y
    fig, ax = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    for i, name in enumerate(LINKS):
        ax[0].plot(t, np.asarray(y.x)[:, i] / INCH, label=name)
        ax[1].plot(t, np.asarray(y.P1)[:, i] / PSI, label=f"{name} P1")
        ax[1].plot(t, np.asarray(y.P2)[:, i] / PSI, "--", label=f"{name} P2")
        ax[2].plot(t, np.asarray(y.xv)[:, i], label=name)
    ax[0].set_ylabel("stroke (in)")
    ax[1].set_ylabel("pressure (psi)")
    ax[2].set_ylabel("spool xv (V)")
    ax[3].plot(t, energy["storage_change"], label="W(t) - W(0)")
    ax[3].plot(t, energy["supply_integral"], "--", label="∫ s dt")
    ax[3].set_ylabel("energy (J)")
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.legend(fontsize=7, loc="best")
        a.grid(alpha=0.3)
    fig.suptitle("Passified valves + actuators + boom-locked backhoe (ch. 3)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
