"""Valve identification from a PRBS test (Fig. 3.5): the Vickers valve (3.16)
``xv' = −Ω1 xv + Ω12 U`` and the flow gains KQ of (3.3)–(3.4).

* ``fit`` — output error: the slave (valve (3.16) with the pressure feedback off, as in the
  test, + compressible actuators (3.18) + backhoe (3.23)) simulated from the logged U in
  ``lax.scan``, against the logged spool signal, strokes and chamber pressures (each
  channel scaled by its spread), by ``core.fit`` (Levenberg–Marquardt by default).
* ``frequency_fit`` — the classical alternative: the empirical transfer function
  ``H(jω) = X_v(jω)/U(jω)`` at the excited frequencies and Levy's linear least squares on
  ``H(jω)(jω + Ω1) = Ω12``.
* ``bode`` — data, both fits, for the Fig. 3.5 analogue (``hydrojax.cli.plots``).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import Checkpointed, DiscreteAdjoint
from hydrojax.plant.models import slave
from identification import core, parameters

GROUPS = ("valve",)


START = ("x", "P1", "P2")  # the first sample's states whose errors never decay


def _initial_state(log, start=None):
    """The logged first sample; ``start`` (6,), if given, offsets its strokes and chamber
    pressures (``START``, per link) by that many of their channels' spreads."""
    first = {"x": log.stack("x"), "P1": log.stack("P", chamber=1),
             "P2": log.stack("P", chamber=2)}
    v = {k: jnp.asarray(a[0]) for k, a in first.items()}
    if start is not None:
        for i, k in enumerate(START):
            spread = np.maximum(np.std(first[k], axis=0), 1e-12)
            v[k] = v[k] + spread * start[2 * i:2 * i + 2]
    return slave.SlaveState(v["x"], jnp.zeros(2), v["P1"], v["P2"],
                            jnp.asarray(log.stack("xv")[0]))


def open_valve(params):
    """``params`` with the valve's pressure feedback off (``valve.feedback = 0``): the test's
    open valve, which ``fit`` fits and ``simulate`` runs."""
    return dataclasses.replace(params, valve=dataclasses.replace(params.valve, feedback=0.0))


def field(t, s, u, params):
    """d/dt SlaveState of the valve test: the command ``u`` (V) drives the spool, (3.16)
    with ``Fx = Ω12 u``, no environment force; the rest is ``slave.vector_field``."""
    return slave.vector_field(s, params.valve.Omega12 * u, jnp.zeros(2), params)


def simulate(params, log, adjoint=Checkpointed(), start=None):
    """The slave driven by the log's U (held per sample), pressure feedback off
    (``adjoint``: as ``integrate.simulate``), from the log's first sample with the chamber
    strokes and pressures offset by ``start`` (``_initial_state``)."""
    # fit() gives the open valve's parameters (open_valve)
    U = jnp.asarray(log.stack("U"))[:-1]
    return integrate.simulate(field, _initial_state(log, start), params, U, dt=log.dt,
                              adjoint=adjoint)


def channels(log):
    """The fitted channels, ``(measured, scale)``: dicts ``xv``, ``x``, ``P1``, ``P2`` of
    (n + 1, 2) arrays and of each channel's spread (its residuals' unit)."""
    meas = {"xv": log.stack("xv"), "x": log.stack("x"), "P1": log.stack("P", chamber=1),
            "P2": log.stack("P", chamber=2)}
    return meas, {k: np.maximum(np.std(v, axis=0), 1e-12) for k, v in meas.items()}


def residual_fn(log, adjoint=Checkpointed(), fit_start=False):
    """The output-error residual, ``residual(params)``, or with ``fit_start``
    ``residual(params, start)`` (the start pressures' offsets fitted too)."""
    meas, scale = channels(log)

    def residual(params, start=None):
        y = simulate(params, log, adjoint, start).y
        model = {"xv": y.xv, "x": y.x, "P1": y.P1, "P2": y.P2}
        return jnp.concatenate([jnp.ravel((model[k] - meas[k]) / scale[k]) for k in meas])

    return residual if fit_start else (lambda params: residual(params))


