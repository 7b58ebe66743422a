"""The statistics behind the robust standard errors and the whiteness check
(``identification.core``: ``ljung_box``, ``newey_west_bandwidth``, ``bartlett_sum``,
``long_run_covariance``) against an independent reference, statsmodels, on fixed data.

A wrong weight, lag count or degree of freedom changes no fit and no shape, so only a
comparison of the numbers themselves catches it."""

import numpy as np
import pytest
from statsmodels.regression.linear_model import OLS
from statsmodels.stats.diagnostic import acorr_ljungbox
from statsmodels.stats.sandwich_covariance import S_hac_simple
from statsmodels.tsa.api import VAR
from statsmodels.tsa.stattools import acf

import hydrojax as hj
from identification import core

hj.configure()  # float64 whether or not JAX_ENABLE_X64 is set: the p-value goes through JAX


def _arma(a, theta, m, seed, n=1, mean=0.0):
    """``v_t = a v_{t−1} + e_t + θ e_{t−1}`` per column, unit-variance e, from v_0 = e_0."""
    e = np.random.default_rng(seed).normal(size=(m, n))
    v = np.empty((m, n))
    v[0] = e[0]
    for t in range(1, m):
        v[t] = a * v[t - 1] + e[t] + theta * e[t - 1]
    return v + mean


def _andrews(x):
    """Andrews (1991, eq. 6.4 with his AR(1) α(1)) for the Bartlett kernel, as the lag
    count hydrojax uses, computed from statsmodels' AR(1) fit (no intercept) rather than
    from hydrojax's own ρ."""
    m = x.size
    rho = float(np.clip(OLS(x[1:], x[:-1]).fit().params[0], -0.97, 0.97))
    # α(1) as Andrews writes it, σ⁴ cancelled: 4ρ²/((1−ρ)⁶(1+ρ)²) over 1/(1−ρ)⁴
    alpha = (4 * rho**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)) / (1 / (1 - rho) ** 4)
    return int(min(m // 4, np.ceil(1.1447 * (alpha * m) ** (1 / 3))))


# a weakly coloured residual with a non-zero mean: Q and p in the body of the distribution,
# where both the (m+2)/(m−k) factor and the degrees of freedom move them measurably, and
# the offset checks that both sides demean
R_LB = _arma(0.12, 0.0, 300, seed=0, mean=2.0)[:, 0]


@pytest.mark.parametrize("h", [5, 12])
def test_ljung_box_statistic_and_p_value_match_statsmodels(h):
    ref = acorr_ljungbox(R_LB, lags=[h])
    q, p = float(ref["lb_stat"].iloc[0]), float(ref["lb_pvalue"].iloc[0])
    assert 0.05 < p < 0.5  # the fixed data sit where a wrong formula shows
    got = core.ljung_box(R_LB, lags=h)
    assert got["lags"] == h
    assert got["statistic"] == pytest.approx(q, rel=1e-10)
    assert got["p_value"] == pytest.approx(p, rel=1e-8)
    assert got["lag1_autocorrelation"] == pytest.approx(acf(R_LB, nlags=1)[1], rel=1e-10)


# three coloured columns (MA part left after any VAR(1)): every lag of the sum matters
U = _arma(0.4, 0.6, 250, seed=1, n=3)


@pytest.mark.parametrize("L", [0, 1, 4, 9])
def test_bartlett_sum_matches_statsmodels_hac_at_fixed_lags(L):
    ref = S_hac_simple(U, nlags=L)  # Newey–West's 1 − l/(L+1), unnormalised, not demeaned
    np.testing.assert_allclose(core.bartlett_sum(U.copy(), L), ref, rtol=1e-12)


def test_long_run_covariance_is_prewhitened_newey_west_with_andrews_bandwidth():
    """Andrews–Monahan rebuilt from statsmodels parts: VAR(1) without intercept, HAC of its
    residuals at Andrews' bandwidth of their row means, recoloured by (I − A)⁻¹."""
    v = _arma(0.5, 0.7, 400, seed=2, n=2)
    m = v.shape[0]
    var = VAR(v).fit(1, trend="n")
    A, u = var.coefs[0], var.resid
    assert np.max(np.abs(np.linalg.eigvals(A))) < 0.9  # no shrinking of A in play
    L = _andrews(u.mean(axis=1))
    assert L >= 2  # u is still coloured: the Bartlett sum is more than its lag 0
    B = np.linalg.inv(np.eye(2) - A)
    ref = B @ (S_hac_simple(u, nlags=L) * m / (m - 1)) @ B.T
    got = core.long_run_covariance(v)
    np.testing.assert_allclose(got, ref, rtol=1e-9)
    # the lags carry weight here, so a lag count of 0 could not pass the line above
    lag0 = B @ (u.T @ u * m / (m - 1)) @ B.T
    assert np.max(np.abs(lag0 - ref) / np.abs(ref)) > 0.05


@pytest.mark.parametrize("a", [0.0, 0.7])
def test_long_run_covariance_recovers_the_ar1_long_run_variance(a):
    """White noise, which leaves nothing to prewhiten, and AR(1), which prewhitening turns
    white: ``Var(Σ v_t)/m → 1/(1 − a)²`` for unit-variance e (the scale is the sum's, not
    the mean's). 8 % is about 2.5 standard errors at this length. (ARMA would not do:
    there the Bartlett sum's O(1/L) bias is still ~15 % at this length.)"""
    m = 20000
    v = _arma(a, 0.0, m, seed=3)
    est = core.long_run_covariance(v)[0, 0] / m
    assert est == pytest.approx(1 / (1 - a) ** 2, rel=0.08)


def _geometric(rho, m):
    # r_t = ρ^t: its no-intercept AR(1) fit is exactly ρ, so the bandwidth is known by hand
    return rho ** np.arange(m)


@pytest.mark.parametrize("rho, m, lags", [
    (0.5, 200, 9),     # α = 1/0.5625 = 1.778; 1.1447 (355.6)^(1/3) = 8.11 -> 9
    (0.99, 1000, 118),  # clipped to 0.97: α = 1077.5; 1.1447 (1.0775e6)^(1/3) = 117.3 -> 118
    (0.9, 40, 10),     # α = 89.75; 1.1447 (3590)^(1/3) = 17.5, capped at m // 4 = 10
    (0.5, 3, 0),       # too short to estimate anything
])
def test_newey_west_bandwidth_is_andrews_ar1_plug_in(rho, m, lags):
    assert core.newey_west_bandwidth(_geometric(rho, m)) == lags


def test_newey_west_bandwidth_matches_andrews_on_an_ar1_draw():
    x = _arma(0.6, 0.0, 500, seed=4)[:, 0]
    assert core.newey_west_bandwidth(x) == _andrews(x) > 1
