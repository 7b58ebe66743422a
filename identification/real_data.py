"""Measured data: the hydraulic robot-arm actuator set (``identification/data/``, a copy of
``../shared/data/hydraulic_actuator.mat``; Sjöberg, Ljung et al.): valve opening ``u`` →
oil pressure ``p``, 1024 scaled samples, unknown units and sample period (time is counted
in samples here). Estimation on samples 0–511, free-run validation on 512–1023
(``examples/hydraulic_actuator.py``; docs/identification.md, "Measured data: the hydraulic
actuator set").

Grey box: the thesis's chain, with every coefficient a lumped physical constant (per
sample, in the data's scaled units):

    xv' = −Ω (xv − u)                                   valve (3.16)
    q   = k_q xv (1 + a tanh(xv/ε)) √(1 − sgn(q) p/p_s)  orifice (3.3)–(3.4)
    p'  = q − k_l p − k_a v                             chamber (3.18)
    v'  = k_p p − b v − f_c tanh(v/ε_v) − g             arm (3.23), y' = v

``k_q (1 ± a)`` are the flow gains of the two directions: a single-rod cylinder fills its
cap and rod chambers at flows in the ratio of their areas. The square root is the orifice
law's pressure drop: the supply's ``p_s`` less the load pressure when the flow goes in, the
load pressure above the tank's (−p_s, symmetric about the reading's zero) when it goes
out; ``sgn`` is a tanh of width ``EPS_Q``, and the root is regularised where the drop
vanishes (``smooth.sqrt_pos``). ``k_l`` is the leakage (β/V·KT), ``k_a`` and ``k_p``
the piston's coupling (β/V·A, A/m), ``b`` and ``f_c`` the arm's viscous and Coulomb
friction over its mass, ``g`` its weight's pressure-equivalent load, plus an offset of
the pressure reading. Which constants are fitted, and why the others are held:
``FITTED``.

The fit is staged, as output error on an oscillating arm needs a start near the right
resonance: the linear chain (a = g = f_c = 0, p_s → ∞) first, from a start at the ARX model's
resonance, then the whole model from its optimum.

Baselines, fitted on the same split: ``arx`` (least squares) and ``narx`` (one tanh
hidden layer on the ARX regressors, one-step prediction error), both simulated free.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import integrate, smooth
from hydrojax.numerics.solvers import RK4
from hydrojax.plant.params import pytree_dataclass
from identification import core, hybrid, parameters

DATA = os.path.join(os.path.dirname(__file__), "data", "hydraulic_actuator.mat")
SPLIT = 512  # estimation 0..511, validation 512..1023
SUBSTEPS = 2  # RK4 steps per sample (the fastest pole, Ω ≈ 0.6/sample, is far inside RK4's region)
EPS_XV = 0.05  # the flow gains' switch width (scaled valve units; |u| reaches 1.45)
EPS_V = 0.3  # the Coulomb friction's (scaled arm velocity; |v| reaches ~10)
EPS_Q = 0.02  # the flow direction's switch width (scaled flow; |q| reaches ~3)
DROP_KNEE = 0.05  # the orifice root's regularisation near a vanishing drop (of p_s)


@pytree_dataclass
class GreyBox:
    """The grey box's constants (module docstring): ``Omega`` valve pole, ``kq`` flow
    gain, ``asym`` its direction asymmetry, ``kl`` leakage, ``ka`` piston-velocity
    coupling, ``kp`` pressure force on the arm, ``b`` viscous and ``fc`` Coulomb friction,
    ``load`` the arm's weight, ``ps`` the supply pressure of the orifice law (the default
    1e6: no load-pressure effect, the linear chain), ``offset`` of the pressure reading
    (per sample, scaled)."""

    Omega: float = 1.0
    kq: float = -0.2
    asym: float = 0.0
    kl: float = 0.02
    ka: float = 0.22
    kp: float = 0.22
    b: float = 0.1
    fc: float = 0.0
    load: float = 0.0
    ps: float = 1e6
    offset: float = 0.0


LINEAR = ("Omega", "kq", "kl", "ka", "b", "offset")  # the first stage: the linear chain
#: The second stage's constants. Held, each for a reason (docs/identification.md): ``kp``
#: at its nominal, as the arm's velocity is not measured and only ``ka kp`` is determined;
#: ``load``, which at rest trades exactly against the reading's offset; the leakage at
#: the first stage's floor (0); the Coulomb friction at 0 (fitted, it returns there).
FITTED = ("Omega", "kq", "asym", "ka", "b", "ps", "offset")
SIGNED = {"kq": "signed", "offset": "signed", "asym": "signed", "load": "signed"}
SCALES = {"offset": 0.1, "asym": 0.3, "load": 0.1}


def load(path=DATA):
    """(u, p) of the .mat file as float arrays.

    Raises:
        FileNotFoundError: no such file.
    """
    import scipy.io

    if not os.path.exists(path):
        raise FileNotFoundError(f"real_data.load: path {path!r}: no such file")
    d = scipy.io.loadmat(path)
    return np.asarray(d["u"], dtype=float).ravel(), np.asarray(d["p"], dtype=float).ravel()


def field(t, y, uk, m):
    """The grey box's vector field (module docstring); state ``(xv, p − offset, v, y)``."""
    xv, P, v, _ = y
    q = m.kq * xv * (1.0 + m.asym * jnp.tanh(xv / EPS_XV))
    drop = 1.0 - jnp.tanh(q / EPS_Q) * P / m.ps
    q = q * smooth.sqrt_pos(drop, DROP_KNEE)
    return jnp.stack([-m.Omega * (xv - uk), q - m.kl * P - m.ka * v,
                      m.kp * P - m.b * v - m.fc * jnp.tanh(v / EPS_V) - m.load, v])


