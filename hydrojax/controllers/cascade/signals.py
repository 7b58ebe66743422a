"""Exact linear signals ``P s + Q W(t)``, their Lie derivatives, and the coordination
(6.14)-(6.19) and locked-system (6.20)-(6.44) chains that build the laws."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.controllers.cascade.decomposition import decomposition
from hydrojax.controllers.cascade.params import damping, ns
from hydrojax.numerics import linalg


class Sig:
    """A signal ``P s + Q W`` (p-vector): s the stacked state, W the flattened jet
    ``(T1, T2, T1', T2', ..., T1^(J), T2^(J))``; stored as one matrix ``[P | Q]``."""

    __slots__ = ("MQ", "S")
    __array_ufunc__ = None  # numpy defers A @ sig to Sig.__rmatmul__

    def __init__(self, MQ, S):
        self.MQ, self.S = MQ, S

    @property
    def P(self):
        return self.MQ[:, :self.S]

    @property
    def Q(self):
        return self.MQ[:, self.S:]

    def __add__(self, o):
        return Sig(self.MQ + o.MQ, self.S)

    def __sub__(self, o):
        return Sig(self.MQ - o.MQ, self.S)

    def __neg__(self):
        return Sig(-self.MQ, self.S)

    def __rmatmul__(self, A):
        return Sig(A @ self.MQ, self.S)

    def __rmul__(self, c):
        return Sig(c * self.MQ, self.S)

    def __call__(self, s, W):
        return self.MQ @ jnp.concatenate([s, W])


class Ops(NamedTuple):
    """The linear closed-loop data the Lie derivative needs: ``AEB = [A | E | B1 | B2]``."""

    AEB: jax.Array
    m: int
    n: int
    p: int
    J: int

    @property
    def S(self):
        return (self.m + self.n) * self.p

    @property
    def nW(self):
        return (self.J + 1) * 2 * self.p

    def x(self, k):
        """x_k (1-based) as a signal."""
        return self._sel(k - 1)

    def y(self, k):
        return self._sel(self.m + k - 1)

    def _sel(self, blk):
        p = self.p
        MQ = np.zeros((p, self.S + self.nW))
        MQ[:, blk * p:(blk + 1) * p] = np.eye(p)
        return Sig(MQ, self.S)

    def T(self, port, order=0):
        """T_port^(order) as a signal (port 1: slave, 2: master)."""
        p = self.p
        a = self.S + (2 * order + port - 1) * p
        MQ = np.zeros((p, self.S + self.nW))
        MQ[:, a:a + p] = np.eye(p)
        return Sig(MQ, self.S)

    def zero(self):
        return Sig(np.zeros((self.p, self.S + self.nW)), self.S)


def lie(sig, ops, laws):
    """``d/dt sig`` along the closed loop ``s' = A s + B1 u1 + B2 u2 + E T``, ``W' =`` shifted
    W. ``laws``: {1: Sig, 2: Sig} for the inputs already known as signals; the others are
    returned as coefficients ``C_i = P B_i`` (d/dt sig = result + Σ C_i u_i). Also returns
    the size of the jet's top order that the shift drops (must be 0: J large enough)."""
    xp = ns(sig.MQ, ops.AEB)
    p, J, S = ops.p, ops.J, ops.S
    X = sig.P @ ops.AEB  # [P A | P E | P B1 | P B2]
    Q = sig.Q
    dropped = xp.max(xp.abs(Q[:, J * 2 * p:]))
    out = Sig(xp.concatenate([X[:, :S + 2 * p], Q[:, :J * 2 * p]], axis=1), S)
    C = {}
    for i in (1, 2):
        PB = X[:, S + (1 + i) * p:S + (2 + i) * p]
        if i in laws:
            out = out + PB @ laws[i]
        else:
            C[i] = PB
    return out, C, dropped


def _leak(C, dropped):
    xp = ns(list(C.values()), dropped)
    vals = [dropped] + [xp.max(xp.abs(c)) for c in C.values()]
    return xp.max(xp.stack(vals))


def coordination_chain(params, ops, laws, variants=frozenset(), d=None):
    """The D-recursion (6.16)-(6.18) (corrected, module docstring). Returns the error
    signals ``eps = [e, e2..en]`` of (6.19), the D's, the final law expression of u2
    ``(a, {i: Y_i})`` meaning ``u2 = a + Σ Y_i u_i`` for the inputs unknown in ``laws``, and
    the structural leak (intermediate dependence on an unknown input; 0 when well-posed).
    ``variants`` (tests only) switch on printed forms shown wrong: 'D_signs' ((6.17)'s
    ``- K_{n-2}ᵀD_{n-2} - O_{n-1}D_{n-1}``), 'no_Lc' ((6.9) without the cross dissipation).
    """
    xp = ns(params, ops.AEB)
    _check_variants(variants)
    n, p = ops.n, ops.p
    d = decomposition(params) if d is None else d
    Psi, Lc = d["Psi"], (0.0 * d["Lc"] if "no_Lc" in variants else d["Lc"])
    I = xp.eye(p)
    Gam, _ = damping(params)
    N2s, Os, Ks = xp.asarray(params.N2), xp.asarray(params.O), xp.asarray(params.K)
    M1 = xp.asarray(params.M)[0]
    e = ops.x(1) - ops.y(1)
    eperp = (I - Psi) @ ops.x(1) + Psi @ ops.y(1)
    F = (Psi.T @ ops.T(1) + (Psi.T - I) @ ops.T(2) + (Psi.T @ M1) @ ops.x(2)
         - Lc @ eperp)
    leak = xp.zeros(())
    if n == 1:
        a = -linalg.inv(Psi.T - I, xp) @ (F + Gam[0] @ e)
        return dict(eps=[e], D={}, final=(a, {}), leak=leak, eperp=eperp)
    G = (Psi.T - I) @ Ks[0]
    Kinv = linalg.inv(Ks[1:], xp) if n > 2 else None
    D = {2: -linalg.inv(G, xp) @ (F + Gam[0] @ e)}  # (6.18)
    eps = [e]
    rho_prev = Ks[0].T @ eperp
    final = None
    for j in range(2, n + 1):
        ej = ops.y(j) - D[j]
        eps.append(ej)
        dD, C, dropped = lie(D[j], ops, laws)
        sg = -1.0 if "D_signs" in variants else 1.0
        rhs = N2s[j - 1] @ dD + sg * (Os[j - 1] @ D[j] + rho_prev) - Gam[j - 1] @ ej
        if j < n:
            leak = xp.maximum(leak, _leak(C, dropped))
            D[j + 1] = Kinv[j - 2] @ rhs  # (6.17)
            rho_prev = Ks[j - 1].T @ D[j]
        else:
            leak = xp.maximum(leak, dropped)
            final = (rhs, {i: N2s[n - 1] @ c for i, c in C.items()})  # (6.16)
    return dict(eps=eps, D=D, final=final, leak=leak, eperp=eperp)


