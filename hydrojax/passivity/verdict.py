"""Verdicts on the dissipation inequality ``W(t) − W(0) ≤ ∫₀ᵗ s dτ`` of a simulated run,
with an error budget measured, not assumed.

``assess(run, ...)`` calls ``run(level, eps) -> Record`` at the base step (level 0) and at
the step divided by ``refine`` (level 1). With the deficit ``d(t) = ΔW(t) − ∫₀ᵗ s`` (J;
``d(0) = 0``), ``D0 = max_t d`` of the base run, the integrator's order ``p``:

* roundoff: ``n · ε_mach · E`` (n integration steps, E the run's energy scale);
* integration error of the refined run: ``max_t |d0 − d1| / (refine^p − 1)`` (Richardson);
* ``tolerance`` = their sum; ``margin = tolerance − D0`` (J, ≥ 0 when passive).

Verdicts:

* ``passive``: ``D0 ≤ tolerance`` — no deficit beyond what the measured error allows; or
  a real deficit that stops growing (its rise over the second half of the run is within
  the tolerance): passive in the sense of (2.2) with ``c² = W(0) + c``, the bounded
  transient ``c`` reported as ``transient`` (theorem 4's ``∫q̇LᵀΨ⁻ᵀz1`` is such a term) and
  ``margin = tolerance − rise``;
* ``numerical-leak``: ``D0 > tolerance`` but the Richardson-extrapolated deficit
  ``d1 + (d1 − d0)/(refine^p − 1)`` is within it (or only its growth after a physical
  transient is): the deficit is integration error, shrinking like O(Δt^p) (the observed
  order is reported); refine the step;
* ``nearly-passive`` (theorems 7, 9; (5.58)): a real deficit that grows at most like
  ``δ(ε)·t`` with ``δ`` shrinking as ``ε`` shrinks, over the family ``eps`` given
  (largest first); ``δ(ε) = max_{t ≥ t_min} d(t)/t``;
* ``violation``: a real deficit otherwise, with a replayable witness (the caller's
  ``witness`` dict plus the time and size of the worst deficit).
"""

import dataclasses
import math
from typing import Any

import numpy as np

VERDICTS = ("passive", "nearly-passive", "violation", "numerical-leak")
EPS = float(np.finfo(np.float64).eps)


@dataclasses.dataclass(frozen=True)
class Verdict:
    verdict: str
    margin: float
    deficit: float
    tolerance: float
    integration_error: float
    roundoff: float
    energy_scale: float
    extrapolated_deficit: float
    observed_order: Any = None
    transient: Any = None
    delta: Any = None
    witness: Any = None

    def to_json(self):
        return dataclasses.asdict(self)


def deficit(rec):
    """``d(t) = W(t) − W(0) − ∫₀ᵗ s`` (J) of a ``Record``."""
    W = np.asarray(rec.storage)
    return W - W[0] - np.asarray(rec.supply)


def _on(t_ref, rec):
    """The deficit of ``rec`` on the sample times ``t_ref`` (refined runs may log faster)."""
    return np.interp(t_ref, np.asarray(rec.t), deficit(rec))


def _scale(*recs):
    return max(max(float(np.max(np.abs(np.asarray(r.storage)))),
                   float(np.max(np.abs(np.asarray(r.supply))))) for r in recs)


def _rise(d, half):
    """How much the deficit grows over the second half of the run beyond its first-half
    maximum (J)."""
    return float(np.max(d[half]) - np.max(d[~half]))


def _order(a, b, refine):
    return math.log(a / b, refine) if a > 0 and b > 0 else math.inf


def growth_rate(rec):
    """``δ`` (W): the least-squares slope of the deficit over the second half of the run,
    after any initial transient — the rate in ``d(t) ≤ c + δ t``."""
    t = np.asarray(rec.t)
    half = t >= t[0] + 0.5 * (t[-1] - t[0])
    return float(np.polyfit(t[half], deficit(rec)[half], 1)[0])


def assess(run, *, steps, refine=2, order=4, eps=None, witness=None):
    """The verdict on ``run(level, eps) -> Record`` (module docstring). ``steps``: the
    number of integration steps of the base run (for the roundoff bound); ``eps``: an
    optional family of the parameter the deficit should shrink with (largest first)."""
    if not (isinstance(refine, int) and refine >= 2):
        raise ValueError(f"assess: refine: expected an integer >= 2, got {refine!r}")
    if eps is not None and len(eps) < 2:
        raise ValueError("assess: eps: expected at least two values (largest first)")
    e0 = None if eps is None else eps[0]
    r0, r1 = run(0, e0), run(1, e0)
    t = np.asarray(r0.t)
    d0, d1 = deficit(r0), _on(t, r1)
    if not (np.all(np.isfinite(d0)) and np.all(np.isfinite(d1))):
        raise ValueError("assess: the run is not finite (NaN/inf in storage or supply)")
    scale = _scale(r0, r1)
    roundoff = refine * steps * EPS * scale
    k = refine**order - 1.0
    err1 = float(np.max(np.abs(d0 - d1))) / k
    tol = err1 + roundoff
    D0, D1 = float(np.max(d0)), float(np.max(d1))
    dx = d1 + (d1 - d0) / k
    extrap = float(np.max(dx))
    common = dict(margin=tol - D0, deficit=D0, tolerance=tol, integration_error=err1,
                  roundoff=roundoff, energy_scale=scale, extrapolated_deficit=extrap)
    if D0 <= tol:
        return Verdict("passive", **common)
    if extrap <= tol:
        return Verdict("numerical-leak", observed_order=_order(D0, D1, refine), **common)
    half = t >= t[0] + 0.5 * (t[-1] - t[0])
    rise0, rise_x = _rise(d0, half), _rise(dx, half)
    if rise_x <= tol:
        if rise0 <= tol:  # a bounded, physical transient: (2.2) with c^2 = W(0) + c
            return Verdict("passive", transient=D0, **dict(common, margin=tol - rise0))
        # the transient is physical, its growth afterwards is integration error
        return Verdict("numerical-leak", transient=float(np.max(dx[~half])),
                       observed_order=_order(rise0, _rise(d1, half), refine), **common)
    delta = None
    if eps is not None:
        delta = {float(e): growth_rate(r0 if e == e0 else run(0, e)) for e in eps}
        vals = list(delta.values())
        if all(b < a for a, b in zip(vals, vals[1:])):
            return Verdict("nearly-passive", delta=delta, **common)
    i = int(np.argmax(d0))
    w = dict(witness or {}, t_worst=float(t[i]), deficit=float(d0[i]))
    return Verdict("violation", delta=delta, witness=w, **common)
