"""Grey-box identification of the Cascaded Tanks benchmark from measured data.

Data: ``identification/data/cascaded_tanks.csv`` (M. Schoukens, P. Mattsson, T. Wigren,
J.-P. Noël, "Cascaded tanks benchmark combining soft and hard nonlinearities", 2016): a
pump driven by ``u`` (V) fills an upper tank, which drains through a small opening into a
lower tank, which drains into a reservoir; ``y`` (V) is the lower tank's level sensor,
1024 samples at Ts = 4 s for estimation (Est) and as many for validation (Val).

Model (levels x1, x2 in sensor volts, time in seconds)::

    x1' = kp * softplus(u(t - tau) - u0) - k1 sqrt(x1)
    x2' = k1 sqrt(x1) - k2 sqrt(x2)
    y   = min(x2, 10 V)

* Each outflow is Torricelli's law ``q = Cd a sqrt(2 g h)``: the same square-root orifice
  law as a valve's flow in the thesis, eqs. (3.3)-(3.7) (``hydrojax/plant/models/valve.py``),
  with the head ``rho g h`` in place of the pressure drop. ``k1``, ``k2`` lump ``Cd a
  sqrt(2g) / A`` and the sensor gain; the square root is ``smooth.sqrt_pos``, the valve
  model's regularisation, so the gradient stays finite when a tank runs dry.
* The tanks are taken to have equal cross-sections, so the flow that lowers x1 raises x2
  by the same amount (one ``k1``, not two). This also fixes the scale of the unmeasured
  x1: with separate coefficients, x1 -> s x1 leaves y unchanged and the fit is singular.
* The pump: a flow gain ``kp`` above a threshold voltage ``u0`` (a pump delivers nothing
  below it; the threshold is a smooth ``softplus`` of width 0.1 V so that it does not pin
  the fit on a kink between two input samples), after a transport delay ``tau`` (pump
  and hose). The input is a low-pass multisine, so it is reconstructed between samples by
  linear interpolation, not held.
* Overflow (the hard nonlinearity): after every RK4 sub-step the levels are projected
  onto the tanks, ``x1 <= x1max``, ``x2 <= x2max``; of the water that spills over the
  upper rim a fraction ``frac`` falls into the lower tank, the rest into the reservoir.
  The projection conserves water exactly and is differentiable almost everywhere.
* The sensor reads the level above the lower orifice (a free output offset came out
  -0.10 +- 0.18 V, not significant, so it was dropped), and its range ends at 10 V: the
  logged signal is flat at exactly 10.0 V while the tank is full.

Fitting: output error (free-run simulation error, ``core.fit`` Levenberg-Marquardt
through the ``lax.scan`` RK4 simulation, forward-mode Jacobian) on Est, estimating the
initial levels x1(0), x2(0) on Est along with the eight physical constants. The start is
round physical numbers (``START``: levels around 5 V, drain time constants around 100 s),
so no equation-error pre-fit is used (it would need the unmeasured x1). The overflow has
two local minima of nearly equal loss: the upper rim at ~10.4 V (the lower tank's height,
as for identical tanks) with ~90 % of the spill caught, or a low rim at ~6.9 V with all
of it caught (``frac`` on its bound; validation 0.318 V). Which one LM reaches depends on
the start, so it is run from three upper-rim starts (``RIM_STARTS``) and the lowest loss
is kept; ``--json`` lists all three.

Validation: a free run on Val with the Est parameters frozen. Val starts from another
state: x2(0) is the measured y(0) and x1(0), which no sensor sees, is estimated by least
squares over the validation record (one scalar; the usual practice in the benchmark
literature). The steady-state alternative, x1(0) from ``x2' = 0`` at y(0), is reported
beside it. Published validation RMS errors (Relan, Tiels, Marconato, Schoukens, "An
unstructured flexible nonlinear model for the cascaded water-tanks benchmark", IFAC 2017):
best linear approximation 0.757 V, polynomial nonlinear state space 0.450 V, NLSS 0.343 V.

How the model grew (validation RMS of exploratory runs, each step kept): the Torricelli
cascade with both rims and an output offset, 0.350 V; + the pump threshold, 0.331 V;
+ the sensor's 10 V range, 0.328 V; + the delay and the interpolated input, 0.314 V;
- the offset, 0.312 V.
Tried and dropped: a laminar (linear) term beside each orifice of the plain cascade,
0.367 V; no lower rim (the sensor range alone), 0.325 V. Freeing the two orifice
exponents of the final model reaches 0.268 V but drives the upper one to 1 (laminar, its
bound) and the delay to its bound: a different, non-Torricelli model, not this example's.

Run ``python examples/cascaded_tanks.py [--json] [--plot FILE.png] [--steps N]``.
"""

