"""Full-trajectory identification from a logged digging run, by multiple shooting.

What is simulated: the teleoperator's slave — valves (3.17), compressible actuators
(3.18), boom-locked backhoe (3.23), ``hydrojax.plant.models.slave`` — driven by the two signals
the log records at its ports, the valve input Fx the controller held over each sample and
the environment force Fe. (The controller and joystick need not be re-simulated: their
effect on the slave is Fx, which is logged; the plant parameters are what is sought.)

Multiple shooting (``identification.shooting``, the generic machinery; this module is its
user for the slave). The log is cut into K segments of L samples. Each segment starts from
the measured state (strokes, pressures, spool; stroke rates by a Savitzky–Golay
derivative) plus a fitted correction ``STATE_SCALE ⊙ e_k``, and is simulated in
``lax.scan`` (vmapped over segments). Residuals: every segment's outputs (x, P1, P2, xv)
against the log, each channel in units of its sensor noise, and the continuity defects
``s_k(L) − s_{k+1}(0)`` (in units of ``STATE_SCALE``, weight ``continuity``), with the
block-structured Jacobian ``shooting.segments`` assembles. Levenberg–Marquardt
(``core.fit``) uses it, and so do the standard errors.

Identifiable from a digging run: the valves' KQ, Ω1, Ω12, the fluid's stiffness β/V (β and
the volumes enter only as that ratio: fit one of them), the stick and bucket inertias and
frictions; the locked boom's parameters are not, and the report says so.
"""

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.io.logs import SENSOR_NOISE
from hydrojax.numerics import integrate
from hydrojax.plant.models import slave
from identification import core, parameters, shooting
from identification.filters import savgol

GROUPS = ("valve", "actuator.beta", "inertia", "friction")
STATE_SCALE = np.array([1e-4, 1e-4, 1e-3, 1e-3, 1e4, 1e4, 1e4, 1e4, 1e-2, 1e-2])
N_STATE = 10


def _state(v):
    return slave.SlaveState(v[0:2], v[2:4], v[4:6], v[6:8], v[8:10])


def _vec(s):
    return jnp.concatenate([s.x, s.xd, s.P1, s.P2, s.xv])


def prepare(log, segment=0.25, window=0.05):
    """Cut the log into segments: measured states at the segment starts, inputs and
    measured outputs per segment, and the output noise scales."""
    if "Fx1_Vps" not in log.signals:
        raise ValueError("trajectory: log: column 'Fx1_Vps' missing: the fit needs the "
                         "valve input the controller held over each sample")
    dt = log.dt
    L = int(round(segment / dt))
    n = max(5, int(round(window / dt)) | 1)
    h = n // 2
    x, xd, _ = savgol(log.stack("x"), dt, n)
    sl = slice(h, len(log.t) - h)
    y = {"x": log.stack("x")[sl], "P1": log.stack("P", chamber=1)[sl],
         "P2": log.stack("P", chamber=2)[sl], "xv": log.stack("xv")[sl]}
    Fx, Fe = log.stack("Fx")[sl], log.stack("Fe")[sl]
    K = (len(x) - 1) // L
    if K < 2:
        raise ValueError(f"trajectory: log: {len(log.t)} samples make fewer than two "
                         f"{segment} s segments")
    starts = np.arange(K) * L
    s0 = np.concatenate([x[starts], xd[starts], y["P1"][starts], y["P2"][starts],
                         y["xv"][starts]], axis=1)
    seg = lambda a: np.stack([a[k * L:(k + 1) * L] for k in range(K)])  # noqa: E731
    outs = np.concatenate([seg(y[k]) for k in ("x", "P1", "P2", "xv")], axis=-1)
    # Fe is a measured force, continuous in time: linear between samples (a held Fe
    # biases the fit — the fluid's stiffness absorbs the error); Fx is a held command
    dFe = np.diff(Fe, axis=0, append=Fe[-1:]) / dt
    sigma = np.array([SENSOR_NOISE["length"]] * 2 + [SENSOR_NOISE["pressure"]] * 4
                     + [SENSOR_NOISE["volt"]] * 2) * max(log.meta.get("noise", 1.0), 0.1)
    tk = np.arange(L) * dt
    return dict(dt=dt, L=L, K=K, s0=jnp.asarray(s0), Fx=jnp.asarray(seg(Fx)),
                Fe=(jnp.asarray(seg(Fe)), jnp.asarray(seg(dFe)),
                    jnp.asarray(np.tile(tk, (K, 1)))),
                y=jnp.asarray(outs), sigma=jnp.asarray(sigma))


def _segment(params, s0, Fx, Fe, dt):
    """One segment: states at its L + 1 sample instants; ``Fe = (value, slope, t_k)`` per
    sample, linear within the sample."""
    def field(t, s, u, p):
        Fx_k, (Fe_k, dFe_k, t_k) = u
        return slave.vector_field(s, Fx_k, Fe_k + dFe_k * (t - t_k), p)

    tr = integrate.simulate(field, _state(s0), params, (Fx, Fe), dt=dt)
    return jax.vmap(_vec)(tr.y)


def _simulate_segment(data):
    """Segment k's output residuals (in sensor-noise units) and end state, from s0."""
    def simulate_segment(p, s0, d):
        Fx_k, Fe_k, y_k = d
        traj = _segment(p, s0, Fx_k, Fe_k, data["dt"])
        out = jnp.concatenate([traj[:-1, 0:2], traj[:-1, 4:6], traj[:-1, 6:8],
                               traj[:-1, 8:10]], axis=1)
        return (out - y_k) / data["sigma"], traj[-1]

    return simulate_segment


def residual_and_jacobian(space, data, continuity=1.0):
    """``(residual(z), jacobian(z))`` over ``z = [z_params, e_0 … e_{K−1}]``, continuity
    weight ``continuity`` (``identification.shooting.segments``)."""
    res, jac = _problem(space, data)
    return (lambda z: res(z, continuity)), (lambda z: jac(z, continuity))


def _problem(space, data):
    return shooting.segments(space, _simulate_segment(data), data["s0"],
                             (data["Fx"], data["Fe"], data["y"]), STATE_SCALE)


def fit(log, nominal, start=None, groups=GROUPS, segment=0.25, continuity=1.0, steps=30,
        method="lm", **kw):
    """Multiple-shooting fit of the slave's parameters to a digging log
    (``core.FitResult``; ``extra`` holds the segment-state corrections). ``continuity``: a
    fixed weight (default 1: the defects in units of ``STATE_SCALE``), or ``"enforce"``
    (``identification.shooting``)."""
    data = prepare(log, segment)
    sp = parameters.space(nominal, groups)
    res, jac = _problem(sp, data)
    return shooting.solve(sp, res, jac, data["K"], N_STATE, continuity=continuity,
                          start=start, method=method, steps=steps, **kw)


def cramer_rao(log, nominal, groups=GROUPS, segment=0.25, continuity=1.0, target=0.01):
    """``core.cramer_rao`` of this log's multiple-shooting residuals at ``nominal``: how
    precisely the log can determine each parameter (relative standard deviation), whatever
    the optimiser."""
    data = prepare(log, segment)
    sp = parameters.space(nominal, groups)
    _, jac = residual_and_jacobian(sp, data, continuity)
    return core.cramer_rao(jac, sp, n_extra=data["K"] * N_STATE, target=target)
