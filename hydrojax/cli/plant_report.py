"""Physical plausibility of a parameter set: what 1000 psi can hold, the valve bandwidth,
and the hydraulic-mechanical modes of the slave about a pose (``hydrojax info``)."""

import numpy as np

from hydrojax.io.units import INCH, PSI
from hydrojax.plant.models import backhoe, slave


def report(params, x=None) -> dict:
    """A JSON-ready summary of the plant about strokes x (m; default 5 in, 3 in)."""
    x = np.array([5.0, 3.0]) * INCH if x is None else np.asarray(x, dtype=float)
    s, Fx = slave.holding_state(x, params)
    v, a, b = params.valve, params.actuator, params.backhoe
    gravity = np.asarray(backhoe.gravity(x, b))
    stall = np.where(gravity >= 0, np.asarray(a.A1), np.asarray(a.A2)) * np.asarray(v.Ps)
    freq, zeta, _ = slave.modes(s, Fx, np.zeros(2), params)
    osc = freq > 1e-6
    w1 = np.asarray(v.Omega1)
    return {
        "pose_strokes_in": (x / INCH).tolist(),
        "joint_angles_rad": np.asarray(backhoe.joint_angles(x, b)).tolist(),
        "gravity_load_N": gravity.tolist(),
        "stall_force_N": stall.tolist(),
        "gravity_fraction_of_stall": (np.abs(gravity) / stall).tolist(),
        "holding_pressure_psi": (np.abs(gravity) / stall * np.asarray(v.Ps) / PSI).tolist(),
        "valve_bandwidth_hz": (w1 / (2 * np.pi)).tolist(),
        "valve_dc_gain": (np.asarray(v.Omega12) / w1).tolist(),
        "no_load_speed_in_per_s_at_full_scale": (np.asarray(v.KQ) * 10.0 / INCH).tolist(),
        "modes_hz": freq[osc].round(3).tolist(),
        "modes_damping": zeta[osc].round(4).tolist(),
        "reflected_mass_kg": np.diag(np.asarray(backhoe.mass_matrix(x, b))).tolist(),
    }
