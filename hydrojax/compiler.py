"""XLA CPU settings that hydrojax picks, each measured (``docs/results.md``, "Compiler").

The closed loop is thousands of scalar operations per vector-field evaluation (the
locked-system controllers take nested Lie derivatives, (5.16)/(5.28)). XLA CPU's newer
MLIR fusion emitters compile such programs 1.2–1.8x slower than its classic elemental
emitters, and the code they produce runs a single trajectory 1.2–1.8x slower; for the
batched structure-of-arrays program of a locked2 sweep, whose kernels are vectors over the
batch, they are 1.5x faster at batch 256 (``python -m experiments.bench_compiler``). So, at
import, before JAX starts its CPU backend, hydrojax
adds ``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS`` (process-wide), and the
sweep's batched program asks for the fusion emitters back with ``BATCHED`` (per-program
``compiler_options``). Results agree to rounding (the emitters' transcendental functions
differ in the last bits; tested).

The flag is applied only where it is known to exist (an unknown name in ``XLA_FLAGS`` is a
fatal error at backend start): jaxlib versions in ``TESTED``. It is not applied when
``HYDROJAX_XLA_DEFAULTS=0``, when ``XLA_FLAGS`` already names it (yours wins), or when the
backend started before hydrojax was imported (then it cannot take effect). ``APPLIED``
says whether hydrojax's setting is in force. Setting the flag also sets ``MARK`` in the
environment, so a child process (a test worker, a sweep's second process) that inherits
``XLA_FLAGS`` knows the flag is hydrojax's, not the user's, and still asks for ``BATCHED``.

``BATCHED`` also asks for 512-bit vectors (``WIDTH``) where the CPU has AVX-512: LLVM's
default of 256 bits left the batched locked2 sweep 1.24x slower (0.2 s at batch 256,
alternating rounds in one process, ``docs/sweep.md`` round 6). A vector width changes no
element's arithmetic (the SoA program has no reductions).
"""

import os

import jaxlib

FLAG = "xla_cpu_use_fusion_emitters"
TESTED = ((0, 10), (0, 11))  # [low, high) jaxlib (major, minor) with the flag, tested
MARK = "HYDROJAX_XLA_APPLIED"
WIDTH = "xla_cpu_prefer_vector_width"


def _version():
    try:
        return tuple(int(p) for p in jaxlib.__version__.split(".")[:2])
    except ValueError:
        return None


def _tested(v):
    return v is not None and TESTED[0] <= v < TESTED[1]


def _backend_started():
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume started, stay out
        return True


def _apply():
    flags = os.environ.get("XLA_FLAGS", "")
    ours = f"--{FLAG}=false"
    if os.environ.get("HYDROJAX_XLA_DEFAULTS", "1") == "0":
        return False
    if os.environ.get(MARK) == ours and ours in flags.split():
        return True  # inherited from a hydrojax process: hydrojax's setting, in force
    v = _version()
    if FLAG in flags or not _tested(v) or _backend_started():
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {ours}".strip()
    os.environ[MARK] = ours
    return True


def _avx512():
    try:
        with open("/proc/cpuinfo") as f:
            return "avx512f" in f.read()
    except OSError:
        return False


APPLIED = _apply()
# per-program options for the batched sweep programs: the fusion emitters back on, and
# 512-bit vectors where the CPU has them (LLVM's default prefers 256)
BATCHED = (({FLAG: True} if APPLIED else {})
           | ({WIDTH: 512} if _tested(_version()) and _avx512() else {}))

