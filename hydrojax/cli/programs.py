"""The command line's compiled programs, kept between runs so that a repeated command
neither traces nor compiles.

JAX's persistent compilation cache (``cli_checks.cache_dir``) saves XLA's compile, but its
key is the lowered program, so every run would still trace and lower the closed loop
first: about 3 s of a 0.5 s ``hydrojax simulate`` rerun. ``stored(name, build, key)``
compiles ``build()``'s function once, saves the executable
(``jax.experimental.serialize_executable``) in the compilation cache's folder
(``programs/``) and, on a later run with the same key, loads it instead: only loading the
executable (~0.7 s for the closed loop) and the run itself remain. Without a persistent
compilation cache (``HYDROJAX_CACHE_DIR=off``) nothing is stored.

The file is named by a hash of everything the program depends on: the source of the
``hydrojax`` and ``identification`` packages, the jax and jaxlib versions, the backend and
the CPU's instruction-set flags (an executable is machine code), the program's name and
key (the command's settings), the inputs' shapes and dtypes, the compiler options and
``XLA_FLAGS`` (an executable compiled under other flags may lack the kernels it calls). A
missing, unreadable or stale file is rebuilt; a folder that cannot be written is skipped;
if the executable cannot be serialised (a program that calls back into Python, as
diffrax's checks in ``method="adaptive"`` do), the program runs compiled as usual. The
progress log says whether the program was kept.
"""

import concurrent.futures
import functools
import hashlib
import os
import pickle
import time

import jax

from hydrojax.numerics import compiler

_PACKAGES = ("hydrojax", "identification")
FORMAT = 1  # bump when the stored layout changes
KEEP = 64  # stored programs kept per folder, newest first (each source edit makes new ones)


@functools.cache
def source_hash():
    """sha256 of the source of the packages a stored program may contain."""
    h = hashlib.sha256()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for pkg in _PACKAGES:
        for d, dirs, files in sorted(os.walk(os.path.join(root, pkg))):
            dirs.sort()
            for f in sorted(files):
                if f.endswith(".py"):
                    path = os.path.join(d, f)
                    h.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as fh:
                        h.update(fh.read())
    return h.hexdigest()


@functools.cache
def _machine():
    """The CPU's model and instruction-set flags (Linux), or the platform string."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("flags", "model name"))]
        return hashlib.sha256("".join(sorted(set(lines))).encode()).hexdigest()[:16]
    except OSError:
        return platform.machine() + platform.processor()


def _cores():
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _digest(name, key, leaves, in_tree, batched):
    import jaxlib

    parts = (FORMAT, source_hash(), jax.__version__, jaxlib.__version__,
             jax.default_backend(), _machine(), bool(jax.config.jax_enable_x64), name,
             repr(key),
             str(in_tree), [(tuple(a.shape), str(a.dtype)) for a in leaves],
             sorted(compiler.options(batched).items()), os.environ.get("XLA_FLAGS", ""))
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:32]


def _load(path):
    from jax.experimental import serialize_executable

    try:
        with open(path, "rb") as f:
            blob, in_tree, out_tree = pickle.load(f)
        return serialize_executable.deserialize_and_load(blob, in_tree, out_tree)
    except Exception:  # missing, truncated, or written by another version: rebuild it
        return None


def _save(path, compiled):
    """Store the executable; returns why it was not stored, or None."""
    from jax.experimental import serialize_executable

    try:
        blob = pickle.dumps(serialize_executable.serialize(compiled))
    except Exception as e:  # e.g. a program that calls back into Python (diffrax's checks)
        return f"it cannot be serialised ({type(e).__name__})"
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
        old = sorted((os.path.join(os.path.dirname(path), f)
                      for f in os.listdir(os.path.dirname(path)) if f.endswith(".xla")),
                     key=os.path.getmtime, reverse=True)[KEEP:]
        for f in old:
            os.remove(f)
    except OSError:  # a read-only cache folder costs the next run its compile, no more
        return "its folder cannot be written"
    return None


def stored(name, build, key, *, batched=False, folder=None, log=None):
    """A callable that runs the jitted function ``build()`` returns, compiled at most once
    per (source, machine, key, input shapes).

    ``build``: a function of no arguments returning the function to run (called only when
    no stored program matches, so the setup it closes over is not rebuilt on a rerun).
    ``key``: whatever ``build``'s function depends on besides its inputs (its ``repr`` is
    hashed). Inputs and outputs are pytrees of arrays. ``folder``: default
    ``programs/`` in JAX's compilation cache folder, if one is set (else compiled each run).
    ``log(message)``: told each phase (tracing and compiling, or loading; running).

    ``run(*args)`` runs the program once; ``run.map(calls)`` runs it on each argument tuple
    of ``calls`` (all of the same shapes: one program), in up to one thread per core
    at once, and returns the outputs in order. One trajectory's program runs on one core
    and XLA releases the GIL while it runs, so two runs on two cores take the time of one.
    """
    log = log or (lambda message: None)

    def program(args):
        leaves, in_tree = jax.tree_util.tree_flatten(args)
        base = folder or (jax.config.jax_compilation_cache_dir
                          and os.path.join(jax.config.jax_compilation_cache_dir, "programs"))
        path = base and os.path.join(base, _digest(name, key, leaves, in_tree, batched) + ".xla")
        t0 = time.perf_counter()
        compiled = _load(path) if path and os.path.exists(path) else None
        if compiled is None:
            log("tracing and compiling the program ...")
            compiled = compiler.jit(build(), batched=batched).lower(*args).compile()
            why = _save(path, compiled) if path else "no cache folder is set"
            log("compiled; " + ("kept for the next run" if why is None else
                                f"not kept for the next run: {why}"))
        else:
            log("loading the compiled program ...")
        log(f"ready in {time.perf_counter() - t0:.1f} s; running ...")
        return compiled

    def map_(calls):
        calls = [tuple(c) for c in calls]
        compiled = program(calls[0])
        t1 = time.perf_counter()
        workers = max(1, min(len(calls), _cores()))
        if workers == 1:
            out = [jax.block_until_ready(compiled(*c)) for c in calls]
        else:
            with concurrent.futures.ThreadPoolExecutor(workers) as pool:
                out = list(pool.map(lambda c: jax.block_until_ready(compiled(*c)), calls))
        log(f"ran in {time.perf_counter() - t1:.1f} s"
            + (f" ({len(calls)} runs, {workers} at a time)" if len(calls) > 1 else ""))
        return out

    def run(*args):
        return map_([args])[0]

    run.map = map_
    return run