def fit(log, nominal, start=None, groups=GROUPS, method="lm", fit_start=None, **kw):
    """Output-error fit of the valve group (module docstring); ``core.FitResult``.

    ``fit_start``: fit the strokes and chamber pressures of the first sample too (six extra
    unknowns, ``START``, in ``FitResult.extra``, in units of each channel's spread). The
    strokes integrate the velocity and (3.3)-(3.4) conserve the chambers' fluid content, so
    errors in the logged start never decay, and a parameter that acts through the
    pressures' level (the entrained ``air``) absorbs them. Default: when ``actuator.air``
    is fitted."""
    if abs(np.log(log.dt / integrate.SAMPLE_DT)) > 0.01:
        raise ValueError(f"valve.fit: log: expected the {1 / integrate.SAMPLE_DT:g} Hz "
                         f"sample rate of the valve test, got {1 / log.dt:g} Hz")
    nominal = open_valve(nominal)
    sp = parameters.space(nominal, groups)
    z0 = None if start is None else sp.to_z(open_valve(start))
    # the optax methods take reverse-mode gradients, by the discrete adjoint
    # (docs/performance.md, "Reverse mode"); LM and GN need jacfwd
    if fit_start is None:
        fit_start = "actuator.air" in sp.paths
    if fit_start:
        if method in ("adam", "lbfgs"):
            raise ValueError(f"valve.fit: fit_start: needs method 'lm' or 'gauss-newton', "
                             f"got {method!r}")
        return core.fit(residual_fn(log, fit_start=True), sp, z0=z0, method=method,
                        n_extra=2 * len(START), **kw)
    if method not in ("adam", "lbfgs"):
        return core.fit(residual_fn(log), sp, z0=z0, method=method, **kw)
    # the Jacobian at the optimum (standard errors) is forward mode: the checkpointed scan
    scan = residual_fn(log)
    kw.setdefault("jacobian", jax.jacfwd(lambda z: jnp.ravel(scan(sp.to_params(z)))))
    return core.fit(residual_fn(log, DiscreteAdjoint()), sp, z0=z0, method=method, **kw)


def empirical_transfer(log, link=1):
    """(ω (rad/s), H(jω)) from U to xv at the frequencies the PRBS excites (FFT ratio,
    bins with at least 1 % of the peak input power, below Nyquist/2)."""
    u = log.stack("U")[:, link - 1]
    y = log.stack("xv")[:, link - 1]
    n = len(u)
    w = np.hanning(n)
    U, Y = np.fft.rfft((u - u.mean()) * w), np.fft.rfft((y - y.mean()) * w)
    f = np.fft.rfftfreq(n, log.dt)
    power = np.abs(U) ** 2
    keep = (f > 0) & (f < 0.25 / log.dt) & (power > 0.01 * power[1:].max())
    return 2 * np.pi * f[keep], Y[keep] / U[keep]


def frequency_fit(log, link=1):
    """Levy's linear least squares for (Ω1, Ω12) on ``H(jω)(jω + Ω1) = Ω12``. The ZOH's
    half-sample delay is removed from the data first."""
    om, H = empirical_transfer(log, link)
    H = H * np.exp(0.5j * om * log.dt)
    A = np.column_stack([H, -np.ones_like(H)])  # H Omega1 - Omega12 = -j om H
    b = -1j * om * H
    A2 = np.vstack([A.real, A.imag])
    b2 = np.concatenate([b.real, b.imag])
    (w1, w12), *_ = np.linalg.lstsq(A2, b2, rcond=None)
    return {"Omega1": float(w1), "Omega12": float(w12)}


def bode(log, values, link=1):
    """Data and model frequency responses of link ``link``: ``(ω, H_data, {label: H})``
    for the output-error fit ``values`` (name -> value) and the frequency-domain fit."""
    om, H = empirical_transfer(log, link)
    i = link - 1
    fits = {"output-error fit": (values[f"valve.Omega1[{i}]"], values[f"valve.Omega12[{i}]"])}
    ff = frequency_fit(log, link)
    fits["frequency-domain fit"] = (ff["Omega1"], ff["Omega12"])
    zoh = np.exp(-0.5j * om * log.dt)
    return om, H, {k: zoh * w12 / (1j * om + w1) for k, (w1, w12) in fits.items()}
