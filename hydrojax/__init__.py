"""hydrojax: a differentiable JAX simulator of Krishnaswamy's (2004) passive hydraulic
teleoperator. Simulation runs in float64 (``jax_enable_x64`` is switched on at import), and
XLA CPU's classic emitters are chosen before the backend starts (``hydrojax.compiler``)."""

import jax

jax.config.update("jax_enable_x64", True)

from hydrojax import compiler  # noqa: E402, I001  (before anything starts the backend)
from hydrojax import (  # noqa: E402
    controllers,
    environment,
    integrate,
    models,
    passivity,
    smooth,
    soa,
    sweep,
    teleop,
    trig,
)
from hydrojax.integrate import SimulationError, Trajectory, check_finite, simulate  # noqa: E402
from hydrojax.models.slave import SlaveState  # noqa: E402
from hydrojax.params import (  # noqa: E402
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

__version__ = "0.1.0"

__all__ = [
    "ActuatorParams", "BackhoeParams", "JoystickParams", "Params", "SimulationError",
    "SlaveState", "Smoothing", "SpoolParams", "Trajectory", "ValveParams", "check_finite",
    "compiler", "controllers", "default_params", "default_spool", "environment", "integrate",
    "models", "passivity",
    "sharp", "simulate", "smooth", "soa", "sweep", "teleop", "trig",
]
