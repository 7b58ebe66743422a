"""Adaptive-step integration of a continuous-time field, logged at the sample rate, by
diffrax: Tsitouras' 5(4) Runge-Kutta pair (``diffrax.Tsit5``) with a PI step-size
controller (``diffrax.PIDController``), the states read off its dense output at each
sample instant (``diffrax.SaveAt(ts=...)``).

Why. The continuous-time closed loop (``teleop.Controller(sampled=False)``) is hardly
stiff: its fastest mode over the first second of the digging task is a real one at
1500-2000 s⁻¹ (|λ|h ≈ 0.2 at the default 10 RK4 sub-steps of 100 µs). What sets a fixed
step there is a few short transients: the pressures' lightly damped ringing of the first
~50 ms, and the moments a link sticks. To keep those within 1e-4 of each state's range
the fixed RK4 needs 16 sub-steps of every 1 ms sample. An error-controlled step is small
there and several ms long elsewhere (``docs/performance.md``, "forward"). A sampled-data
law holds
its output over each sample, so it has a discontinuity at every sample instant and gains
nothing from an adaptive step: ``rk4.sample_loop`` remains the integrator for those.

Tolerances. Each step keeps the local error estimate of every state component ``i`` below
``atol + rtol |y_i|`` (diffrax's RMS norm of the ratio). The states are integrated as one
flat vector (``jax.flatten_util.ravel_pytree``): one array for the solver's own
arithmetic, not one per small leaf (``docs/performance.md``, "forward").

Failure. A run that needs more than ``max_steps`` steps, or whose step size collapses, is
returned as NaN (``Trajectory.finite`` is then False, and ``integrate.check_finite`` says
so) instead of raising inside a jitted or vmapped caller.

Differentiable in reverse mode through diffrax's checkpointed adjoint
(``RecursiveCheckpointAdjoint``), jittable and vmappable; the tolerances are static
(``solvers.Adaptive``).
"""

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from hydrojax.numerics import solvers


def sample_states(field, y0, args, n: int, dt: float, t0: float = 0.0,
                  solver: solvers.Adaptive = solvers.Adaptive()):
    """The states at ``t0 + k dt``, k = 1 ... n, of ``dy/dt = field(t, y, None, args)``.

    Args:
        field: ``field(t, y, None, args) -> dy/dt``.
        y0: the initial state (a pytree of float arrays).
        args: the field's parameters (traced).
        n, dt, t0: the number of samples, their period (s) and the start time (s).
        solver: the tolerances and the step budget (``solvers.Adaptive``).

    Returns:
        ``(ys, steps)``: the states, shaped like ``y0`` with a leading axis n on every leaf
        (NaN throughout for a failed run), and the number of steps taken.
    """
    import diffrax  # imported here: importing hydrojax stays free of diffrax's import cost

    y0f, unravel = ravel_pytree(y0)

    def rhs(t, y, a):
        return ravel_pytree(field(t, unravel(y), None, a))[0]

    t1 = t0 + n * dt
    ts = t0 + dt * jnp.arange(1, n + 1)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), diffrax.Tsit5(), t0, t1, dt0=None, y0=y0f, args=args,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=solver.rtol, atol=solver.atol),
        max_steps=solver.max_steps,
        throw=False)
    ok = sol.result == diffrax.RESULTS.successful
    ys = jnp.where(ok, sol.ys, jnp.nan)  # unreached samples are inf already; all of it NaN
    return jax.vmap(unravel)(ys), sol.stats["num_steps"]
