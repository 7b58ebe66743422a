"""Energy ledger of a closed-loop run: energy in and out per port, stored per element,
dissipated per element, and closure residuals that tell a real passivity violation apart
from integration error or a units slip.

The supply integrals come from ``TeleopState.ledger``, integrated in the same scan as the
dynamics (``hydrojax.teleop.LEDGER``); storages are evaluated at the logged samples.

Closure. The physical teleoperator (ρ-scaled joystick, valves, fluid, backhoe with gravity)
obeys ``ΔW_tele + D_valve + D_friction = ∫(ρq̇ᵀTq − ẋᵀFe) − ∫s_c`` exactly: the joystick's
(below (3.1)), valve's (3.13), actuator's (3.19) and backhoe's (3.24) supplies telescope and
the controller's (3.27) supply ``s_c`` is what the controller takes out. Each block's own
residual ``ΔW_block + D_block − ∫s_block`` is reported too, so a slip is located. All
residuals are integration error only; a passivity violation shows in the *verdict*
(``hydrojax.passivity.verdict``), never in the closure.

Storages for the passivity inequality (``record``):

* kinematic controller (ch. 4): ``W = W_tele + ½ḟᵀMf ḟ`` (flywheel (4.2)) against the 2-port
  supply (3.25) ``ρq̇ᵀTq − ẋᵀFe`` (Fe: the environment's force);
* locked-system controllers (ch. 5): ``W = W_locked + V`` against the locked 1-port supply
  (5.10) ``q̇Lᵀ(ρTq − αFe_tot)`` (Fe_tot: environment + gravity − friction, the thesis's
  Fe), with ``W_locked = ½q̇LᵀMLq̇L + ½Δ1|z1|² + ½(KQ/Γ)|z|²`` ((5.23), z = z2 for the
  4th-order and z3 for the 2nd-order system) and ``V = ½ĖᵀMEĖ + ½EᵀKE E`` ((5.25) with
  ε1 = 0), both with the controller's parameter *estimates*; or, ``supply="2port"``, the
  same storage against (5.26) ``ρq̇ᵀTq − ẋᵀFe_tot``, whose difference from (5.10),
  ``ρĖᵀΨᵀTE``, vanishes once coordinated (theorem 3).
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hydrojax import teleop
from hydrojax.controllers import bondgraph


class Record(NamedTuple):
    """A run seen by the passivity inequality: sample times, ∫₀ᵗ s dτ and W(t) (J)."""

    t: jax.Array
    supply: jax.Array
    storage: jax.Array


def _col(traj, name):
    return traj.y.ledger[:, teleop.LEDGER.index(name)]


def element_storages(X, setup):
    """Stored energy per physical element (J) at one state (``teleop.element_storages``)."""
    return teleop.element_storages(X, setup)


def locked_storages(X, t, controller, setup):
    """``W_locked`` (5.23) and ``V`` (5.25, ε1 = 0) of a locked-system controller (J),
    evaluated with the controller's estimates at one state."""
    if not controller.locked:
        raise ValueError("locked_storages: controller.kind: expected 'locked4' or "
                         "'locked2', got 'kinematic'")
    g = setup.gains
    info = teleop.bondgraph_exact(X, t, setup, controller.order)[2]
    return bondgraph.design_storage(info["dec"], info["z1"], info["z"],
                                    g.alpha * X.q - X.slave.x, setup.estimate, g)


