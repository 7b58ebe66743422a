"""The chapter-7 digging experiments (Figs. 7.3-7.8), shared by their scripts: simulate one
controller at several rho in one vmapped run and measure what the thesis says about it —
the maximum coordination error, the locked-system force range, and whether the force the
operator feels oscillates when the bucket hits the buried box."""

import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy import signal as sps

from hydrojax import teleop
from hydrojax.cli import plots
from hydrojax.io.units import INCH
from hydrojax.plant import environment
from hydrojax.studies import sweep

ALPHA = 5.0 * INCH  # m/rad, chapter 7
HIGHPASS_HZ = 10.0  # above the operator's digging motion (< 1 Hz), below the valve (≈ 50 Hz)
WINDOW_S = (-0.1, 1.0)  # around each contact onset


def scenario():
    """The default digging task: the operator reaches the box 40 mm under the ground with
    every controller (his integral action holds the weight each one reflects)."""
    return teleop.digging()


def box_penetration(traj, setup):
    p = setup.params.backhoe
    return np.asarray(jax.vmap(lambda x: environment.box_penetration(
        x, setup.scenario.soil, p))(traj.y.slave.x))


def contact_onsets(traj, setup, threshold=1e-4):
    """Times (s) at which the bucket tip enters the buried box (penetration > threshold m)."""
    inside = box_penetration(traj, setup) > threshold
    k = np.flatnonzero(inside[1:] & ~inside[:-1]) + 1
    return np.asarray(traj.t)[k]


def ringing(t, f, onsets, prominence=0.05):
    """Per link, the most local extrema of f found in the window about any contact onset,
    counting those whose prominence exceeds ``prominence`` x the window's range
    (``scipy.signal.find_peaks``): a force that follows the contact — a step or one impact
    spike — has at most 2-3 in the 1.1 s window (the operator's motion is below 1 Hz); a
    force ringing at a hydraulic or structural mode has many. None without a contact."""
    if len(onsets) == 0:
        return [None] * f.shape[1]
    out = [0] * f.shape[1]
    for tc in onsets:
        w = (t >= tc + WINDOW_S[0]) & (t <= tc + WINDOW_S[1])
        for i in range(f.shape[1]):
            x = f[w, i]
            p = prominence * max(float(np.ptp(x)), 1e-300)
            n = len(sps.find_peaks(x, prominence=p)[0]) + len(sps.find_peaks(-x,
                                                                              prominence=p)[0])
            out[i] = max(out[i], n)
    return out


def highpass_fraction(t, f, onsets, dt):
    """Per link, the largest over contacts of RMS(f high-passed at HIGHPASS_HZ) / range(f)
    in the window: the share of fast content (ringing or impact spikes). None without a
    contact."""
    if len(onsets) == 0:
        return [None] * f.shape[1]
    b, a = sps.butter(2, HIGHPASS_HZ, btype="high", fs=1.0 / dt)
    hp = sps.filtfilt(b, a, f, axis=0)
    out = np.zeros(f.shape[1])
    for tc in onsets:
        w = (t >= tc + WINDOW_S[0]) & (t <= tc + WINDOW_S[1])
        rng = np.ptp(f[w], axis=0)
        out = np.maximum(out, np.sqrt(np.mean(hp[w] ** 2, axis=0)) / np.where(rng > 0, rng,
                                                                                np.inf))
    return out.tolist()


def run(kind, rhos, duration, model="perfect"):
    """Simulate ``kind`` at each rho; returns (controller, [(rho, traj, signals, setup)], wall_s).
    ``signals`` adds the haptic torque ``Fq`` to ``teleop.signals``."""
    ctrl = teleop.Controller(kind=kind, model=model, passivation=None)
    base = teleop.make_setup(ctrl, alpha=ALPHA, scenario=scenario())

    def one(rho):
        s = sweep.apply(base, ("gains.rho",), rho[None])
        tr = teleop.simulate(ctrl, s, duration)
        return tr, {**teleop.signals(tr, s), "Fq": teleop.haptic_torque(tr, ctrl, s)}

    t0 = time.perf_counter()
    trajs, sigs = jax.block_until_ready(jax.jit(jax.vmap(one))(jnp.asarray(rhos, float)))
    wall = time.perf_counter() - t0
    runs = []
    for i, rho in enumerate(rhos):
        pick = lambda a, i=i: a[i]  # noqa: E731
        s = sweep.apply(base, ("gains.rho",), jnp.asarray([float(rho)]))
        runs.append((float(rho), jax.tree_util.tree_map(pick, trajs),
                     {k: np.asarray(v[i]) for k, v in sigs.items()}, s))
    return ctrl, runs, wall


def measure(runs):
    """The JSON rows: teleop.metrics plus the box-contact onsets and, about them, the
    ringing and high-pass share of the haptic torque Fq and of the locked-system force."""
    rows = []
    for rho, tr, sig, s in runs:
        t = np.asarray(tr.t)
        dt = float(t[1] - t[0])
        on = contact_onsets(tr, s)
        m = {k: np.asarray(v).tolist() for k, v in teleop.metrics(tr, s).items()}
        pen = box_penetration(tr, s)
        rows.append({"rho": rho, **m, "box_contacts_s": on.tolist(),
                     "box_spring_force_peak_N": float(s.scenario.soil.k_box * pen.max()),
                     "haptic_extrema": ringing(t, sig["Fq"], on),
                     "locked_force_extrema": ringing(t, sig["locked_force"], on),
                     "haptic_highpass_fraction": highpass_fraction(t, sig["Fq"], on, dt),
                     "locked_force_highpass_fraction": highpass_fraction(
                         t, sig["locked_force"], on, dt),
                     "haptic_range_Nm": np.ptp(sig["Fq"], axis=0).tolist(),
                     "series_100hz": {k: _sig(v[::10]) for k, v in (
                         ("t", t), ("locked_force", sig["locked_force"]), ("Fq", sig["Fq"]),
                         ("E_in", np.asarray(sig["E"]) / INCH))}})
    return rows


def _sig(a, digits=6):
    """A JSON-sized copy of a plotted series (6 significant digits)."""
    return np.vectorize(lambda x: float(f"{x:.{digits}g}"))(np.asarray(a, float)).tolist()


def experiment(kind, rhos, duration, names, figs, force, out_dir):
    """Run, measure, plot; returns the JSON-ready result."""
    os.makedirs(out_dir, exist_ok=True)
    ctrl, runs, wall = run(kind, rhos, duration)
    rows = measure(runs)
    res_soil = runs[0][3].scenario.soil
    paths = plots.digging_figures(runs, out_dir, names=names, force=force, figs=figs)
    return {"controller": kind, "model": ctrl.model, "law": ctrl.law,
            "box_top_below_ground_m": float(res_soil.y_ground - res_soil.y_box),
            "alpha_in_per_rad": ALPHA / INCH, "duration_s": duration,
            "highpass_hz": HIGHPASS_HZ, "window_s": list(WINDOW_S), "runs": rows,
            "figures": [p.rsplit("/", 1)[-1] for p in paths], "wall_s": wall}
