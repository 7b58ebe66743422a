"""Logged data: the schema, CSV/NPZ reading and writing, validation.

Schema (decided once, here). A log is a table with a time column ``t`` (s; ``t_s`` is
accepted) and signal columns named ``<quantity><link>[_<chamber>]_<unit>``:

==========  =========================================  ==========================
quantity    meaning                                    units accepted
==========  =========================================  ==========================
``q``       joystick angle                             rad, deg
``qd``      joystick rate                              radps, degps
``x``       cylinder stroke                            m, mm, in
``xd``      stroke rate                                mps, ins
``P``       chamber pressure, ``P<chamber>_<link>``    Pa, kPa, MPa, bar, psi
``xv``      spool signal                               V (the unit may be omitted)
``U``       valve command                              V (the unit may be omitted)
``Fx``      passified valve input (3.17)               Vps (V/s)
``Tq``      operator torque                            Nm, lbfin
``Fq``      joystick motor torque                      Nm, lbfin
``Fe``      environment force                          N, lbf
``FL``      cylinder load force                        N, lbf
==========  =========================================  ==========================

e.g. ``q1_rad``, ``x2_in``, ``P1_1_psi`` (cap chamber of link 1), ``xv1``, ``Tq1_Nm``. Links
count from 1. Other columns are allowed when their unit suffix is known (``_V``, ``_N``,
``_m`` …) and are kept in SI under their name. Values are converted to SI on reading
(``Log.signals``) and the original units are kept (``Log.units``) so a log round-trips.

Metadata (``Log.meta``, a JSON object): free, but ``truth`` (parameter name -> value, SI)
is what ``hydrojax make-log`` writes and ``hydrojax fit`` compares against. In a CSV it is
the first line, ``# {json}``; in an NPZ the 0-d string array ``__meta__`` (NPZ files are
read with ``allow_pickle=False``). ``write`` adds ``rows`` and ``sha256`` (of the columns'
values) and ``read`` checks them, so a file cut short or altered is refused; a log without
them (your own) is read as it is.

Validation (``LogError``, a ``ValueError``, always naming the column): missing ``t`` or a
required column, duplicate column, unknown unit or a unit of the wrong kind, NaN/inf,
time not strictly increasing, sampling not uniform within 1 %, columns of different
lengths.
"""

import csv
import dataclasses
import io
import json
import os
import re
import zipfile
from typing import Any

import numpy as np

from hydrojax.io.units import LOG_UNITS, PSI

UNITS = LOG_UNITS  # hydrojax.io.units: the table the plant file shares
QUANTITIES = {"q": "angle", "qd": "rate", "x": "length", "xd": "speed", "P": "pressure",
              "xv": "volt", "U": "volt", "Fx": "vrate", "Tq": "torque", "Fq": "torque",
              "Fe": "force", "FL": "force"}
UNITLESS_OK = ("xv", "U")
# a typical sensor's noise (standard deviation, SI) per quantity kind: LVDT strokes 25 um,
# encoders 1e-4 rad, pressure transducers 1 psi, load cells 5 N; commands (vrate) none.
# The synthetic logs add ``noise`` times these, and the fits weigh residuals by them.
SENSOR_NOISE = {"angle": 1e-4, "rate": 1e-3, "length": 25e-6, "speed": 1e-3,
                "pressure": PSI, "volt": 5e-3, "vrate": 0.0, "torque": 5e-3, "force": 5.0}
UNIFORM_TOL = 0.01
_NAME = re.compile(r"^(qd|q|xd|xv|x|P|U|Fx|Tq|Fq|Fe|FL)(\d+)(?:_(\d+))?(?:_([A-Za-z]+))?$")
_ALL_UNITS = {u: (kind, f) for kind, d in UNITS.items() for u, f in d.items()}


class LogError(ValueError):
    """A log that does not meet the schema (the message names the column)."""