def locked_chain(params, ops, laws, r, variants=frozenset(), d=None):
    """The G-recursion (6.22)-(6.25) / (6.35)-(6.38) for ``r`` locked blocks (r = m:
    m-order, r = 1: 2nd-order). Returns ``zeta = [e⊥, z2..zm]``, the G's, the final law
    expression of u1 ``(a, {i: Y_i})`` (``u1 = a + Σ Y_i u_i``) and the structural leak.
    ``variants`` (tests only): 'EF2_sign' ((6.20)/(6.22)'s ``+ΨᵀM1 e``), 'u1_factor'
    ((6.24)'s leading ``M_{m-1}ᵀ``), 'no_Lc'."""
    xp = ns(params, ops.AEB)
    _check_variants(variants)
    m, n, p = ops.m, ops.n, ops.p
    d = decomposition(params) if d is None else d
    Psi, Lc = d["Psi"], (0.0 * d["Lc"] if "no_Lc" in variants else d["Lc"])
    I = xp.eye(p)
    _, Lam = damping(params)
    N1s, Ls, Ms = xp.asarray(params.N1), xp.asarray(params.L), xp.asarray(params.M)
    e = ops.x(1) - ops.y(1)
    eperp = (I - Psi) @ ops.x(1) + Psi @ ops.y(1)
    if n >= 2:
        phi = xp.asarray(params.K)[0] @ ops.y(2)  # EF1
    else:
        if 2 not in laws:
            raise ValueError("locked_chain: n = 1 needs the coordination law u2 first")
        phi = laws[2]
    Minv = linalg.inv(Ms, xp)
    G = {1: -Psi @ e,  # so that z1 = x1 + G1 = e⊥
         2: Minv[0] @ (phi - Lc.T @ e + Lam[0] @ eperp)}  # (6.22) row 2
    zeta = [eperp]
    leak = xp.zeros(())
    final = None

    def H(k):
        if k == 1 and r != 1 and "EF2_sign" in variants:
            return -Minv[0].T @ (Psi.T @ Ms[0]) @ e  # M1ᵀH1 = +ΨᵀM1 e
        return -ops.x(k) if k == r else G[k]

    for k in range(2, m + 1):
        zk = ops.x(k) + G[k]
        zeta.append(zk)
        dG, C, dropped = lie(G[k], ops, laws)
        rhs = N1s[k - 1] @ dG + Ls[k - 1] @ G[k] + Lam[k - 1] @ zk + Ms[k - 2].T @ H(k - 1)
        if k < m:
            leak = xp.maximum(leak, _leak(C, dropped))
            G[k + 1] = Minv[k - 1] @ rhs  # (6.22), (6.35)
        else:
            leak = xp.maximum(leak, dropped)
            f = Ms[m - 2].T if "u1_factor" in variants else I
            final = (-(f @ rhs), {i: -(f @ N1s[m - 1]) @ c for i, c in C.items()})  # (6.24)
    return dict(zeta=zeta, G=G, final=final, leak=leak)


VARIANTS = ("D_signs", "no_Lc", "EF2_sign", "u1_factor")


def _check_variants(variants):
    bad = set(variants) - set(VARIANTS)
    if bad:
        raise ValueError(f"variants: expected a subset of {VARIANTS}, got {sorted(bad)}")


def _solve_group(finals, ops):
    """Solve ``u_i = a_i + Σ_j Y_ij u_j`` for the inputs i in ``finals`` ({i: (a, Y)}),
    every Y_ij with j outside the group being a structural leak. Returns ({i: Sig}, margin,
    leak)."""
    xp = ns(ops.AEB, [f[0].MQ for f in finals.values()])
    p = ops.p
    idx = sorted(finals)
    k = len(idx)
    leak = xp.zeros(())
    rows = [[xp.zeros((p, p)) for _ in idx] for _ in idx]
    for a_, i in enumerate(idx):
        for j, Y in finals[i][1].items():
            if j in idx:
                rows[a_][idx.index(j)] = Y
            else:
                leak = xp.maximum(leak, xp.max(xp.abs(Y)))
    Ymat = xp.block(rows)
    Amat = xp.eye(k * p) - Ymat
    KMQ = xp.linalg.solve(Amat, xp.concatenate([finals[i][0].MQ for i in idx]))
    margin = xp.min(xp.linalg.svd(Amat, compute_uv=False))
    laws = {i: Sig(KMQ[a_ * p:(a_ + 1) * p], ops.S) for a_, i in enumerate(idx)}
    return laws, margin, leak, Amat
