"""The plant file: one TOML file that describes a user's machine (``hydrojax plant``).

It holds everything ``Params`` holds (Tables 3.1-3.2, geometry, supply pressure, hose
volumes, frictions, smoothing widths) and, in a table of its own, the rig's sensors and
valve deadband (``hydrojax.plant.rig.Rig``). Each value carries its unit::

    schema = 1
    base = "calibrated"        # the reading of Table 3.2 for the entries left out

    [valve]
    Ps = {value = [2000, 2000], unit = "psi"}

Units come from ``hydrojax.io.units`` (the log schema's tables plus the plant's compound
kinds); ``save`` writes SI. Per-link entries hold one value per teleoperated link
[stick, bucket] (a single number sets both), the backhoe's per-joint entries one per
joint [boom, stick, bucket].

Decisions, stated once:

- A file may be partial: an entry it leaves out takes the value of the named reading
  ``base`` (``default_params(base)``; a ``[rig]`` table's missing entries come from
  ``rig.thesis_rig()``). The valve's ``Gamma``, when left out, is derived from the file's
  own ``Omega1``, ``A1`` and ``Ps`` by the default rule (``params.passifying_gain``), so that
  a file that changes the supply pressure or the bores keeps a well-damped pressure loop.
- The optional ``[fit]`` table is metadata written by ``hydrojax fit --out``: the log and
  its hash, the standard errors of each fitted entry and the entries the log could not
  identify. It never changes the parameters.
- ``load(save(p)) == p`` bit for bit: values are written in SI with Python's shortest
  round-tripping float representation.

Bad files raise ``PlantFileError`` (a ``ValueError``) naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import sys
from typing import Any

import numpy as np

from hydrojax.io import atomic, units
from hydrojax.numerics import paths
from hydrojax.plant import rig as rig_
from hydrojax.plant.params import (
    DEFAULT_READING,
    READINGS,
    ActuatorParams,
    BackhoeParams,
    BoomMode,
    JoystickParams,
    Params,
    Smoothing,
    ValveParams,
    default_params,
    passifying_gain,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - the backport of the same parser
    import tomli as tomllib

SCHEMA_VERSION = 1
LINKS = "per link [stick, bucket]"
JOINTS = "per joint [boom, stick, bucket]"


@dataclasses.dataclass(frozen=True)
class Entry:
    """One entry of the file: its unit kind, shape (None: a scalar or one per link), the
    unit it is shown in as a comment, and its comment (meaning and thesis reference)."""

    kind: str
    shape: tuple | None
    comment: str
    shown: str | None = None


#: group -> (class, comment, entries), in the file's order
SCHEMA = {
    "joystick": (JoystickParams, "Master joystick inertia (3.1), from Lee and Li (2002)", {
        "m11": Entry("inertia", (), "Mq11 = m11 + 2 h cos q2 (3.1)"),
        "m22": Entry("inertia", (), "Mq22 = m22 (3.1)"),
        "h": Entry("inertia", (), "coupling inertia h (3.1)"),
    }),
    "valve": (ValveParams, "Passified proportional valves (3.16)-(3.17), Table 3.1", {
        "KQ": Entry("flow_gain", (2,), f"no-load flow gain, Q1 = A1 KQ xv (3.3); {LINKS}",
                    "in/s/V"),
        "Omega1": Entry("frequency", (2,), f"spool pole (3.16), Table 3.1; {LINKS}", "Hz"),
        "Omega12": Entry("frequency", (2,), f"command gain (3.16), Table 3.1; {LINKS}"),
        "Gamma": Entry("force_feedback", (2,), "passifying load-force feedback (3.17); "
                       "left out: full-scale command at stall, Omega1 10 V/(A1 Ps); "
                       f"{LINKS}"),
        "Ps": Entry("pressure", (2,), f"supply pressure, Table 3.1; {LINKS}", "psi"),
        "feedback": Entry("dimensionless", None, "fraction of Gamma FL applied: 1 = (3.17), "
                          "0 = the unpassified valve (3.16)"),
    }),
    "actuator": (ActuatorParams, "Single-rod cylinders with compressible fluid (3.18), "
                 "Table 3.1", {
        "A1": Entry("area", (2,), f"cap-side piston area, Table 3.1; {LINKS}", "in^2"),
        "A2": Entry("area", (2,), f"rod-side piston area, Table 3.1; {LINKS}", "in^2"),
        "V1": Entry("volume", (2,), f"cap chamber + hose volume (3.18); {LINKS}", "in^3"),
        "V2": Entry("volume", (2,), f"rod chamber + hose volume (3.18); {LINKS}", "in^3"),
        "beta": Entry("pressure", (2,), f"bulk modulus (3.18), Table 3.1; {LINKS}", "psi"),
        "air": Entry("dimensionless", (2,), "entrained-air volume fraction at atmospheric "
                     "pressure: 0 = the constant-beta fluid of (3.18), 0.005 = the fluid "
                     f"that cannot pull a vacuum (docs/modelling.md, 'The fluid'); {LINKS}"),
        "polytropic": Entry("dimensionless", (), "polytropic index of the entrained air"),
        "p_cav": Entry("pressure", (), "cavitation pressure, absolute: the chambers stay "
                       "above it when air > 0"),
        "p_atm": Entry("pressure", (), "atmospheric pressure, absolute (gauge zero)"),
    }),
    "backhoe": (BackhoeParams, "Backhoe rigid-body model (3.23), Table 3.2", {
        "phi": Entry("mass_length", (3,), "first mass moments phi1, phi2, phi3 of Table "
                     "3.2 (3.23); phi3 enters only the boom's gravity"),
        "psi": Entry("inertia", (3,), "inertias psi1, psi2, psi3 of Table 3.2 (3.23); "
                     "psi3 enters only Mx11"),
        "coulomb": Entry("torque", (3,), f"Coulomb friction magnitude, -delta_1,3,5 of "
                         f"Table 3.2; {JOINTS}", "lbf*in"),
        "viscous": Entry("viscous_torque", (3,), f"viscous friction, delta_2,4,6 of Table "
                         f"3.2; {JOINTS}"),
        "lengths": Entry("length", (3,), f"link lengths l (3.23); {JOINTS}", "in"),
        "moment_arm": Entry("moment_arm", (3,), f"cylinder moment arms, stroke = r (theta - "
                            f"theta0); {JOINTS}", "in/rad"),
        "theta0": Entry("angle", (3,), f"joint angles at zero stroke; {JOINTS}", "deg"),
        "boom_angle": Entry("angle", (), "angle of the locked boom (ch. 7)", "deg"),
        "g": Entry("acceleration", (), "gravity"),
    }),
    "smoothing": (Smoothing, "Widths of the smooth regularisations (0 = sharp model)", {
        "xv": Entry("volt", (), "sgn(xv), |xv| and the supply-area switch of (3.5)-(3.7)"),
        "force": Entry("force", (), "the square root of (3.6) at the operating region's edge"),
        "velocity": Entry("rate", (), "the Coulomb friction sign"),
    }),
    "boom": (BoomMode, "The locked boom's flexible mode (hydrojax.plant.models.boom): "
             "leave the table out for the rigid boom of chapter 7", {
        "stiffness": Entry("torsional_stiffness", (), "torsional stiffness at the boom joint "
                           "(the locked cylinder's oil column and the structure)"),
        "damping": Entry("viscous_torque", (), "the mode's damping at the boom joint"),
    }),
    "rig": (rig_.Rig, "The rig's sensors and valve deadband (section 7.1, hydrojax.plant.rig)", {
        "encoder": Entry("angle", (), "joystick encoder quantum"),
        "stroke": Entry("length", (), "cylinder position sensor quantum", "in"),
        "stroke_noise": Entry("length", (), "cylinder position noise (std)", "in"),
        "pressure": Entry("pressure", (), "pressure transducer quantum", "psi"),
        "pressure_noise": Entry("pressure", (), "pressure transducer noise (std)", "psi"),
        "spool": Entry("volt", (), "spool LVDT quantum"),
        "spool_noise": Entry("volt", (), "spool LVDT noise (std)"),
        "torque_noise": Entry("torque", (), "operator torque sensor (JR3) noise (std)"),
        "filter_tau": Entry("time", (), "velocity filter time constant"),
        "deadband": Entry("volt", (), "valve command deadband, half-width (3.16)"),
        "width": Entry("volt", (), "the deadband's smoothing width"),
        "seed": Entry("dimensionless", (), "the sensor noise's seed"),
    }),
}
PARAM_GROUPS = ("joystick", "valve", "actuator", "backhoe", "smoothing")  # "boom": optional
TOP_KEYS = ("schema", "base", "description", *SCHEMA, "fit")


class PlantFileError(ValueError):
    """A plant file that cannot be read: the message names the file and the key."""


@dataclasses.dataclass(frozen=True)
class PlantFile:
    """A plant file as read: ``params`` (``Params``, SI), ``rig`` (``rig.Rig`` or None),
    ``base`` (the reading the left-out entries come from), ``given`` (the dotted keys the
    file sets), ``fit`` (the ``[fit]`` metadata, a dict), ``description``, ``path`` and
    ``sha256`` (of the file's bytes)."""

    params: Params
    rig: Any
    base: str
    given: tuple
    fit: dict
    description: str
    path: str
    sha256: str

    @property
    def from_base(self) -> tuple:
        """The dotted keys of ``params`` (and of the rig, with a ``[rig]`` table) that the
        file leaves to ``base`` or derives (``Gamma``)."""
        groups = PARAM_GROUPS + (("rig",) if self.rig is not None else ())
        return tuple(f"{g}.{k}" for g in groups for k in SCHEMA[g][2]
                     if f"{g}.{k}" not in self.given)

    def identity(self) -> dict:
        """``{"plant": path, "plant_sha256": hash}``: what every JSON output names."""
        return {"plant": self.path, "plant_sha256": self.sha256}


def _err(path, msg):
    return PlantFileError(f"plant file {path}: {msg}")


def _number_array(raw, key, entry, path):
    """The entry's ``value`` as a float array of the schema's shape."""
    def is_num(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if is_num(raw):
        arr = np.asarray(float(raw))
    elif isinstance(raw, list) and raw and all(is_num(v) for v in raw):
        arr = np.asarray([float(v) for v in raw])
    else:
        raise _err(path, f"{key}: value: expected a number or a list of numbers, got "
                         f"{raw!r}")
    if not np.all(np.isfinite(arr)):
        raise _err(path, f"{key}: value: expected finite numbers, got {arr.tolist()}")
    shapes = [entry.shape] if entry.shape is not None else [(), (2,)]
    if entry.shape == (2,) and arr.ndim == 0:  # one number: the same on every link
        return np.full((2,), float(arr))
    if entry.shape == (2,):
        shapes = [(), (2,)]
    if arr.shape not in shapes:
        want = " or ".join("a single number" if s == () else f"a list of {s[0]} numbers"
                           for s in shapes)
        where = f" ({LINKS})" if (2,) in shapes else f" ({JOINTS})" if (3,) in shapes else ""
        raise _err(path, f"{key}: value: expected {want}{where}, got "
                         f"{'a single number' if arr.ndim == 0 else f'{arr.size} numbers'}")
    return arr


def _entry_value(item, key, entry, path):
    if not isinstance(item, dict):
        raise _err(path, f"{key}: expected {{value = ..., unit = \"...\"}} (every entry carries "
                         f"its unit, e.g. unit = \"{units.si_unit(entry.kind)}\"), got "
                         f"{item!r}")
    extra = sorted(set(item) - {"value", "unit"})
    if extra:
        raise _err(path, f"{key}: unknown key {extra[0]!r}; an entry has 'value' and 'unit'")
    if "value" not in item:
        raise _err(path, f"{key}: missing 'value'")
    if "unit" not in item:
        raise _err(path, f"{key}: missing 'unit'; expected one of "
                         f"{list(units.UNITS[entry.kind])}")
    unit = item["unit"]
    if not isinstance(unit, str):
        raise _err(path, f"{key}: unit: expected a string, got {unit!r}")
    try:
        f = units.factor(entry.kind, unit, key)
    except ValueError as e:
        raise _err(path, str(e)) from None
    arr = _number_array(item["value"], key, entry, path)
    return arr if f == 1.0 else arr * f


def _build(cls, base, values, where, path):
    try:
        return dataclasses.replace(base, **values) if values else base
    except ValueError as e:  # the dataclass names its field; the file's key is group.field
        raise _err(path, str(e).replace(f"{cls.__name__}.", f"{where}.", 1)) from None


def parse(text: str, path: str = "<string>") -> PlantFile:
    """A ``PlantFile`` from the file's text (``read`` reads it from a path)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise _err(path, f"not a TOML file ({e})") from None
    unknown = [k for k in doc if k not in TOP_KEYS]
    if unknown:
        raise _err(path, f"unknown key {unknown[0]!r}; expected one of {list(TOP_KEYS)}")
    if "schema" not in doc:
        raise _err(path, f"schema: missing; expected schema = {SCHEMA_VERSION}")
    if doc["schema"] != SCHEMA_VERSION or isinstance(doc["schema"], bool):
        raise _err(path, f"schema: expected {SCHEMA_VERSION} (this hydrojax reads plant "
                         f"files of schema {SCHEMA_VERSION}), got {doc['schema']!r}")
    base = doc.get("base", DEFAULT_READING)
    if base not in READINGS:
        raise _err(path, f"base: expected one of {list(READINGS)}, got {base!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise _err(path, f"description: expected a string, got {description!r}")
    fit = doc.get("fit", {})
    if not isinstance(fit, dict):
        raise _err(path, f"fit: expected a table, got {fit!r}")
    given, values = [], {}
    for group, (_, _, entries) in SCHEMA.items():
        table = doc.get(group)
        if table is None:
            continue
        if not isinstance(table, dict):
            raise _err(path, f"{group}: expected a table [{group}], got {table!r}")
        values[group] = {}
        for k, item in table.items():
            key = f"{group}.{k}"
            if k not in entries:
                raise _err(path, f"{key}: unknown key; [{group}] has {list(entries)}")
            values[group][k] = _entry_value(item, key, entries[k], path)
            given.append(key)
    nominal = default_params(base)
    groups = {}
    for group in PARAM_GROUPS:
        groups[group] = _build(SCHEMA[group][0], getattr(nominal, group),
                               values.get(group, {}), group, path)
    if "Gamma" not in values.get("valve", {}):  # validated Omega1, A1, Ps: the rule is finite
        v = groups["valve"]
        groups["valve"] = dataclasses.replace(v, Gamma=passifying_gain(
            v.Omega1, groups["actuator"].A1, v.Ps))
    if "boom" in values:  # a mode has no base reading: both entries are the file's
        missing = [k for k in SCHEMA["boom"][2] if k not in values["boom"]]
        if missing:
            raise _err(path, f"boom.{missing[0]}: missing; a [boom] table gives "
                             f"{list(SCHEMA['boom'][2])}")
        try:
            groups["boom"] = BoomMode(**values["boom"])
        except ValueError as e:
            raise _err(path, str(e).replace("BoomMode.", "boom.", 1)) from None
    try:
        params = Params(**groups)
    except ValueError as e:
        raise _err(path, str(e)) from None
    rig = (_build(rig_.Rig, rig_.thesis_rig(), values["rig"], "rig", path)
           if "rig" in values else None)
    return PlantFile(params, rig, base, tuple(given), fit, description, path,
                     hashlib.sha256(text.encode()).hexdigest())


def read(path) -> PlantFile:
    """Read and validate a plant file (module docstring); ``PlantFileError`` names the file
    and the key at fault."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise _err(path, "no such file")
    if os.path.isdir(path):
        raise _err(path, "a directory, expected a .toml file")
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise _err(path, f"cannot be read ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise _err(path, "not a TOML file (not UTF-8 text)") from None
    pf = parse(text, path)
    digest = hashlib.sha256(data).hexdigest()
    return dataclasses.replace(pf, sha256=digest)


def load(path) -> Params:
    """The plant file's ``Params`` (SI); ``read(path).rig`` holds its rig, if any."""
    return read(path).params


def _si(v):
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else [float(x) for x in a]


def _shown(v, entry):
    """The entry in its customary unit, for the comment (``None`` where it has none)."""
    if entry.shown is None:
        return None
    f = units.UNITS[entry.kind][entry.shown]
    a = np.atleast_1d(np.asarray(v, dtype=float)) / f
    return ", ".join(f"{x:.6g}" for x in a) + f" {entry.shown}"


def dumps(params: Params, rig=None, *, base: str = DEFAULT_READING, description: str = "",
          fit: dict | None = None) -> str:
    """The complete, commented plant file of ``params`` (and ``rig``) as text, in SI."""
    import tomlkit

    if base not in READINGS:
        raise ValueError(f"plant.save: base: expected one of {list(READINGS)}, got {base!r}")
    doc = tomlkit.document()
    doc.add(tomlkit.comment("hydrojax plant file: one machine, every value with its unit "
                            "(SI as written; psi, in, lbf ... are accepted)."))
    doc.add(tomlkit.comment("Entries left out take the values of the reading `base`; "
                            "docs/your-rig.md walks through one."))
    doc.add("schema", SCHEMA_VERSION)
    doc.add("base", base)
    if description:
        doc.add("description", description)
    groups = [(g, getattr(params, g)) for g in PARAM_GROUPS]
    if params.boom is not None:
        groups.append(("boom", params.boom))
    if rig is not None:
        groups.append(("rig", rig))
    for group, obj in groups:
        table = tomlkit.table()
        table.comment(SCHEMA[group][1])
        for k, entry in SCHEMA[group][2].items():
            v = getattr(obj, k)
            item = tomlkit.inline_table()
            item.update({"value": _si(v), "unit": units.si_unit(entry.kind)})
            table.add(k, item)
            shown = _shown(v, entry)
            table[k].comment(entry.comment + (f" (= {shown})" if shown else ""))
        doc.add(group, table)
    if fit:
        doc.add("fit", _plain(fit))
    return tomlkit.dumps(doc)


def _plain(obj):
    """TOML-able copy: numpy scalars and arrays to Python, None left out."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj if v is not None]
    if hasattr(obj, "tolist"):
        return _plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def save(params: Params, path, rig=None, *, base: str = DEFAULT_READING,
         description: str = "", fit: dict | None = None) -> str:
    """Write ``params`` (and ``rig``) as a complete plant file (``dumps``), atomically;
    returns the path. ``load(save(p, path)) == p`` bit for bit."""
    text = dumps(params, rig, base=base, description=description, fit=fit)
    parse(text, os.fspath(path))  # what is written must read back
    return atomic.write_text(path, text)


# --- edits and comparisons ------------------------------------------------------------------


def entry_of(key):
    """``(group, name, Entry)`` of a dotted key such as ``valve.Ps`` or ``actuator.A1[0]``."""
    base, _ = paths.split(key)
    group, _, name = base.partition(".")
    if group not in SCHEMA or name not in SCHEMA[group][2]:
        known = [f"{g}.{k}" for g in SCHEMA for k in SCHEMA[g][2]]
        raise ValueError(f"{key!r}: not a plant file entry; expected one of {known}")
    return group, name, SCHEMA[group][2][name]


def with_entries(params: Params, rig, assignments) -> tuple:
    """``(params, rig)`` with ``assignments`` (``[(key, value)]``, SI) in place: a key such
    as ``valve.Ps`` sets every link (a single value) or each link (a list), ``valve.Ps[0]``
    one link; ``rig.*`` keys set the rig's (``rig.thesis_rig()`` where there is none yet).
    ``Gamma`` follows a changed ``Omega1``, ``A1`` or ``Ps`` by the default rule unless it is
    set itself. ``ValueError`` names the key."""
    touched = set()
    for key, value in assignments:
        group, name, _ = entry_of(key)
        base, i = paths.split(key)
        if group == "boom" and params.boom is None:  # from the locked cylinder's estimate
            from hydrojax.plant.models import boom

            params = dataclasses.replace(params, boom=boom.oil_column(params))
        tree = {"params": params, "rig": rig if rig is not None else rig_.thesis_rig()}
        target = f"rig.{key[4:]}" if group == "rig" else f"params.{key}"
        old = np.asarray(paths.get(tree, target.split("[")[0]), dtype=float)
        v = np.asarray(value, dtype=float)
        if i is None and v.ndim == 0 and old.ndim == 1:
            v = np.full(old.shape, float(v))
        try:
            tree = paths.put(tree, target, v if i is None else float(v))
        except ValueError as e:
            raise ValueError(f"{key}: {e}") from None
        if group == "rig":
            rig = tree["rig"]
        else:
            params = tree["params"]
        touched.add(f"{group}.{name}")
    if touched & {"valve.Omega1", "actuator.A1", "valve.Ps"} and "valve.Gamma" not in touched:
        v = params.valve
        params = dataclasses.replace(params, valve=dataclasses.replace(
            v, Gamma=passifying_gain(v.Omega1, params.actuator.A1, v.Ps)))
    return params, rig


def entries(params: Params, rig=None) -> dict:
    """``{dotted key: (SI value as a float array, Entry)}`` of every entry."""
    out = {}
    for group in (PARAM_GROUPS + (("boom",) if params.boom is not None else ())
                  + (("rig",) if rig is not None else ())):
        obj = rig if group == "rig" else getattr(params, group)
        for k, entry in SCHEMA[group][2].items():
            out[f"{group}.{k}"] = (np.asarray(getattr(obj, k), dtype=float), entry)
    return out


def diff(a: PlantFile, b: PlantFile) -> list:
    """The entries that differ between two plant files: ``[{key, unit, a, b, rel}]`` (SI
    values; ``rel`` the largest relative change, ``|b - a| / |a|``)."""
    ea, eb = entries(a.params, a.rig), entries(b.params, b.rig)
    rows = []
    for key in list(ea) + [k for k in eb if k not in ea]:
        va, entry = ea.get(key, (None, None))
        vb, entry_b = eb.get(key, (None, None))
        entry = entry or entry_b
        if va is not None and vb is not None and va.shape == vb.shape \
                and np.array_equal(va, vb):
            continue
        rel = None
        if va is not None and vb is not None and va.shape == vb.shape:
            scale = np.where(va != 0, np.abs(va), 1.0)
            rel = float(np.max(np.abs(vb - va) / scale))
        rows.append({"key": key, "unit": units.si_unit(entry.kind),
                     "a": None if va is None else _si(va),
                     "b": None if vb is None else _si(vb), "rel": rel})
    return rows
