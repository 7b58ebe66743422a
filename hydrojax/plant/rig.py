"""The rig's imperfections (§7.1): what the xPC target measured, how finely, and the
valve's deadband, as an option of the sampled closed loop (``teleop.make_setup(rig=...)``).

The thesis's coordination errors (0.5, 0.1 and 0.01 in, chapter 7) are hardware numbers;
the simulated plant has perfect sensors unless a ``Rig`` is given. Each sample the
controller sees ``measure(X)``: every signal quantised to its sensor's resolution plus
white noise of its sensor's size, drawn from ``jax.random.fold_in(key, sample)`` (so a run
is reproducible, jittable and vmappable). Velocities are not measured on the rig: they are
backward differences of the quantised positions, filtered; they are modelled by their
noise, white noise of the filtered difference's standard deviation (``velocity_noise``),
not by the filter's lag (~45 degrees at the coordination bandwidth for the 10 ms filter),
so this rig is an optimistic one. The passifying law ``Omega12 U = Fx - Gamma FL`` (3.17)
runs in the xPC target's software too: with a rig its FL is the measured pressures' and it
is held over the sample with the rest of the command. The Vickers valve's deadband acts
on that command ``U`` (3.16) inside the plant (a spool overlap would act on the flow
instead; at the 1 % size assumed here the difference is second order).

The laws' exact Lie derivatives are then taken at the measured state, as a perfect
differentiator of the measured signals would return them.
"""

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.io.units import INCH, PSI
from hydrojax.numerics import smooth
from hydrojax.plant.params import check_field, pytree_dataclass


@pytree_dataclass
class Rig:
    """Sensor resolutions (quanta) and noise (standard deviations), SI units.

    ``encoder`` joystick angle quantum (rad); ``stroke`` cylinder position quantum (m) and
    ``stroke_noise`` (m); ``pressure`` transducer quantum (Pa) and ``pressure_noise`` (Pa);
    ``spool`` valve LVDT quantum (V) and ``spool_noise`` (V); ``torque_noise`` the JR3
    sensor's noise on Tq (N m); ``filter_tau`` the velocity filter's time constant (s);
    ``deadband`` half-width of the valve's command deadband (V of U); ``width`` its
    smoothing (V); ``seed`` the noise's seed."""

    encoder: Any
    stroke: Any
    stroke_noise: Any
    pressure: Any
    pressure_noise: Any
    spool: Any
    spool_noise: Any
    torque_noise: Any
    filter_tau: Any
    deadband: Any
    width: Any = 0.01
    seed: Any = 0

    def _validate(self):
        for n in ("encoder", "stroke", "stroke_noise", "pressure", "pressure_noise", "spool",
                  "spool_noise", "torque_noise", "deadband"):
            check_field(self, n, low=0.0, strict=False, shape=())
        for n in ("filter_tau", "width"):
            check_field(self, n, low=0.0, shape=())


def thesis_rig(seed=0, scale=1.0):
    """The rig of §7.1 as its parts would have it (``scale`` multiplies every imperfection):

    - joystick: co-axial optical encoders, 2000 lines x4 = 8000 counts/rev
      (7.9e-4 rad);
    - cylinders: Hydroline position sensors read by a 12-bit A/D over a 10-in stroke
      (0.0025 in), noise of one count;
    - chamber pressures: 0-3000 psi transducers on a 12-bit A/D (0.73 psi), noise 1 psi
      (0.1 % of full scale, a typical transducer's);
    - spool LVDTs: +-10 V on a 12-bit A/D (4.9 mV), noise 5 mV;
    - JR3 6-axis sensor on the joystick: 0.01 N m;
    - velocities: backward differences at 1 kHz filtered with 10 ms;
    - Vickers KBFDG4V-5 valve: a deadband of 1 % of full-scale command (0.1 V), the
      order of a proportional valve's spool overlap after its electronics' compensation.
    """
    s = float(scale)
    return Rig(encoder=s * 2 * np.pi / 8000, stroke=s * 10.0 * INCH / 4096,
               stroke_noise=s * 10.0 * INCH / 4096, pressure=s * 3000 * PSI / 4096,
               pressure_noise=s * 1.0 * PSI, spool=s * 20.0 / 4096, spool_noise=s * 5e-3,
               torque_noise=s * 0.01, filter_tau=0.01, deadband=s * 0.1, seed=seed)


def _quantise(v, q):
    """v rounded to whole quanta q (q = 0: v), with the identity's derivative (straight
    through), so gradients of a rig run keep the measured-feedback paths."""
    r = jnp.round(v / jnp.where(q > 0, q, 1.0)) * q
    return jnp.where(q > 0, v + jax.lax.stop_gradient(r - v), v)


def velocity_noise(quantum, noise, dt, tau):
    """Standard deviation of a first-order-filtered backward difference of a position read
    with independent errors of variance ``quantum^2/12 + noise^2`` per sample: the filter
    ``y_n = (1 - k) y_(n-1) + k (e_n - e_(n-1))/dt``, k = dt/(tau + dt), has the noise gain
    ``sum h^2 = 2 k^2/(2 - k)`` (its impulse response: k, then -k^2 (1 - k)^(n-1))."""
    var = quantum**2 / 12.0 + noise**2
    k = dt / (tau + dt)
    return k * jnp.sqrt(2.0 * var / (2.0 - k)) / dt


def measure(X, k, rig, dt):
    """What the controller reads at sample ``k`` of the true state ``X`` (a
    ``teleop.TeleopState``), and the JR3's torque error (N m)."""
    seed = jnp.asarray(rig.seed).astype(jnp.uint32)  # stored as a float leaf
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), k), 7)
    s = X.slave

    def noisy(key, v, sd):
        return v + sd * jax.random.normal(key, jnp.shape(v))

    q = _quantise(X.q, rig.encoder)
    qd = noisy(keys[0], X.qd, velocity_noise(rig.encoder, 0.0, dt, rig.filter_tau))
    x = _quantise(noisy(keys[1], s.x, rig.stroke_noise), rig.stroke)
    xd = noisy(keys[2], s.xd, velocity_noise(rig.stroke, rig.stroke_noise, dt, rig.filter_tau))
    P1 = _quantise(noisy(keys[3], s.P1, rig.pressure_noise), rig.pressure)
    P2 = _quantise(noisy(keys[4], s.P2, rig.pressure_noise), rig.pressure)
    xv = _quantise(noisy(keys[5], s.xv, rig.spool_noise), rig.spool)
    dTq = rig.torque_noise * jax.random.normal(keys[6], jnp.shape(X.q))
    return X._replace(q=q, qd=qd, slave=s._replace(x=x, xd=xd, P1=P1, P2=P2, xv=xv)), dTq


def deadband(u, rig):
    """The valve's response to its command u (V): zero within +-``deadband``, slope 1
    outside (smooth over ``width``)."""
    d, w = rig.deadband, rig.width
    return smooth.softplus(u - d, w) - smooth.softplus(-u - d, w)
