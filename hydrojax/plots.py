"""Figures (matplotlib, Agg backend: files only, no display needed)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hydrojax.params import INCH  # noqa: E402

LINKS = ("stick", "bucket")


def digging_figures(runs, out_dir):
    """Figs. 7.7-7.8 analogues: scaled joystick alpha q vs backhoe x per link, and the locked
    system force rho Tq - alpha Fe, one row per rho. ``runs``: list of (rho, traj, signals,
    setup). Returns the written paths."""
    import os

    paths = []
    fig, ax = plt.subplots(2 * len(runs), 1, figsize=(7, 2.2 * 2 * len(runs)), sharex=True)
    for r, (rho, traj, _, setup) in enumerate(runs):
        t = np.asarray(traj.t)
        aq = float(setup.gains.alpha) * np.asarray(traj.y.q) / INCH
        x = np.asarray(traj.y.slave.x) / INCH
        for i, name in enumerate(LINKS):
            a = ax[2 * r + i]
            a.plot(t, aq[:, i], "-", label="scaled joystick αq")
            a.plot(t, x[:, i], "--", label="backhoe x")
            a.set_ylabel(f"{name} (in)\nρ = {rho:g}")
            a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[-1].set_xlabel("time (s)")
    fig.suptitle("Displacements during digging (cf. Fig. 7.7)")
    fig.tight_layout()
    p = os.path.join(out_dir, "displacements.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(len(runs), 1, figsize=(7, 2.6 * len(runs)), sharex=True,
                           squeeze=False)
    for r, (rho, traj, sig, _) in enumerate(runs):
        t = np.asarray(traj.t)
        f = np.asarray(sig["locked_force"])
        for i, (name, style) in enumerate(zip(LINKS, ("-", "--"))):
            ax[r, 0].plot(t, f[:, i], style, label=name)
        ax[r, 0].set_ylabel(f"ρTq − αFe (N m)\nρ = {rho:g}")
        ax[r, 0].grid(alpha=0.3)
        ax[r, 0].legend(fontsize=7)
    ax[-1, 0].set_xlabel("time (s)")
    fig.suptitle("Locked-system force during digging (cf. Fig. 7.8)")
    fig.tight_layout()
    p = os.path.join(out_dir, "locked_force.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
