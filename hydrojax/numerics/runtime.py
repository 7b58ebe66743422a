"""The process-wide JAX settings hydrojax needs, set only when asked (``configure``).

hydrojax simulates in float64: the chamber pressures (1e7 Pa) and the spool (1e-3 V) in one
state, and passivity margins of 1e-6 J over a 30 s run, are beyond float32. Importing
hydrojax changes nothing; a program enables float64 once, at its start, with
``hydrojax.configure()`` or ``jax.config.update("jax_enable_x64", True)``. The entry points
that build parameters or simulate check it (``require_x64``) and say how, rather than
computing silently in float32.
"""

import os

import jax


def configure(*, compilation_cache=None):
    """Enable float64 for this process, and, given a folder, JAX's persistent compilation
    cache there (programs compiled by an earlier run are loaded, not recompiled)."""
    jax.config.update("jax_enable_x64", True)
    if compilation_cache is not None:
        jax.config.update("jax_compilation_cache_dir", str(compilation_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def cpu_devices_per_core():
    """Ask JAX for one CPU device per core this process may run on, so that a batch
    sharded over ``jax.devices()`` (a sweep) keeps every core busy: XLA CPU does not split
    one device's batch-wide kernels across threads (docs/sweep.md, "Devices, processes,
    hosts"). ``hydrojax sweep`` calls it at its start.

    A process-wide setting, made only when asked (never on import), only before JAX's
    backend has started, and only where the user has not chosen a count
    (``JAX_NUM_CPU_DEVICES``, or ``--xla_force_host_platform_device_count`` in
    ``XLA_FLAGS``); otherwise the process is left as it is. One-trajectory programs run
    slower in a process with several CPU devices (docs/performance.md, "sweep_e2e"), so
    only the sweep asks.

    Returns:
        int | None: the device count asked for, or ``None`` where nothing was changed.
    """
    if ("JAX_NUM_CPU_DEVICES" in os.environ
            or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")):
        return None
    cores = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
             else os.cpu_count() or 1)
    try:
        jax.config.update("jax_num_cpu_devices", cores)
    except RuntimeError:  # the backend has started: the host program's devices stand
        return None
    return cores


def require_x64(where):
    """Raise if float64 is off, naming the entry point ``where`` and the fix."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"{where}: hydrojax simulates in float64, and jax_enable_x64 is off: call "
            "hydrojax.configure() (or jax.config.update('jax_enable_x64', True)) at the start "
            "of your program, before creating any arrays")