def start_state(m, p0):
    """The state at rest with the pressure reading p0."""
    return jnp.array([0.0, p0 - m.offset, 0.0, 0.0])


def output(y, m):
    """The pressure reading of state y."""
    return y[1:2] + m.offset


def simulate(m, u, p0):
    """Free-run pressure of the grey box driven by u (held per sample), from rest at p0."""
    tr = integrate.simulate(field, start_state(m, p0), m, jnp.asarray(u)[:-1], dt=1.0,
                            solver=RK4(SUBSTEPS))
    return tr.y[:, 1] + m.offset


def _space(nominal, names):
    return parameters.space(nominal, names,
                            transforms={k: v for k, v in SIGNED.items() if k in names},
                            scales={k: v for k, v in SCALES.items() if k in names})


def fit_grey_box(u, p, steps=200):
    """LM output-error fit of ``GreyBox``, staged (module docstring): the linear chain
    (``LINEAR``), then ``FITTED`` from its optimum; returns the second stage's
    ``core.FitResult``."""
    scale = float(np.std(p))

    def residual(m):
        return (simulate(m, u, p[0]) - p) / scale

    # the start: a hydraulic resonance near the ARX model's (0.23 rad/sample, zeta 0.2);
    # the flow gain's sign follows the data's unknown scaling, so kq is not sign-bound
    first = core.fit(residual, _space(GreyBox(), LINEAR), steps=steps, tol=1e-10)
    # the second stage from there, with a small asymmetry and a supply 2.5x the largest
    # measured pressure (the same optimum from 5, 10 and 20: docs/identification.md)
    nominal = GreyBox(**{**_fields(first.params), "asym": 0.01, "ps": 10.0, "fc": 0.0})
    return core.fit(residual, _space(nominal, FITTED), steps=steps, tol=1e-10)


def _fields(m):
    return {k: float(getattr(m, k)) for k in GreyBox.__dataclass_fields__}


def fit_arx(u, p, na=3, nb=2, nk=1):
    """ARX(na, nb, nk) by least squares: ``p_k = Σ_{i=1..na} a_i p_{k−i} +
    Σ_{j=0..nb−1} b_j u_{k−nk−j}``."""
    rows, start = _regressors(p, u, na, nb, nk)
    theta, *_ = np.linalg.lstsq(rows, p[start:], rcond=None)
    return theta[:na], theta[na:], (na, nb, nk)


