"""A user's own model, fitted by multiple shooting: a 1-DOF positioning stage.

The model is not part of hydrojax. A carriage of mass M on a guide with viscous friction
c, Coulomb friction Fc and a force offset F0 (the drive's bias: either sign, nominal 0),
driven by a measured force F:

    M x'' = F − c x' − Fc·tanh(x'/v_s) − F0,     v_s = 1 mm/s (a smooth sign, so the
                                                   vector field has derivatives)

The "log" is simulated here, with its truth known: 20 s at 100 Hz of a random force
(a held PRBS-like sequence of levels, so the stage reverses often and the friction is
seen), position measured with 5 µm noise, velocity not measured. The simulated rig has
what the model lacks, as a real one would: a Stribeck peak in its friction (1.5 N above
Coulomb, 5 mm/s wide), so the fit is of an imperfect model. The first 14 s estimate, the
last 6 s validate (free run from the fitted model, started from the state the estimation
record ends in). The stage is an integrator (no spring), so a free run over seconds drifts
with any force error; the validation is therefore the held-out record's 0.5 s-ahead
simulations, each from the measured position and a central-difference velocity, beside the
same simulations of the true rig from the same starts (their floor: the start velocity's
noise).

Multiple shooting (``identification.shooting.fit``): 0.5 s segments, each started from the
measured position and a central-difference velocity plus a fitted correction, continuity
enforced to 1e-8 of the state scale by penalty continuation. The script also fits with a
fixed continuity weight (``--penalty``, default 1) and prints how far those estimates are
from the enforced ones: the trade-off docs/identification.md quotes. With continuity
enforced the segments join into one trajectory whose only free start is the first
segment's, and the imperfect model pulls that start far from the measured state (reported
as ``start_moved``, in state scales, with a warning).

``--halves`` also fits the log's two 10 s halves apart (continuity enforced) and prints how
many standard errors (robust and white) their estimates differ by.

Run: ``python examples/positioning_stage.py [--json] [--penalty W] [--halves]``.
"""

import argparse
import json
import time
import typing

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import RK4
from identification import parameters, shooting

DT, SUBSTEPS = 0.01, 4
V_S = 1e-3  # m/s: the smooth Coulomb sign's velocity scale
NOISE = 5e-6  # m: the position sensor's noise
STRIBECK = (1.5, 5e-3)  # N above Coulomb, m/s: the rig's friction peak, not in the model


class Stage(typing.NamedTuple):
    """The user's parameters: SI units."""

    M: float  # kg
    c: float  # N s/m
    Fc: float  # N
    F0: float  # N, the force offset (either sign)


TRUTH = Stage(M=4.0, c=12.0, Fc=3.0, F0=-0.8)
NOMINAL = Stage(M=3.0, c=8.0, Fc=2.0, F0=0.0)  # a rough guess: 25-100 % off, offset 0


def field(t, s, F, p):
    """The stage's state s = (x, x'): its equation of motion."""
    x, v = s
    return jnp.stack([v, (F - p.c * v - p.Fc * jnp.tanh(v / V_S) - p.F0) / p.M])


def rig_field(t, s, F, p):
    """The simulated rig: the model plus the Stribeck peak it does not have."""
    peak = STRIBECK[0] * jnp.exp(-(s[1] / STRIBECK[1]) ** 2) * jnp.tanh(s[1] / V_S)
    return field(t, s, F, p) - jnp.stack([0.0, peak / p.M])


def output(s, p):
    return s[:1]  # the position only


def simulate(p, s0, F, f=field):
    return integrate.simulate(f, jnp.asarray(s0, dtype=float), p, jnp.asarray(F), dt=DT,
                              solver=RK4(SUBSTEPS)).y


