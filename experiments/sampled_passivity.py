"""Passivity of the three 1 kHz sampled laws as the thesis ran them, each output held over
the sample without a passivation (``Controller(passivation=None)``; the passive
implementations are measured by ``experiments.passive_sampled``), over the 30 s digging
task (the thesis's theorems are continuous-time): the verdict of ``hydrojax.passivity`` for rho in
{1, 6, 12, 18, 24}, and, where sampling breaks passivity, the deficit against rho and the
sample rate.

The deficit is the energy the loop creates beyond its supply, with the storage and supply
the verdicts use (``passivity.ledger.record``: the flywheel's and the teleoperator's energy
against (3.25) for the kinematic law, the locked-system storage (5.23)/(5.36) plus the
coordination storage (5.25) against (5.10) for the locked laws),
``D = max_t [W(t) - W(0) - int_0^t s]`` (J; <= 0 for a passive loop): it is measured over one
digging cycle (6 s) at 1, 2, 4 and 10 kHz with the same 100 us RK4 step, so the rate that
restores passivity can be read off. The physical energy (``teleop.storage`` against
(3.25)) is given beside it. The verdicts are given at three horizons, one cycle (6 s, the
default of ``hydrojax verify``), 15 s and 30 s (five cycles), so a reader sees whether the
verdict has stopped changing by the default horizon.

Writes experiments/out/sampled_passivity.json. Run: ``python -m experiments.sampled_passivity``.
"""


import jax
import jax.numpy as jnp
import numpy as np

from experiments._common import OUT, log, write_json
from hydrojax import teleop
from hydrojax.numerics import paths
from hydrojax.passivity import verify

RHOS = (1.0, 6.0, 12.0, 18.0, 24.0)
KINDS = ("kinematic", "locked4", "locked2")
HORIZONS_S = (6.0, 15.0, 30.0)
RATES_HZ = (1000.0, 2000.0, 4000.0, 10000.0)
CYCLE_S = 6.0


def deficit(kind, rhos, rate_hz, duration=CYCLE_S):
    """Max over t of the energy created beyond the supply (J), per rho, at ``rate_hz``:
    ``(design storage's, physical energy's)``, None where the run is not finite."""
    ctrl = teleop.Controller(kind=kind, passivation=None)
    base = teleop.make_setup(ctrl)
    dt = 1.0 / rate_hz
    substeps = max(1, int(round(10 * 1000.0 / rate_hz)))  # the same RK4 step, 100 us

    def one(rho):
        s = paths.put(base, "gains.rho", rho)
        tr, rec, _ = verify.member(ctrl, s, duration, substeps=substeps, dt=dt)
        design = jnp.max(rec.storage - rec.storage[0] - rec.supply)
        sig = teleop.signals(tr, s)
        physical = jnp.max(sig["W"] - sig["W"][0] - sig["supply_integral"])
        return design, physical, tr.finite

    d, ph, fin = jax.jit(jax.vmap(one))(jnp.asarray(rhos, dtype=float))
    pick = lambda a: [float(v) if f else None for v, f in zip(np.asarray(a), np.asarray(fin))]  # noqa: E731
    return pick(d), pick(ph)


def verdicts(kind, rhos, horizon, finite):
    """Verdicts at the rho whose 1 kHz run stays finite; the others are reported as
    ``diverges`` (the closed loop is unstable there: no verdict to give)."""
    ctrl = teleop.Controller(kind=kind, passivation=None)
    keep = [r for r, f in zip(rhos, finite) if f]
    out = {r: {"rho": r, "verdict": "diverges", "margin": None} for r in rhos}
    if keep:
        try:
            vs, rows = verify.closed_loop(ctrl, teleop.make_setup(ctrl), keep, horizon)
            out.update({r: dict(row, verdict=v.verdict, margin=v.margin)
                        for r, v, row in zip(keep, vs, rows)})
        except ValueError as e:  # a member that diverges later than the 1 kHz check ran
            log(f"sampled_passivity: {kind}, {horizon:g} s: {e}")
            out.update({r: {"rho": r, "verdict": "diverges", "margin": None} for r in keep})
    return [out[r] for r in rhos]


def main(out_dir=OUT, kinds=KINDS, rhos=RHOS, horizons=HORIZONS_S, rates=RATES_HZ):
    result = {"horizons_s": list(horizons), "rho": list(rhos), "rates_hz": list(rates),
              "cycle_s": CYCLE_S, "controllers": {}}
    for kind in kinds:
        entry = {"verdicts": {}, "deficit_J": {}, "physical_deficit_J": {}}
        for r in rates:
            log(f"sampled_passivity: {kind}, deficit at {r:g} Hz ...")
            entry["deficit_J"][f"{r:g}"], entry["physical_deficit_J"][f"{r:g}"] = deficit(
                kind, rhos, r)
        finite = [d is not None for d in entry["deficit_J"][f"{rates[0]:g}"]]
        for h in horizons:
            log(f"sampled_passivity: {kind}, verdicts over {h:g} s ...")
            entry["verdicts"][f"{h:g}"] = verdicts(kind, rhos, h, finite)
        result["controllers"][kind] = entry
    write_json("sampled_passivity", result, out_dir)
    return result


if __name__ == "__main__":
    main()
