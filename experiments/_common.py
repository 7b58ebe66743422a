"""What every experiment script shares: the output folder, JSON writing, and parameter sets
scaled off the nominal (the fits' starting points)."""

import dataclasses
import json
import math
import os
import sys

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out")


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _clean(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # JSON has no inf/nan; null says "not a number" explicitly
    return obj


def write_json(name, obj, out_dir=OUT):
    """``out_dir/name.json`` (NaN/inf as null); returns the path (logged on stderr)."""
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, f"{name}.json")
    obj = _clean(obj)
    with open(path, "w") as f:  # compact: the plotted series make indented files large
        json.dump(obj, f, separators=(",", ":"))
    log(f"wrote {path}")
    return path


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def scaled(p, **groups):
    """``p`` with fields of its sub-pytrees scaled: ``scaled(p, valve={"KQ": 1.3})``."""
    out = p
    for group, fields in groups.items():
        sub = getattr(out, group)
        sub = dataclasses.replace(sub, **{f: getattr(sub, f) * k for f, k in fields.items()})
        out = dataclasses.replace(out, **{group: sub})
    return out
