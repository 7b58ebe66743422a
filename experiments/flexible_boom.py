"""Does a flexible boom reproduce the thesis's ranking of the locked laws? (docs/teleoperation.md,
finding 3: the 4th-order law's coordination error a decade above the 2nd-order's, 0.1 in
against 0.01 in on the rig.)

One flexible mode of the locked boom (``hydrojax.plant.models.boom``) at frequencies from
3 Hz to 60 Hz (damping 5 % of critical; the locked cylinder's oil column puts it at
``boom.oil_column``'s 15 Hz), both locked laws at 1 kHz, imperfect model, rho = 12, one
digging cycle, with ideal sensors and with the thesis rig's; beside the rigid boom.

Writes experiments/out/flexible_boom.{json,png}. Run: ``python -m experiments.flexible_boom``.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from experiments._common import OUT, log, write_json
from hydrojax import teleop
from hydrojax.io.units import INCH
from hydrojax.plant import rig
from hydrojax.plant.models import boom
from hydrojax.plant.params import default_params

DURATION = 6.0
FREQUENCIES_HZ = (3.0, 5.0, 8.0, 12.0, 20.0, 30.0, 60.0)
ZETA = boom.ZETA
KINDS = ("locked4", "locked2")
THESIS_IN = {"locked4": 0.1, "locked2": 0.01}


def _errors(kind, modes, sensors, duration):
    """Max |E| (in) per link of ``kind`` on each boom mode (None: rigid), one vmapped run."""
    ctrl = teleop.Controller(kind=kind, model="imperfect", passivation=None)
    p = default_params()
    setups = [teleop.make_setup(ctrl, params=dataclasses.replace(p, boom=m), rho=12.0,
                                rig=sensors) for m in modes]
    stack = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *setups)

    def one(s):
        tr = teleop.simulate(ctrl, s, duration)
        E = jnp.max(jnp.abs(teleop.coordination_error(tr, s)), axis=0) / INCH
        eta = (jnp.zeros(()) if tr.y.boom is None
               else jnp.max(jnp.abs(tr.y.boom[:, 0] - tr.y.boom[0, 0])))
        return E, eta, tr.finite

    return jax.device_get(jax.jit(jax.vmap(one))(stack))


def main(out_dir=OUT, duration=DURATION, frequencies=FREQUENCIES_HZ):
    p = default_params()
    oil = boom.oil_column(p)
    modes = [boom.mode_at(p, f, ZETA) for f in frequencies]
    result = {"duration_s": duration, "rho": 12.0, "model": "imperfect", "zeta": ZETA,
              "thesis_in": THESIS_IN, "inertia_kg_m2": boom.inertia(p),
              "oil_column": {"stiffness_Nm_per_rad": float(oil.stiffness),
                             "frequency_hz": boom.frequency(p, oil)},
              "frequencies_hz": list(frequencies), "sensors": {}}
    for sensors_name, sensors in (("ideal", None), ("rig", rig.thesis_rig())):
        rows = {}
        for kind in KINDS:
            log(f"flexible_boom: {kind}, {sensors_name} sensors, rigid and "
                f"{len(modes)} modes ...")
            rigid = _errors(kind, [None], sensors, duration)
            flex = _errors(kind, modes, sensors, duration)
            rows[kind] = {"rigid_in": np.max(rigid[0][0]).item(),
                          "flexible_in": np.max(flex[0], axis=1).tolist(),
                          "boom_swing_mrad": (1e3 * flex[1]).tolist(),
                          "finite": [bool(v) for v in flex[2]]}
        ratio = (np.asarray(rows["locked4"]["flexible_in"])
                 / np.asarray(rows["locked2"]["flexible_in"]))
        rows["ratio_4th_over_2nd"] = ratio.tolist()
        rows["ratio_rigid"] = rows["locked4"]["rigid_in"] / rows["locked2"]["rigid_in"]
        result["sensors"][sensors_name] = rows
    result["figure"] = _plot(result, out_dir)
    write_json("flexible_boom", result, out_dir)
    return result


def _plot(result, out_dir):
    import os

    import matplotlib.pyplot as plt

    f = result["frequencies_hz"]
    fig, ax = plt.subplots(figsize=(8.4, 4.0))
    for name, style in (("ideal", "-"), ("rig", "--")):
        rows = result["sensors"][name]
        for kind, color in (("locked4", "C0"), ("locked2", "C1")):
            ax.loglog(f, rows[kind]["flexible_in"], style, color=color, marker="o",
                      label=f"{kind}, {name} sensors")
            ax.axhline(rows[kind]["rigid_in"], color=color, ls=style, lw=0.6, alpha=0.5)
    for kind, color in (("locked4", "C0"), ("locked2", "C1")):
        ax.axhline(result["thesis_in"][kind], color=color, ls=":", lw=1.5,
                   label=f"{kind}, thesis (rig)")
    ax.axvline(result["oil_column"]["frequency_hz"], color="0.5", ls="-.", lw=0.8,
               label="oil-column estimate")
    ax.set_xticks(f, [f"{v:g}" for v in f])
    ax.minorticks_off()
    ax.set_xlabel("boom mode frequency (Hz)")
    ax.set_ylabel("max |E| (in)")
    ax.set_title("Locked laws on a flexible boom (thin lines: rigid boom)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    path = os.path.join(out_dir, "flexible_boom.png")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return os.path.basename(path)


if __name__ == "__main__":
    main()
