"""Measured data: the hydraulic robot-arm actuator set (``identification/data/``, a copy of
``../shared/data/hydraulic_actuator.mat``; Sjöberg, Ljung et al.): valve opening ``u`` →
oil pressure ``p``, 1024 scaled samples, unknown units and sample period (time is counted
in samples here).

Grey-box model, the thesis's chain in linear form: a first-order valve (3.16)
``xv' = −Ω (xv − u)``; the flow through it into a compressible chamber (3.18) with leakage
and the piston moving a spring-mounted arm (3.23):

    p' = k_q xv − k_l p − k_a v,   v' = k_p p − b v − ω² y,   y' = v

(p the measured pressure, v and y the arm's velocity and position; every coefficient is a
lumped positive physical constant: β/V·KQ, β/V·KT, β/V·A, A/m, damping/m, stiffness/m),
plus an output offset. It is fitted by output error (``core.fit``, LM through the
``lax.scan`` simulation) on the first half and validated, free-running, on the second,
beside a linear ARX model ``p_k = Σ a_i p_{k−i} + Σ b_j u_{k−j}`` fitted by numpy least
squares and simulated the same way.
"""

import os

import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import RK4
from hydrojax.plant.params import pytree_dataclass
from identification import core, parameters

DATA = os.path.join(os.path.dirname(__file__), "data", "hydraulic_actuator.mat")


@pytree_dataclass
class GreyBox:
    """Lumped coefficients (per sample): ``Omega`` valve pole, ``kq`` flow gain, ``kl``
    leakage, ``ka`` piston-velocity coupling, ``kp`` pressure force on the arm, ``b`` arm
    damping, ``w2`` arm stiffness; ``offset`` of the pressure reading."""

    Omega: float = 1.0
    kq: float = -0.2
    kl: float = 0.02
    ka: float = 0.22
    kp: float = 0.22
    b: float = 0.1
    w2: float = 0.01
    offset: float = 0.0


def load(path=DATA):
    """(u, p) of the .mat file as float arrays."""
    import scipy.io

    if not os.path.exists(path):
        raise FileNotFoundError(f"real_data.load: path {path!r}: no such file")
    d = scipy.io.loadmat(path)
    return np.asarray(d["u"], dtype=float).ravel(), np.asarray(d["p"], dtype=float).ravel()


def simulate(m, u, p0):
    """Free-run pressure of the grey-box model driven by u (held per sample)."""
    def field(t, y, uk, m):
        xv, p, v, pos = y
        return jnp.stack([-m.Omega * (xv - uk), m.kq * xv - m.kl * p - m.ka * v,
                          m.kp * p - m.b * v - m.w2 * pos, v])

    y0 = jnp.array([0.0, p0 - m.offset, 0.0, 0.0])
    tr = integrate.simulate(field, y0, m, jnp.asarray(u)[:-1], dt=1.0, solver=RK4(4))
    return tr.y[:, 1] + m.offset


def fit_grey_box(u, p, steps=200):
    """LM output-error fit of ``GreyBox`` (positive coefficients, signed offset)."""
    names = ("Omega", "kl", "ka", "kp", "b", "w2")
    nominal = GreyBox()
    # the start: a hydraulic resonance near the ARX model's (0.23 rad/sample, zeta 0.2);
    # the flow gain's sign follows the data's unknown scaling, so kq is not sign-bound
    sp = parameters.space(nominal, names + ("kq", "offset"),
                          transforms={"offset": "signed", "kq": "signed"},
                          scales={"offset": 0.1})
    scale = float(np.std(p))

    def residual(m):
        return (simulate(m, u, p[0]) - p) / scale

    return core.fit(residual, sp, steps=steps, tol=1e-10)


def fit_arx(u, p, na=3, nb=2, nk=1):
    """ARX(na, nb, nk) by least squares: ``p_k = Σ_{i=1..na} a_i p_{k−i} +
    Σ_{j=0..nb−1} b_j u_{k−nk−j}``."""
    start = max(na, nk + nb - 1)
    rows = [np.concatenate([p[k - na:k][::-1], u[k - nk - nb + 1:k - nk + 1][::-1]])
            for k in range(start, len(p))]
    theta, *_ = np.linalg.lstsq(np.asarray(rows), p[start:], rcond=None)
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


def worked_example(path=DATA, steps=200):
    """Estimation on samples 0..511, validation on 512..1023: free-run RMS of both models
    (the validation runs start from the measured state at sample 512)."""
    u, p = load(path)
    n = len(u) // 2
    gb = fit_grey_box(u[:n], p[:n], steps=steps)
    m = gb.params
    # validation: run over the whole record so the states carry over, score the 2nd half
    p_gb = np.asarray(simulate(m, u, p[0]))
    arx = fit_arx(u[:n], p[:n])
    p_arx = simulate_arx(arx, u, p)
    return {"grey_box": {"params": gb.values, "std_err": gb.std_err,
                         "rms_estimation": rms(p_gb[:n], p[:n]),
                         "rms_validation": rms(p_gb[n:], p[n:])},
            "arx": {"orders": list(arx[2]), "rms_estimation": rms(p_arx[:n], p[:n]),
                    "rms_validation": rms(p_arx[n:], p[n:])},
            "rms_of_signal_validation": float(np.std(p[n:])),
            "series": {"p": p, "grey_box": p_gb, "arx": p_arx}}
