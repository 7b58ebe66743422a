"""The choices a simulation takes as objects: how it steps (``RK4``, ``Adaptive``) and how
reverse mode differentiates it (``Checkpointed``, ``DiscreteAdjoint``).

``integrate.simulate`` and ``teleop.simulate`` take ``solver=`` and ``adjoint=``; a pair
they cannot run together is a ``TypeError`` at the call (``check``), and a bad setting a
``ValueError`` when the object is built. The objects are frozen and hashable: a jitted
caller passes them as static arguments.

Why each exists (numbers in ``docs/performance.md``):

* ``RK4(substeps)``: classical RK4, ``substeps`` steps per sample with the input held (the
  thesis's 1 kHz zero-order hold); the sampled-data laws need it, since their output jumps
  at every sample instant.
* ``Adaptive(rtol, atol, max_steps)``: diffrax's Tsit5 with a PI controller, for the
  continuous-time law only (``hydrojax.numerics.adaptive``).
* ``Checkpointed(samples, substeps)``: reverse mode through JAX's transpose of the scan,
  storing one state per sample and recomputing the sample's sub-steps (``samples``), and
  differentiating each sub-step as straight-line code (``substeps``). Both on, a 30 s,
  1 kHz run needs O(30 000 x state) memory; both off stores every intermediate. With
  ``Adaptive`` it is diffrax's recursive checkpointing (the flags do not apply).
* ``DiscreteAdjoint()``: the adjoint of the same RK4 map computed across time
  (``hydrojax.numerics.adjoint``): the same gradient to rounding, O(samples x state)
  memory, reverse mode only (not ``jacfwd``), ``RK4`` only.
"""

import dataclasses
import numbers

SUBSTEPS = 10  # RK4 steps per 1 ms sample (``hydrojax.numerics.integrate``, "Stiffness")
RTOL = 1e-6  # relative tolerance: 1.8e-5 of each state's range on the digging task
ATOL = 1e-9  # absolute tolerance (SI units: m, m/s, Pa, rad, ...)
MAX_STEPS = 1_000_000


@dataclasses.dataclass(frozen=True)
class RK4:
    """Classical RK4 with ``substeps`` (int >= 1) steps of ``dt / substeps`` per sample.

    Raises:
        ValueError: ``substeps`` is not an integer >= 1.
    """

    substeps: int = SUBSTEPS

    def __post_init__(self):
        if isinstance(self.substeps, bool) or not (
                isinstance(self.substeps, numbers.Integral) and self.substeps >= 1):
            raise ValueError(f"RK4: substeps: expected an integer >= 1, got {self.substeps!r}")


@dataclasses.dataclass(frozen=True)
class Adaptive:
    """Error-controlled Tsit5 (diffrax): each step keeps every state component's local error
    below ``atol + rtol |y_i|`` (``rtol``, ``atol`` in (0, 1); ``atol`` in SI units), in at
    most ``max_steps`` steps; a run that needs more is returned as NaN.

    Raises:
        ValueError: a tolerance outside (0, 1), or ``max_steps`` not an integer >= 1.
    """

    rtol: float = RTOL
    atol: float = ATOL
    max_steps: int = MAX_STEPS

    def __post_init__(self):
        for name in ("rtol", "atol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and 0 < v < 1):
                raise ValueError(f"Adaptive: {name}: expected a number in (0, 1), got {v!r}")
        if isinstance(self.max_steps, bool) or not (
                isinstance(self.max_steps, numbers.Integral) and self.max_steps >= 1):
            raise ValueError(f"Adaptive: max_steps: expected an integer >= 1, got "
                             f"{self.max_steps!r}")


@dataclasses.dataclass(frozen=True)
class Checkpointed:
    """Reverse mode through the scan's transpose, with ``jax.checkpoint`` around each sample
    (``samples``) and each RK4 sub-step (``substeps``)."""

    samples: bool = True
    substeps: bool = True


@dataclasses.dataclass(frozen=True)
class DiscreteAdjoint:
    """Reverse mode by the discrete adjoint of the RK4 map (``hydrojax.numerics.adjoint``)."""


SOLVERS = (RK4, Adaptive)
ADJOINTS = (Checkpointed, DiscreteAdjoint)


def check(solver, adjoint, where: str) -> None:
    """Raise ``TypeError`` naming ``where`` unless ``solver`` is an ``RK4`` or ``Adaptive``,
    ``adjoint`` a ``Checkpointed`` or ``DiscreteAdjoint``, and the pair one that runs
    (``DiscreteAdjoint`` differentiates RK4 only)."""
    if not isinstance(solver, SOLVERS):
        raise TypeError(f"{where}: solver: expected hydrojax.RK4(substeps) or "
                        f"hydrojax.Adaptive(rtol, atol, max_steps), got {solver!r}")
    if not isinstance(adjoint, ADJOINTS):
        raise TypeError(f"{where}: adjoint: expected hydrojax.Checkpointed(...) or "
                        f"hydrojax.DiscreteAdjoint(), got {adjoint!r}")
    if isinstance(solver, Adaptive) and isinstance(adjoint, DiscreteAdjoint):
        raise TypeError(f"{where}: adjoint=DiscreteAdjoint() differentiates the RK4 map; "
                        "solver=Adaptive(...) is differentiated by diffrax's checkpointing "
                        "(adjoint=Checkpointed())")
