"""Inertia, gravity and friction from sinusoidal trajectories about several poses (Fig. 3.7):
the load force the pressure transducers measure against the model's
``FL = Mx(x)ẍ + Cx(x, ẋ)ẋ + Gr(x) − Ff(ẋ)`` ((3.23) with Fe = 0, Table 3.2).

That force is linear in φ, ψ and the friction magnitudes (the Coulomb sign is the smoothed
one, of fixed width), so ``FL = Y(x, ẋ, ẍ)·θ`` with the regressor ``Y = ∂FL/∂θ`` (exact, by
``jax.jacfwd``) and the closed-form least-squares solution ``θ = Y⁺ FL_meas`` — which the
gradient fit must reproduce. With the boom locked, the boom's ψ3, φ3 and friction do not
enter the stick/bucket forces: the identifiability report names them.
"""

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.plant.models import backhoe
from identification import core, parameters
from identification.filters import savgol

GROUPS = ("inertia", "friction")


def load_force(params, x, xd, xdd):
    """(3.23) solved for FL (N) at one sample: ``Mx ẍ + Cx ẋ + Gr − Ff`` (Fe = 0)."""
    bh, sm = params.backhoe, params.smoothing
    return (backhoe.mass_matrix(x, bh) @ xdd + backhoe.coriolis_matrix(x, xd, bh) @ xd
            + backhoe.gravity(x, bh) - backhoe.friction(xd, bh, sm))


def signals(log, window=0.1):
    """(x, ẋ, ẍ, FL) from a poses log: the strokes smoothed and differentiated with a
    Savitzky–Golay filter of ``window`` s, per pose segment (``meta["poses"]``; the jumps
    between poses are not differentiated)."""
    n = max(5, int(round(window / log.dt)) | 1)
    h = n // 2
    segs = log.meta.get("poses", {}).get("segments_s", [[log.t[0], log.t[-1] + log.dt]])
    x_all, FL_all = log.stack("x"), log.stack("FL")
    out = [[], [], [], []]
    for a, b in segs:
        m = (log.t >= a - 1e-12) & (log.t < b - 1e-12)
        if m.sum() <= n:
            continue
        x, xd, xdd = savgol(x_all[m], log.dt, n)
        for lst, v in zip(out, (x, xd, xdd, FL_all[m][h:-h])):
            lst.append(v)
    if not out[0]:
        raise ValueError(f"inertia.signals: log: no segment longer than the {window} s "
                         "filter window")
    return tuple(np.concatenate(v) for v in out)


def residual_fn(log):
    """``params -> (FL_model − FL_meas) / std(FL_meas)`` per link (dimensionless)."""
    x, xd, xdd, FL = (jnp.asarray(a) for a in signals(log))
    scale = jnp.asarray(np.std(np.asarray(FL), axis=0))

    def residual(params):
        model = jax.vmap(lambda a, b, c: load_force(params, a, b, c))(x, xd, xdd)
        return (model - FL) / scale

    return residual


def least_squares(log, nominal, groups=GROUPS):
    """The closed-form solution on the linear problem: ``name -> value`` (minimum-norm in
    the directions the data do not determine) and the regressor's rank."""
    sp = parameters.space(nominal, groups, transforms={p: "free" for p in
                                                       parameters.paths_of(groups)})
    res = residual_fn(log)
    z0 = jnp.zeros(sp.size)
    r0 = res(sp.to_params(-jnp.ones(sp.size)))  # all linear parameters 0: r = -FL/scale
    Y = jax.jacfwd(lambda z: jnp.ravel(res(sp.to_params(z))))(z0)
    # r(z) = r0 + Y (z + 1): solve r = 0 for z + 1 = p / p0
    u, *_ = np.linalg.lstsq(np.asarray(Y), -np.asarray(jnp.ravel(r0)), rcond=None)
    return sp.values(jnp.asarray(u) - 1.0), int(np.linalg.matrix_rank(np.asarray(Y)))


def fit(log, nominal, start=None, groups=GROUPS, method="lm", **kw):
    """Gradient (Gauss–Newton/LM or optax) fit of the groups from ``start`` (default:
    ``nominal``); returns ``core.FitResult``."""
    sp = parameters.space(nominal, groups)
    z0 = None if start is None else sp.to_z(start)
    return core.fit(residual_fn(log), sp, z0=z0, method=method, **kw)