import argparse
import json
import math
import os
import sys
import time
from typing import NamedTuple

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hydrojax.numerics import smooth  # noqa: E402
from identification import core, parameters  # noqa: E402

DATA = os.path.join(os.path.dirname(parameters.__file__), "data", "cascaded_tanks.csv")
TS = 4.0  # s, the benchmark's sample period (the csv's first "Ts")
SUBSTEPS = 2  # RK4 steps of 2 s: 0.004 V RMS from 8 sub-steps; drain poles < 0.05/s above 0.2 V
Y_RANGE = 10.0  # V, the level sensor's full scale
PUMP_KNEE = 0.1  # V, the width of the pump threshold's softplus
DRY = 1e-3  # V, the width of the square root's regularisation near an empty tank
PUBLISHED_RMS_V = {"best_linear": 0.757, "polynomial_nlss": 0.450, "nlss": 0.343}


class Tanks(NamedTuple):
    """Physical constants (levels in V, time in s) and the initial levels."""

    kp: float  # V/s per V: pump flow / tank area
    u0: float  # V: pump threshold
    tau: float  # s: transport delay, pump to upper tank
    k1: float  # sqrt(V)/s: upper orifice, Cd a sqrt(2 g) / A
    k2: float  # sqrt(V)/s: lower orifice
    x1max: float  # V: upper tank's rim
    x2max: float  # V: lower tank's rim
    frac: float  # share of the upper tank's overflow that falls into the lower tank
    x1_0: float  # V: initial upper level
    x2_0: float  # V: initial lower level


START = Tanks(kp=0.05, u0=0.5, tau=TS, k1=0.05, k2=0.05, x1max=10.0, x2max=10.0, frac=0.5,
              x1_0=5.0, x2_0=5.0)
RIM_STARTS = (8.0, 10.0, 12.0)  # V: starts of x1max, the multi-start below
PHYSICAL = ("kp", "u0", "tau", "k1", "k2", "x1max", "x2max", "frac")
TRANSFORMS = {"tau": "box", "frac": "box"}  # the rest positive: p = p0 exp(z)
BOUNDS = {"tau": (0.0, 4 * TS), "frac": (0.0, 1.0)}


# --- the physics: all of it is in these three functions ---------------------------------

def field(x, u, p):
    """d(x1, x2)/dt at pump voltage u (already delayed): pump in, Torricelli out."""
    q1 = p.k1 * smooth.sqrt_pos(x[0], DRY)
    q2 = p.k2 * smooth.sqrt_pos(x[1], DRY)
    pump = p.kp * smooth.softplus(u - p.u0, PUMP_KNEE)
    return jnp.stack([pump - q1, q1 - q2])


def overflow(x, p):
    """Project the levels onto the tanks: the upper spill, ``frac`` of it into the lower
    tank; the lower spill to the reservoir."""
    spill = jnp.maximum(x[0] - p.x1max, 0.0)
    return jnp.stack([x[0] - spill, jnp.minimum(x[1] + p.frac * spill, p.x2max)])


def sensor(x2):
    return jnp.minimum(x2, Y_RANGE)


# --- simulation ------------------------------------------------------------------------

def stage_inputs(p, u, substeps=SUBSTEPS):
    """u(t - tau) at every RK4 stage time: (n, 2 substeps + 1), linear interpolation of the
    samples (the input before t = 0 is taken as u[0])."""
    t = TS * jnp.arange(len(u))
    h = TS / substeps
    stages = t[:, None] + 0.5 * h * jnp.arange(2 * substeps + 1)[None, :] - p.tau
    return jnp.interp(stages, t, jnp.asarray(u))


