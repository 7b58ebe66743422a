"""Unit tables: each physical kind, the unit names accepted for it and their SI factors.

One table serves the log schema (``hydrojax.io.logs``: column suffixes such as ``_psi``) and the
plant file (``hydrojax.plant``: ``{value = 1000, unit = "psi"}``). The first unit of each
kind is its SI unit, the one ``hydrojax.plant.save`` writes. The log kinds use names that
can end a column name (``radps``, ``lbfin``); the plant's compound kinds are written as
products and quotients (``kg*m^2``, ``in/s/V``).
"""

import math

# exact definitions
INCH = 0.0254  # m
LBF = 4.4482216152605  # N
PSI = LBF / INCH**2  # Pa
IN2 = INCH**2  # m^2
IN3 = INCH**3  # m^3
LBF_IN = LBF * INCH  # N m
G_STANDARD = 9.80665  # m/s^2 (= 386.09 in/s^2)

#: kinds a log column can carry (its suffix)
LOG_UNITS = {
    "angle": {"rad": 1.0, "deg": math.pi / 180},
    "rate": {"radps": 1.0, "degps": math.pi / 180},
    "length": {"m": 1.0, "mm": 1e-3, "in": INCH},
    "speed": {"mps": 1.0, "ins": INCH},
    "pressure": {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "bar": 1e5, "psi": PSI},
    "volt": {"V": 1.0},
    "vrate": {"Vps": 1.0},
    "torque": {"Nm": 1.0, "lbfin": LBF_IN},
    "force": {"N": 1.0, "lbf": LBF},
    "time": {"s": 1.0},
}

#: the further kinds of a plant's parameters (Tables 3.1-3.2, the rig of section 7.1)
PLANT_UNITS = {
    "dimensionless": {"1": 1.0},
    "time": {"s": 1.0, "ms": 1e-3},
    "frequency": {"rad/s": 1.0, "1/s": 1.0, "Hz": 2 * math.pi},
    "area": {"m^2": 1.0, "cm^2": 1e-4, "mm^2": 1e-6, "in^2": IN2},
    "volume": {"m^3": 1.0, "L": 1e-3, "cm^3": 1e-6, "in^3": IN3},
    "inertia": {"kg*m^2": 1.0, "lbf*in*s^2": LBF_IN},
    "mass_length": {"kg*m": 1.0, "lbf*s^2": LBF},
    "viscous_torque": {"N*m*s/rad": 1.0, "lbf*in*s/rad": LBF_IN},
    "torsional_stiffness": {"N*m/rad": 1.0, "lbf*in/rad": LBF_IN},
    "flow_gain": {"m/s/V": 1.0, "mm/s/V": 1e-3, "in/s/V": INCH},
    "force_feedback": {"V/(s*N)": 1.0, "V/(s*lbf)": 1.0 / LBF},
    "moment_arm": {"m/rad": 1.0, "in/rad": INCH},
    "acceleration": {"m/s^2": 1.0, "in/s^2": INCH},
    "rate": {"rad/s": 1.0, "deg/s": math.pi / 180},
    "torque": {"N*m": 1.0, "lbf*in": LBF_IN, "lbf*ft": 12 * LBF_IN},
    "force": {"N": 1.0, "kN": 1e3, "lbf": LBF},
}

#: every kind; where a kind is in both tables the plant's spelling comes first
UNITS = {**LOG_UNITS, **{k: {**v, **LOG_UNITS.get(k, {})} for k, v in PLANT_UNITS.items()}}


def si_unit(kind):
    """The SI unit's name of ``kind`` (the first of its table)."""
    return next(iter(UNITS[kind]))


def factor(kind, unit, where):
    """The SI factor of ``unit`` for ``kind``; ``ValueError`` naming ``where`` otherwise
    (and, for a unit of another kind, which kind it is)."""
    table = UNITS[kind]
    if unit in table:
        return table[unit]
    other = [k for k, t in UNITS.items() if unit in t]
    hint = f" ({unit!r} is a unit of {other[0]})" if other else ""
    raise ValueError(f"{where}: unit {unit!r} is not a unit of {kind}{hint}; expected one of "
                     f"{list(table)}")
