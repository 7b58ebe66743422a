"""Synthetic logs in the ``hydrojax.io.logs`` schema, made by simulating the models with known
parameters (``hydrojax make-log``). The generating parameters go into ``meta["truth"]``
(flattened, SI) so fits can be scored against them.

Scenarios (``SCENARIOS``):

* ``valve-prbs`` — Fig. 3.5's valve test: the slave at a pose, the Vickers valve (3.16)
  driven directly by a pseudo-random binary command U (held per sample, no pressure
  feedback); logs U, the spool signal xv, strokes, chamber pressures.
* ``poses`` — Fig. 3.7's inertia test: sinusoidal stroke trajectories about several poses,
  the load force FL from the inverse dynamics (3.23) (what the pressure transducers
  measure); logs x, x', FL. ``meta["poses"]`` gives each pose and its time segment.
* ``digging`` — chapter 7's task with the 2nd-order locked controller: joystick angles,
  strokes, pressures, spool signals, operator torque, environment force and the valve
  input Fx the 1 kHz controller held over each sample (commands carry no noise).

Measurement model: additive Gaussian noise of ``noise`` × a typical sensor's noise for the
channel's kind (``SENSOR_NOISE``, SI: LVDT strokes 25 µm, encoders 1e-4 rad, pressure
transducers 1 psi, load cells 5 N, …; ``noise = 1`` is a realistic bench, 0 is clean;
seeded), uniform quantisation to ``bits`` over each channel's range (0 = none), and
decimation to ``rate`` Hz (a divisor of the 1 kHz simulation rate).

With a ``rig`` (``hydrojax.plant.rig.Rig``: a plant file's ``[rig]`` table, or the thesis's),
each channel is read through that rig's sensor instead: its noise and its quantum
(``rig_channel``). Commands (U, Fx) carry neither.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax import teleop
from hydrojax.io import logs
from hydrojax.io.units import INCH
from hydrojax.numerics import compiler, integrate
from hydrojax.plant import rig as rig_
from hydrojax.plant.models import backhoe, slave
from hydrojax.plant.params import default_params

SCENARIOS = ("valve-prbs", "poses", "digging")
SENSOR_NOISE = logs.SENSOR_NOISE  # per quantity kind (hydrojax.io.logs)


def truth(params):
    """Flattened parameters, ``"group.field" -> list`` (SI), for ``meta["truth"]``."""
    out = {}
    for group in dataclasses.fields(params):
        sub = getattr(params, group.name)
        if sub is None:  # an optional part the plant has not (Params.boom)
            continue
        for f in dataclasses.fields(sub):
            v = np.asarray(getattr(sub, f.name), dtype=float)
            out[f"{group.name}.{f.name}"] = v.tolist()
    return out


def prbs(key, n, dt, clock=0.01):
    """A ±1 pseudo-random binary sequence switching on a ``clock``-second grid, (n, 2)."""
    hold = max(1, int(round(clock / dt)))
    m = -(-n // hold)
    bits = jax.random.bernoulli(key, 0.5, (m, 2)).astype(float) * 2 - 1
    return jnp.repeat(bits, hold, axis=0)[:n]


def _valve_prbs(params, duration, key, amplitude=0.3):
    # the valve test drives the command U itself (held by the DAC), pressure feedback off
    p = dataclasses.replace(params, valve=dataclasses.replace(params.valve, feedback=0.0))
    s0, _ = slave.holding_state(jnp.array([4.0, 3.0]) * INCH, p)
    n = int(round(duration / integrate.SAMPLE_DT))
    U = amplitude * prbs(key, n, integrate.SAMPLE_DT)

    def field(t, s, u, p):  # (3.16): Omega12 U enters where (3.17) has Fx - Gamma FL
        return slave.vector_field(s, p.valve.Omega12 * u, jnp.zeros(2), p)

    tr = integrate.simulate(field, s0, p, U)
    s = tr.y
    cols = {"U{}": jnp.concatenate([U, U[-1:]]), "xv{}": s.xv, "x{}_in": s.x,
            "P1_{}_psi": s.P1, "P2_{}_psi": s.P2}
    return tr.t, cols, {}


def _poses(params, duration, key, amplitude=0.5 * INCH, freq=2.0):
    p = params.backhoe
    poses = np.array([[2.0, 2.0], [5.0, 3.0], [3.0, 6.0], [6.0, 5.0]]) * INCH
    seg = duration / len(poses)
    t = jnp.arange(int(round(duration / integrate.SAMPLE_DT)) + 1) * integrate.SAMPLE_DT
    k = jnp.minimum((t // seg).astype(int), len(poses) - 1)
    w = 2 * jnp.pi * freq * jnp.array([1.0, 1.7])
    tl = t - k * seg
    x = jnp.asarray(poses)[k] + amplitude * jnp.sin(w * tl[:, None])
    xd = amplitude * w * jnp.cos(w * tl[:, None])
    xdd = -amplitude * w**2 * jnp.sin(w * tl[:, None])

    def load(x, xd, xdd):  # (3.23) is affine in FL: FL = Mx (x'' - x''|FL=0)
        a0 = backhoe.acceleration(x, xd, jnp.zeros(2), jnp.zeros(2), p, params.smoothing)
        return backhoe.mass_matrix(x, p) @ (xdd - a0)

    FL = jax.vmap(load)(x, xd, xdd)
    segments = [[i * seg, (i + 1) * seg] for i in range(len(poses))]
    cols = {"x{}_in": x, "xd{}_ins": xd, "FL{}_N": FL}
    return t, cols, {"poses": {"strokes_m": poses.tolist(), "segments_s": segments,
                               "amplitude_m": amplitude, "freq_hz": [freq, 1.7 * freq]}}


def _digging(setup, duration, key):
    c = teleop.Controller(kind="locked2", passivation=None)
    s = setup
    tr = teleop.simulate(c, s, duration)
    sig = teleop.signals(tr, s)
    y = tr.y
    # the sampled controller's valve input, held over each sample (a command: no noise)
    Fx = jax.vmap(lambda X, t: teleop.bondgraph_exact(X, t, s, c.order)[1])(y, tr.t)
    cols = {"q{}_rad": y.q, "x{}_in": y.slave.x, "P1_{}_psi": y.slave.P1,
            "P2_{}_psi": y.slave.P2, "xv{}": y.slave.xv, "Tq{}_Nm": sig["Tq"],
            "Fe{}_N": sig["Fe"], "Fx{}_Vps": Fx}
    return tr.t, cols, {"rho": s.gains.rho, "alpha_m_per_rad": s.gains.alpha}


def rig_channel(name, rig, params, dt):
    """``(noise std, quantum)`` (SI) of log column ``name`` read through ``rig``'s sensors:
    encoders (quantum), stroke sensors, pressure transducers and spool LVDTs (noise and
    quantum), stroke rates as the filtered differences of the strokes
    (``rig.velocity_noise``), the torque sensor's noise, the load force FL as
    ``A1 P1 - A2 P2`` of two transducers (noise ``sqrt(A1^2 + A2^2)`` times theirs);
    commands (U, Fx) and computed forces (Fe) none."""
    q, kind, _, _ = logs.parse_column(name)
    link = int("".join(c for c in name.split("_")[0] if c.isdigit()) or 1) - 1
    f = {k: float(getattr(rig, k)) for k in ("encoder", "stroke", "stroke_noise", "pressure",
                                             "pressure_noise", "spool", "spool_noise",
                                             "torque_noise", "filter_tau")}
    if q == "q":
        return 0.0, f["encoder"]
    if q == "x":
        return f["stroke_noise"], f["stroke"]
    if q == "xd":
        return float(rig_.velocity_noise(f["stroke"], f["stroke_noise"], dt,
                                         f["filter_tau"])), 0.0
    if q == "P":
        return f["pressure_noise"], f["pressure"]
    if q == "xv":
        return f["spool_noise"], f["spool"]
    if q == "Tq":
        return f["torque_noise"], 0.0
    if q == "FL":
        a = params.actuator
        A = float(np.hypot(np.asarray(a.A1)[link], np.asarray(a.A2)[link]))
        return A * np.hypot(f["pressure_noise"], f["pressure"] / np.sqrt(12.0)), 0.0
    return 0.0, 0.0


def make(scenario, *, params=None, rig=None, duration=None, seed=0, noise=0.0, bits=0,
         rate=1000.0):
    """A ``logs.Log`` of the scenario (module docstring); ``rig``: read every channel
    through that rig's sensors (``rig_channel``) instead of ``noise`` and ``bits``."""
    if scenario not in SCENARIOS:
        raise ValueError(f"make: scenario: expected one of {SCENARIOS}, got {scenario!r}")
    for name, v in (("noise", noise), ("bits", bits)):
        if v < 0:
            raise ValueError(f"make: {name}: expected a value >= 0, got {v!r}")
    base = 1.0 / integrate.SAMPLE_DT
    step = base / rate if rate > 0 else 0.0
    if not (rate > 0 and abs(step - round(step)) < 1e-9):
        raise ValueError(f"make: rate: expected a divisor of {base:g} Hz, got {rate!r}")
    params = params or default_params()
    duration = duration or {"valve-prbs": 4.0, "poses": 8.0, "digging": 12.0}[scenario]
    key_sim, key_noise = jax.random.split(jax.random.PRNGKey(seed))
    gen = {"valve-prbs": _valve_prbs, "poses": _poses, "digging": _digging}[scenario]
    # built outside jit: its defaults become arrays as pytree leaves
    arg = (teleop.make_setup(teleop.Controller(passivation=None), params=params)
           if scenario == "digging" else params)
    t, cols, meta = compiler.jit(gen, static_argnums=(1,))(arg, duration, key_sim)
    rng = np.random.default_rng(int(jax.random.randint(key_noise, (), 0, 2**31 - 1)))
    step = int(round(step))
    signals = {}
    for pattern, v in cols.items():
        v = np.asarray(v)[::step]
        for j in range(v.shape[1]):
            name = pattern.format(j + 1)
            if rig is None:
                sigma, quantum = noise * SENSOR_NOISE[logs.parse_column(name)[1]], 0.0
            else:
                sigma, quantum = rig_channel(name, rig, params, integrate.SAMPLE_DT)
            signals[name] = _measure(v[:, j], rng, sigma, bits, quantum)
    if scenario == "digging":
        meta["controller"] = {"kind": "locked2", "model": "perfect"}
    meta = dict(meta, scenario=scenario, seed=seed, noise=noise, bits=bits, rate_hz=rate,
                duration_s=duration, truth=truth(params))
    if rig is not None:
        meta["rig"] = {f.name: float(np.asarray(getattr(rig, f.name)))
                       for f in dataclasses.fields(rig)}
    return logs.from_si(np.asarray(t)[::step], signals, _plain(meta))


def _measure(v, rng, sigma, bits, quantum=0.0):
    if sigma > 0:
        v = v + sigma * rng.standard_normal(v.shape)
    if quantum > 0:
        v = np.round(v / quantum) * quantum
    if bits > 0:
        lo, hi = float(np.min(v)), float(np.max(v))
        q = (hi - lo) / (2**bits - 1) if hi > lo else 0.0
        if q > 0:
            v = lo + np.round((v - lo) / q) * q
    return v


def _plain(obj):
    """JSON-able copy (jax/numpy scalars and arrays to Python)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj
