"""Figures, written to files. They are built on ``matplotlib.figure.Figure`` directly, not
through pyplot, so they need no display and leave the caller's backend alone."""

import numpy as np
from matplotlib.figure import Figure

from hydrojax.io import atomic
from hydrojax.io.units import INCH


def _subplots(*args, figsize, **kw):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kw)


def _margins(fig, bottom_in=0.55, top_in=0.45, **kw):
    """Fixed margins (the x label below, the title above, in inches): ``tight_layout``
    would draw the figure once more to measure them, ~0.3 s of the demo's figures."""
    height = fig.get_figheight()
    fig.subplots_adjust(bottom=bottom_in / height, top=1 - top_in / height, **kw)


LINKS = ("stick", "bucket")


def digging_figures(runs, out_dir, names=("displacements.png", "locked_force.png"),
                    force="locked_force", figs=("7.7", "7.8")):
    """Figs. 7.3-7.8 analogues: scaled joystick alpha q vs backhoe x per link beside the
    coordination error alpha q - x, and a force
    per link, one row per rho. ``runs``: list of (rho, traj, signals, setup); ``force``: the
    key of ``signals`` to plot (``"locked_force"``: rho Tq - alpha Fe, Figs. 7.6/7.8;
    ``"Fq"``: the haptic torque, Fig. 7.4); ``figs``: the thesis figures named in the
    titles. Returns the written paths."""
    import os

    paths = []
    # left: the displacements as the thesis plots them; right: the coordination error
    # alpha q - x, which the curves on the left hide and which tells the controllers apart
    fig, ax = _subplots(2 * len(runs), 2, figsize=(11, 2.2 * 2 * len(runs)), sharex=True,
                        squeeze=False, gridspec_kw={"width_ratios": (3, 2)})
    for r, (rho, traj, _, setup) in enumerate(runs):
        t = np.asarray(traj.t)
        aq = float(setup.gains.alpha) * np.asarray(traj.y.q) / INCH
        x = np.asarray(traj.y.slave.x) / INCH
        for i, name in enumerate(LINKS):
            a, e = ax[2 * r + i]
            a.plot(t, aq[:, i], "-", label="scaled joystick αq")
            a.plot(t, x[:, i], "--", label="backhoe x")
            a.set_ylabel(f"{name} (in)\nρ = {rho:g}")
            a.grid(alpha=0.3)
            e.plot(t, aq[:, i] - x[:, i], "k-", lw=0.8)
            e.set_ylabel(f"{name} αq − x (in)")
            e.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7)
    ax[0, 1].set_title("coordination error", fontsize=9)
    for a in ax[-1]:
        a.set_xlabel("time (s)")
    fig.suptitle(f"Displacements during digging (cf. Fig. {figs[0]})")
    _margins(fig, left=0.08, right=0.99, wspace=0.3, hspace=0.12)
    p = os.path.join(out_dir, names[0])
    atomic.savefig(fig, p, dpi=110)
    paths.append(p)

    label = {"locked_force": "ρTq − αFe (N m)", "Fq": "haptic Fq (N m)"}.get(force, force)
    title = {"locked_force": "Locked-system force", "Fq": "Haptic torque"}.get(force, force)
    fig, ax = _subplots(len(runs), 1, figsize=(7, 2.6 * len(runs)), sharex=True,
                           squeeze=False)
    for r, (rho, traj, sig, _) in enumerate(runs):
        t = np.asarray(traj.t)
        f = np.asarray(sig[force])
        for i, (name, style) in enumerate(zip(LINKS, ("-", "--"))):
            ax[r, 0].plot(t, f[:, i], style, lw=0.9, label=name)
        ax[r, 0].set_ylabel(f"{label}\nρ = {rho:g}")
        ax[r, 0].grid(alpha=0.3)
        ax[r, 0].legend(fontsize=7)
    ax[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"{title} during digging (cf. Fig. {figs[1]})")
    _margins(fig, left=0.13, right=0.98, hspace=0.15)
    p = os.path.join(out_dir, names[1])
    atomic.savefig(fig, p, dpi=110)
    paths.append(p)
    return paths


def ledger_figure(led, path):
    """Energy ledger of one run: stored energy per element stacked against time, the
    dissipated energies stacked above it, and the net energy in through the ports (J)."""
    t = np.asarray(led["t"])
    stored = {k: np.asarray(v) - np.asarray(v)[0] for k, v in led["stored"].items()
              if k not in ("locked", "coordination")}
    dis = {f"dissipated: {k}": np.asarray(v) for k, v in led["dissipated"].items()}
    fig, ax = _subplots(figsize=(7, 3.6))
    layers = {**{f"stored: {k}": v for k, v in stored.items()}, **dis}
    ax.stackplot(t, *layers.values(), labels=list(layers.keys()), alpha=0.8)
    net = (np.asarray(led["ports"]["operator"]["net"]) + np.asarray(
        led["ports"]["environment"]["net"]) + np.asarray(led["ports"]["controller"]["net"]))
    ax.plot(t, net, "k--", lw=1.5, label="net in: operator + environment + controller")
    if "passivation" in led:
        pas = led["passivation"]
        ax.plot(np.asarray(pas["t"]), np.asarray(pas["tank"]), "m-", lw=1.2,
                label="passivity observer's tank (design energy)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("energy since t = 0 (J)")
    ax.legend(fontsize=6, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic.savefig(fig, path, dpi=120)
    return path


def supply_figure(rec, path, label="∫ s dτ"):
    """The passivity inequality (2.2): the supply integral against −c² = −W(0), and the
    dissipation inequality's ΔW (J)."""
    t = np.asarray(rec.t)
    S, W = np.asarray(rec.supply), np.asarray(rec.storage)
    fig, ax = _subplots(figsize=(7, 3.0))
    ax.plot(t, S, label=label)
    ax.plot(t, W - W[0], "--", label="W(t) − W(0)")
    ax.axhline(-W[0], color="r", lw=1, label="−c² = −W(0)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("J")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic.savefig(fig, path, dpi=120)
    return path


def bode_figure(omega, H_data, fits, path, title="valve: U -> xv"):
    """Fig. 3.5 analogue: magnitude and phase of the measured transfer function against
    the fitted models (``fits``: label -> H(jω))."""
    f = np.asarray(omega) / (2 * np.pi)
    fig, ax = _subplots(2, 1, figsize=(6, 5), sharex=True)
    ax[0].semilogx(f, 20 * np.log10(np.abs(H_data)), ".", ms=3, label="data")
    ax[1].semilogx(f, np.degrees(np.angle(H_data)), ".", ms=3)
    for label, H in fits.items():
        ax[0].semilogx(f, 20 * np.log10(np.abs(H)), label=label)
        ax[1].semilogx(f, np.degrees(np.angle(H)))
    ax[0].set_ylabel("magnitude (dB)")
    ax[1].set_ylabel("phase (deg)")
    ax[1].set_xlabel("frequency (Hz)")
    ax[0].set_title(title)
    ax[0].legend(fontsize=7)
    for a in ax:
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    atomic.savefig(fig, path, dpi=120)
    return path


def forces_figure(t, measured, modelled, path):
    """Fig. 3.7 analogue: modelled vs measured load force per link (N)."""
    t = np.asarray(t)
    fig, ax = _subplots(measured.shape[1], 1, figsize=(7, 4), sharex=True)
    for i, a in enumerate(np.atleast_1d(ax)):
        a.plot(t, measured[:, i], lw=0.6, label="measured FL")
        a.plot(t, modelled[:, i], lw=1.0, label="model FL")
        a.set_ylabel(f"{LINKS[i]} (N)")
        a.grid(alpha=0.3)
    np.atleast_1d(ax)[0].legend(fontsize=7)
    np.atleast_1d(ax)[-1].set_xlabel("time (s)")
    fig.tight_layout()
    atomic.savefig(fig, path, dpi=120)
    return path


def sweep_figures(table, design, out_dir, prefix="sweep"):
    """A sweep's figures: each metric against the first axis — one curve per link, and per
    value of a second axis when it takes at most 6 values; otherwise (a random design)
    points coloured by the second axis — and for a full 2-D grid a heatmap of the worst
    link's max |E| over the two axes, as ``<prefix>_metrics.png``, ``<prefix>_heatmap.png``.
    Diverged points have no metrics: red dotted lines (a red x on the heatmap) mark them.
    Returns the written paths."""
    import os

    names = list(design.names)
    x = design.values[:, 0]
    metrics = [("max_abs_coordination_error_in", "max |E| (in)", True),
               ("locked_force_range_Nm", "locked-force range (N m)", True),
               ("peak_pressure_psi", "peak pressure (psi)", True),
               ("margin", "passivity margin (J)", False)]
    metrics = [m for m in metrics if m[0] in table.rows[0]]
    second = np.unique(design.values[:, 1]) if len(names) > 1 else None
    scatter = second is not None and len(second) > 6
    groups = ([(None, np.ones(len(design), bool))] if second is None or scatter else
              [(v, design.values[:, 1] == v) for v in second])
    fig, ax = _subplots(len(metrics), 1, figsize=(7, 2.3 * len(metrics)), sharex=True,
                           squeeze=False)
    for a, (key, label, per_link) in zip(ax[:, 0], metrics):
        col = np.array([np.nan if r[key] is None else r[key] for r in table.rows], float)
        cols = [(col[:, i], name) for i, name in enumerate(LINKS)] if per_link else [(col, None)]
        for j, (c, name) in enumerate(cols):
            if scatter:
                sc = a.scatter(x, c, c=design.values[:, 1], s=8, marker="os"[j], label=name)
                continue
            for v, sel in groups:
                order = np.argsort(x[sel])
                tag = ", ".join(t for t in (name, None if v is None else f"{names[1]} = {v:g}")
                                if t)
                a.plot(x[sel][order], c[sel][order], "o-" if j == 0 else "s--", ms=3,
                       label=tag or None)
        if scatter:
            fig.colorbar(sc, ax=a, label=names[1])
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    diverged = [r for r in table.rows if r.get("status") == "diverged"]
    for i, r in enumerate(diverged):  # no metrics: a red line where each one lies
        for a in ax[:, 0]:
            a.axvline(r[names[0]], color="tab:red", ls=":", lw=1,
                      label="diverged" if i == 0 and a is ax[0, 0] else None)
    ax[0, 0].legend(fontsize=6)
    ax[-1, 0].set_xlabel(names[0])
    fig.tight_layout()
    paths = [os.path.join(out_dir, f"{prefix}_metrics.png")]
    atomic.savefig(fig, paths[0], dpi=110)
    if len(names) == 2:
        u0, u1 = np.unique(design.values[:, 0]), second
        if len(u0) * len(u1) == len(design) and len(u0) > 1 < len(u1):
            Z = np.full((len(u0), len(u1)), np.nan)
            E = [np.nan if r["max_abs_coordination_error_in"] is None else
                 max(r["max_abs_coordination_error_in"]) for r in table.rows]
            Z[np.searchsorted(u0, design.values[:, 0]),
              np.searchsorted(u1, design.values[:, 1])] = E
            fig, a = _subplots(figsize=(6, 4.5))
            m = a.pcolormesh(u1, u0, Z, shading="nearest")
            fig.colorbar(m, ax=a, label="max |E| over links (in)")
            for r in table.rows:
                if r.get("status") == "diverged":
                    a.plot(r[names[1]], r[names[0]], "x", color="tab:red", ms=8)
            a.set_xlabel(names[1])
            a.set_ylabel(names[0])
            fig.tight_layout()
            paths.append(os.path.join(out_dir, f"{prefix}_heatmap.png"))
            atomic.savefig(fig, paths[-1], dpi=110)
    return paths
