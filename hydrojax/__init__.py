"""hydrojax: a differentiable JAX simulator of Krishnaswamy's (2004) passive hydraulic
teleoperator.

The package is layered, lowest first (``docs/modules.md``; ``tests/test_layers.py``):
``numerics`` (integrators, adjoints, compiler options), ``io`` (units, log files, atomic
writes), ``plant`` (parameters, chapter-3 models, environment, rig, plant files),
``controllers`` (chapters 5-6), ``teleop`` (the closed loop), ``passivity`` (numerical
verification), ``studies`` (sweeps, synthetic logs) and ``cli``; ``identification`` is a
package of its own beside them.

Importing it changes no global state. Simulation runs in float64: call
``hydrojax.configure()`` (or ``jax.config.update("jax_enable_x64", True)``) once at the
start of a program (``hydrojax.numerics.runtime``)."""

import importlib

from hydrojax.numerics.integrate import SimulationError, Trajectory, check_finite, simulate
from hydrojax.numerics.runtime import configure
from hydrojax.numerics.solvers import RK4, Adaptive, Checkpointed, DiscreteAdjoint
from hydrojax.plant.models.slave import SlaveState
from hydrojax.plant.params import (
    ActuatorParams,
    BackhoeParams,
    JoystickParams,
    Params,
    Smoothing,
    SpoolParams,
    ValveParams,
    default_params,
    default_spool,
    sharp,
    with_fluid,
)

__version__ = "0.1.0"

# the layers load on first use, so `import hydrojax` (and every CLI command) pays only for
# what it touches
_LAZY = ("controllers", "io", "numerics", "passivity", "plant", "studies", "teleop")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"hydrojax.{name}")
    raise AttributeError(f"module 'hydrojax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "RK4", "ActuatorParams", "Adaptive", "BackhoeParams", "Checkpointed", "DiscreteAdjoint",
    "JoystickParams", "Params", "SimulationError", "SlaveState", "Smoothing", "SpoolParams",
    "Trajectory", "ValveParams", "check_finite", "configure", "controllers", "default_params",
    "default_spool", "io", "numerics", "passivity", "plant", "sharp", "simulate", "studies",
    "teleop", "with_fluid",
]
