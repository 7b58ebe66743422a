"""The price of a passive sampled implementation (``hydrojax.controllers.passivation``):
each implementation of the 2nd- and 4th-order locked laws beside the thesis's plain hold
and the continuous-time law, on the digging task, for the perfect and the imperfect model,
ideal and rig sensors, rho in {1, 6, 12, 18, 24}, at 1 and 2 kHz.

Per run (one digging cycle, the same 100 us RK4 step at both rates):

* ``deficit_J``: ``max_t [H(t) - H(0) - int_0^t s]`` with the verdicts' design storage
  H = W_locked + V and supply (5.10) (``passivity.ledger.record``); <= 0: passive;
* ``max_E_in``: the largest coordination error |alpha q - x| (in);
* ``locked_range_Nm``: the larger link's range of the locked-system force rho Tq - alpha Fe;
* ``transparency``: how much the implementation changes what the operator feels, the RMS
  of its operator torque Tq minus the continuous-time law's (same model and sensors; the
  ideal sensors' continuous run for the rig) over the latter's RMS;
* ``pc_active``: the fraction of samples at which the passivity controller acted (the
  observer's tank below its reserve), for the observer-based implementations.

Writes experiments/out/passive_sampled.json and passive_sampled.png (deficit and
coordination error against rho, per implementation and rate). Run:
``python -m experiments.passive_sampled``.
"""

import jax
import jax.numpy as jnp
import numpy as np

from experiments._common import OUT, log, write_json
from hydrojax import teleop
from hydrojax.controllers import passivation
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler, paths
from hydrojax.passivity import ledger
from hydrojax.plant import rig as rig_

RHOS = (1.0, 6.0, 12.0, 18.0, 24.0)
KINDS = ("locked2", "locked4")
IMPLEMENTATIONS = ("plain", "midpoint", "observer", "tank")
RATES_HZ = (1000.0, 2000.0)
CYCLE_S = 6.0


def _controller(kind, model, impl):
    if impl == "continuous":
        return teleop.Controller(kind=kind, model=model, sampled=False)
    return teleop.Controller(kind=kind, model=model,
                             passivation=None if impl == "plain" else impl)


def runs(kind, model, impl, sensors, rate_hz, rhos=RHOS, duration=CYCLE_S):
    """Per rho: the metrics of the module docstring (without ``transparency``) and the
    operator torque Tq per sample (for it); None where a run is not finite."""
    ctrl = _controller(kind, model, impl)
    base = teleop.make_setup(ctrl, rig=rig_.thesis_rig() if sensors == "rig" else None)
    dt = 1.0 / rate_hz
    substeps = max(1, int(round(10 * 1000.0 / rate_hz)))

    def one(rho):
        s = paths.put(base, "gains.rho", rho)
        tr = teleop.simulate(ctrl, s, duration, dt=dt, solver=teleop.solvers.RK4(substeps))
        rec = ledger.record(tr, ctrl, s)
        sig = teleop.signals(tr, s)
        lf = sig["locked_force"]
        out = {"deficit_J": jnp.max(rec.storage - rec.storage[0] - rec.supply),
               "max_E_in": jnp.max(jnp.abs(sig["E"])) / INCH,
               "locked_range_Nm": jnp.max(jnp.max(lf, 0) - jnp.min(lf, 0)),
               "pc_active": (jnp.mean(tr.log["tank"] < tr.log["reserve"])
                             if tr.log is not None else jnp.nan),
               "finite": tr.finite}
        # Tq at the 1 kHz instants, whatever the rate, so that runs compare sample by sample
        every = int(round(1e-3 / dt))
        return out, sig["Tq"][::every]

    out, Tq = compiler.jit(jax.vmap(one))(jnp.asarray(rhos, dtype=float))
    out, Tq = jax.device_get((out, Tq))
    rows = []
    for i, rho in enumerate(rhos):
        ok = bool(out["finite"][i])
        row = {"rho": rho, "finite": ok}
        for k in ("deficit_J", "max_E_in", "locked_range_Nm", "pc_active"):
            v = float(out[k][i])
            row[k] = v if ok and np.isfinite(v) else None
        rows.append((row, Tq[i] if ok else None))
    return rows


