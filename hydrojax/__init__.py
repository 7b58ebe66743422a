"""hydrojax: a differentiable JAX simulator of Krishnaswamy's (2004) passive hydraulic
teleoperator.

Importing it changes no global state. Simulation runs in float64: call
``hydrojax.configure()`` (or ``jax.config.update("jax_enable_x64", True)``) once at the
start of a program (``hydrojax.runtime``)."""

import importlib

from hydrojax import compiler, integrate, smooth, trig
from hydrojax.integrate import SimulationError, Trajectory, check_finite, simulate
from hydrojax.models.slave import SlaveState
from hydrojax.params import (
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
)
from hydrojax.runtime import configure

__version__ = "0.1.0"

# the heavier subpackages load on first use, so `import hydrojax` (and every CLI command)
# pays only for what it touches
_LAZY = ("controllers", "environment", "models", "passivity", "soa", "sweep", "teleop")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"hydrojax.{name}")
    raise AttributeError(f"module 'hydrojax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "ActuatorParams", "BackhoeParams", "JoystickParams", "Params", "SimulationError",
    "SlaveState", "Smoothing", "SpoolParams", "Trajectory", "ValveParams", "check_finite",
    "compiler", "configure", "controllers", "default_params", "default_spool", "environment",
    "integrate", "models", "passivity",
    "sharp", "simulate", "smooth", "soa", "sweep", "teleop", "trig",
]
