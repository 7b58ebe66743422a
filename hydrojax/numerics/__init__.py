"""The numerical layer: nothing here knows the teleoperator.

* ``solvers``: the strategy objects a simulation takes (``RK4``, ``Adaptive``;
  ``Checkpointed``, ``DiscreteAdjoint``);
* ``rk4``, ``integrate``: fixed-step RK4 at the sample rate, with a zero-order hold or a
  sampled-data controller; ``adjoint``: its discrete adjoint; ``adaptive``: diffrax's
  error-controlled step at the sample rate; ``soa``: the structure-of-arrays evaluator of a
  batched program;
* ``smooth``, ``trig``, ``linalg``: smoothed signs and saturations, sines of sums, small
  dense algebra written out for XLA;
* ``paths``: dotted paths into parameter pytrees (``"valve.KQ"``);
* ``runtime``, ``compiler``: float64 and the compilation cache (``configure``), and the XLA
  options hydrojax's own programs ask for, per program.
"""
