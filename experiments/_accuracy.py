"""How the benchmarks judge accuracy, shared by ``benchmarks`` and ``bench_sampled``: each
state component's error relative to its range along a reference, and diffrax's classical
RK4 (the reference engine's tableau)."""

import numpy as np


def _physical(X):
    """The states compared for accuracy (not the ledger integrals)."""
    s = X.slave
    return [X.q, X.qd, s.x, s.xd, s.P1, s.P2, s.xv, X.fly]


def rel_error(Y, Yref):
    """max over samples and components of |Y - Yref| / range(Yref) (per component)."""
    return rel_error_scaled(Y, Yref, Yref)


def rel_error_scaled(Y, Yref, Yrange):
    """As ``rel_error``, each component's range taken along ``Yrange`` (a longer reference
    than the compared window)."""
    worst = 0.0
    for a, b, r in zip(_physical(Y), _physical(Yref), _physical(Yrange)):
        a, b = np.asarray(a).reshape(len(a), -1), np.asarray(b).reshape(len(b), -1)
        r = np.asarray(r).reshape(len(r), -1)
        scale = np.maximum(np.ptp(r, axis=0), np.max(np.abs(r), axis=0) * 1e-6 + 1e-300)
        worst = max(worst, float(np.max(np.abs(a - b) / scale)))
    return worst


def diffrax_rk4():
    """diffrax's classical RK4 (the tableau of hydrojax.numerics.rk4.rk4_step)."""
    from typing import ClassVar

    import diffrax as dfx

    class RK4(dfx.AbstractERK):
        tableau: ClassVar[dfx.ButcherTableau] = dfx.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]), b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])))
        interpolation_cls: ClassVar = dfx.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    return RK4()