def main(out_dir=OUT, kinds=KINDS, rhos=RHOS, rates=RATES_HZ, duration=CYCLE_S,
         merge=False):
    """Measure ``kinds`` and write the JSON and the figure; ``merge``: keep the other laws
    of an existing JSON measured with the same settings (one law per call)."""
    import json
    import os

    result = {"rho": list(rhos), "rates_hz": list(rates), "horizon_s": duration,
              "reserve_J": passivation.RESERVE, "laws": {}}
    path = os.path.join(out_dir, "passive_sampled.json")
    if merge and os.path.exists(path):
        with open(path) as f:
            old = json.load(f)
        if {k: old.get(k) for k in ("rho", "rates_hz", "horizon_s")} == {
                k: result[k] for k in ("rho", "rates_hz", "horizon_s")}:
            result["laws"] = old["laws"]
    for kind in kinds:
        table = {}
        for model in ("perfect", "imperfect"):
            log(f"passive_sampled: {kind}, {model}, continuous ...")
            ref = runs(kind, model, "continuous", "ideal", 1000.0, rhos, duration)
            table[f"{model}/ideal/continuous"] = [r for r, _ in ref]
            for sensors in ("ideal", "rig"):
                for rate in rates:
                    for impl in IMPLEMENTATIONS:
                        key = f"{model}/{sensors}/{impl}/{rate:g}"
                        log(f"passive_sampled: {kind}, {key} ...")
                        rows = []
                        for (row, Tq), (_, Tq0) in zip(
                                runs(kind, model, impl, sensors, rate, rhos, duration), ref):
                            if Tq is not None and Tq0 is not None:
                                row["transparency"] = float(np.sqrt(np.mean((Tq - Tq0)**2))
                                                            / np.sqrt(np.mean(Tq0**2)))
                            rows.append(row)
                        table[key] = rows
        result["laws"][kind] = table
        write_json("passive_sampled", result, out_dir)
    _figure(result, out_dir)
    return result


def _figure(result, out_dir):
    """Deficit and coordination error against rho, per implementation and rate (perfect
    model, ideal sensors), one column per law."""
    import os

    import matplotlib.pyplot as plt

    from hydrojax.io import atomic

    kinds = list(result["laws"])
    fig, axes = plt.subplots(2, len(kinds), figsize=(5 * len(kinds), 6), squeeze=False)
    for j, kind in enumerate(kinds):
        table = result["laws"][kind]
        for impl in IMPLEMENTATIONS:
            for rate, style in zip(result["rates_hz"], ("-", "--")):
                rows = table[f"perfect/ideal/{impl}/{rate:g}"]
                rho = [r["rho"] for r in rows if r["finite"]]
                d = [r["deficit_J"] for r in rows if r["finite"]]
                e = [r["max_E_in"] for r in rows if r["finite"]]
                lab = f"{impl}, {rate / 1000:g} kHz"
                axes[0, j].plot(rho, d, style, marker="o", label=lab)
                axes[1, j].plot(rho, e, style, marker="o", label=lab)
        axes[0, j].axhline(0.0, color="k", lw=0.8)
        axes[0, j].set_title(f"{kind}: design storage's deficit (J; <= 0 passive)")
        axes[1, j].set_title(f"{kind}: max coordination error (in)")
        axes[1, j].set_yscale("log")
        for ax in axes[:, j]:
            ax.set_xlabel("rho")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    path = os.path.join(out_dir, "passive_sampled.png")
    atomic.savefig(fig, path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    main()


def markdown(result, kind):
    """The docs' table for ``kind`` from ``main``'s result: one row per model, sensors,
    implementation and rate."""
    rhos = result["rho"]
    i12 = rhos.index(12.0) if 12.0 in rhos else 0
    head = ("| model | sensors | implementation | rate | deficit (mJ), ρ = "
            + " / ".join(f"{r:g}" for r in rhos)
            + " | max \\|E\\| (in), worst ρ | locked range (N·m), ρ = 12 | transparency, "
              "ρ = 12 | PC active, ρ = 12 |")
    lines = [head, "| " + " | ".join(["---"] * 9) + " |"]

    def f(v, fmt):
        return "—" if v is None else format(v, fmt)

    for key, rows in result["laws"][kind].items():
        parts = key.split("/")
        model, sensors, impl = parts[:3]
        rate = f"{float(parts[3]) / 1000:g} kHz" if len(parts) > 3 else "—"
        if any(not r["finite"] for r in rows):
            dtxt = " / ".join("diverges" if not r["finite"] else f(1e3 * r["deficit_J"], ".2g")
                              for r in rows)
        else:
            dtxt = " / ".join(f(None if r["deficit_J"] is None else 1e3 * r["deficit_J"],
                                ".2g") for r in rows)
        E = [r["max_E_in"] for r in rows if r["max_E_in"] is not None]
        r12 = rows[i12]
        pc = r12.get("pc_active")
        lines.append(f"| {model} | {sensors} | {impl} | {rate} | {dtxt} | "
                     f"{f(max(E) if E else None, '.2g')} | {f(r12['locked_range_Nm'], '.3g')} | "
                     f"{f(r12.get('transparency'), '.2g')} | "
                     f"{'—' if pc is None else format(pc, '.1%')} |")
    return "\n".join(lines)