def simulate_arx(model, u, p_init):
    """Free-run ARX simulation from the first ``na`` measured samples."""
    a, b, (na, nb, nk) = model
    y = list(p_init[:max(na, nk + nb - 1)])
    for k in range(len(y), len(u)):
        y.append(float(a @ np.asarray(y[k - na:k][::-1])
                       + b @ u[k - nk - nb + 1:k - nk + 1][::-1]))
    return np.asarray(y)


def rms(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def _regressors(y, u, na=3, nb=2, nk=1):
    """(rows, start): the ARX regressors ``[y_{k−1..k−na}, u_{k−nk..k−nk−nb+1}]``."""
    start = max(na, nk + nb - 1)
    rows = np.asarray([np.concatenate([y[k - na:k][::-1], u[k - nk - nb + 1:k - nk + 1][::-1]])
                       for k in range(start, len(y))])
    return rows, start


NARX_HIDDEN = 10


def fit_narx(u, p, hidden=NARX_HIDDEN, reg=1e-3, steps=300, seeds=(0, 1, 2), orders=(3, 2, 1)):
    """A one-hidden-layer tanh NARX on the ARX(3, 2, 1) regressors, plus a linear part,
    fitted by one-step prediction error (LM) from each seed; the seed whose free run fits
    the estimation data best is kept (the validation half is not looked at)."""
    X, start = _regressors(p, u, *orders)
    mu, sd = X.mean(0), X.std(0)
    theta_lin = np.linalg.lstsq(np.c_[X, np.ones(len(X))], p[start:], rcond=None)[0]
    best = None
    for seed in seeds:
        net = hybrid.network(X.shape[1], 1, hidden, 1, seed, affine=True)
        lin = {"a": jnp.asarray(theta_lin[:-1]), "c": jnp.asarray(theta_lin[-1])}
        sp = parameters.space(lin, ("a", "c"), transforms={"a": "signed", "c": "signed"},
                              scales={"a": 0.1, "c": 0.1})

        def predict(m, w, x, net=net):
            return x @ m["a"] + m["c"] + net.apply(w, (x - mu) / sd)[0]

        def residual(m, w, data):
            x, y, lam = data
            return jnp.concatenate([jax.vmap(lambda r: predict(m, w, r))(x) - y, lam * w])

        res = core.fit(residual, sp, data=(jnp.asarray(X), jnp.asarray(p[start:]),
                                           jnp.sqrt(reg)),
                       n_extra=net.size, extra0=net.w0, steps=steps, tol=1e-10)
        model = (res, predict, orders)
        sim = simulate_narx(model, u, p[:start])
        score = rms(sim, p) if np.all(np.isfinite(sim)) else np.inf
        if best is None or score < best[0]:
            best = (score, model)
    return best[1]


def simulate_narx(model, u, p_init):
    """Free-run NARX simulation from the first measured samples (``lax.scan``)."""
    res, predict, (na, nb, nk) = model
    start = max(na, nk + nb - 1)
    u = jnp.asarray(u)

    def step(hist, k):
        x = jnp.concatenate([hist[::-1][:na], jax.lax.dynamic_slice(
            u, (k - nk - nb + 1,), (nb,))[::-1]])
        y = predict(res.params, res.extra, x)
        return jnp.concatenate([hist[1:], y[None]]), y

    hist0 = jnp.asarray(p_init[start - na:start], dtype=float)
    _, ys = jax.lax.scan(step, hist0, jnp.arange(start, len(u)))
    return np.concatenate([np.asarray(p_init[:start], dtype=float), np.asarray(ys)])


#: the hybrid's network (module docstring of identification.hybrid): its inputs are the
#: valve, pressure and arm velocity at their scales, its two outputs enter p' and v'
FEATURE_SCALES = (1.0, 2.0, 10.0)
# chosen inside the estimation half (fit on 0-383, free run scored on 384-511) among
# reg 0.1-3 with and without the network's affine part (docs/identification.md)
HYBRID = {"hidden": 6, "depth": 1, "reg": 1.0, "affine": True}
CORRECTION_SCALE = 0.3  # the network's outputs in units of p' and v' per sample


def features(t, y, uk, m):
    """The hybrid network's inputs: (xv, p − offset, v) over their scales."""
    return y[:3] / jnp.asarray(FEATURE_SCALES)


INTO = CORRECTION_SCALE * np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])