@dataclasses.dataclass
class Log:
    """``t`` (s), ``signals`` (column name -> SI array), ``units`` (column name -> unit as
    written), ``meta`` (JSON-able dict)."""

    t: np.ndarray
    signals: dict
    units: dict
    meta: dict = dataclasses.field(default_factory=dict)

    @property
    def dt(self):
        return float(np.mean(np.diff(self.t)))

    def __getitem__(self, name):
        return self.signals[name]

    def stack(self, quantity, links=(1, 2), chamber=None):
        """The SI signals of one quantity for the given links as an (n, links) array, e.g.
        ``log.stack("x")`` or ``log.stack("P", chamber=1)``; raises naming what is
        missing."""
        cols = []
        for i in links:
            name = self.find(quantity, i, chamber)
            cols.append(self.signals[name])
        return np.stack(cols, axis=-1)

    def find(self, quantity, link, chamber=None):
        """The column name of a quantity for a link (and chamber, for pressures)."""
        for name in self.signals:
            parts = _split(name)
            if parts and parts[:3] == (quantity, link, chamber):
                return name
        want = (f"{quantity}{link}" if quantity != "P"
                else f"P{chamber or 1}_{link}")
        raise LogError(f"log: column {want}_<unit>: missing (columns: {sorted(self.signals)})")


def _split(name):
    """(quantity, link, chamber, unit) of a schema name, or None."""
    m = _NAME.match(name)
    if not m:
        return None
    q, a, b, unit = m.groups()
    if q == "P":  # P<chamber>_<link>
        return (q, int(b), int(a), unit) if b is not None else (q, None, int(a), unit)
    return (q, int(a), None if b is None else int(b), unit)


def parse_column(name):
    """(quantity or None, kind, SI factor, unit) of a column name, or raise LogError."""
    parts = _split(name)
    if parts:
        q, link, chamber, unit = parts
        if (q == "P") != (link is not None and chamber is not None):
            raise LogError(f"log: column {name!r}: pressures are named P<chamber>_<link>_"
                           f"<unit> (e.g. P1_1_psi); other quantities take no chamber")
        kind = QUANTITIES[q]
        if unit is None:
            if q in UNITLESS_OK:
                return q, kind, 1.0, "V"
            first = next(iter(UNITS[kind]))
            raise LogError(f"log: column {name!r}: no unit; expected one of "
                           f"{sorted(UNITS[kind])} as a suffix, e.g. {name}_{first}")
        if unit not in UNITS[kind]:
            raise LogError(f"log: column {name!r}: unit {unit!r} is not a {kind} unit; "
                           f"expected one of {sorted(UNITS[kind])}")
        return q, kind, UNITS[kind][unit], unit
    unit = name.rsplit("_", 1)[-1] if "_" in name else None
    if unit in _ALL_UNITS:
        kind, f = _ALL_UNITS[unit]
        return None, kind, f, unit
    raise LogError(f"log: column {name!r}: unknown unit {unit!r}; name columns "
                   f"<quantity><link>_<unit> with a unit among {sorted(_ALL_UNITS)}")


