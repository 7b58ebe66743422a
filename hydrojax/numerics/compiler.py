"""XLA CPU options that hydrojax's own programs ask for, per program. Nothing here touches
the process: no ``XLA_FLAGS``, no ``jax.config``.

The closed loop is thousands of scalar operations per vector-field evaluation (the
locked-system controllers take nested Lie derivatives, (5.16)/(5.28)). For such a program
run one trajectory at a time XLA CPU's classic elemental emitters compile faster, and
give faster code, than its newer MLIR fusion emitters; for the batched
structure-of-arrays program of a sweep, whose kernels are vectors over the batch, the
fusion emitters win, with 512-bit vectors where the CPU has AVX-512
(``docs/performance.md``, "Compiler"). So ``options()`` asks for the classic emitters for
one trajectory and ``options(batched=True)`` keeps the fusion emitters and asks for
512-bit vectors. Both agree to rounding (tested): a vector width changes no element's
arithmetic, and the emitters' transcendental functions differ in the last bits.

The options are given only on the CPU backend and only for the jaxlib versions in
``TESTED`` (an option XLA does not know is an error); elsewhere ``options`` is ``{}``.
``jit(fn, batched=...)`` is ``jax.jit`` with them.
"""

import functools

import jax
import jaxlib

FLAG = "xla_cpu_use_fusion_emitters"
WIDTH = "xla_cpu_prefer_vector_width"
TESTED = ((0, 10), (0, 11))  # [low, high) jaxlib (major, minor) with both options, tested


def _version():
    try:
        return tuple(int(p) for p in jaxlib.__version__.split(".")[:2])
    except ValueError:
        return None


def tested():
    """Whether this jaxlib is one the options were tested on."""
    v = _version()
    return v is not None and TESTED[0] <= v < TESTED[1]


@functools.cache
def _avx512():
    try:
        with open("/proc/cpuinfo") as f:
            return "avx512f" in f.read()
    except OSError:
        return False


def options(batched=False):
    """``compiler_options`` for a hydrojax program on this backend: one trajectory (the
    classic emitters) or a batch (the fusion emitters, wide vectors on AVX-512)."""
    if not tested() or jax.default_backend() != "cpu":
        return {}
    if batched:
        return {WIDTH: 512} if _avx512() else {}
    return {FLAG: False}


def jit(fn, *, batched=False, **kw):
    """``jax.jit(fn, **kw)`` compiled with ``options(batched)``."""
    return jax.jit(fn, compiler_options=options(batched), **kw)