@functools.partial(jax.jit, static_argnums=1)  # on logged runs: eager ops compile one by one
def energy_ledger(traj, controller, setup):
    """The ledger of one run (arrays over the samples, J): ``ports`` (in, out, net per
    port), ``stored`` (per element, and locked/coordination storages for ch. 5),
    ``dissipated`` (per element), ``supplied`` (every supply integral of LEDGER),
    ``residual`` (closure of the teleoperator and of each block) and, for a law with a
    passivity observer, ``passivation`` (its tank, ``_tank_ledger``)."""
    t = traj.t
    stored = jax.vmap(lambda X: element_storages(X, setup))(traj.y)
    if controller.locked:
        stored.update(jax.vmap(lambda X, s: locked_storages(X, s, controller, setup))(
            traj.y, t))
    sup = {n: _col(traj, n) for n in teleop.LEDGER}
    op_in, env_in = sup["operator_in"], sup["environment_in"]
    ports = {
        "operator": {"in": op_in, "out": op_in - sup["operator"], "net": sup["operator"]},
        "environment": {"in": env_in, "out": env_in + sup["environment"],
                        "net": -sup["environment"]},
        "controller": {"net": -sup["controller_supply"]},
    }
    dis = {"valve": sup["valve_dissipation"], "friction": sup["friction_dissipation"],
           "environment": sup["environment_dissipation"]}
    d = {k: v - v[0] for k, v in stored.items()}
    W_tele = (d["joystick"] + d["valve"] + d["fluid"] + d["backhoe_kinetic"]
              + d["backhoe_potential"])
    residual = {
        "teleoperator": W_tele + dis["valve"] + dis["friction"]
        - (sup["operator"] - sup["environment"] - sup["controller_supply"]),
        "joystick": d["joystick"] - sup["joystick_supply"],
        "valve": d["valve"] + dis["valve"] - sup["valve_supply"],
        "actuator": d["fluid"] - sup["actuator_supply"],
        "backhoe": d["backhoe_kinetic"] + d["backhoe_potential"] + dis["friction"]
        - sup["backhoe_supply"],
    }
    if "flywheel" in d:
        residual["flywheel"] = d["flywheel"] - sup["controller_supply"]
    out = {"t": t, "ports": ports, "stored": stored, "dissipated": dis, "supplied": sup,
           "residual": residual}
    if traj.log is not None and "tank" in traj.log:
        out["passivation"] = _tank_ledger(traj, controller, setup, stored)
    return out


def _tank_ledger(traj, controller, setup, stored):
    """The passivity observer's books (``hydrojax.controllers.passivation``), over the n
    samples at which the controller read them (the last logged state has not been read):
    ``tank``, its energy T (J); ``design_residual``, ``ΔH + ΔT − ∫s``, the design storage
    H and the tank against the exact supply integral (the observer's quadrature error
    on the sampled supply rate; the physical ledger's residuals above close to roundoff
    whatever the passivity controller does, its work being booked in the controller's
    supply)."""
    T = traj.log["tank"]
    n = T.shape[0]
    rec = record(traj, controller, setup, "default", {"stored": stored})
    H, S = rec.storage[:n], rec.supply[:n]
    return {"t": traj.t[:n], "tank": T,
            "design_residual": (H - H[0]) + (T - T[0]) - (S - S[0])}


def energy_scale(ledger):
    """The run's energy scale (J): the largest stored or exchanged energy."""
    vals = [jnp.max(jnp.abs(v)) for v in ledger["stored"].values()]
    vals += [jnp.max(jnp.abs(ledger["supplied"][n])) for n in ("operator", "environment",
                                                                  "controller_supply")]
    return jnp.max(jnp.stack(vals))


def record(traj, controller, setup, supply="default", led=None):
    """The run as a ``Record`` for the passivity inequality (module docstring):
    ``supply="default"`` is (3.25) for the kinematic controller and (5.10) for the
    locked-system controllers; ``"2port"`` is (3.25) / (5.26). ``led``: the run's
    ``energy_ledger``, whose storages are then reused rather than evaluated again."""
    if supply not in ("default", "2port"):
        raise ValueError(f"record: supply: expected 'default' or '2port', got {supply!r}")
    if not controller.locked:
        st = led["stored"] if led is not None else jax.vmap(
            lambda X: element_storages(X, setup))(traj.y)
        W = (st["joystick"] + st["valve"] + st["fluid"] + st["backhoe_kinetic"]
             + st["backhoe_potential"] + st["flywheel"])
        S = _col(traj, "operator") - _col(traj, "environment")
        return Record(traj.t, S, W)
    st = led["stored"] if led is not None else jax.vmap(
        lambda X, s: locked_storages(X, s, controller, setup))(traj.y, traj.t)
    S = _col(traj, "locked_supply" if supply == "default" else "teleop_supply")
    return Record(traj.t, S, st["locked"] + st["coordination"])