def fit_hybrid(u, p, grey, steps=80):
    """The grey box plus a learned correction (``identification.hybrid``), fitted together
    by output error from the grey box's optimum ``grey`` (a ``GreyBox``)."""
    sp = _space(grey, FITTED)
    return hybrid.fit(field, sp, jnp.asarray(u), jnp.asarray(p[:, None]),
                      output, x0=start_state(grey, p[0]), t0=0.0, dt=1.0,
                      features=features, into=INTO, substeps=SUBSTEPS,
                      noise=float(np.std(p)), steps=steps, tol=1e-9, **HYBRID)


def _stats(res):
    return {"params": res.values, "std_err": res.std_err, "std_err_robust": res.std_err_robust,
            "whiteness_p": res.whiteness["p_value"], "status": res.status,
            "message": res.message, "iterations": res.iterations,
            "identifiability": {k: res.identifiability[k] for k in (
                "rank", "parameters", "condition", "unidentifiable")}}


def worked_example(path=DATA, steps=200, hybrid_steps=80, narx=True):
    """Estimation on samples 0..511, validation on 512..1023: the free-run RMS of each
    model (each run over the whole record from its start, so the states carry over; the
    second half is scored). Returns a JSON-ready dict (``series``: the runs, arrays)."""
    u, p = load(path)
    n = SPLIT
    gb = fit_grey_box(u[:n], p[:n], steps=steps)
    p_gb = np.asarray(simulate(gb.params, u, p[0]))
    hy = fit_hybrid(u[:n], p[:n], gb.params, steps=hybrid_steps)
    x0 = start_state(hy.params, p[0])
    p_hy = np.asarray(hybrid.simulate(hy, field, jnp.asarray(u), x0, dt=1.0, output=output,
                                      substeps=SUBSTEPS))[:, 0]
    # the hybrid's physics alone: its fitted constants with the network switched off
    p_hy_phys = np.asarray(simulate(hy.params, u, p[0]))
    arx = fit_arx(u[:n], p[:n])
    p_arx = simulate_arx(arx, u, p)
    out = {"data": os.path.basename(path), "split": [0, n, len(p)],
           "rms_of_signal_validation": float(np.std(p[n:])),
           "validation_rms": {"grey_box": rms(p_gb[n:], p[n:]),
                              "hybrid": rms(p_hy[n:], p[n:]),
                              "hybrid_physics_alone": rms(p_hy_phys[n:], p[n:]),
                              "arx": rms(p_arx[n:], p[n:])},
           "estimation_rms": {"grey_box": rms(p_gb[:n], p[:n]), "hybrid": rms(p_hy[:n], p[:n]),
                              "arx": rms(p_arx[:n], p[:n])},
           "grey_box": _stats(gb),
           "hybrid": {**_stats(hy), **{k: hy.hybrid[k] for k in (
               "hidden", "depth", "reg", "affine", "weights", "correction_rms",
               "physics_rms")}},
           "arx": {"orders": list(arx[2])},
           "series": {"p": p, "u": u, "grey_box": p_gb, "hybrid": p_hy, "arx": p_arx}}
    if narx:
        nx = fit_narx(u[:n], p[:n])
        p_nx = simulate_narx(nx, u, p)
        out["validation_rms"]["narx"] = rms(p_nx[n:], p[n:])
        out["estimation_rms"]["narx"] = rms(p_nx[:n], p[:n])
        out["narx"] = {"hidden": NARX_HIDDEN, "status": nx[0].status,
                       "orders": list(nx[2])}
        out["series"]["narx"] = p_nx
    return out