def validate(columns, required=()):
    """Check a dict of raw columns (name -> 1-D array) against the schema; returns a
    ``Log`` in SI. ``required``: column names (or quantity prefixes like ``"x1"``) that
    must be present."""
    names = list(columns)
    tname = "t" if "t" in columns else "t_s" if "t_s" in columns else None
    if tname is None:
        raise LogError(f"log: column 't': missing (the time column, s); columns: {names}")
    n = None
    for name in names:
        v = np.asarray(columns[name])
        if v.ndim != 1:
            raise LogError(f"log: column {name!r}: expected a 1-D column, got shape {v.shape}")
        if n is None:
            n = v.shape[0]
        elif v.shape[0] != n:
            raise LogError(f"log: column {name!r}: {v.shape[0]} rows, expected {n} like "
                           f"column {names[0]!r}")
        if not np.issubdtype(v.dtype, np.number):
            raise LogError(f"log: column {name!r}: expected numbers, got dtype {v.dtype}")
        bad = ~np.isfinite(v.astype(float))
        if bad.any():
            i = int(np.argmax(bad))
            raise LogError(f"log: column {name!r}: non-finite value {float(v[i])} at row {i}")
    t = np.asarray(columns[tname], dtype=float)
    if n < 2:
        raise LogError(f"log: column {tname!r}: expected at least 2 samples, got {n}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise LogError(f"log: column {tname!r}: time must increase strictly; row {i + 1} "
                       f"({t[i + 1]:g} s) follows {t[i]:g} s")
    mean = float(np.mean(dt))
    worst = float(np.max(np.abs(dt - mean)) / mean)
    if worst > UNIFORM_TOL:
        raise LogError(f"log: column {tname!r}: sampling not uniform: steps deviate "
                       f"{100 * worst:.1f} % from the mean {mean:g} s (allowed "
                       f"{100 * UNIFORM_TOL:g} %); resample first")
    signals, units = {}, {}
    for name in names:
        if name == tname:
            continue
        _, _, f, unit = parse_column(name)
        signals[name] = np.asarray(columns[name], dtype=float) * f
        units[name] = unit
    for r in required:
        if r not in signals and not any(k.startswith(r + "_") for k in signals):
            raise LogError(f"log: column {r!r}: missing (required); columns: {names}")
    return Log(t, signals, units)


def _raw_columns(log):
    cols = {"t": log.t}
    for name, v in log.signals.items():
        _, _, f, _ = parse_column(name)
        cols[name] = v / f
    return cols


def _digest(cols):
    """SHA-256 of the columns' names and float64 values, in name order: what a log's
    metadata records so that reading it finds a truncated or altered file."""
    import hashlib

    h = hashlib.sha256()
    for name in sorted(cols):
        h.update(name.encode() + b"\0")
        h.update(np.ascontiguousarray(np.asarray(cols[name], dtype="<f8")).tobytes())
    return h.hexdigest()


def write(log, path):
    """Write a ``Log`` as CSV or NPZ (by extension), in its own units, whole or not at all
    (``hydrojax.io.atomic``). The metadata gains ``rows`` and ``sha256`` (of the columns), which
    ``read`` checks."""
    from hydrojax.io import atomic

    cols = _raw_columns(log)
    meta = {**log.meta, "rows": len(log.t), "sha256": _digest(cols)}
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        atomic.savez(path, __meta__=np.asarray(json.dumps(meta)), **cols)
    elif ext == ".csv":
        buf = io.StringIO()
        buf.write("# " + json.dumps(meta) + "\n")
        w = csv.writer(buf)
        w.writerow(list(cols))
        for row in zip(*cols.values()):
            w.writerow([repr(float(v)) for v in row])
        atomic.write_text(path, buf.getvalue())
    else:
        raise LogError(f"log: path {path!r}: expected a .csv or .npz file")
    return path


def _check_recorded(cols, meta, path):
    """A log whose metadata records its row count and checksum (``write``) must match them:
    a file cut short or edited is refused. A log without them is read as it is."""
    n = len(next(iter(cols.values()), ()))
    rows = meta.get("rows")
    if rows is not None and rows != n:
        raise LogError(f"log: path {path!r}: {n} rows, but its metadata records {rows} (the "
                       f"file is truncated or was edited; rewrite it, or drop 'rows' and "
                       f"'sha256' from its metadata to read it as it is)")
    digest = meta.get("sha256")
    if digest is not None and digest != _digest(cols):
        raise LogError(f"log: path {path!r}: its values do not match the checksum its "
                       f"metadata records (the file was altered; drop 'rows' and 'sha256' "
                       f"from its metadata to read it as it is)")


