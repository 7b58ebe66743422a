"""What every experiment script shares: the output folder, JSON writing, timing, and
parameter sets scaled off the nominal (the fits' starting points)."""

import dataclasses
import json
import math
import os
import sys
import time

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


def alternating(progs, *args, rounds=3):
    """Each program run once per round, in turn (after a warm-up call each): every run's
    seconds. This machine's speed drifts within seconds; alternating puts the programs
    whose ratio is quoted under the same conditions."""
    import jax

    for f in progs.values():
        jax.block_until_ready(f(*args))
    times = {k: [] for k in progs}
    for _ in range(rounds):
        for k, f in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[k].append(time.perf_counter() - t0)
    return times


def best_of(fn, *args, repeat=3):
    """The fastest of ``repeat`` runs after a warm-up (compile) call (s)."""
    return min(alternating({"fn": fn}, *args, rounds=repeat)["fn"])


def run_process(argv, env=None):
    """Run ``argv`` to its end: ``(returncode, stdout, stderr, peak_rss_gib)``, the last the
    child's peak resident memory (``wait4``'s ``ru_maxrss``, Linux's KiB; it covers the
    largest of the child and the processes it waited for). Where ``os.wait4`` is missing,
    ``peak_rss_gib`` is None."""
    import subprocess
    import tempfile

    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        p = subprocess.Popen(argv, env=env, stdout=out, stderr=err, text=True)
        if hasattr(os, "wait4"):
            _, status, usage = os.wait4(p.pid, 0)
            p.returncode = os.waitstatus_to_exitcode(status)
            peak = usage.ru_maxrss / 2**20
        else:
            p.wait()
            peak = None
        out.seek(0)
        err.seek(0)
        return p.returncode, out.read(), err.read(), peak