def levels(p, u, x0, substeps=SUBSTEPS, correction=None):
    """Levels (n, 2) at the sample instants, from x0 = (x1, x2), classical RK4 with
    ``substeps`` steps per sample in ``lax.scan``. ``correction(x) -> (2,)`` (V/s), if
    given, is added to the field (the hybrid model's learned term)."""
    h = TS / substeps
    if correction is not None:
        def field_(x, u, p):
            return field(x, u, p) + correction(x)
    else:
        field_ = field

    def sample(x, us):
        out = x
        for i in range(substeps):
            ua, um, ue = us[2 * i], us[2 * i + 1], us[2 * i + 2]
            a = field_(x, ua, p)
            b = field_(x + 0.5 * h * a, um, p)
            c = field_(x + 0.5 * h * b, um, p)
            d = field_(x + h * c, ue, p)
            x = overflow(x + h / 6 * (a + 2 * b + 2 * c + d), p)
        return x, out

    return jax.lax.scan(sample, jnp.asarray(x0, dtype=float), stage_inputs(p, u, substeps))[1]


def simulate(p, u, x0=None, correction=None):
    """Free-run sensor output (n,) from x0 (default: the parameters' x1_0, x2_0)."""
    x0 = jnp.stack([p.x1_0, p.x2_0]) if x0 is None else x0
    return sensor(levels(p, u, x0, correction=correction)[:, 1])


# --- physics plus a learned residual (identification.hybrid) ---------------------------

HYBRID = {"hidden": 6, "reg": 1e-2}  # a 6-unit network in both tanks' equations
CORRECTION_SCALE = 0.01  # V/s per unit of the network's output (the drains are ~0.05 V/s)


def hybrid_correction(net):
    """The learned term of d(x1, x2)/dt: the network of the levels over 10 V."""
    return lambda x: CORRECTION_SCALE * net(x / 10.0)


def hybrid_predict(p, net, d):
    return simulate(p, d["u"], correction=hybrid_correction(net))[:, None]


def fit_hybrid(u, y, start, steps=60):
    """The grey box plus a network correction, fitted together on Est from the grey box's
    optimum ``start``."""
    from identification import hybrid

    return hybrid.fit_model(hybrid_predict, SPACE, jnp.asarray(y)[:, None],
                            {"u": jnp.asarray(u)}, n_in=2, n_out=2, start=start,
                            steps=steps, tol=1e-10, **HYBRID)


def hybrid_validation(res, u, y, steps=50):
    """The hybrid's free run on another record: x2(0) = y(0), x1(0) by least squares with
    the model frozen (as ``fit_initial_level``); returns (series, x1_0)."""
    net = res.hybrid["net"]
    corr = hybrid_correction(lambda f: net.apply(res.extra, f))
    p = res.params
    start = p._replace(x1_0=steady_state_level(p, y[0]), x2_0=float(y[0]))
    sp = parameters.space(start, ["x1_0"])
    u, y = jnp.asarray(u), jnp.asarray(y)
    fit = core.fit(lambda q: simulate(q, u, correction=corr) - y, sp, base=start,
                   method="lm", steps=steps, tol=1e-10)
    return np.asarray(simulate(fit.params, u, correction=corr)), float(fit.params.x1_0)


# --- fitting ---------------------------------------------------------------------------

def load(path=DATA):
    """dict of the csv's columns uEst, uVal, yEst, yVal (V)."""
    d = np.genfromtxt(path, delimiter=",", names=True)  # the trailing comma: a blank column
    return {k: np.asarray(d[k], dtype=float) for k in ("uEst", "uVal", "yEst", "yVal")}


def finite(v):
    """JSON has no inf: an undetermined standard error becomes null."""
    return float(v) if math.isfinite(v) else None


