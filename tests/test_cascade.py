"""Chapter 6 (6.1)-(6.44): cascades of first-order passive blocks (hydrojax.controllers.cascade).

Every check is against something computed independently of the controller's own algebra:
``jax.jvp`` of the coordinates along the true closed loop, closed-form solutions of the
target systems, the integrator's own Richardson error estimate, the energy ledger
integrated in the RK4 state, and chapter 5's ``hydrojax.controllers.bondgraph``.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import hydrojax
from hydrojax.controllers import bondgraph
from hydrojax.controllers import cascade as cc
from hydrojax.numerics import compiler
from hydrojax.numerics.solvers import RK4
from hydrojax.passivity import cascade as pcascade
from hydrojax.passivity.ledger import Record
from hydrojax.passivity.verdict import assess

FAST = settings(max_examples=10, deadline=None, derandomize=True)
SLOW = settings(max_examples=150, deadline=None)

shapes = st.tuples(st.integers(2, 6), st.integers(1, 6), st.integers(1, 3),
                   st.integers(0, 2**31 - 1), st.sampled_from(["m-order", "2nd-order"]))


def _setup(m, n, p, seed, locked, damping=False, **kw):
    P = cc.random_params(seed, m, n, p, **kw)
    if damping:  # the design freedoms Γ, Λ (random PSD, rank-deficient)
        rng = np.random.default_rng(seed + 7)

        def psd(k):
            a = rng.standard_normal((k, p, max(p - 1, 1)))
            return a @ np.swapaxes(a, -1, -2)

        P = dataclasses.replace(P, coord_damping=psd(n), locked_damping=psd(m))
    ctl = cc.build(P, locked)
    eff = cc.random_sinusoids(seed + 1, p)
    return P, ctl, eff


# --- jitted helpers, one compilation per controller (shape) -------------------------------


@functools.lru_cache(maxsize=None)
def _pointwise_jit(ctl):
    """(d/dt coordinates along the true closed loop by jax.jvp, the targets' rates)."""

    def f(a, s, t):
        def coords(t, s):
            X = cc.CascadeState(*ctl.unstack(s), jnp.zeros(len(cc.LEDGER)))
            eps, z = ctl.coordinates(t, X, a)
            return jnp.concatenate([eps.ravel(), z.ravel()])

        X = cc.CascadeState(*ctl.unstack(s), jnp.zeros(len(cc.LEDGER)))
        ds = ctl.stack(ctl.field(t, X, None, a))
        c, dc = jax.jvp(coords, (t, s), (jnp.ones_like(t), ds))
        tg = a.targets
        npn = ctl.n * ctl.p
        W = ctl.jet(a.efforts, t)
        forcing = jnp.zeros(ctl.m * ctl.p).at[:ctl.p].set(W[:ctl.p] + W[ctl.p:2 * ctl.p])
        want = jnp.concatenate([jnp.linalg.solve(tg["Ne"], tg["Oe"] @ c[:npn]),
                                jnp.linalg.solve(tg["NL"], tg["OL"] @ c[npn:] + forcing)])
        scale = (1.0 + jnp.max(jnp.abs(a.K1)) + jnp.max(jnp.abs(a.K2))) * (
            1.0 + jnp.max(jnp.abs(s)) + jnp.max(jnp.abs(W)))
        return dc, want, scale

    return compiler.jit(f)


def _pointwise(ctl, P, eff, s, t, variants=frozenset()):
    a = cc._prepare(ctl, eff, P, variants)
    dc, want, scale = _pointwise_jit(ctl)(a, s, t)
    return np.asarray(dc), np.asarray(want), float(scale), a


@functools.lru_cache(maxsize=None)
def _runs_jit(ctl, n_steps, dt, substeps):
    """Trajectories at substeps and 2 x substeps, with their coordinates and storages."""

    def f(a, X0):
        out = []
        for sub in (substeps, 2 * substeps):
            tr = ctl.simulate(a, X0, n_steps, dt=dt, substeps=sub)
            eps, z = jax.jit(jax.vmap(lambda t, X: ctl.coordinates(t, X, a)))(tr.t, tr.y)
            st_ = jax.jit(jax.vmap(lambda t, X: ctl.storage(t, X, a)))(tr.t, tr.y)
            out.append(dict(t=tr.t, eps=eps, zeta=z, ledger=tr.y.ledger, W=st_,
                            finite=tr.finite))
        return out

    return compiler.jit(f)


def _runs(ctl, P, eff, X0, n_steps, dt, substeps, variants=frozenset()):
    a = cc._prepare(ctl, eff, P, variants)
    return _runs_jit(ctl, n_steps, dt, substeps)(a, X0), a


def _random_state(ctl, seed):
    rng = np.random.default_rng(seed)
    return ctl.initial_state(rng.standard_normal((ctl.m, ctl.p)),
                             rng.standard_normal((ctl.n, ctl.p)))


def _err_budget(coarse, fine, scale):
    """The integrator's own error estimate (Richardson, factor 2 of headroom) + roundoff."""
    return 2.0 * np.max(np.abs(np.asarray(coarse) - np.asarray(fine))) + 1e-12 * scale


# --- decomposition (6.2)-(6.11) ---------------------------------------------------------------


@settings(max_examples=20, deadline=None, derandomize=True)
@given(st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_cascade_psi_decouples_storage_print_readings_do_not(p, seed):
    """Ψ = (N11 + N21)⁻¹N21 makes ½x1ᵀN11x1 + ½y1ᵀN21y1 = ½eᵀNe e + ½e⊥ᵀNe⊥e⊥ (no cross
    term) with e = x1 - y1, x1 = e⊥ + Ψe, y1 = e⊥ + (Ψ - I)e; Ne = (N11⁻¹ + N21⁻¹)⁻¹. The
    print's readings of (6.4): (N11N21⁻¹ + I)⁻¹ = Ψᵀ (fails for p ≥ 2) and
    (N11⁻¹N21 + I)⁻¹ = I - Ψ (fails always)."""
    P = cc.random_params(seed, 2, 2, p)
    N11, N21 = np.asarray(P.N1[0]), np.asarray(P.N2[0])
    d = cc.decomposition(P)
    Psi = np.asarray(d["Psi"])
    I = np.eye(p)

    def cross(S):
        return np.max(np.abs(N11 @ S + N21 @ (S - I)))

    assert cross(Psi) < 1e-12 * np.max(np.abs(N11))
    Ne = np.asarray(d["Ne"])
    np.testing.assert_allclose(Ne, np.linalg.inv(np.linalg.inv(N11) + np.linalg.inv(N21)),
                               rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Ne, N11 @ Psi, rtol=1e-12, atol=1e-13)
    rng = np.random.default_rng(seed)
    x1, y1 = rng.standard_normal((2, p))
    e = x1 - y1
    ep = np.asarray(d["T"] @ np.concatenate([x1, y1]))[p:]
    np.testing.assert_allclose(ep, x1 - Psi @ e, atol=1e-12)
    np.testing.assert_allclose(y1, ep + (Psi - I) @ e, atol=1e-12)
    W = 0.5 * x1 @ N11 @ x1 + 0.5 * y1 @ N21 @ y1
    np.testing.assert_allclose(0.5 * e @ Ne @ e + 0.5 * ep @ (N11 + N21) @ ep, W, rtol=1e-12)
    print_t = np.linalg.inv(N11 @ np.linalg.inv(N21) + I)
    print_b = np.linalg.inv(np.linalg.inv(N11) @ N21 + I)
    np.testing.assert_allclose(print_t, Psi.T, atol=1e-12)
    np.testing.assert_allclose(print_b, I - Psi, atol=1e-12)
    assert cross(print_b) > 1e-3 * np.max(np.abs(N11))
    if p >= 2:
        assert cross(print_t) > 1e-6 * np.max(np.abs(N11))


@settings(max_examples=6, deadline=None, derandomize=True)
@given(shapes)
def test_cascade_transformed_system_equals_model(case):
    """(6.3) with (6.5)-(6.11) reproduces (6.1) at random states and inputs — with the cross
    dissipation Lc in A's (e, e⊥) block; the print's zero block does not (Lc ≠ 0 unless
    O1⁻¹L1 = N21⁻¹N11)."""
    m, n, p, seed, _ = case
    P = cc.random_params(seed, m, n, p)
    pm = cc.plant_matrices(P)
    ts = compiler.jit(cc.transformed_system)(P)
    rng = np.random.default_rng(seed)
    s = rng.standard_normal((m + n) * p)
    T, u = rng.standard_normal(2 * p), rng.standard_normal(2 * p)
    ds = (pm["A"] @ s + pm["B1"] @ u[:p] + pm["B2"] @ u[p:] + pm["E"] @ T)
    xi, dxi = cc.to_transformed(P, s), cc.to_transformed(P, ds)
    rhs = ts["Omega1"] @ xi + ts["GT"] @ T + ts["Gu"] @ u
    np.testing.assert_allclose(ts["N1"] @ dxi, rhs, atol=1e-11 * (1 + np.max(np.abs(rhs))))
    Lc = np.asarray(cc.decomposition(P)["Lc"])
    assert np.max(np.abs(Lc)) > 1e-3
    no_lc = np.asarray(ts["Omega1"]).copy()
    no_lc[:p, p:2 * p] = 0.0
    no_lc[p:2 * p, :p] = 0.0
    assert np.max(np.abs(ts["N1"] @ dxi - (no_lc @ xi + ts["GT"] @ T + ts["Gu"] @ u))) > 1e-6


# --- the laws: (6.19) and the locked targets, pointwise along the true closed loop -----------


def _same_spectrum(a, b, tol):
    """Every eigenvalue of a within tol of one of b and vice versa, same count."""
    if len(a) != len(b):
        return False
    d = np.abs(a[:, None] - b[None, :])
    return bool(np.all(d.min(axis=1) < tol) and np.all(d.min(axis=0) < tol))


def _check_pointwise(m, n, p, seed, locked, damping=False):
    P, ctl, eff = _setup(m, n, p, seed, locked, damping)
    rng = np.random.default_rng(seed + 2)
    s = jnp.asarray(rng.standard_normal((m + n) * p))
    t = jnp.asarray(rng.uniform(0, 5))
    dc, want, scale, a = _pointwise(ctl, P, eff, s, t)
    assert float(a.diag["leak"]) == 0.0  # no intermediate D/G depends on an unknown input
    assert np.max(np.abs(dc - want)) < 1e-10 * scale
    # no hidden dynamics: the closed loop's spectrum is the union of the two targets'
    S = (m + n) * p
    Acl = np.asarray(a.targets["F"])[:S, :S]
    tg = {k: np.asarray(v) for k, v in a.targets.items()}
    want_ev = np.concatenate([np.linalg.eigvals(np.linalg.solve(tg["Ne"], tg["Oe"])),
                              np.linalg.eigvals(np.linalg.solve(tg["NL"], tg["OL"]))])
    got_ev = np.linalg.eigvals(Acl)
    assert _same_spectrum(got_ev, want_ev, 1e-6 * max(1.0, np.max(np.abs(want_ev))))
    return P, ctl, eff, s, t, a.K2, a.R2


def _check_implicit_eigenvalues(P, ctl, eff):
    """(I - Y)'s eigenvalues: 1 + λ(N21N11⁻¹) (n ≠ m) or 1 ± i√λ(N21N11⁻¹) (n = m)."""
    A = np.asarray(ctl.prepare(eff).diag["implicit"])
    lam = np.linalg.eigvals(np.asarray(P.N2[0]) @ np.linalg.inv(np.asarray(P.N1[0]))).real
    assert np.all(lam > 0)
    if ctl.n == ctl.m:
        want = np.concatenate([1 + 1j * np.sqrt(lam), 1 - 1j * np.sqrt(lam)])
    else:
        want = 1 + lam + 0j
    got = np.linalg.eigvals(A)
    tol = 1e-8 * np.max(np.abs(want))
    np.testing.assert_allclose(np.sort(got.real), np.sort(want.real), atol=tol)
    np.testing.assert_allclose(np.sort(got.imag), np.sort(want.imag), atol=tol)


@FAST
@given(shapes)
def test_cascade_laws_give_coordination_and_locked_dynamics_pointwise(case):
    """d/dt of (e, e2..en) and (e⊥, z2..zm) along the true closed loop (6.1) under (6.16)
    and (6.25)/(6.38), by jax.jvp, equals the targets (6.19) and (6.26) / (6.39) at random
    states and times, for any m in [2, 6], n in [1, 6] (n < m, n = m, n > m), p in [1, 3];
    no intermediate D/G depends on a still-unknown input; the closed loop's spectrum is the
    union of the two targets' (no hidden dynamics); the implicit control equation is never
    singular (its eigenvalues are 1 + λ(N21N11⁻¹), or 1 ± i√λ when n = m); for n < m the
    coordination law does not depend on the locked-system design."""
    m, n, p, seed, locked = case
    P, ctl, eff, s, t, K2, R2 = _check_pointwise(m, n, p, seed, locked)
    _check_implicit_eigenvalues(P, ctl, eff)
    if n < m:
        other = cc.build(P, "2nd-order" if locked == "m-order" else "m-order")
        ao = other.prepare(eff)
        np.testing.assert_allclose(K2, ao.K2, atol=1e-12)
        np.testing.assert_allclose(R2, ao.R2, atol=1e-12)


@pytest.mark.parametrize("damping", [False, True])
@pytest.mark.parametrize("m,n,p,locked", [(3, 2, 2, "m-order"), (2, 4, 2, "2nd-order"),
                                          (4, 1, 3, 2), (6, 6, 3, "m-order"),
                                          (2, 2, 1, "2nd-order")])
def test_cascade_pointwise_fixed_shapes(m, n, p, locked, damping):
    """The same on fixed shapes: n < m, n > m, n = 1 with an intermediate locked order
    r = 2, the largest supported-and-tested case, and the smallest; with and without the
    extra damping Γ, Λ of the targets (a design freedom the thesis leaves)."""
    P, ctl, eff, *_ = _check_pointwise(m, n, p, 11 * m + n, locked, damping)
    _check_implicit_eigenvalues(P, ctl, eff)


# --- along trajectories ---------------------------------------------------------------------

N_STEPS, DT, SUB = 400, 0.02, 2


def _forced_solution(A, B, eff, x0, t):
    """Exact x(t) of x' = A x + B (T1(t) + T2(t)) for sinusoidal T (bias 0)."""
    A = np.asarray(A)
    x0 = np.asarray(x0, complex)
    xp = np.zeros((len(t), A.shape[0]), complex)
    xp0 = np.zeros(A.shape[0], complex)
    for a, w, ph in ((eff.amp1, eff.freq1, eff.phase1), (eff.amp2, eff.freq2, eff.phase2)):
        for k in range(len(w)):
            b = np.asarray(B) @ (np.asarray(a[k]) * np.exp(1j * np.asarray(ph[k])))
            v = np.linalg.solve(1j * w[k] * np.eye(A.shape[0]) - A, b)
            xp += np.exp(1j * w[k] * t)[:, None] * v[None]
            xp0 += v
    # particular solution Im(xp); the homogeneous part starts from x0 - Im(xp(0))
    return _free_response(A, x0.real - xp0.imag, t) + xp.imag


def _free_response(A, x0, t):
    """exp(A t_k) x0 on a uniform grid t (one expm, then powers)."""
    E = scipy.linalg.expm(np.asarray(A) * (t[1] - t[0]))
    out = [np.asarray(x0, float)]
    for _ in t[1:]:
        out.append(E @ out[-1])
    return np.stack(out)


def _trajectory_case(m, n, p, seed, locked):
    P, ctl, eff = _setup(m, n, p, seed, locked, dissipation=(0.5, 2.0))
    X0 = _random_state(ctl, seed + 3)
    (r0, r1), a = _runs(ctl, P, eff, X0, N_STEPS, DT, SUB)
    assert bool(r0["finite"]) and bool(r1["finite"])
    return P, ctl, eff, r0, r1, a


def _check_trajectory(m, n, p, seed, locked):
    P, ctl, eff, r0, r1, a = _trajectory_case(m, n, p, seed, locked)
    t = np.asarray(r0["t"])
    # (6.19): exact solution from eps(0)
    Ne, Oe = np.asarray(a.targets["Ne"]), np.asarray(a.targets["Oe"])
    eps = np.asarray(r0["eps"]).reshape(len(t), -1)
    exact = _free_response(np.linalg.solve(Ne, Oe), eps[0], t)
    scale = (np.max(np.abs(eps)) + 1) * (1 + float(np.max(np.abs(a.Pe))))
    assert np.max(np.abs(eps - exact)) <= _err_budget(r0["eps"], r1["eps"], scale) \
        + 1e-10 * scale
    # e -> 0 exponentially: V(t) <= V(0) exp(-2 lam t)
    V, V1 = np.asarray(r0["W"]["coordination"]), np.asarray(r1["W"]["coordination"])
    w, U = np.linalg.eigh(Ne)
    Nmh = (U / np.sqrt(w)) @ U.T
    lam = np.min(np.linalg.eigvalsh(Nmh @ (-0.5 * (Oe + Oe.T)) @ Nmh))
    assert lam > 0
    assert np.all(V <= V[0] * np.exp(-2 * lam * t) + 2 * np.abs(V - V1) + 1e-14 * V[0])
    assert V[-1] < 1e-1 * V[0]
    # the locked target, exact solution driven by T1 + T2
    NL, OL = np.asarray(a.targets["NL"]), np.asarray(a.targets["OL"])
    z = np.asarray(r0["zeta"]).reshape(len(t), -1)
    A = np.linalg.solve(NL, OL)
    B = np.linalg.solve(NL, np.eye(m * p)[:, :p])
    exact = _forced_solution(A, B, eff, z[0], t)
    scale = (np.max(np.abs(z)) + 1) * (1 + float(np.max(np.abs(a.Pz))))
    assert np.max(np.abs(z - exact)) <= _err_budget(r0["zeta"], r1["zeta"], scale) \
        + 1e-10 * scale
    if ctl.r == 1:  # 2nd order: the tail z2..zm is autonomous and decays; e⊥ -> (6.40)
        At = A[p:, p:]
        tail = _free_response(At, z[0, p:], t)
        assert np.max(np.abs(z[:, p:] - tail)) <= 1e-8 * scale
        assert np.max(np.real(np.linalg.eigvals(At))) < 0


@settings(max_examples=6, deadline=None, derandomize=True)
@given(shapes)
@pytest.mark.slow  # (pointwise: test_cascade_laws_give_coordination_and_locked_dynamics_pointwise)
def test_cascade_error_and_locked_dynamics_along_trajectories(case):
    """Along a simulated run of the true closed loop from an uncoordinated state:
    (e, e2..en) follow the exact solution of (6.19) and (e⊥, z2..zm) the exact solution of
    the target locked system ((6.26) m-order, (6.39) 2nd-order) driven by T1 + T2, to
    integration accuracy (RK4's own Richardson error estimate); V = ½εᵀNeε (6.33) decays at
    least like exp(-2λt), λ = λmin(Ne^-½ Diss Ne^-½) > 0 (e -> 0 exponentially); for the
    2nd-order design the tail decays on its own, so e⊥ tends to (6.40)."""
    _check_trajectory(*case)


# --- passivity w.r.t. (6.13) ------------------------------------------------------------------


def _verdict(runs, key, steps):
    """verdict.assess on precomputed runs (base step, step/2): 'teleop' = W_L + V against
    (6.13), 'locked' = W_L against e⊥ᵀ(T1 + T2)."""
    def rec(r):
        if key == "teleop":
            return Record(r["t"], r["ledger"][:, 0], r["W"]["total"])
        return Record(r["t"], r["ledger"][:, 1], r["W"]["locked"])

    return assess(lambda level, eps: rec(runs[level]), steps=steps, refine=2)


@pytest.mark.parametrize("m,n,p,locked", [(3, 2, 2, "m-order"), (4, 2, 2, "2nd-order"),
                                          (3, 3, 1, "m-order"), (2, 4, 2, "2nd-order")])
def test_cascade_passivity_verdicts_and_energy_closure(m, n, p, locked):
    """[passivity]'s verdict.assess on W = W_L + V against (6.13): 'passive' from a
    coordinated and from an uncoordinated start (theorem 10/11, remark 3), and W_L against
    e⊥ᵀ(T1 + T2) 'passive'; the ledger integrated in the RK4 state closes:
    ΔW_L + ΔV + dissipation = ∫(6.13) - ∫eᵀTE and ΔW_L + locked dissipation =
    ∫e⊥ᵀ(T1 + T2), to integration accuracy, every dissipation non-decreasing."""
    P, ctl, eff = _setup(m, n, p, 5 * m + n, locked, dissipation=(0.5, 2.0))
    a = ctl.prepare(eff)
    rng = np.random.default_rng(3)
    Xc = ctl.coordinated_state(a, zeta0=jnp.asarray(rng.standard_normal((m, p))))
    Xu = _random_state(ctl, 4)
    runs_c, _ = _runs(ctl, P, eff, Xc, N_STEPS, DT, SUB)
    runs_u, _ = _runs(ctl, P, eff, Xu, N_STEPS, DT, SUB)
    for runs, key in ((runs_c, "teleop"), (runs_u, "teleop"), (runs_u, "locked")):
        v = _verdict(runs, key, N_STEPS * SUB)
        assert v.verdict == "passive", (key, v)
        assert v.margin >= 0
    closures = []
    for r in runs_u:
        led = {k: np.asarray(r["ledger"][:, i]) for i, k in enumerate(cc.LEDGER)}
        W = {k: np.asarray(v) for k, v in r["W"].items()}
        tele = (W["locked"] - W["locked"][0] + W["coordination"] - W["coordination"][0]
                + led["locked_dissipation"] + led["coordination_dissipation"]
                - led["teleop_supply"] + led["error_port"])
        lock = W["locked"] - W["locked"][0] + led["locked_dissipation"] - led["locked_supply"]
        closures.append((tele, lock))
        for k in ("locked_dissipation", "coordination_dissipation"):
            assert np.all(np.diff(led[k]) >= -1e-12)
    scale = max(np.max(np.abs(np.asarray(runs_u[0]["ledger"]))), 1.0)
    for c0, c1 in zip(*closures):
        assert np.max(np.abs(c0)) <= 2 * np.max(np.abs(c0 - c1)) + 1e-11 * scale
        assert np.max(np.abs(c0)) < 1e-6 * scale


def test_cascade_verify_helper():
    """Cascade.verify (the run at dt and dt/2 through verdict.assess) on a coordinated start:
    'passive'; ctl.record gives the same Record as the ledger."""
    P, ctl, eff = _setup(3, 2, 2, 17, "2nd-order", dissipation=(0.5, 2.0))
    a = ctl.prepare(eff)
    Xc = ctl.coordinated_state(a, zeta0=jnp.ones((3, 2)))
    v = pcascade.verify(ctl, a, Xc, N_STEPS, dt=DT, substeps=SUB)
    assert v.verdict == "passive" and v.margin >= 0
    v = pcascade.verify(ctl, a, Xc, N_STEPS, dt=DT, substeps=SUB, supply="locked")
    assert v.verdict == "passive"


def test_cascade_uncoordinated_start_transient_is_theorem_3_term():
    """From an uncoordinated start the deficit W(t) - W(0) - ∫(6.13) is bounded by
    theorem 3's port term -∫eᵀTE, which stops growing as e -> 0 (a bounded transient)."""
    P, ctl, eff = _setup(3, 2, 2, 7, "m-order", dissipation=(0.5, 2.0))
    X0 = _random_state(ctl, 8)
    (r0, _), a = _runs(ctl, P, eff, X0, N_STEPS, DT, SUB)
    led = np.asarray(r0["ledger"])
    W = np.asarray(r0["W"]["total"])
    d = W - W[0] - led[:, 0]
    assert np.all(d <= -led[:, 5] + 1e-9)
    port = -led[:, 5]
    half = len(port) // 2
    first, second = np.ptp(port[:half + 1]), np.ptp(port[half:])
    assert second < 0.1 * first  # the transient settles (e -> 0 exponentially)
    assert np.max(np.abs(led[:, 2])) > 1e-3  # the controllers exchange energy


# one printed form in the quick suite; the other compiles its own closed loop
@pytest.mark.parametrize("variant", [pytest.param("u1_factor", marks=pytest.mark.slow),
                                     "D_signs"])
def test_cascade_printed_forms_flagged_by_verdict(variant):
    """The verdict tool is not blind: the print's (6.24) (extra M_{m-1}ᵀ) and (6.17) (signs)
    laws give a 'violation' of (6.13) with the storage W_L + V (from a coordinated start)."""
    P, ctl, eff = _setup(3, 2, 2, 3, "m-order", dissipation=(0.5, 2.0))
    eff = dataclasses.replace(eff, amp1=2 * eff.amp1, amp2=2 * eff.amp2)
    a = cc._prepare(ctl, eff, P, frozenset([variant]))
    a_ok = ctl.prepare(eff)
    rng = np.random.default_rng(1)
    Xc = ctl.coordinated_state(a_ok, zeta0=jnp.asarray(rng.standard_normal((3, 2))))
    v = pcascade.verify(ctl, a, Xc, 1000, dt=DT, substeps=SUB)
    assert v.verdict == "violation"
    assert pcascade.verify(ctl, a_ok, Xc, 1000, dt=DT, substeps=SUB).verdict == "passive"


@pytest.mark.parametrize("variant,locked", [("D_signs", "m-order"), ("no_Lc", "m-order"),
                                            ("EF2_sign", "m-order"), ("u1_factor", "m-order"),
                                            ("u1_factor", "2nd-order")])
def test_cascade_printed_forms_fail_pointwise(variant, locked):
    """Each form the docs correct, as printed, breaks (6.19) or (6.26)/(6.39) at a random
    state (D_signs: (6.17); no_Lc: (6.9); EF2_sign: (6.20)/(6.22); u1_factor: (6.24))."""
    m, n, p = 4, 3, 2
    P, ctl, eff = _setup(m, n, p, 21, locked)
    s = jnp.asarray(np.random.default_rng(5).standard_normal((m + n) * p))
    t = jnp.asarray(1.3)
    dc, want, scale, _ = _pointwise(ctl, P, eff, s, t, frozenset([variant]))
    assert np.max(np.abs(dc - want)) > 1e-4 * scale
    dc, want, scale, _ = _pointwise(ctl, P, eff, s, t)
    assert np.max(np.abs(dc - want)) < 1e-10 * scale


def test_cascade_tail_weight_makes_storage_exact():
    """2nd-order design: with β = 2β* ('auto') the dissipation form of W_L is PSD, so
    W_L' <= e⊥ᵀ(T1 + T2) pointwise; with the thesis's β = 1 it can be indefinite (here the
    cut's coupling M1 is large against the dissipation) and W_L' > supply somewhere."""
    P = cc.random_params(2, 3, 2, 2, dissipation=(0.05, 0.1), coupling=(2.0, 3.0))
    for tw, psd in (("auto", True), ("thesis", False)):
        ctl = cc.build(P, "2nd-order", tail_weight=tw)
        a = ctl.prepare(cc.random_sinusoids(0, 2))
        Q = np.asarray(a.targets["w"][:, None] * a.targets["OL"])
        ev = np.linalg.eigvalsh(-0.5 * (Q + Q.T))
        assert (ev.min() >= -1e-12) == psd, (tw, ev.min())
        assert (float(a.diag["tail_weight"]) > 1.0) == psd


# --- usable by simulate, vmap, grad -------------------------------------------------------


@pytest.mark.slow  # a vmapped and a differentiated closed loop
def test_cascade_vmap_over_gain_equals_individual_runs():
    """A vmapped batch over the coordination damping Γ = g I (a pytree leaf) equals the
    individual runs to 1e-12, and jax.grad of the final coordination storage w.r.t. g
    matches central differences; the design algebra gives the same laws on its NumPy path
    (concrete parameters) and its jax path (traced)."""
    m, n, p = 3, 2, 2
    P, ctl, eff = _setup(m, n, p, 9, "m-order")
    X0 = _random_state(ctl, 10)
    I = jnp.eye(p)

    def final_V(g):
        q = dataclasses.replace(P, coord_damping=g * jnp.broadcast_to(I, (n, p, p)))
        a = ctl.prepare(eff, q)
        tr = ctl.simulate(a, X0, 100, dt=DT, substeps=SUB)
        X = jax.tree_util.tree_map(lambda v: v[-1], tr.y)
        return ctl.storage(tr.t[-1], X, a)["coordination"], tr.y.x

    a_np = ctl.prepare(eff)  # NumPy path (concrete params) = jax path (traced params)
    a_jx = compiler.jit(lambda q: ctl.prepare(eff, q))(ctl.params)
    for u, v in zip(jax.tree_util.tree_leaves(a_np), jax.tree_util.tree_leaves(a_jx)):
        np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=1e-11,
                                   atol=1e-12 * max(1.0, float(np.max(np.abs(u)))))
    gs = jnp.array([0.0, 0.5, 2.0])
    Vb, xb = compiler.jit(jax.vmap(final_V))(gs)
    f1 = compiler.jit(final_V)
    for i, g in enumerate(gs):
        Vi, xi = f1(g)
        np.testing.assert_allclose(Vb[i], Vi, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(xb[i], xi, rtol=1e-12, atol=1e-12)
    assert float(Vb[2]) < float(Vb[0])  # extra damping coordinates faster
    grad = compiler.jit(jax.grad(lambda g: final_V(g)[0]))(0.5)
    h = 1e-4
    fd = (f1(0.5 + h)[0] - f1(0.5 - h)[0]) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


@pytest.mark.slow  # two more cascade programs (the field runs under simulate in every verdict)
def test_cascade_field_with_integrate_simulate_and_function_efforts():
    """``field`` runs under ``hydrojax.simulate`` directly; efforts given as a JAX function
    (nested-jvp jets) give the same run as the equivalent Sinusoids; Sinusoids' jets are the
    nested jvp's."""
    P, ctl, eff = _setup(3, 2, 2, 12, "m-order")

    def fn(t):
        T1 = jnp.sum(eff.amp1 * jnp.sin(eff.freq1[:, None] * t + eff.phase1), axis=0)
        T2 = jnp.sum(eff.amp2 * jnp.sin(eff.freq2[:, None] * t + eff.phase2), axis=0)
        return T1, T2

    fe = cc.FunctionEfforts(fn)
    t = jnp.asarray(0.7)
    np.testing.assert_allclose(fe.jet(t, ctl.J), eff.jet(t, ctl.J), rtol=1e-12, atol=1e-12)
    X0 = _random_state(ctl, 1)
    a1, a2 = ctl.prepare(eff), ctl.prepare(fe)
    tr1 = hydrojax.simulate(ctl.field, X0, a1, n_steps=50, dt=DT, solver=RK4(SUB))
    tr2 = compiler.jit(lambda a: hydrojax.simulate(ctl.field, X0, a, n_steps=50, dt=DT,
                                              solver=RK4(SUB)))(a2)
    np.testing.assert_allclose(tr1.y.x, tr2.y.x, rtol=1e-11, atol=1e-12)


def test_cascade_coordinated_state_roundtrip():
    """coordinated_state inverts the map s -> (ε, ζ): coordinates of the result are (ε0,
    ζ0)."""
    P, ctl, eff = _setup(4, 3, 2, 13, "2nd-order")
    a = ctl.prepare(eff)
    rng = np.random.default_rng(0)
    z0, e0 = rng.standard_normal((4, 2)), rng.standard_normal((3, 2))
    X = ctl.coordinated_state(a, zeta0=z0, eps0=e0, t=0.4)
    eps, z = ctl.coordinates(0.4, X, a)
    np.testing.assert_allclose(z, z0, atol=1e-10)
    np.testing.assert_allclose(eps, e0, atol=1e-10)


# --- chapter 5 as a special case ---------------------------------------------------------


def test_cascade_chapter5_coordination_law_is_the_n1_case():
    """Chapter 5 with constant inertias (no Coriolis, no Ψ'), α, ρ, KE E = 0: joystick =
    one master block (y1 = αq', N21 = ρMq/α², T2 = ρTq/α, u2 = ρFq/α); slave = backhoe,
    actuator, valve (x = (x', FL, xv), N1 = (Mx, Δ1, KQΓ⁻¹), L = (0, KT, KQΓ⁻¹Ω1),
    M = (I, KQ), T1 = -Fe). Then bondgraph.psi_matrix = (I - Ψ)/α, ME = Ne, ML = α²Ne⊥,
    bondgraph.coordination_torque's ρFq/α equals the n = 1 law u2 with Γ1 = BE, and
    bondgraph's z1 = FL + ΨᵀD equals (I - Ψᵀ) z2 of (6.22): same total effort on the locked
    mass, but a different locked coordinate (hence a different target locked system)."""
    rng = np.random.default_rng(4)
    p = 2
    a_, rho = 0.127, 12.0
    Mq = cc.random_params(1, 2, 1, p).N1[0] * 0.01
    Mx = cc.random_params(2, 2, 1, p).N1[0] * 5.0
    BE = np.array([600.0, 150.0])
    Delta1, KT, KQ = np.diag([1e-8, 2e-8]), np.diag([1e-6, 3e-6]), np.diag([0.047, 0.047])
    Gam, Om1 = np.diag([0.2, 0.2]), np.diag([282.0, 282.0])
    Z = np.zeros((1, p, p))
    P = cc.CascadeParams(
        N1=np.stack([Mx, Delta1, KQ @ np.linalg.inv(Gam)]),
        L=np.stack([0 * Mx, KT, KQ @ np.linalg.inv(Gam) @ Om1]),
        M=np.stack([np.eye(p), KQ]),
        N2=(rho * Mq / a_**2)[None], O=Z, K=np.zeros((0, p, p)),
        coord_damping=np.diag(BE)[None])
    Psi6 = np.asarray(cc.decomposition(P)["Psi"])
    Psi5 = np.asarray(bondgraph.psi_matrix(jnp.asarray(Mq), jnp.asarray(Mx), a_, rho))
    np.testing.assert_allclose(Psi5, (np.eye(p) - Psi6) / a_, rtol=1e-10)
    A5 = a_ * Psi5 - np.eye(p)
    ME = rho * Psi5.T @ Mq @ Psi5 + A5.T @ Mx @ A5
    d = cc.decomposition(P)
    np.testing.assert_allclose(ME, d["Ne"], rtol=1e-10)
    # (6.7)'s Ne⊥ = N11 + N21 under this mapping is chapter 5's ML = ρMq + α²Mx over α²
    # (a check of decomposition's Ne⊥; bondgraph's ML is that formula)
    np.testing.assert_allclose(rho * Mq + a_**2 * Mx, a_**2 * d["Neperp"], rtol=1e-12)
    # a state with E = alpha q - x = 0 (the KE term vanishes) and E' != 0
    q = rng.standard_normal(p)
    x = a_ * q
    qd, xd = rng.standard_normal(p), rng.standard_normal(p)
    FL, xv = rng.standard_normal(p) * 1e3, rng.standard_normal(p)
    Tq, Fe = rng.standard_normal(p), rng.standard_normal(p) * 1e2
    est = hydrojax.default_params()
    est = dataclasses.replace(est, backhoe=dataclasses.replace(
        est.backhoe, g=np.asarray(0.0), coulomb=np.zeros(3), viscous=np.zeros(3)))
    g = bondgraph.BondgraphGains(alpha=a_, rho=rho, BE=tuple(BE))
    Ed = a_ * qd - xd
    dec = dict(Psi=jnp.asarray(Psi5), PsiinvT=jnp.asarray(np.linalg.inv(Psi5).T),
               CEL=jnp.zeros((p, p)), CLE=jnp.zeros((p, p)), Ed=jnp.asarray(Ed),
               qLd=jnp.asarray(qd - Psi5 @ Ed))
    Fq = bondgraph.coordination_torque(q, qd, x, xd, FL, Tq, Fe, est, g, dec)
    ctl = cc.build(P, "m-order")
    eff = cc.sinusoids(p, bias1=-Fe, bias2=rho * Tq / a_)
    args = ctl.prepare(eff)
    s = jnp.concatenate([xd, FL, xv, a_ * qd])
    u1, u2 = ctl.control(0.0, s, args)
    np.testing.assert_allclose(u2, rho * np.asarray(Fq) / a_, rtol=1e-9)
    D = bondgraph.locked_disturbance(q, qd, x, xd, FL, Fq, est, g, dec)
    z1_ch5 = FL + Psi5.T @ np.asarray(D)
    X = cc.CascadeState(*ctl.unstack(s), jnp.zeros(len(cc.LEDGER)))
    _, zeta = ctl.coordinates(0.0, X, args)
    np.testing.assert_allclose(z1_ch5, (np.eye(p) - Psi6.T) @ np.asarray(zeta[1]),
                               rtol=1e-9, atol=1e-9 * np.max(np.abs(z1_ch5)))
    np.testing.assert_allclose(np.asarray(zeta[0]), a_ * np.asarray(dec["qLd"]), rtol=1e-9)


# --- errors ----------------------------------------------------------------------------------


def test_cascade_clear_errors():
    """Bad input raises ValueError/TypeError naming the field, never a deep JAX error."""
    P = cc.random_params(0, 3, 2, 2)
    good = {f.name: getattr(P, f.name) for f in dataclasses.fields(P)}

    def bad(**kw):
        return cc.CascadeParams(**dict(good, **kw))

    with pytest.raises(ValueError, match="CascadeParams.N1: expected 2 <= m"):
        bad(N1=P.N1[:1], L=P.L[:1], M=P.M[:0])
    with pytest.raises(ValueError, match="CascadeParams.N1: expected 2 <= m"):
        cc.random_params(0, 9, 2, 2)
    with pytest.raises(ValueError, match="CascadeParams.N2: expected 1 <= n"):
        bad(N2=P.N2[:0], O=P.O[:0], K=P.K[:0])
    with pytest.raises(ValueError, match="CascadeParams.N1: expected positive definite"):
        bad(N1=np.stack([np.diag([1.0, -1.0])] * 3))
    with pytest.raises(ValueError, match="CascadeParams.N2: expected symmetric"):
        bad(N2=np.stack([[[1.0, 0.5], [0.0, 1.0]]] * 2))
    with pytest.raises(ValueError, match="CascadeParams.L: expected positive semi-definite"):
        bad(L=np.stack([np.diag([1.0, -0.1])] * 3))
    with pytest.raises(ValueError, match="CascadeParams.O: expected shape"):
        bad(O=np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="CascadeParams.M: expected invertible"):
        bad(M=np.stack([np.eye(2), np.zeros((2, 2))]))
    with pytest.raises(ValueError, match="CascadeParams.coord_damping: expected positive"):
        bad(coord_damping=-np.stack([np.eye(2)] * 2))
    with pytest.raises(ValueError, match="build: locked"):
        cc.build(P, locked="4th-order")
    with pytest.raises(ValueError, match="build: locked"):
        cc.build(P, locked=4)
    with pytest.raises(ValueError, match="build: tail_weight"):
        cc.build(P, tail_weight=-1.0)
    with pytest.raises(TypeError, match="build: params"):
        cc.build({"N1": P.N1})
    ctl = cc.build(P)
    with pytest.raises(ValueError, match="initial_state: x0: expected shape"):
        ctl.initial_state(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="efforts.jet: expected shape"):
        ctl.control(0.0, jnp.zeros(10), ctl.prepare(cc.random_sinusoids(0, 3)))
    with pytest.raises(TypeError, match="args: expected the Prepared"):
        ctl.field(0.0, ctl.initial_state(), None, (P, None))
    with pytest.raises(ValueError, match="Cascade.prepare: params: expected"):
        ctl.prepare(cc.random_sinusoids(0, 2), cc.random_params(0, 4, 2, 2))
    with pytest.raises(ValueError, match="Sinusoids.freq1: expected shape"):
        cc.Sinusoids(np.zeros((2, 2)), np.zeros(3), np.zeros((2, 2)), np.zeros(2),
                     np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.zeros(2))


# --- heavier sweeps --------------------------------------------------------------------------


@pytest.mark.slow
@SLOW
@given(shapes)
def test_cascade_sweep_pointwise_slow(case):
    """The pointwise identities over many random cascades."""
    _check_pointwise(*case)


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(shapes)
def test_cascade_sweep_trajectories_and_verdicts_slow(case):
    """Trajectory matching of (6.19) and the locked targets, e -> 0, and passive verdicts,
    over random cascades."""
    m, n, p, seed, locked = case
    _check_trajectory(*case)
    P, ctl, eff = _setup(m, n, p, seed, locked, dissipation=(0.5, 2.0))
    a = ctl.prepare(eff)
    v = pcascade.verify(ctl, a, _random_state(ctl, seed), N_STEPS, dt=DT, substeps=SUB)
    assert v.verdict == "passive", v


@pytest.mark.slow  # the example script in a fresh interpreter
def test_cascade_example_script_runs(tmp_path, capsys):
    """examples/cascade_new_pair.py, the docs' walk-through, runs end to end (2nd-order design,
    with its plot) and reports passive verdicts."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).parent.parent / "examples" / "cascade_new_pair.py"
    spec = importlib.util.spec_from_file_location("cascade_new_pair", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    png = tmp_path / "run.png"
    mod.main(["--design", "2nd-order", "--png", str(png)])
    assert png.exists()
    out = capsys.readouterr().out
    assert out.count(": passive (") >= 2 and "violation" not in out


@pytest.mark.slow  # a batched cascade sweep compiled
def test_cascade_sweep_points_equal_individual_runs_and_are_passive():
    """sweep.cascade over a grid scaling the coordination damping (a stack) and one slave
    dissipation block: each row equals the run of the correspondingly scaled parameters to
    1e-12, the coordination error decays, and every point is passive w.r.t. (6.13) from a
    coordinated start; a block index out of range is refused by name."""
    from hydrojax.studies import sweep

    m, n, p = 3, 2, 2
    P, ctl, eff = _setup(m, n, p, 21, "m-order")
    P = dataclasses.replace(P, coord_damping=np.broadcast_to(np.eye(p), (n, p, p)).copy())
    ctl = cc.build(P, "m-order")
    X0 = ctl.coordinated_state(ctl.prepare(eff))
    design = sweep.grid({"coord_damping": (0.5, 2.0), "L[1]": (1.0, 3.0)})
    table = sweep.cascade(ctl, eff, design, X0, 200, dt=DT, substeps=SUB)
    assert len(table) == 4
    for row in table.rows:
        q = dataclasses.replace(P, coord_damping=P.coord_damping * row["coord_damping"],
                                L=np.asarray(P.L).copy())
        q.L[1] *= row["L[1]"]
        tr = ctl.simulate(ctl.prepare(eff, q), X0, 200, dt=DT, substeps=SUB)
        e = np.linalg.norm(np.asarray(tr.y.x[:, 0] - tr.y.y[:, 0]), axis=-1)
        np.testing.assert_allclose(row["max_abs_e"], e.max(), rtol=1e-12, atol=1e-15)
        assert row["finite"] and row["verdict"] == "passive", row
    with pytest.raises(ValueError, match="L\\[7\\]"):
        sweep.cascade(ctl, eff, sweep.grid({"L[7]": (1.0,)}), X0, 10, dt=DT, substeps=SUB)


def test_cascade_simulate_warns_outside_rk4_stability():
    P, ctl, eff = _setup(3, 2, 2, 5, "m-order")
    a = ctl.prepare(eff)
    lam = ctl.diagnostics()["fastest_mode"]
    with pytest.warns(UserWarning, match="outside RK4's stability region"):
        ctl.simulate(a, ctl.coordinated_state(a), 2, dt=4.0 / lam, substeps=1)
