"""The command line's checks, made before any computation: argparse types for numbers and
paths, one-line errors (``Parser``), the memory a run will hold against what the machine
has, and the compilation cache's folder."""

import argparse
import math
import os
import sys

from hydrojax.numerics.integrate import SAMPLE_DT


class Parser(argparse.ArgumentParser):
    """argparse, with a bad argument reported in one line on stderr (exit 2)."""

    def error(self, message):
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)


def _number(text, what):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


#: the ceilings every size on the command line is checked against before any work
#: (docs/cli.md, "Limits")
LIMITS = {"duration_s": 3600.0, "substeps": 1000, "samples": 1_000_000, "chunk": 4096,
          "bits": 32, "seed": 2**32 - 1, "steps": 100_000, "processes": 1024,
          "noise": 1000.0, "start_scale": 1000.0, "points": 1_000_000}
#: the fewest 1 kHz samples a run must have to mean anything (verify: a verdict)
MIN_SAMPLES = {"run": 10, "verdict": 100}


def seconds(text):
    """A finite duration > 0 (s), at most ``LIMITS["duration_s"]``."""
    v = _number(text, "a finite number of seconds > 0")
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, got {text!r}")
    if v > LIMITS["duration_s"]:
        raise argparse.ArgumentTypeError(f"expected at most {LIMITS['duration_s']:g} s (an "
                                         f"hour of simulated time), got {text!r}")
    return v


def at_most(kind, limit):
    """A finite number > 0 and at most ``limit`` (``kind`` names it in the message)."""
    def check(text):
        v = positive(text)
        if v > limit:
            raise argparse.ArgumentTypeError(f"expected {kind} at most {limit:g}, got {text!r}")
        return v
    return check


def positive(text):
    v = _number(text, "a finite number > 0")
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def nonnegative(text):
    v = _number(text, "a finite number >= 0")
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def fraction(text):
    """A number strictly between 0 and 1 (a tolerance)."""
    v = _number(text, "a number in (0, 1)")
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}")
    return v


def count(low, high=None):
    """An integer in ``[low, high]`` (``high``: none when None)."""
    def check(text):
        what = (f"expected an integer >= {low}" if high is None else
                f"expected an integer from {low} to {high}") + f", got {text!r}"
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(what) from None
        if v < low or (high is not None and v > high):
            raise argparse.ArgumentTypeError(what)
        return v
    return check


def seed(text):
    """A random seed: an integer from 0 to 2**32 - 1 (numpy's and JAX's range)."""
    return count(0, LIMITS["seed"])(text)


def _writable_parent(path):
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise argparse.ArgumentTypeError(f"{path!r}: the folder {parent!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"{path!r}: the folder {parent!r} is not writable")


def out_file(*exts):
    """A file to write: its folder exists and is writable, it is not a folder, and its
    extension is one of ``exts`` (any if none)."""
    def check(text):
        if exts and os.path.splitext(text)[1].lower() not in exts:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a {' or '.join(exts)} path")
        if os.path.isdir(text):
            raise argparse.ArgumentTypeError(f"{text!r}: a folder, expected a file path")
        _writable_parent(text)
        return text
    return check


def out_dir(text):
    """A folder to write into: an existing writable folder, or one that can be made."""
    if os.path.exists(text):
        if not os.path.isdir(text):
            raise argparse.ArgumentTypeError(f"{text!r}: a file, expected a folder")
        if not os.access(text, os.W_OK):
            raise argparse.ArgumentTypeError(f"{text!r}: the folder is not writable")
        return text
    _writable_parent(text)
    return text


def in_file(*exts):
    """A file to read: it exists, is a file, is not empty, has one of ``exts``."""
    def check(text):
        if exts and os.path.splitext(text)[1].lower() not in exts:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a {' or '.join(exts)} file")
        if not os.path.exists(text):
            raise argparse.ArgumentTypeError(f"{text!r}: no such file")
        if not os.path.isfile(text):
            raise argparse.ArgumentTypeError(f"{text!r}: not a file")
        if os.path.getsize(text) == 0:
            raise argparse.ArgumentTypeError(f"{text!r}: empty file")
        return text
    return check


def available_memory():
    """Bytes of memory available to a new allocation (``MemAvailable``; else the physical
    memory; None if unknown)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


# state and logged signals per sample (TeleopState's 32 floats, the signals' ~10), and the
# copies a run holds of them (the scan's stack, the signals, the host copy)
FLOATS_PER_SAMPLE, COPIES = 42, 3


def run_bytes(duration, floats=FLOATS_PER_SAMPLE):
    """The bytes one run of ``duration`` s holds: ``floats`` per 1 kHz sample, in
    ``COPIES`` copies."""
    samples = math.ceil((duration or 0.0) / SAMPLE_DT) + 1
    return samples * floats * 8 * COPIES


def check_memory(what, nbytes, fraction=0.8):
    """Refuse (``ValueError``, naming ``what``) a run whose estimated memory exceeds
    ``fraction`` of the available memory."""
    avail = available_memory()
    if avail is not None and nbytes > fraction * avail:
        raise ValueError(f"{what}: the run would hold about {nbytes / 2**30:.3g} GiB, and "
                         f"{avail / 2**30:.3g} GiB are available; shorten it")


def cache_dir():
    """The folder of JAX's persistent compilation cache for the command line:
    ``$HYDROJAX_CACHE_DIR`` (empty or ``off``: no cache), else
    ``$XDG_CACHE_HOME/hydrojax``, else ``~/.cache/hydrojax``."""
    env = os.environ.get("HYDROJAX_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "hydrojax")
