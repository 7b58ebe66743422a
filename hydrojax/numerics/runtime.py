"""The process-wide JAX settings hydrojax needs, set only when asked (``configure``).

hydrojax simulates in float64: the chamber pressures (1e7 Pa) and the spool (1e-3 V) in one
state, and passivity margins of 1e-6 J over a 30 s run, are beyond float32. Importing
hydrojax changes nothing; a program enables float64 once, at its start, with
``hydrojax.configure()`` or ``jax.config.update("jax_enable_x64", True)``. The entry points
that build parameters or simulate check it (``require_x64``) and say how, rather than
computing silently in float32.
"""

import jax


def configure(*, compilation_cache=None):
    """Enable float64 for this process, and, given a folder, JAX's persistent compilation
    cache there (programs compiled by an earlier run are loaded, not recompiled)."""
    jax.config.update("jax_enable_x64", True)
    if compilation_cache is not None:
        jax.config.update("jax_compilation_cache_dir", str(compilation_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def require_x64(where):
    """Raise if float64 is off, naming the entry point ``where`` and the fix."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"{where}: hydrojax simulates in float64, and jax_enable_x64 is off: call "
            "hydrojax.configure() (or jax.config.update('jax_enable_x64', True)) at the start "
            "of your program, before creating any arrays")
