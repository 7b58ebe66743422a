"""What every command prints: ``--json``'s one object on stdout, people's ``key: value``
lines, and progress on stderr (a tqdm bar on a terminal, plain lines elsewhere)."""

import json
import math
import sys
import time


def log(args, msg):
    if not getattr(args, "quiet", False):
        print(msg, file=sys.stderr)


def finite_json(obj):
    """JSON has no NaN/inf: non-finite numbers become null (and 'finite' says why)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy / jax scalars and arrays
        return finite_json(obj.tolist())
    return obj


def plain(v):
    """A value for people: floats to 4 significant digits, arrays and lists element-wise,
    nested tables one level deep."""
    v = finite_json(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(plain(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {plain(x)}" for k, x in v.items()) + "}"
    return "n/a" if v is None else str(v)


def lines(obj):
    """``key: value`` lines of a result (``plain`` values)."""
    return "\n".join(f"{k}: {plain(v)}" for k, v in obj.items())


class Progress:
    """Progress on stderr: a tqdm bar on a terminal; elsewhere (a log file, a pipe) plain
    lines, at most one per ``every`` seconds and always the last, with the ETA."""

    def __init__(self, args, what, total, unit, every=5.0):
        self.what, self.total, self.unit, self.every = what, total, unit, every
        self.quiet = getattr(args, "quiet", False)
        self.t0, self.last, self.bar, self.first = time.perf_counter(), -math.inf, None, None
        if not self.quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=what, unit=unit, file=sys.stderr,
                            dynamic_ncols=True)

    def __call__(self, done, note=""):
        if self.bar is not None:
            self.bar.update(done - self.bar.n)
            if note:
                self.bar.set_postfix_str(note, refresh=False)
            if done >= self.total:
                self.bar.close()
            return
        now = time.perf_counter()
        if self.first is None:  # the first update includes compiling: rates start after it
            self.first = (done, now)
        if self.quiet or (now - self.last < self.every and done < self.total):
            return
        self.last, elapsed = now, now - self.t0
        d0, t0 = self.first
        left = (f"~{(now - t0) / (done - d0) * (self.total - done):.0f} s left" if done > d0
                else "compiling included")
        print(f"{self.what}: {done}/{self.total} {self.unit}, {elapsed:.0f} s elapsed, {left}"
              + (f", {note}" if note else ""), file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def emit(args, obj, human):
    if args.json:
        print(json.dumps(finite_json(obj)))
    else:
        print(human)


def file_sha256(path):
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
