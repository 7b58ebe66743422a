"""Parameter identification on top of hydrojax (docs/identification.md): ``parameters``
(which leaves move, transforms, scaling), ``core`` (LM / Gauss-Newton / optax fits,
checkpoints, standard errors, identifiability), ``valve`` (Fig. 3.5), ``inertia``
(Fig. 3.7)."""

from identification import core, inertia, parameters, valve
from identification.core import FitResult, fit

__all__ = ["FitResult", "core", "fit", "inertia", "parameters", "valve"]
