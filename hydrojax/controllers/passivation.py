"""Passive sampled implementations of the teleoperation laws: what the controller does
between its samples so that the design storage stays within its supply *as implemented*.

The thesis's laws are passive in continuous time. Run at 1 kHz with their outputs held
(a zero-order hold), the designed structure is enforced only at each sample instant: the
locked systems' z-rows (5.20)/(5.32) become ``z' = -Gamma z1 - Omega1bar z + delta(t)``
with ``delta(t) ~ -(t - t_k) dFx*/dt``, and ``(KQ/Gamma) z^T delta`` is energy the design
storage ``W_locked + V`` ((5.23) + (5.25)) gains without the supply (5.10) giving it:
first order in the sample period (docs/passivity.md, "The 1 kHz sampled laws").

``PASSIVATIONS`` names the implementations ``teleop.Controller(passivation=...)`` selects:

* ``None``: the thesis's plain sampled law, each output held from its sample instant.
* ``"midpoint"``: the hold enforces the z-rows over the hold interval instead of at its
  start: each held output is the law's value extrapolated to the interval's midpoint,
  ``u_k = u*(X_k) + (u*(X_k) - u*(X_{k-1}))/2``, so ``delta`` averages to zero over the
  sample to first order and the created energy is second order in the period.
* ``"observer"``: the time-domain passivity observer and controller (Hannaford & Ryu,
  IEEE T-RA 18(1), 2002) on the plain hold. The observer books, at each sample, the energy
  ``T_k = T_{k-1} + int s - (H_k - H_{k-1})`` the design storage H has not received from
  its supply rate s (integrated from the sampled port power, ``observe``). When ``T_k``
  is short of ``reserve`` the passivity controller damps the
  valve law's own storage coordinate ``zeta`` (z of the locked systems, the spool xv of
  the kinematic controller), ``Fx -= beta zeta``, with the ``beta`` that dissipates the
  shortfall over the next sample, and the joystick, ``Fq -= beta Mq q'``:
  ``beta = shortfall / (dt ((KQ/Gamma)|zeta|^2 + rho q'^T Mq q'))``, capped at
  ``BETA_DT / dt``. The valve's channel is where the hold puts the energy, but z is
  small between transients; the joystick's has the authority (its kinetic energy is
  part of W_locked), and the operator feels it as damping while it acts. Hannaford &
  Ryu's rule is ``reserve = 0``: the correction follows a deficit by one sample.
* ``"tank"``: the midpoint hold plus the observer run as an energy tank (Franken et al.,
  IEEE T-RO 27(4), 2011) that keeps a reserve: it harvests the design's own dissipation
  (the damping BE, Omega1bar and KT terms) and spends it on the hold's residual, and the
  passivity controller acts before the tank runs dry, not after. The default.

The tank measures its books' noise (from their second difference, ``noise``) and keeps a
reserve of at least ``NOISE_K`` times it; on books too noisy to act on (``NOISY``: a
rig's differentiated encoders) it stands down to the plain hold, since a correction
driven by noise, damping noisy velocities, heats the loop (docs/passivity.md, "Passive as
implemented").

The tank starts empty (``T_0 = 0``): the design storage itself, not the storage plus a
budget, stays within its supply, ``H(t) - H(0) <= int s`` at every sample, up to the
observer's quadrature error. The observer's supply rate is integrated by the Hermite rule
(``observe``); the correction is dissipation (on z, a design freedom of (5.15)/(5.27),
and on the joystick), zero while the tank holds its reserve, so coordination is the
law's.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

#: the implementations ``teleop.Controller(passivation=...)`` accepts
PASSIVATIONS = (None, "midpoint", "observer", "tank")
#: the default: the one that is passive at every rho in [1, 24] at 1 and 2 kHz with the
#: least coordination cost (docs/passivity.md, "Passive as implemented")
DEFAULT = "tank"
#: the tank's least reserve (J): the passivity controller acts when the tank holds less
RESERVE = 1e-3
#: the reserve is at least this many times the observer's noise, the RMS noise of its
#: books, estimated from their second difference from sample to sample, which white noise
#: has and a drift (the design's dissipation, a model error) does not (measured velocities
#: make the design storage noisy: ~0.06 J with the thesis rig's encoders), so that the
#: passivity controller does not fire on noise
NOISE_K = 4.0
#: the samples over which that RMS is averaged (an exponential moving average)
NOISE_SAMPLES = 100.0
#: the tank stands down (plain hold, no correction) while its reserve would exceed this
#: (J): books that noisy cannot see the hold's energy (1e-5 J a sample), and a correction
#: driven by them, damping measured velocities, heats the loop instead
NOISY = 1e-2
#: the largest damping as a fraction of the sample rate: ``beta dt <= BETA_DT`` keeps the
#: held correction's discrete pole ``1 - beta dt`` in (0, 1)
BETA_DT = 0.5


def check(passivation, where="Controller.passivation"):
    """Raise ``ValueError`` naming ``where`` unless ``passivation`` is in ``PASSIVATIONS``."""
    if passivation not in PASSIVATIONS:
        raise ValueError(f"{where}: expected one of {PASSIVATIONS}, got {passivation!r}")


def uses_midpoint(passivation) -> bool:
    """Whether the held outputs are extrapolated to the hold interval's midpoint."""
    return passivation in ("midpoint", "tank")