def rms(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def free_run_error(p, data):
    """The output error: the free-run simulation minus the measured level (V)."""
    return simulate(p, data["u"]) - data["y"]


SPACE = parameters.space(START, PHYSICAL + ("x1_0", "x2_0"), transforms=TRANSFORMS,
                         bounds=BOUNDS)


def fit_output_error(u, y, start=START, steps=100):
    """LM on the free-run simulation error over the physical constants and both initial
    levels (x2(0) starts at the measured y(0)). The data go in as ``data=``, so every start
    and record reuses one compiled problem."""
    start = start._replace(x2_0=float(y[0]))
    return core.fit(free_run_error, SPACE, start=start,
                    data={"u": jnp.asarray(u), "y": jnp.asarray(y)}, method="lm",
                    steps=steps, tol=1e-10)


def fit_estimation(u, y, steps=100, rims=RIM_STARTS):
    """``fit_output_error`` from each upper-rim start in ``rims``; the lowest loss and all
    the fits. The overflow has two nearly equal local minima (module docstring)."""
    fits = [fit_output_error(u, y, START._replace(x1max=r), steps) for r in rims]
    return min(fits, key=lambda f: f.loss), fits


def fit_initial_level(p, u, y, steps=50):
    """x1(0) of another record by least squares on its free-run error, the model frozen
    and x2(0) = y(0) (the sensor reads it)."""
    start = p._replace(x1_0=steady_state_level(p, y[0]), x2_0=float(y[0]))
    sp = parameters.space(start, ["x1_0"])
    u, y = jnp.asarray(u), jnp.asarray(y)
    return core.fit(lambda q: simulate(q, u) - y, sp, base=start, method="lm", steps=steps,
                    tol=1e-10)


def steady_state_level(p, y0):
    """x1 that keeps the lower tank still at level y0: k1 sqrt(x1) = k2 sqrt(y0)."""
    return float(min((p.k2 / p.k1) ** 2 * y0, p.x1max))


def worked_example(path=DATA, steps=100, with_hybrid=False):
    """The fit on Est and the free-run validation on Val; a JSON-ready dict and the
    series for a plot. ``with_hybrid``: also the grey box plus a learned residual
    (``fit_hybrid``), under ``"hybrid"``."""
    d = load(path)
    t0 = time.perf_counter()
    est, starts = fit_estimation(d["uEst"], d["yEst"], steps=steps)
    p = est.params
    val = fit_initial_level(p, d["uVal"], d["yVal"])
    pv = val.params
    p_ss = pv._replace(x1_0=steady_state_level(p, d["yVal"][0]))
    series = {"est": np.asarray(simulate(p, d["uEst"])),
              "val": np.asarray(simulate(pv, d["uVal"])),
              "val_steady": np.asarray(simulate(p_ss, d["uVal"]))}
    out = {
        "validation_rms_v": rms(series["val"], d["yVal"]),
        "estimation_rms_v": rms(series["est"], d["yEst"]),
        "validation_rms_steady_state_x0_v": rms(series["val_steady"], d["yVal"]),
        "validation_x0": {"x1_0": float(pv.x1_0), "x2_0": float(pv.x2_0),
                          "x1_0_steady_state": float(p_ss.x1_0),
                          "x1_0_std_err": finite(val.std_err["x1_0"])},
        "published_rms_v": PUBLISHED_RMS_V,
        "params": est.values,
        "std_err": {k: finite(v) for k, v in est.std_err.items()},
        "std_err_robust": {k: finite(v) for k, v in est.std_err_robust.items()},
        "whiteness": est.whiteness,
        "whiteness_p": est.whiteness["p_value"],
        "status": est.status,
        "message": est.message,
        "method": est.method,
        "iterations": est.iterations,
        "loss": est.loss,
        "starts": [{"x1max_start": r, "loss": f.loss, "iterations": f.iterations,
                    "x1max": f.values["x1max"], "frac": f.values["frac"]}
                   for r, f in zip(RIM_STARTS, starts)],
        "condition": finite(est.identifiability["condition"]),
        "unidentifiable": est.identifiability["unidentifiable"],
        "model": "x1' = kp softplus(u(t-tau) - u0) - k1 sqrt(x1); x2' = k1 sqrt(x1) - "
                 "k2 sqrt(x2); x1 <= x1max (frac of the spill into tank 2); x2 <= x2max; "
                 "y = min(x2, 10 V)",
        "substeps": SUBSTEPS,
        "wall_s": time.perf_counter() - t0,
    }
    if with_hybrid:
        hy = fit_hybrid(d["uEst"], d["yEst"], est.params)
        val_h, x1_0 = hybrid_validation(hy, d["uVal"], d["yVal"])
        est_h = np.asarray(hybrid_predict(hy.params, lambda f: hy.hybrid["net"].apply(
            hy.extra, f), {"u": jnp.asarray(d["uEst"])}))[:, 0]
        # the hybrid's constants with the network off, on Val from the same x1(0)
        phys = np.asarray(simulate(hy.params._replace(x1_0=x1_0, x2_0=float(d["yVal"][0])),
                                   d["uVal"]))
        series["val_hybrid"] = val_h
        out["hybrid"] = {
            "validation_rms_v": rms(val_h, d["yVal"]),
            "estimation_rms_v": rms(est_h, d["yEst"]),
            "validation_rms_physics_alone_v": rms(phys, d["yVal"]),
            "params": hy.values, "status": hy.status, "iterations": hy.iterations,
            "std_err": {k: finite(v) for k, v in hy.std_err.items()},
            "std_err_robust": {k: finite(v) for k, v in hy.std_err_robust.items()},
            "whiteness_p": hy.whiteness["p_value"],
            **{k: hy.hybrid[k] for k in ("hidden", "reg", "weights")}}
    return out, d, series


def plot(path, d, series):
    """Measured vs simulated on Est and Val (matplotlib's Figure, no pyplot)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 6), layout="constrained")
    t = TS * np.arange(len(d["yEst"]))
    for ax, k, title in zip(fig.subplots(2, 1, sharex=True), ("Est", "Val"),
                            ("estimation", "validation (free run)")):
        sim = series[k.lower()]
        ax.plot(t, d["y" + k], "k", lw=1, label="measured y")
        ax.plot(t, sim, "C3", lw=1, label=f"grey box, RMS {rms(sim, d['y' + k]):.3f} V")
        ax.plot(t, d["u" + k], "C0", lw=0.6, alpha=0.5, label="pump u")
        ax.set_title(title)
        ax.set_ylabel("V")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("t (s)")
    fig.savefig(path, dpi=120)


def table(out):
    lines = ["Cascaded tanks, grey box, output-error fit on Est "
             f"({out['method']}, {out['iterations']} iterations, loss {out['loss']:.4g})",
             f"  {'parameter':<8} {'value':>11} {'std err':>10}"]
    for k, v in out["params"].items():
        s = out["std_err"][k]
        lines.append(f"  {k:<8} {v:>11.5g} {('-' if s is None else f'{s:.2g}'):>10}")
    vx = out["validation_x0"]
    lines += ["free-run RMS error (V):",
              f"  estimation                         {out['estimation_rms_v']:.3f}",
              f"  validation, x1(0) least squares    {out['validation_rms_v']:.3f}"
              f"   (x1(0) = {vx['x1_0']:.2f} V, x2(0) = y(0) = {vx['x2_0']:.2f} V)",
              f"  validation, x1(0) steady state     "
              f"{out['validation_rms_steady_state_x0_v']:.3f}"
              f"   (x1(0) = {vx['x1_0_steady_state']:.2f} V)",
              "  published (validation): " + ", ".join(
                  f"{k} {v:.3f}" for k, v in out["published_rms_v"].items())]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--plot", metavar="FILE.png", help="save measured vs simulated")
    ap.add_argument("--steps", type=int, default=100, help="LM iterations at most")
    ap.add_argument("--data", default=DATA, help="the benchmark's csv")
    ap.add_argument("--hybrid", action="store_true",
                    help="also fit the grey box plus a learned residual (identification.hybrid)")
    args = ap.parse_args(argv)
    out, d, series = worked_example(args.data, steps=args.steps, with_hybrid=args.hybrid)
    if args.plot:
        plot(args.plot, d, series)
    if args.json:
        json.dump(out, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(table(out))
    return out


if __name__ == "__main__":
    main()
