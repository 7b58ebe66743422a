"""Parameter identification on top of hydrojax (docs/identification.md): ``parameters``
(which leaves of any pytree move, transforms, scaling), ``core`` (LM / Gauss-Newton /
optax fits, status, resume files, standard errors white and robust, whiteness,
identifiability), ``shooting`` (multiple shooting for any model), ``hybrid`` (physics plus a
learned residual), ``filters``
(Savitzky-Golay derivatives), ``valve`` (Fig. 3.5), ``inertia`` (Fig. 3.7)."""

from identification import core, filters, hybrid, inertia, parameters, shooting, valve
from identification.core import FitResult, fit

__all__ = ["FitResult", "core", "filters", "fit", "hybrid", "inertia", "parameters",
           "shooting", "valve"]