def _meta(text, path):
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise LogError(f"log: path {path!r}: its metadata is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise LogError(f"log: path {path!r}: its metadata is not a JSON object")
    return meta


def _is_text(head):
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:  # also a multi-byte character cut at the end of ``head``
        return False
    return all(c.isprintable() or c.isspace() for c in text)


def read(path, required=()):
    """Read and validate a CSV or NPZ log (module docstring); returns a ``Log`` in SI."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".csv", ".npz"):
        raise LogError(f"log: path {path!r}: expected a .csv or .npz file")
    if not os.path.exists(path):
        raise LogError(f"log: path {path!r}: no such file")
    if os.path.isdir(path):
        raise LogError(f"log: path {path!r}: a directory, expected a file")
    if os.path.getsize(path) == 0:
        raise LogError(f"log: path {path!r}: empty file")
    meta: Any = {}
    if ext == ".npz":
        with open(path, "rb") as f:
            head = f.read(64)
        if not head.startswith(b"PK"):  # np.load would read a .npy, or call text "pickled"
            kind = ("a single .npy array" if head.startswith(b"\x93NUMPY") else
                    "text" if _is_text(head) else "binary, not a zip archive")
            raise LogError(f"log: path {path!r}: not an .npz archive (it is {kind}; an .npz "
                           f"is numpy's zip of named columns, a CSV log needs the .csv "
                           f"extension)")
        try:
            with np.load(path, allow_pickle=False) as z:
                cols = {k: z[k] for k in z.files if k != "__meta__"}
                meta_text = str(z["__meta__"]) if "__meta__" in z.files else None
        except ValueError as e:
            if "allow_pickle" not in str(e):
                raise LogError(f"log: path {path!r}: not a readable .npz archive (truncated "
                               f"or corrupt: {type(e).__name__}: {e})") from None
            raise LogError(f"log: path {path!r}: holds a pickled (object) array, which "
                           f"hydrojax does not load (unpickling can run code); save the "
                           f"columns as numeric arrays") from None
        except (zipfile.BadZipFile, EOFError, OSError, KeyError) as e:
            raise LogError(f"log: path {path!r}: not a readable .npz archive (truncated or "
                           f"corrupt: {type(e).__name__}: {e})") from None
        if meta_text is not None:
            meta = _meta(meta_text, path)
    elif ext == ".csv":
        try:
            with open(path, newline="") as f:
                lines = f.read().splitlines()
        except (OSError, UnicodeDecodeError) as e:
            raise LogError(f"log: path {path!r}: not a readable text file ({e})") from None
        if lines and lines[0].startswith("#"):
            meta = _meta(lines[0][1:].strip() or "{}", path)
            lines = lines[1:]
        rows = list(csv.reader(lines))
        if not rows:
            raise LogError(f"log: path {path!r}: empty file")
        header = [h.strip() for h in rows[0]]
        dup = sorted({h for h in header if header.count(h) > 1})
        if dup:
            raise LogError(f"log: path {path!r}: column {dup[0]!r}: duplicate column")
        body = rows[1:]
        for i, r in enumerate(body):
            if len(r) != len(header):
                raise LogError(f"log: path {path!r}: row {i + 1}: {len(r)} values for "
                               f"{len(header)} columns")
        try:
            data = np.array(body, dtype=float).reshape(len(body), len(header))
        except ValueError as e:
            raise LogError(f"log: path {path!r}: non-numeric value ({e})") from None
        cols = {h: data[:, j] for j, h in enumerate(header)}
    else:
        raise LogError(f"log: path {path!r}: expected a .csv or .npz file")
    _check_recorded(cols, meta, path)
    try:
        log = validate(cols, required)
    except LogError as e:  # the schema's message, with the file it is about
        raise LogError(f"log: path {path!r}: {str(e).removeprefix('log: ')}") from None
    log.meta = meta
    return log


def from_si(t, signals, meta=None):
    """A validated ``Log`` from SI arrays keyed by their column names (the unit suffix says
    how they are written)."""
    raw = {"t": np.asarray(t, dtype=float)}
    for name, v in signals.items():
        raw[name] = np.asarray(v, dtype=float) / parse_column(name)[2]
    log = validate(raw)
    log.meta = dict(meta or {})
    return log