def uses_observer(passivation) -> bool:
    """Whether a passivity observer books the design storage's energy."""
    return passivation in ("observer", "tank")


def reserve(passivation, noise=0.0):
    """The energy (J) the passivity controller keeps in the observer's tank: 0 for the
    observer (Hannaford & Ryu), for the tank ``RESERVE`` or ``NOISE_K`` times the
    observer's noise ``sqrt(noise)`` (``State.noise``), the larger."""
    if passivation != "tank":
        return 0.0
    return jnp.maximum(RESERVE, NOISE_K * jnp.sqrt(noise))


class State(NamedTuple):
    """The implementation's own state, carried from sample to sample: the law's previous
    outputs (``u``, as the law gave them; ``held``, as applied), the observer's energy
    ``T`` (J), the design storage ``H`` (J), supply rate ``s`` (W) and the supply's slope
    ``ds`` just after the previous sample (W/s), the books' last change ``dT`` (J) and
    their noise's mean square ``noise`` (J^2), the samples seen ``k``, and whether there
    was a previous sample."""

    u: tuple
    held: tuple
    T: jax.Array
    H: jax.Array
    s: jax.Array
    ds: jax.Array
    dT: jax.Array
    noise: jax.Array
    k: jax.Array
    started: jax.Array


def initial(u_like) -> State:
    """The state before the first sample, the tank empty; ``u_like``: the law's outputs
    (shapes)."""
    z = jnp.zeros((), dtype=float)
    u0 = jax.tree_util.tree_map(jnp.zeros_like, u_like)
    return State(u0, u0, z, z, z, z, z, z, z, jnp.zeros((), bool))


def hold(u, state: State, midpoint: bool):
    """The outputs to hold over the sample: ``u`` itself, or extrapolated to the interval's
    midpoint from the previous sample's outputs (the first sample holds ``u``)."""
    if not midpoint:
        return u
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(state.started, 1.5 * a - 0.5 * b, a), u, state.u)


def observe(state: State, H, s, ds, dt):
    """The observer's energy at this sample (J): the last value plus the supply received
    over the last sample minus the design storage's change; unchanged at the first
    sample. The supply is integrated by the Hermite rule on the sampled rate and its
    one-sided slopes, ``dt/2 (s_{k-1} + s_k) + dt^2/12 (s'_{k-1}+ - s'_k-)`` (``ds``: the
    slope just before this sample, the previous output still held): the slope jumps at
    every sample as the held outputs change, and the trapezoid alone books that kink's
    error at every sample, a drift that grows with time."""
    gained = 0.5 * dt * (state.s + s) + dt**2 / 12.0 * (state.ds - ds) - (H - state.H)
    return jnp.where(state.started, state.T + gained, state.T)


def stands_down(passivation, state: State):
    """Whether the tank stands down: its books too noisy to act on (``NOISY``), or their
    noise not yet measured (the first ``NOISE_SAMPLES`` samples)."""
    return (passivation == "tank") & ((NOISE_K * jnp.sqrt(state.noise) > NOISY)
                                      | (state.k < NOISE_SAMPLES))


def noise(state: State, T):
    """The books' change this sample (J) and their noise's mean square (J^2) after it: a
    white noise of variance v in the books gives their second difference the variance
    6 v, while a drift leaves it near zero."""
    dT = jnp.where(state.started, T - state.T, 0.0)
    k = 1.0 / NOISE_SAMPLES
    fresh = (dT - state.dT)**2 / 6.0
    return dT, jnp.where(state.k >= 2, state.noise + k * (fresh - state.noise), state.noise)


def damping(T, room, dt, reserve_J):
    """The passivity controller's gain ``beta`` (1/s, >= 0) that dissipates the tank's
    shortfall ``reserve_J - T`` (J) over one sample, capped at ``BETA_DT / dt``.

    ``room`` (J) is the power (W) a damping of ``beta`` = 1/s draws,
    ``(KQ/Gamma)|zeta|^2 + rho q'^T Mq q'`` for ``Fx -= beta zeta``, ``Fq -= beta Mq q'``.
    The gain is 0 while the tank holds its reserve."""
    short = jnp.maximum(reserve_J - T, 0.0)
    beta = short / (dt * room + 1e-300)
    return jnp.minimum(beta, BETA_DT / dt)