def make_log(seed=0, seconds=20.0):
    """A force of random levels held for 0.1-0.5 s (N), and the noisy positions (m)."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / DT))
    F, k = np.empty(n), 0
    while k < n:
        hold = rng.integers(10, 50)
        F[k:k + hold] = rng.uniform(-10.0, 10.0)
        k += hold
    x = np.asarray(simulate(TRUTH, [0.0, 0.0], F, rig_field))
    return F, x[:-1, 0] + rng.normal(0.0, NOISE, n), x[:-1]


def velocity(y):
    """The stage's velocity from its positions: a central difference. (A wider smoother,
    ``identification.filters.savgol``, is biased here: the force steps make the
    acceleration jump, and a 0.1 s window triples the error.)"""
    return np.gradient(y, DT)


def fit(F, y, continuity="enforce", segment=0.5):
    v = velocity(y)  # the segment starts' velocity guesses
    space = parameters.space(NOMINAL, ["M", "c", "Fc", "F0"])
    return shooting.fit(field, space, F, y[:, None], output, segment=int(round(segment / DT)),
                        x0=np.stack([y, v], axis=1), dt=DT, substeps=SUBSTEPS, noise=NOISE,
                        state_scale=np.array([1e-4, 1e-2]), continuity=continuity,
                        steps=60)


def validate(p, F, y, horizon=0.5):
    """RMS error (m) of the model's ``horizon``-ahead simulations over a held-out record,
    each from the measured position and its central-difference velocity, and the same for
    the true rig from the same starts."""
    L = int(round(horizon / DT))
    v = velocity(y)
    err = {"model": [], "rig": []}
    for k in range(0, len(y) - L + 1, L):
        s0 = [y[k], v[k]]
        for name, pp, f in (("model", p, field), ("rig", TRUTH, rig_field)):
            x = np.asarray(simulate(pp, s0, F[k:k + L], f))[:-1, 0]
            err[name].append(x - y[k:k + L])
    return tuple(float(np.sqrt(np.mean(np.concatenate(err[n]) ** 2))) for n in ("model", "rig"))


def halves(F, y):
    """The two halves of a log fitted apart: per parameter, their difference in units of
    the combined robust and white standard errors."""
    n = len(y) // 2
    a, b = fit(F[:n], y[:n]), fit(F[n:2 * n], y[n:2 * n])
    z = lambda se: {k: (a.values[k] - b.values[k]) / np.hypot(getattr(a, se)[k],  # noqa: E731
                                                              getattr(b, se)[k])
                    for k in a.values}
    return {"first": a.values, "second": b.values, "diff_in_robust_se": z("std_err_robust"),
            "diff_in_white_se": z("std_err")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--penalty", type=float, default=1.0, metavar="W",
                    help="the fixed continuity weight of the comparison fit (default 1)")
    ap.add_argument("--halves", action="store_true",
                    help="also fit the two 10 s halves of the log apart and compare them")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    F, y, _ = make_log()
    n_est = int(round(14.0 / DT))
    t0 = time.perf_counter()
    res = fit(F[:n_est], y[:n_est])
    wall = time.perf_counter() - t0
    fixed = fit(F[:n_est], y[:n_est], continuity=args.penalty)
    rms_val, rms_floor = validate(res.params, F[n_est:], y[n_est:])
    truth = TRUTH._asdict()
    rel_error = lambda values: {k: abs(v - truth[k]) / abs(truth[k])  # noqa: E731
                                for k, v in values.items()}
    out = {"model": "1-DOF stage: M x'' = F - c x' - Fc tanh(x'/v_s) - F0",
           "route": "multiple shooting, continuity enforced",
           "params": res.values, "truth": truth,
           "rel_error": rel_error(res.values),
           "std_err": res.std_err, "std_err_robust": res.std_err_robust,
           "whiteness_p": res.whiteness["p_value"], "status": res.status,
           "message": res.message, "shooting": {k: v for k, v in res.shooting.items()
                                                if k != "starts"},
           "validation_rms_um": rms_val * 1e6, "validation_rms_true_rig_um": rms_floor * 1e6,
           "sensor_noise_um": NOISE * 1e6,
           "penalty": {"weight": args.penalty, "params": fixed.values,
                       "rel_error": rel_error(fixed.values),
                       "max_defect": fixed.shooting["max_defect"],
                       "start_moved": fixed.shooting["start_moved"],
                       "validation_rms_um": validate(fixed.params, F[n_est:],
                                                     y[n_est:])[0] * 1e6,
                       "rel_change_vs_enforced": {
                           k: abs(fixed.values[k] - v) / abs(v)
                           for k, v in res.values.items()}},
           "wall_s": wall, "iterations": res.iterations,
           **({"halves": halves(F, y)} if args.halves else {})}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['model']}\nfitted by {out['route']} ({res.status}: {res.message}), "
          f"{res.shooting['segments']} segments, weights {res.shooting['weights']}")
    for k, v in res.values.items():
        print(f"  {k:3s} {v:10.5g}  ± {res.std_err_robust[k]:.2g} (robust)  truth "
              f"{truth[k]:g}  penalty w={args.penalty:g}: {fixed.values[k]:.5g}")
    print("start moved from x0 by up to (state scales, per state): "
          f"{[round(m, 1) for m in res.shooting['start_moved']]} (segments "
          f"{res.shooting['start_moved_segment']}); penalty: "
          f"{[round(m, 1) for m in fixed.shooting['start_moved']]}")
    print(f"validation (last 6 s, 0.5 s ahead): RMS {out['validation_rms_um']:.2f} µm; the "
          f"true rig's {out['validation_rms_true_rig_um']:.2f} µm (sensor noise "
          f"{out['sensor_noise_um']:.1f} µm); fit {wall:.1f} s")
    if args.halves:
        for k in res.values:
            h = out["halves"]
            print(f"  halves: {k:3s} {h['first'][k]:.5g} vs {h['second'][k]:.5g}: "
                  f"{h['diff_in_robust_se'][k]:+.1f} robust, {h['diff_in_white_se'][k]:+.1f} "
                  "white standard errors apart")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
