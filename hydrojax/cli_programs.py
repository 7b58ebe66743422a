"""The command line's traced programs, kept between runs so that a repeated command skips
tracing as well as compiling.

JAX's persistent compilation cache (``cli_checks.cache_dir``) saves XLA's compile, but its
key is the lowered program, so every run still traces and lowers the closed loop first:
about 3 s of a 0.5 s ``hydrojax simulate`` rerun. ``stored(name, build, key)`` traces
``build()`` once, saves it with ``jax.export`` in the compilation cache's folder
(``programs/``) and, on a later run with the same key, loads it instead (milliseconds), so
only the cached compile and the run itself remain. Without a persistent compilation cache
(``HYDROJAX_CACHE_DIR=off``) nothing is stored: the executable would be compiled anew anyway.

The file is named by a hash of everything the program depends on: the source of the
``hydrojax`` and ``identification`` packages, the jax and jaxlib versions, the backend, the
program's name and key (the command's settings), the inputs' shapes and dtypes, and the
compiler options. A missing, unreadable or stale file is rebuilt; a folder that cannot be
written is skipped. A program ``jax.export`` cannot serialise runs traced as before.
"""

import functools
import hashlib
import os
import pickle
import time
import warnings

import jax

from hydrojax import compiler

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


def _digest(name, key, leaves, in_tree, batched):
    import jaxlib

    parts = (FORMAT, source_hash(), jax.__version__, jaxlib.__version__,
             jax.default_backend(), bool(jax.config.jax_enable_x64), name, repr(key),
             str(in_tree), [(tuple(a.shape), str(a.dtype)) for a in leaves],
             sorted(compiler.options(batched).items()))
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:32]


def _load(path):
    from jax import export

    try:
        with open(path, "rb") as f:
            blob = pickle.load(f)
        return export.deserialize(bytearray(blob["exported"])), blob["out_tree"]
    except Exception:  # missing, truncated, or written by another version: rebuild it
        return None


def _save(path, blob):
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
        old = sorted((os.path.join(os.path.dirname(path), f)
                      for f in os.listdir(os.path.dirname(path)) if f.endswith(".jaxexport")),
                     key=os.path.getmtime, reverse=True)[KEEP:]
        for f in old:
            os.remove(f)
    except OSError:  # a read-only cache folder costs the next run its tracing, no more
        pass


def stored(name, build, key, *, batched=False, folder=None, log=None):
    """A callable that runs the jitted function ``build()`` returns, traced at most once
    per (source, key, input shapes).

    ``build``: a function of no arguments returning the function to run (called only when
    no stored program matches, so the setup it closes over is not rebuilt on a rerun).
    ``key``: whatever ``build``'s function depends on besides its inputs (its ``repr`` is
    hashed). Inputs and outputs are pytrees of arrays. ``folder``: default
    ``programs/`` in JAX's compilation cache folder, if one is set (else traced each time).
    ``log(message)``: told each phase (tracing, compiling or loading, running).
    """
    log = log or (lambda message: None)

    def run(*args):
        leaves, in_tree = jax.tree_util.tree_flatten(args)
        base = folder or (jax.config.jax_compilation_cache_dir
                          and os.path.join(jax.config.jax_compilation_cache_dir, "programs"))
        path = base and os.path.join(
            base, _digest(name, key, leaves, in_tree, batched) + ".jaxexport")
        got = _load(path) if path and os.path.exists(path) else None
        t0 = time.perf_counter()
        if got is None:
            log("tracing the program" + (" (kept for the next run)" if path else "") + " ...")
            fn = build()
            got = _export(fn, leaves, in_tree, batched)
            if got is None:  # not serialisable: run it traced
                return compiler.jit(fn, batched=batched)(*args)
            if path:
                _save(path, got[2])
        exported, out_tree = got[:2]
        log("compiling (or loading the compiled program) ...")
        compiled = compiler.jit(exported.call, batched=batched).lower(*leaves).compile()
        t1 = time.perf_counter()
        log(f"ready in {t1 - t0:.1f} s; running ...")
        out = jax.block_until_ready(compiled(*leaves))
        log(f"ran in {time.perf_counter() - t1:.1f} s")
        return jax.tree_util.tree_unflatten(out_tree, out)

    return run


def _export(fn, leaves, in_tree, batched):
    from jax import export

    box = {}

    def flat(*xs):
        out = fn(*jax.tree_util.tree_unflatten(in_tree, xs))
        out_leaves, box["tree"] = jax.tree_util.tree_flatten(out)
        return out_leaves

    try:
        exported = export.export(compiler.jit(flat, batched=batched))(
            *[jax.ShapeDtypeStruct(a.shape, a.dtype) for a in leaves])
        blob = pickle.dumps({"exported": bytes(exported.serialize()), "out_tree": box["tree"]})
    except Exception as e:  # e.g. a custom call outside export's stable set, no flatbuffers
        warnings.warn(f"hydrojax: program not stored between runs ({type(e).__name__}: {e})",
                      stacklevel=3)
        return None
    return exported, box["tree"], blob
