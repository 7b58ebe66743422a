"""Chapter 6: passive teleoperation of cascades of first-order passive p-DOF blocks.

Model (6.1). Slave ``x = (x1..xm)`` and master ``y = (y1..yn)``, every ``xi, yj`` in R^p::

    N11 x1' = -L1 x1 + M1 x2 + T1          N21 y1' = -O1 y1 + K1 y2 + T2
    N1i xi' = -M_{i-1}^T x_{i-1} - Li xi + Mi x_{i+1}        (1 < i < m; same for y)
    N1m xm' = -M_{m-1}^T x_{m-1} - Lm xm + u1                N2n yn' = ... - On yn + u2

with ``N ≻ 0`` symmetric (inertances/capacitances), ``L, O ⪰ 0`` symmetric (dissipation) and
invertible couplings ``M, K``. Storage ``½Σ xiᵀN1i xi + ½Σ yjᵀN2j yj``; the slave is passive
w.r.t. ``x1ᵀT1 + xmᵀu1``, the master w.r.t. ``y1ᵀT2 + ynᵀu2``. ``T1`` is the environment's
effort on the slave's port, ``T2`` the operator's on the master's. The thesis calls u2 "the
slave control input" in §6.3.1; by (6.1) it acts on the master (block yn), as chapter 5's
joystick torque does, and it is the coordinating input. A one-block master (n = 1: u2 acts
on y1 itself, chapter 5's joystick) is supported; a one-block slave is not (u1 would enter
the coordination row): build it with master and slave swapped.

Decomposition (6.2)-(6.11), derived. ``e = x1 - y1``, ``x1 = e⊥ + Ψe``, ``y1 = e⊥ + (Ψ - I)e``
(so ``e⊥ = (I - Ψ)x1 + Ψy1``, the second row of (6.2)). The cross term of the storage,
``e⊥ᵀ(N11Ψ + N21(Ψ - I))e``, vanishes iff ``Ψ = (N11 + N21)⁻¹N21 = (I + N21⁻¹N11)⁻¹``. The
print's (6.4) reads most likely ``(N11 N21⁻¹ + I)⁻¹``, which is ``Ψᵀ`` (the same slip as
(5.3)); ``(N11⁻¹N21 + I)⁻¹`` is ``I - Ψ``. Then (6.6) ``Ne = ΨᵀN11Ψ + (Ψᵀ - I)N21(Ψ - I)``
(= ``(N11⁻¹ + N21⁻¹)⁻¹``), (6.7) ``Ne⊥ = N11 + N21``, the e-row's port effort
``TE = ΨᵀT1 + (Ψᵀ - I)T2`` and ``x1ᵀT1 + y1ᵀT2 = e⊥ᵀ(T1 + T2) + eᵀTE``. Dissipation
transforms to ``Le = ΨᵀL1Ψ + (Ψᵀ - I)O1(Ψ - I)``, ``Le⊥ = L1 + O1`` and a cross term
``Lc = ΨᵀL1 + (Ψᵀ - I)O1`` (e-row: ``-Lc e⊥``; e⊥-row: ``-Lcᵀe``) that (6.9) omits; it is
zero only when ``O1⁻¹L1 = N21⁻¹N11``. It is kept here: cancelled by the coordination law,
absorbed into z2 by the locked-system law.

Coordination (6.14)-(6.19). Uniform convention ``ek = yk - Dk`` (k = 2..n; the thesis mixes
``p2 + D2`` with ``pk - Dk``), ``e1 := e``. Target (6.19), with the coupling
``G = (Ψᵀ - I)K1`` (invertible: ``Ψ - I = -(N11 + N21)⁻¹N11``)::

    Ne e'   = -(Le + Γ1) e + G e2
    N22 e2' = -Gᵀ e - (O2 + Γ2) e2 + K2 e3,   N2k ek' = -K_{k-1}ᵀe_{k-1} - (Ok + Γk)ek + Kk e_{k+1}

(``Γ ⪰ 0``: extra damping, a design freedom; Γ = 0 is the thesis's (6.19)). It holds with
(6.18) ``D2 = -G⁻¹(F + Γ1 e)``, ``F = ΨᵀT1 + (Ψᵀ - I)T2 + ΨᵀM1 x2 - Lc e⊥``; (6.17)
``D_{k+1} = Kk⁻¹(N2k Dk' + Ok Dk + ρ_{k-1} - Γk ek)`` with ``ρ1 = K1ᵀe⊥``,
``ρk = Kkᵀ Dk``; and (6.16) ``u2 = N2n Dn' + On Dn + ρ_{n-1} - Γn en``. (The print's (6.17)
has ``-K_{n-2}ᵀD - O D``, its (6.18) ``K1 e⊥`` with a minus and ``D2`` without the inverse:
the ``-K_{n-2}ᵀD - O D`` signs give (6.19) under no sign convention (tested); the ``K1 e⊥``
minus is consistent with the print's own mixed ``p2 + D2`` convention, and the missing
inverse in D2 may be the extraction's, so those two are not claimed as errors.) n = 1:
``u2 = -(Ψᵀ - I)⁻¹(F + Γ1 e)``.

Locked system (6.20)-(6.44), generalised to ``r`` locked blocks: r = m is the m-order design
(6.20)-(6.30), theorem 10; r = 1 the "2nd-order" design (6.34)-(6.44), theorem 11 (one
p-DOF mass e⊥; the thesis counts its position). ``zk = xk + Gk``, ``z1 := e⊥`` (so
``G1 = -Ψe``). Target (6.21)/(6.26) (r = m) or (6.34)/(6.39) (r = 1)::

    Ne⊥ e⊥' = -(Le⊥ + Λ1) e⊥ + M1 z2 + T1 + T2
    N1k zk' = -δk M_{k-1}ᵀz_{k-1} - (Lk + Λk) zk + Mk z_{k+1}   (no Mm z_{m+1} term)

with ``δ_{r+1} = 0`` (the cut: row r+1 lacks its skew partner) and 1 otherwise; ``Λ ⪰ 0``
extra locked damping (default 0, the thesis's). Matching rows: (6.22)
``G2 = M1⁻¹(φ - Lcᵀe + Λ1 e⊥)`` with ``φ = K1 y2`` (n ≥ 2; the thesis's effort source EF1)
or ``φ = u2`` (n = 1); ``G_{k+1} = Mk⁻¹(N1k Gk' + Lk Gk + Λk zk + M_{k-1}ᵀH_{k-1})`` and
(6.24)-(6.25)/(6.37)-(6.38) ``u1 = -(N1m Gm' + Lm Gm + Λm zm + M_{m-1}ᵀH_{m-1})``, where
``Hk = Gk`` except ``Hr = -xr`` (``H1 = -x1``: the ``-M1ᵀe⊥`` of (6.35)). The print's (6.24)
has an extra factor ``M_{m-1}ᵀ`` in front (wrong unless ``M_{m-1} = I``; tested) and
(6.20)/(6.22) write the x2-row's EF2 as ``ΨᵀM1 e``; derived: ``-M1ᵀΨe`` — the transpose is
certain (the EF2 definition and (6.14)'s Ω2 have ``M1ᵀΨ``), the sign may be the extraction's
(the test's variant changes both).

Derivatives and implicitness. The laws need d/dt of the D's and G's along the true closed
loop: exact Lie derivatives. Everything is linear, so every signal is represented exactly as
``P s + Q W(t)`` (``s`` the stacked state, ``W`` the jet ``(T, T', ..., T^(J))`` of the
exogenous efforts) and ``d/dt (P s + Q W) = P (A s + B1 u1 + B2 u2 + E T) + Q W'`` — the
same Lie derivative chapter 5 computes with ``jax.jvp`` (tested against ``jax.jvp``), at a
cost linear, not exponential, in the nesting depth. Dk contains at most x_k and y_{k-1}; Gk
at most y_k and x_{k-1}, plus, for k > n, u2 and its derivatives, which contain x_k. Hence:

* n < m: u2 is explicit; u1 enters ``Gm'`` (through ``xm'``): ``(I + N1m ∂Gm/∂xm N1m⁻¹) u1
  = ...``, a p x p linear equation, solved (``solve_margin``: its least singular value);
* n > m: mirror image (u1 explicit, u2 implicit in itself);
* n = m: ``Dn'`` contains u1 and ``Gm'`` contains u2: a 2p x 2p joint linear solve.

No intermediate D or G depends on a still-unknown input (``diag["leak"]`` = 0, tested). The
equation's matrix ``I - Y`` has eigenvalues ``1 + λ(N21N11⁻¹)`` (n ≠ m) or
``1 ± i√λ(N21N11⁻¹)`` (n = m) — found numerically, tested on random cascades: never
singular, since ``N21N11⁻¹`` (a product of two SPD matrices) has positive eigenvalues.

The thesis's "WLOG n odd < m even" is not needed: parity only fixes which bond-graph
element type ends each chain, and (6.1)'s matrix form is the same for all. Supported:
``2 <= m <= MAX_BLOCKS``, ``1 <= n <= MAX_BLOCKS``.

Exogenous efforts. ``T1(t), T2(t)`` are smooth functions of time whose derivatives up to
order ``max(m, n) - 1`` the laws use (``Sinusoids``: exact; ``FunctionEfforts``: any JAX
function, nested ``jax.jvp``). A linear damper impedance at a port is a block's dissipation
(add it to L1 or O1).

Passivity w.r.t. (6.13) ``s = x1ᵀT1 + y1ᵀT2``. Storage ``W = W_L + V`` with (6.31)
``W_L = ½Σ_{k<=r} zkᵀN zk + β½Σ_{k>r} zkᵀN zk`` (``N = Ne⊥`` for z1) and (6.33)
``V = ½ Σ ekᵀ N ek`` (``Ne, N22..N2n``). Then ``W' = s - eᵀTE - (dissipation)`` exactly (the
cut's one-way ``zrᵀMr z_{r+1}`` is dominated for ``β >= β* = ¼ λmax(L̃_{r+1}^-½ Mrᵀ L̃r⁻¹ Mr
L̃_{r+1}^-½)``; ``tail_weight="auto"`` uses 2β*, ``"thesis"`` β = 1, which leaves a bounded
transient). ``eᵀTE`` is theorem 3's term: zero once coordinated, so the teleoperator is
passive exactly when started coordinated (``coordinated_state``). From an uncoordinated
start it is NOT passive in the sense of (2.2): e decays by (6.19) whatever the efforts, so
``c = -∫eᵀTE`` is bounded by ``‖e(0)‖ · sup‖TE‖`` — a bound that grows with the efforts,
not a constant of the initial state (the thesis's theorem 3 has the same gap). With given
bounded efforts ``verdict.assess`` sees it as a ``transient``. W.r.t. the locked supply
``e⊥ᵀ(T1 + T2)`` W_L alone is exactly passive (for ``tail_weight`` β >= β*).
The running integrals of both supplies, of both dissipations and of ``eᵀTE`` are integrated
in the RK4 state (``LEDGER``), so the energy balance closes to the integrator's order.

Implementation. The design algebra runs on NumPy when the parameters are concrete (building
a controller costs about a millisecond, nothing is compiled) and on jax.numpy when they are
traced, so ``prepare`` works under ``jax.jit``, ``jax.vmap`` (sweeps over matrices or gains)
and ``jax.grad``; both paths agree to roundoff (tested). ``field(t, y, u, args)`` is one
matrix-vector product ``[s'; u1; u2; ζ; ε] = F [s; W(t)]`` plus the ledger's rates.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax import integrate
from hydrojax.params import check_field, pytree_dataclass
from hydrojax.passivity.ledger import Record
from hydrojax.passivity.verdict import assess

MAX_BLOCKS = 8
LEDGER = ("teleop_supply", "locked_supply", "control_supply", "locked_dissipation",
          "coordination_dissipation", "error_port")
DESIGNS = {"m-order": "theorem 10, (6.20)-(6.30)", "2nd-order": "theorem 11, (6.34)-(6.44)"}


# --- parameters ---------------------------------------------------------------------------


def _blocks(obj, name, count, p, *, kind):
    """Validate a stack of ``count`` p x p blocks; ``kind`` in ('pd', 'psd', 'inv', 'any')."""
    v = check_field(obj, name, shape=(count, p, p))
    where = f"{type(obj).__name__}.{name}"
    if count == 0 or kind == "any":
        return v
    scale = max(1.0, float(np.max(np.abs(v))))
    if kind in ("pd", "psd"):
        if np.max(np.abs(v - np.swapaxes(v, -1, -2))) > 1e-10 * scale:
            raise ValueError(f"{where}: expected symmetric blocks")
        lo = np.min(np.linalg.eigvalsh(0.5 * (v + np.swapaxes(v, -1, -2))), axis=-1)
        if kind == "pd" and np.any(lo <= 1e-12 * scale):
            raise ValueError(f"{where}: expected positive definite blocks, least eigenvalues "
                             f"{np.atleast_1d(lo).tolist()}")
        if kind == "psd" and np.any(lo < -1e-12 * scale):
            raise ValueError(f"{where}: expected positive semi-definite blocks, least "
                             f"eigenvalues {np.atleast_1d(lo).tolist()}")
    if kind == "inv":
        c = np.linalg.cond(v)
        if np.any(~np.isfinite(c)) or np.any(c > 1e12):
            raise ValueError(f"{where}: expected invertible blocks (the design divides by "
                             f"them), condition numbers {np.atleast_1d(c).tolist()}")
    return v


@pytree_dataclass
class CascadeParams:
    """The block matrices of (6.1) and the design's damping gains; every field a stack of
    p x p blocks (leading axes beyond that are a batch).

    ``N1`` (m,p,p) slave inertances N11..N1m (SPD); ``L`` (m,p,p) slave dissipation (sym.
    PSD; the thesis assumes PD); ``M`` (m-1,p,p) slave couplings (invertible); ``N2``
    (n,p,p), ``O`` (n,p,p), ``K`` (n-1,p,p) the master's. ``coord_damping`` Γ (n,p,p) and
    ``locked_damping`` Λ (m,p,p), sym. PSD, default 0 (= the thesis): extra dissipation of
    the target error dynamics (6.19) and of the target locked system (6.21)/(6.34), the
    freedom the thesis's "the locked system is a design variable" leaves."""

    N1: Any
    L: Any
    M: Any
    N2: Any
    O: Any
    K: Any
    coord_damping: Any = None
    locked_damping: Any = None

    @property
    def m(self):
        return int(np.shape(self.N1)[-3])

    @property
    def n(self):
        return int(np.shape(self.N2)[-3])

    @property
    def p(self):
        return int(np.shape(self.N1)[-1])

    def _validate(self):
        n1 = np.shape(self.N1)
        n2 = np.shape(self.N2)
        if len(n1) < 3 or n1[-1] != n1[-2]:
            raise ValueError(f"CascadeParams.N1: expected shape (m, p, p), got {n1}")
        if len(n2) < 3:
            raise ValueError(f"CascadeParams.N2: expected shape (n, p, p), got {n2}")
        m, n, p = n1[-3], n2[-3], n1[-1]
        if not 2 <= m <= MAX_BLOCKS:
            raise ValueError(
                f"CascadeParams.N1: expected 2 <= m <= {MAX_BLOCKS} slave blocks, got m = {m} "
                "(a one-block slave: swap master and slave, the coordinating input must not "
                "act on the port block of the locked side)")
        if not 1 <= n <= MAX_BLOCKS:
            raise ValueError(f"CascadeParams.N2: expected 1 <= n <= {MAX_BLOCKS} master "
                             f"blocks, got n = {n}")
        _blocks(self, "N1", m, p, kind="pd")
        _blocks(self, "N2", n, p, kind="pd")
        _blocks(self, "L", m, p, kind="psd")
        _blocks(self, "O", n, p, kind="psd")
        _blocks(self, "M", m - 1, p, kind="inv")
        _blocks(self, "K", n - 1, p, kind="inv")
        _blocks(self, "coord_damping", n, p, kind="psd")
        _blocks(self, "locked_damping", m, p, kind="psd")


def _ns(*trees):
    """The array namespace for the design algebra: NumPy for concrete inputs (no
    compilation: preparing a controller takes about a millisecond), jax.numpy when any leaf is
    traced (under jit, vmap, grad)."""
    leaves = jax.tree_util.tree_leaves(trees)
    return jnp if any(isinstance(v, jax.core.Tracer) for v in leaves) else np


def _inv(A):
    """Inverse of (a stack of) small p x p matrices: closed forms for p <= 3 (no LAPACK
    call: each one would cost compilation time out of all proportion to a 3 x 3 inverse),
    ``xp.linalg.inv`` beyond."""
    xp = _ns(A)
    A = xp.asarray(A)
    p = A.shape[-1]
    if p == 1:
        return 1.0 / A
    if p == 2:
        d = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
        adj = xp.stack([xp.stack([A[..., 1, 1], -A[..., 0, 1]], -1),
                         xp.stack([-A[..., 1, 0], A[..., 0, 0]], -1)], -2)
        return adj / d[..., None, None]
    if p == 3:
        r0, r1, r2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
        c = xp.stack([xp.cross(r1, r2), xp.cross(r2, r0), xp.cross(r0, r1)], -1)
        d = xp.sum(r0 * c[..., :, 0], axis=-1)
        return c / d[..., None, None]
    return xp.linalg.inv(A)


def _fill_damping(self, _generic=CascadeParams.__post_init__):
    """Default Γ, Λ = 0 of the right shapes before the generic validation (which skips
    objects with a None field as "traced")."""
    try:
        p = int(np.shape(self.N1)[-1])
        shapes = {"coord_damping": np.shape(self.N2)[:-2], "locked_damping":
                  np.shape(self.N1)[:-2]}
    except (IndexError, TypeError):
        shapes = {}
    for name, lead in shapes.items():
        if getattr(self, name) is None and not isinstance(self.N1, jax.core.Tracer):
            object.__setattr__(self, name, np.zeros(tuple(lead) + (p, p)))
    _generic(self)


CascadeParams.__post_init__ = _fill_damping


def _damping(params):
    xp = _ns(params)
    m, n, p = _mnp(params)
    G = params.coord_damping
    Lam = params.locked_damping
    G = xp.zeros((n, p, p)) if G is None else xp.asarray(G)
    Lam = xp.zeros((m, p, p)) if Lam is None else xp.asarray(Lam)
    return G, Lam


def _mnp(params):
    return (int(jnp.shape(params.N1)[-3]), int(jnp.shape(params.N2)[-3]),
            int(jnp.shape(params.N1)[-1]))


def random_params(rng, m, n, p, *, dissipation=(0.3, 1.5), inertia=(0.5, 2.0),
                  coupling=(0.5, 2.0), psd_rank=None):
    """A random well-posed cascade: SPD N with eigenvalues in ``inertia``; L, O = a random
    PSD part (rank ``psd_rank``, default p) plus ``dissipation[0] I``, eigenvalues up to
    about ``dissipation[1]``; M, K random orthogonal x diagonal x orthogonal with singular
    values in ``coupling``, random signs (so invertible, condition <= hi/lo)."""
    rng = np.random.default_rng(rng)

    def orth():
        q, r = np.linalg.qr(rng.standard_normal((p, p)))
        return q * np.sign(np.diag(r))

    def spd(lo, hi):
        q = orth()
        return (q * rng.uniform(lo, hi, p)) @ q.T

    def psd(lo, hi):
        k = p if psd_rank is None else psd_rank
        a = rng.standard_normal((p, k))
        a *= np.sqrt((hi - lo) / max(np.linalg.eigvalsh(a @ a.T).max(), 1e-300))
        return a @ a.T + lo * np.eye(p)

    def cpl():
        return (orth() * (rng.uniform(*coupling, p) * rng.choice([-1.0, 1.0], p))) @ orth()

    return CascadeParams(
        N1=np.stack([spd(*inertia) for _ in range(m)]),
        L=np.stack([psd(*dissipation) for _ in range(m)]),
        M=np.array([cpl() for _ in range(m - 1)]).reshape(m - 1, p, p),
        N2=np.stack([spd(*inertia) for _ in range(n)]),
        O=np.stack([psd(*dissipation) for _ in range(n)]),
        K=np.array([cpl() for _ in range(n - 1)]).reshape(n - 1, p, p),
    )


# --- exogenous efforts --------------------------------------------------------------------


@pytree_dataclass
class Sinusoids:
    """``T(t) = bias + Σ_k amp_k ⊙ sin(freq_k t + phase_k)`` at each port (1: slave /
    environment, 2: master / operator). ``amp*``, ``phase*`` (k, p), ``freq*`` (k,) rad/s,
    ``bias*`` (p,). Derivatives are exact: ``d^j/dt^j sin(ωt + φ) = ω^j sin(ωt + φ + jπ/2)``.
    """

    amp1: Any
    freq1: Any
    phase1: Any
    bias1: Any
    amp2: Any
    freq2: Any
    phase2: Any
    bias2: Any

    def _validate(self):
        for i in ("1", "2"):
            a = check_field(self, "amp" + i)
            if a.ndim < 2:
                raise ValueError(f"Sinusoids.amp{i}: expected shape (k, p), got {a.shape}")
            check_field(self, "freq" + i, shape=a.shape[-2:-1])
            check_field(self, "phase" + i, shape=a.shape[-2:])
            check_field(self, "bias" + i, shape=a.shape[-1:])

    @property
    def p(self):
        return int(jnp.shape(self.bias1)[-1])

    def jet(self, t, order):
        """(order+1, 2, p): ``[j, port]`` = the j-th time derivative of T_port at t."""
        out = []
        for a, w, ph, b in ((self.amp1, self.freq1, self.phase1, self.bias1),
                            (self.amp2, self.freq2, self.phase2, self.bias2)):
            j = jnp.arange(order + 1.0)[:, None, None]
            terms = (jnp.asarray(a)[None] * jnp.asarray(w)[None, :, None] ** j
                     * jnp.sin(jnp.asarray(w)[None, :, None] * t + jnp.asarray(ph)[None]
                               + 0.5 * jnp.pi * j))
            d = jnp.sum(terms, axis=1)
            d = d.at[0].add(jnp.asarray(b))
            out.append(d)
        return jnp.stack(out, axis=1)


def sinusoids(p, T1=(), T2=(), bias1=None, bias2=None):
    """``Sinusoids`` from lists of ``(amplitude (p,), frequency, phase (p,))`` per port."""
    def pack(terms):
        if not terms:
            return np.zeros((1, p)), np.zeros(1), np.zeros((1, p))
        a = np.array([np.broadcast_to(np.asarray(t[0], float), (p,)) for t in terms])
        w = np.array([float(t[1]) for t in terms])
        ph = np.array([np.broadcast_to(np.asarray(t[2] if len(t) > 2 else 0.0, float), (p,))
                       for t in terms])
        return a, w, ph

    a1, w1, p1 = pack(list(T1))
    a2, w2, p2 = pack(list(T2))
    return Sinusoids(a1, w1, p1, np.zeros(p) if bias1 is None else bias1,
                     a2, w2, p2, np.zeros(p) if bias2 is None else bias2)


def random_sinusoids(rng, p, k=3, amplitude=1.0, freq=(0.3, 2.0)):
    """Band-limited random efforts at both ports (k sinusoids each)."""
    rng = np.random.default_rng(rng)

    def port():
        return (rng.uniform(-amplitude, amplitude, (k, p)) / np.sqrt(k),
                rng.uniform(*freq, k), rng.uniform(0, 2 * np.pi, (k, p)))

    a1, w1, p1 = port()
    a2, w2, p2 = port()
    return Sinusoids(a1, w1, p1, np.zeros(p), a2, w2, p2, np.zeros(p))


class FunctionEfforts:
    """Efforts from any JAX function ``fn(t) -> (T1 (p,), T2 (p,))``; derivatives by nested
    ``jax.jvp`` (cost 2^order: fine for the orders the laws need, max(m, n) - 1). A pytree
    with no leaves (``fn`` is static)."""

    def __init__(self, fn):
        self.fn = fn

    def jet(self, t, order):
        def stacked(s):
            a, b = self.fn(s)
            return jnp.stack([jnp.asarray(a, float), jnp.asarray(b, float)])

        fns = [stacked]
        for _ in range(order):
            prev = fns[-1]
            fns.append(lambda s, f=prev: jax.jvp(f, (s,), (jnp.ones_like(s),))[1])
        t = jnp.asarray(t, float)
        return jnp.stack([f(t) for f in fns])


jax.tree_util.register_pytree_node(FunctionEfforts, lambda e: ((), e.fn),
                                   lambda fn, _: FunctionEfforts(fn))


# --- decomposition (6.2)-(6.11) -------------------------------------------------------------


def psi(N11, N21):
    """Ψ = (N11 + N21)⁻¹ N21 = (I + N21⁻¹N11)⁻¹ (6.4), derived (module docstring)."""
    xp = _ns(N11, N21)
    return _inv(xp.asarray(N11) + xp.asarray(N21)) @ xp.asarray(N21)


def decomposition(params):
    """Every matrix of (6.2)-(6.8) (with the cross dissipation ``Lc`` (6.9) omits)."""
    xp = _ns(params)
    N11, N21 = xp.asarray(params.N1)[0], xp.asarray(params.N2)[0]
    L1, O1 = xp.asarray(params.L)[0], xp.asarray(params.O)[0]
    p = N11.shape[-1]
    I = xp.eye(p)
    Psi = psi(N11, N21)
    Pm = Psi - I
    return dict(
        Psi=Psi,
        Ne=Psi.T @ N11 @ Psi + Pm.T @ N21 @ Pm,  # (6.6)
        Neperp=N11 + N21,  # (6.7)
        Le=Psi.T @ L1 @ Psi + Pm.T @ O1 @ Pm,
        Leperp=L1 + O1,
        Lc=Psi.T @ L1 + Pm.T @ O1,
        T=xp.block([[I, -I], [I - Psi, Psi]]),  # (6.2): (e, e⊥) = T (x1, y1)
    )


def transformed_system(params):
    """(6.3): ``N1 ξ' = Ω1 ξ + G_T (T1, T2) + G_u (u1, u2)`` in ``ξ = (e, e⊥, x2..xm,
    y2..yn)``, with ``N1`` of (6.5) and ``Ω1 = [[A, B], [-Bᵀ, C]]`` of (6.8)-(6.11), A's
    (e, e⊥) block ``[[-Le, -Lc], [-Lcᵀ, -Le⊥]]`` (the print has zeros off the diagonal)."""
    m, n, p = _mnp(params)
    d = decomposition(params)
    Psi = d["Psi"]
    I = jnp.eye(p)
    N1s, N2s = jnp.asarray(params.N1), jnp.asarray(params.N2)
    Ls, Os = jnp.asarray(params.L), jnp.asarray(params.O)
    Ms, Ks = jnp.asarray(params.M), jnp.asarray(params.K)
    S = (m + n) * p
    bl = [d["Ne"], d["Neperp"]] + [N1s[i] for i in range(1, m)] + [N2s[j] for j in range(1, n)]
    Nb = jax.scipy.linalg.block_diag(*bl)
    Om = jnp.zeros((S, S))

    def put(Om, i, j, X):
        return Om.at[i * p:(i + 1) * p, j * p:(j + 1) * p].add(X)

    xi = {("x", k): k for k in range(2, m + 1)}  # block index of x_k (k >= 2)
    xi.update({("y", k): m + k - 1 for k in range(2, n + 1)})
    Om = put(Om, 0, 0, -d["Le"])
    Om = put(Om, 0, 1, -d["Lc"])
    Om = put(Om, 1, 0, -d["Lc"].T)
    Om = put(Om, 1, 1, -d["Leperp"])
    # x2 couples to x1 = e⊥ + Ψe, y2 to y1 = e⊥ + (Ψ - I)e
    Om = put(Om, 0, xi["x", 2], Psi.T @ Ms[0])
    Om = put(Om, 1, xi["x", 2], Ms[0])
    Om = put(Om, xi["x", 2], 0, -Ms[0].T @ Psi)
    Om = put(Om, xi["x", 2], 1, -Ms[0].T)
    if n >= 2:
        Om = put(Om, 0, xi["y", 2], (Psi.T - I) @ Ks[0])
        Om = put(Om, 1, xi["y", 2], Ks[0])
        Om = put(Om, xi["y", 2], 0, -Ks[0].T @ (Psi - I))
        Om = put(Om, xi["y", 2], 1, -Ks[0].T)
    for k in range(2, m + 1):
        Om = put(Om, xi["x", k], xi["x", k], -Ls[k - 1])
        if k < m:
            Om = put(Om, xi["x", k], xi["x", k + 1], Ms[k - 1])
            Om = put(Om, xi["x", k + 1], xi["x", k], -Ms[k - 1].T)
    for k in range(2, n + 1):
        Om = put(Om, xi["y", k], xi["y", k], -Os[k - 1])
        if k < n:
            Om = put(Om, xi["y", k], xi["y", k + 1], Ks[k - 1])
            Om = put(Om, xi["y", k + 1], xi["y", k], -Ks[k - 1].T)
    GT = jnp.zeros((S, 2 * p))
    GT = GT.at[0:p, :p].set(Psi.T).at[0:p, p:].set(Psi.T - I)
    GT = GT.at[p:2 * p, :p].set(I).at[p:2 * p, p:].set(I)
    Gu = jnp.zeros((S, 2 * p))
    Gu = Gu.at[xi["x", m] * p:(xi["x", m] + 1) * p, :p].set(I)
    if n >= 2:
        Gu = Gu.at[xi["y", n] * p:(xi["y", n] + 1) * p, p:].set(I)
    else:  # u2 acts on y1 itself: into both the e- and e⊥-rows
        Gu = Gu.at[0:p, p:].set(Psi.T - I).at[p:2 * p, p:].set(I)
    return dict(N1=Nb, Omega1=Om, GT=GT, Gu=Gu)


def to_transformed(params, s):
    """ξ = (e, e⊥, x2..xm, y2..yn) of a stacked state s = (x1..xm, y1..yn)."""
    m, n, p = _mnp(params)
    x = s[:m * p].reshape(m, p)
    y = s[m * p:].reshape(n, p)
    Psi = decomposition(params)["Psi"]
    e = x[0] - y[0]
    return jnp.concatenate([e, x[0] - Psi @ e, x[1:].ravel(), y[1:].ravel()])


# --- the plant (6.1) as s' = A s + B1 u1 + B2 u2 + E (T1, T2) ---------------------------------


def _chain_matrix(diss, cpl):
    """The tridiagonal block matrix with ``-diss[i]`` on the diagonal, ``cpl[i]`` above and
    ``-cpl[i]ᵀ`` below (k blocks of p x p), assembled without scatters."""
    xp = _ns(diss, cpl)
    diss = xp.asarray(diss)
    k, p = diss.shape[0], diss.shape[-1]
    cpl = xp.asarray(cpl).reshape(k - 1, p, p)
    pad = xp.concatenate([cpl, xp.zeros((1, p, p))])
    up = np.eye(k, k=1)
    Om = (-xp.einsum("ij,jab->iajb", np.eye(k), diss)
          + xp.einsum("ij,iab->iajb", up, pad)
          - xp.einsum("ij,jab->iajb", up.T, xp.swapaxes(pad, -1, -2)))
    return Om.reshape(k * p, k * p)


def _block_diag(blocks):
    xp = _ns(blocks)
    blocks = xp.asarray(blocks)
    k, p = blocks.shape[0], blocks.shape[-1]
    return xp.einsum("ij,jab->iajb", np.eye(k), blocks).reshape(k * p, k * p)


def plant_matrices(params):
    """``A = N⁻¹Ω``, ``B1``, ``B2``, ``E`` of (6.1) in the stacked state (x1..xm, y1..yn),
    and ``N``, ``Ω`` themselves."""
    xp = _ns(params)
    m, n, p = _mnp(params)
    S = (m + n) * p
    N = _block_diag(xp.concatenate([xp.asarray(params.N1), xp.asarray(params.N2)]))
    Ninv = _block_diag(_inv(xp.concatenate([xp.asarray(params.N1),
                                                       xp.asarray(params.N2)])))
    Z = xp.zeros((m * p, n * p))
    Om = xp.block([[_chain_matrix(params.L, params.M), Z],
                    [Z.T, _chain_matrix(params.O, params.K)]])
    I = np.eye(p)
    Bu1 = np.zeros((S, p))
    Bu1[(m - 1) * p:m * p] = I
    Bu2 = np.zeros((S, p))
    Bu2[(m + n - 1) * p:] = I
    ET = np.zeros((S, 2 * p))
    ET[0:p, :p] = I
    ET[m * p:(m + 1) * p, p:] = I
    return dict(N=N, Omega=Om, A=Ninv @ Om, B1=Ninv @ Bu1, B2=Ninv @ Bu2, E=Ninv @ ET)


# --- exact linear signals and their Lie derivatives --------------------------------------------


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
    xp = _ns(sig.MQ, ops.AEB)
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
    xp = _ns(list(C.values()), dropped)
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
    xp = _ns(params, ops.AEB)
    _check_variants(variants)
    n, p = ops.n, ops.p
    d = decomposition(params) if d is None else d
    Psi, Lc = d["Psi"], (0.0 * d["Lc"] if "no_Lc" in variants else d["Lc"])
    I = xp.eye(p)
    Gam, _ = _damping(params)
    N2s, Os, Ks = xp.asarray(params.N2), xp.asarray(params.O), xp.asarray(params.K)
    M1 = xp.asarray(params.M)[0]
    e = ops.x(1) - ops.y(1)
    eperp = (I - Psi) @ ops.x(1) + Psi @ ops.y(1)
    F = (Psi.T @ ops.T(1) + (Psi.T - I) @ ops.T(2) + (Psi.T @ M1) @ ops.x(2)
         - Lc @ eperp)
    leak = xp.zeros(())
    if n == 1:
        a = -_inv(Psi.T - I) @ (F + Gam[0] @ e)
        return dict(eps=[e], D={}, final=(a, {}), leak=leak, eperp=eperp)
    G = (Psi.T - I) @ Ks[0]
    Kinv = _inv(Ks[1:]) if n > 2 else None
    D = {2: -_inv(G) @ (F + Gam[0] @ e)}  # (6.18)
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
    xp = _ns(params, ops.AEB)
    _check_variants(variants)
    m, n, p = ops.m, ops.n, ops.p
    d = decomposition(params) if d is None else d
    Psi, Lc = d["Psi"], (0.0 * d["Lc"] if "no_Lc" in variants else d["Lc"])
    I = xp.eye(p)
    _, Lam = _damping(params)
    N1s, Ls, Ms = xp.asarray(params.N1), xp.asarray(params.L), xp.asarray(params.M)
    e = ops.x(1) - ops.y(1)
    eperp = (I - Psi) @ ops.x(1) + Psi @ ops.y(1)
    if n >= 2:
        phi = xp.asarray(params.K)[0] @ ops.y(2)  # EF1
    else:
        if 2 not in laws:
            raise ValueError("locked_chain: n = 1 needs the coordination law u2 first")
        phi = laws[2]
    Minv = _inv(Ms)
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
    xp = _ns(ops.AEB, [f[0].MQ for f in finals.values()])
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


# --- the controller -----------------------------------------------------------------------------


class CascadeState(NamedTuple):
    """Closed-loop state: slave ``x`` (m, p), master ``y`` (n, p), and ``ledger`` (6,): the
    running integrals of ``LEDGER``, integrated in the same RK4 state: the (6.13) supply
    ``x1ᵀT1 + y1ᵀT2``, the locked supply ``e⊥ᵀ(T1 + T2)``, the controllers' power
    ``xmᵀu1 + ynᵀu2``, the target locked system's dissipation ``-ζᵀdiag(β)ΩL ζ``, the error
    dynamics' ``-εᵀΩe ε`` and theorem 3's port term ``eᵀTE``. Closure:
    ``ΔW_L + ΔV + locked_dissipation + coordination_dissipation = teleop_supply - error_port``
    and ``ΔW_L + locked_dissipation = locked_supply``, to integration accuracy."""

    x: jax.Array
    y: jax.Array
    ledger: jax.Array


class Prepared(NamedTuple):
    """Everything the closed loop needs, computed once from (params, efforts): a pytree, so
    ``jax.vmap``/``jax.grad`` over params or efforts work. ``K1 s + R1 W`` is u1, ``K2 s +
    R2 W`` u2; ``Pz, Qz`` map to ``zeta = (e⊥, z2..zm)``, ``Pe, Qe`` to ``eps = (e, e2..en)``;
    ``targets``: (6.19)'s ``Ne, Oe`` and the locked system's ``NL, OL``, storage weights
    ``w`` (1 on the locked blocks, β on the tail); ``diag``: solve_margin (least singular
    value of the implicit equation's matrix ``implicit``), leak (structural, 0),
    tail_weight β."""

    params: Any
    efforts: Any
    plant: Any
    K1: jax.Array
    R1: jax.Array
    K2: jax.Array
    R2: jax.Array
    Pz: jax.Array
    Qz: jax.Array
    Pe: jax.Array
    Qe: jax.Array
    targets: Any
    diag: Any


def _locked_index(locked, m):
    if isinstance(locked, str):
        if locked not in DESIGNS:
            raise ValueError(f"build: locked: expected one of {sorted(DESIGNS)} or an integer "
                             f"number of locked blocks 1..m, got {locked!r}")
        return m if locked == "m-order" else 1
    if isinstance(locked, (int, np.integer)) and not isinstance(locked, bool) \
            and 1 <= locked <= m:
        return int(locked)
    raise ValueError(f"build: locked: expected 'm-order', '2nd-order' or an integer in "
                     f"[1, m = {m}], got {locked!r}")


@dataclasses.dataclass(frozen=True)
class Cascade:
    """A chapter-6 controller for fixed (m, n, p) and locked-system design; static and
    hashable, the matrices travel as a ``CascadeParams`` pytree (``prepare``). Build it with
    ``build``. ``r``: locked blocks (m: theorem 10, 1: theorem 11); ``J``: the order of the
    exogenous jet W; ``tail_weight``: β of the storage ("auto", "thesis" or a float)."""

    m: int
    n: int
    p: int
    r: int
    J: int
    tail_weight: Any = "auto"
    params: Any = dataclasses.field(default=None, compare=False, hash=False, repr=False)

    # -- the laws -------------------------------------------------------------------------

    def ops(self, params, pm=None):
        xp = _ns(params)
        pm = plant_matrices(params) if pm is None else pm
        AEB = xp.concatenate([pm["A"], pm["E"], pm["B1"], pm["B2"]], axis=1)
        return Ops(AEB, self.m, self.n, self.p, self.J)

    def prepare(self, efforts, params=None):
        """The ``args`` of ``field``: the laws u1, u2 (exact, linear in the state and the
        jet of T) and the coordinate maps, from ``params`` (default: the built ones)."""
        return _prepare(self, efforts, self.params if params is None else params)

    def _check_shapes(self, params):
        m, n, p = _mnp(params)
        if (m, n, p) != (self.m, self.n, self.p):
            raise ValueError(f"Cascade.prepare: params: expected (m, n, p) = "
                             f"{(self.m, self.n, self.p)}, got {(m, n, p)}")

    def jet(self, efforts, t):
        """W(t): the flattened jet of (T1, T2) up to order J."""
        W = efforts.jet(t, self.J)
        if W.shape != (self.J + 1, 2, self.p):
            raise ValueError(f"efforts.jet: expected shape {(self.J + 1, 2, self.p)}, got "
                             f"{W.shape}")
        return W.reshape(-1)

    @staticmethod
    def _args(args):
        if not isinstance(args, Prepared):
            raise TypeError("Cascade: args: expected the Prepared pytree of "
                            "Cascade.prepare(efforts, params), got "
                            f"{type(args).__name__}")
        return args

    def control(self, t, s, args):
        """(u1, u2) at the stacked state s (the laws (6.16)/(6.28), (6.25)/(6.38))."""
        a = self._args(args)
        W = self.jet(a.efforts, t)
        return a.K1 @ s + a.R1 @ W, a.K2 @ s + a.R2 @ W

    # -- the closed loop ------------------------------------------------------------------

    @staticmethod
    def stack(state):
        return jnp.concatenate([jnp.ravel(state.x), jnp.ravel(state.y)])

    def unstack(self, s):
        m, p = self.m, self.p
        return s[:m * p].reshape(m, p), s[m * p:].reshape(self.n, p)

    def field(self, t, state, u, args):
        """``field(t, y, u, args)`` for ``integrate.simulate``: the plant (6.1) under both
        laws, plus the ledger rates. ``u`` is ignored (the efforts come from
        ``args.efforts`` as smooth functions of t: the laws need their derivatives)."""
        a = self._args(args)
        m, p, S = self.m, self.p, (self.m + self.n) * self.p
        s = self.stack(state)
        W = self.jet(a.efforts, t)
        tg = a.targets
        out = tg["F"] @ jnp.concatenate([s, W])
        ds, u1, u2 = out[:S], out[S:S + p], out[S + p:S + 2 * p]
        zeta, eps = out[S + 2 * p:S + 2 * p + m * p], out[S + 2 * p + m * p:]
        T1, T2 = W[:p], W[p:2 * p]
        rates = jnp.stack([s[:p] @ T1 + s[m * p:(m + 1) * p] @ T2, zeta[:p] @ (T1 + T2),
                           s[(m - 1) * p:m * p] @ u1 + s[S - p:] @ u2,
                           zeta @ (tg["Qz"] @ zeta), eps @ (tg["Qe"] @ eps),
                           eps[:p] @ (tg["TE"] @ W[:2 * p])])
        dx, dy = self.unstack(ds)
        return CascadeState(dx, dy, rates)

    def initial_state(self, x0=None, y0=None):
        """A ``CascadeState`` from slave/master states (m, p), (n, p) (default 0)."""
        x0 = jnp.zeros((self.m, self.p)) if x0 is None else jnp.asarray(x0, float)
        y0 = jnp.zeros((self.n, self.p)) if y0 is None else jnp.asarray(y0, float)
        for name, v, k in (("x0", x0, self.m), ("y0", y0, self.n)):
            if v.shape != (k, self.p):
                raise ValueError(f"Cascade.initial_state: {name}: expected shape "
                                 f"{(k, self.p)}, got {v.shape}")
        return CascadeState(x0, y0, jnp.zeros(len(LEDGER)))

    def coordinates(self, t, state, args):
        """``(eps, zeta)``: eps = (e, e2..en) (n, p) of (6.19), zeta = (e⊥, z2..zm) (m, p)
        of (6.22)/(6.35)."""
        a = self._args(args)
        s = self.stack(state)
        W = self.jet(a.efforts, t)
        return ((a.Pe @ s + a.Qe @ W).reshape(self.n, self.p),
                (a.Pz @ s + a.Qz @ W).reshape(self.m, self.p))

    def coordinated_state(self, args, zeta0=None, t=0.0, eps0=None):
        """The state whose coordinates are (eps0 (default 0: coordinated), zeta0 (default 0))
        at time t: inverts the (linear, invertible when well-posed) map s -> (eps, zeta)."""
        a = self._args(args)
        p = self.p
        zeta0 = jnp.zeros((self.m, p)) if zeta0 is None else jnp.asarray(zeta0, float)
        eps0 = jnp.zeros((self.n, p)) if eps0 is None else jnp.asarray(eps0, float)
        if zeta0.shape != (self.m, p) or eps0.shape != (self.n, p):
            raise ValueError(f"Cascade.coordinated_state: expected zeta0 {(self.m, p)} and "
                             f"eps0 {(self.n, p)}, got {zeta0.shape}, {eps0.shape}")
        W = self.jet(a.efforts, t)
        Pm = jnp.concatenate([a.Pe, a.Pz])
        rhs = jnp.concatenate([eps0.ravel(), zeta0.ravel()]) - jnp.concatenate(
            [a.Qe, a.Qz]) @ W
        x, y = self.unstack(jnp.linalg.solve(Pm, rhs))
        return self.initial_state(x, y)

    # -- targets --------------------------------------------------------------------------

    def error_system(self, params=None, d=None):
        """``(Ne, Ωe)`` of the target coordination error dynamics (6.19)/(6.33)."""
        xp = _ns(params)
        params = self.params if params is None else params
        n, p = self.n, self.p
        d = decomposition(params) if d is None else d
        Gam, _ = _damping(params)
        N2s, Os, Ks = (xp.asarray(params.N2), xp.asarray(params.O),
                       xp.asarray(params.K))
        Nb = _block_diag(xp.concatenate([d["Ne"][None], N2s[1:]]))
        diss = [d["Le"] + Gam[0]] + [Os[j] + Gam[j] for j in range(1, n)]
        cpl = ([(d["Psi"].T - xp.eye(p)) @ Ks[0]] if n >= 2 else []) + \
            [Ks[j] for j in range(1, n - 1)]
        return Nb, _tridiag(diss, cpl, p)

    def locked_system(self, params=None, d=None):
        """``(NL, ΩL)`` of the target locked system: (6.21)/(6.26) for r = m, (6.34)/(6.39)
        for r = 1; input ``T1 + T2`` on its first row."""
        xp = _ns(params)
        params = self.params if params is None else params
        m, p, r = self.m, self.p, self.r
        d = decomposition(params) if d is None else d
        _, Lam = _damping(params)
        N1s, Ls, Ms = (xp.asarray(params.N1), xp.asarray(params.L),
                       xp.asarray(params.M))
        Nb = _block_diag(xp.concatenate([d["Neperp"][None], N1s[1:]]))
        diss = [d["Leperp"] + Lam[0]] + [Ls[k] + Lam[k] for k in range(1, m)]
        Om = _tridiag(diss, [Ms[k] for k in range(m - 1)], p)
        if r < m:  # the cut: row r+1 loses -M_r^T z_r
            cut = np.ones((m * p, m * p))
            cut[r * p:(r + 1) * p, (r - 1) * p:r * p] = 0.0
            Om = Om * cut
        return Nb, Om

    def _beta(self, params, d=None):
        xp = _ns(params)
        if self.r == self.m or self.tail_weight == "thesis":
            return xp.asarray(1.0)
        if self.tail_weight != "auto":
            return xp.asarray(float(self.tail_weight))
        d = decomposition(params) if d is None else d
        _, Lam = _damping(params)
        r, p = self.r, self.p
        Ls, Ms = xp.asarray(params.L), xp.asarray(params.M)
        La = d["Leperp"] + Lam[0] if r == 1 else Ls[r - 1] + Lam[r - 1]
        Lb = Ls[r] + Lam[r]
        ea, eb = xp.linalg.eigvalsh(La), xp.linalg.eigvalsh(Lb)
        ok = (xp.min(ea) > 1e-12) & (xp.min(eb) > 1e-12)
        I = xp.eye(p)
        La_s = xp.where(ok, La, I)
        Lb_s = xp.where(ok, Lb, I)
        w, V = xp.linalg.eigh(Lb_s)
        Lb_mh = (V / xp.sqrt(w)) @ V.T
        X = Lb_mh @ Ms[r - 1].T @ xp.linalg.solve(La_s, Ms[r - 1]) @ Lb_mh
        bstar = 0.25 * xp.max(xp.linalg.eigvalsh(0.5 * (X + X.T)))
        if xp is np and not bool(ok):  # concrete: say so (traced, the fallback is silent)
            warnings.warn("cascade: tail_weight='auto': the dissipation at the cut (L of "
                          f"locked blocks {r} and {r + 1}) is singular, so no weight makes "
                          "W_L a storage; falling back to the thesis's beta = 1 (W_L + V then "
                          "leaves a transient)", stacklevel=3)
        return xp.where(ok, 2.0 * bstar, 1.0)

    # -- energy ---------------------------------------------------------------------------

    def storage(self, t, state, args):
        """{'locked': W_L (6.31), 'coordination': V (6.33), 'total', 'plant'} (J)."""
        a = self._args(args)
        eps, zeta = self.coordinates(t, state, a)
        tg = a.targets
        z = zeta.ravel()
        locked = 0.5 * (tg["w"] * z) @ tg["NL"] @ z
        ev = eps.ravel()
        coord = 0.5 * ev @ tg["Ne"] @ ev
        s = self.stack(state)
        plant = 0.5 * s @ a.plant["N"] @ s
        return dict(locked=locked, coordination=coord, total=locked + coord, plant=plant)

    def supply(self, t, state, args):
        """The ledger's rates at one state (``LEDGER``): 'teleop_supply' (6.13),
        'locked_supply' e⊥ᵀ(T1 + T2), 'control_supply', the two dissipations, 'error_port'."""
        r = self.field(t, state, None, args).ledger
        return dict(zip(LEDGER, r))

    # -- runs and verdicts ----------------------------------------------------------------

    def simulate(self, args, state0, n_steps, *, dt=1e-2, substeps=2):
        """``integrate.simulate`` of the closed loop (no sampled inputs); choose
        ``dt / substeps`` against ``diagnostics()["fastest_mode"]`` (a warning when the
        build-time parameters' fastest mode is outside RK4's stability region)."""
        lam = self._fastest_mode()
        if lam * dt / substeps > 2.5:
            warnings.warn(f"Cascade.simulate: h = dt/substeps = {dt / substeps:g} s times the "
                          f"fastest closed-loop mode {lam:.4g} 1/s is {lam * dt / substeps:.3g}"
                          " > 2.5: outside RK4's stability region; use more substeps",
                          stacklevel=2)
        return integrate.simulate(self.field, state0, args, None, dt=dt, substeps=substeps,
                                  n_steps=n_steps)

    def record(self, traj, args, supply="teleop"):
        """The run as a passivity ``Record``: supply 'teleop' ((6.13), storage W_L + V) or
        'locked' (e⊥ᵀ(T1 + T2), storage W_L)."""
        if supply not in ("teleop", "locked"):
            raise ValueError(f"Cascade.record: supply: expected 'teleop' or 'locked', got "
                             f"{supply!r}")
        st = jax.vmap(lambda t, X: self.storage(t, X, args))(traj.t, traj.y)
        if supply == "teleop":
            return Record(traj.t, traj.y.ledger[:, 0], st["total"])
        return Record(traj.t, traj.y.ledger[:, 1], st["locked"])

    def verify(self, args, state0, n_steps, *, dt=1e-2, substeps=2, refine=2,
               supply="teleop"):
        """``verdict.assess`` of the run at the base step and at step/refine."""
        if supply not in ("teleop", "locked"):
            raise ValueError(f"Cascade.verify: supply: expected 'teleop' or 'locked', got "
                             f"{supply!r}")
        fn = _records_jit(self, int(n_steps), float(dt))

        def run(level, eps):
            return fn(args, state0, substeps * refine**level)[supply]

        return assess(run, steps=n_steps * substeps, refine=refine)

    def sweep(self, efforts, design, state0, n_steps, *, dt=1e-2, substeps=2, refine=2):
        """Evaluate a ``hydrojax.sweep`` design (``sweep.grid``/``sweep.random``) whose axes
        are dotted paths into ``CascadeParams`` — a stack (``"coord_damping"``) or one block
        (``"L[1]"``) — each value a factor *scaling* that leaf or block (matrices have no
        scalar value to set). One jitted vmapped call per step level; per point the max and
        final |e| = |x1 - y1| and the passivity verdict w.r.t. (6.13) with storage W_L + V
        (``verify.judge``: base step and step/refine). Returns a ``hydrojax.sweep.Table``."""
        from hydrojax import paths
        from hydrojax import sweep as sw
        from hydrojax.passivity import verify as pv

        base = self.params
        # sweep.Design files bare names under teleop's "gains."; CascadeParams has no such
        # field, so the prefix is dropped
        names = [nm[6:] if nm.startswith("gains.") else nm for nm in design.names]
        for name in names:
            path, i = paths.split(name)
            leaf = np.shape(paths.get(base, path))
            if i is not None and not 0 <= i < leaf[0]:
                raise ValueError(f"Cascade.sweep: axis {name!r}: block index out of range "
                                 f"(the stack has {leaf[0]} blocks)")

        def at(v):
            q = base
            for k, name in enumerate(names):
                path, i = paths.split(name)
                leaf = jnp.asarray(paths.get(q, path), dtype=float)
                leaf = leaf * v[k] if i is None else leaf.at[i].multiply(v[k])
                q = paths.put_traced(q, path, leaf)
            return q

        def one(v, sub):
            a = self.prepare(efforts, at(v))
            tr = self.simulate(a, state0, n_steps, dt=dt, substeps=sub)
            e = jnp.sqrt(jnp.sum((tr.y.x[:, 0] - tr.y.y[:, 0]) ** 2, axis=-1))
            return {"max_abs_e": jnp.max(e), "final_abs_e": e[-1], "finite": tr.finite,
                    "record": self.record(tr, a, "teleop")}

        vals = jnp.asarray(design.values, dtype=float)
        out = [jax.jit(jax.vmap(lambda v, s=substeps * refine**lv: one(v, s)))(vals)
               for lv in (0, 1)]
        rows = []
        for j in range(len(design)):
            row = {nm: float(design.values[j, k]) for k, nm in enumerate(names)}
            row.update({k: float(out[0][k][j]) for k in ("max_abs_e", "final_abs_e")},
                       finite=bool(out[0]["finite"][j]))
            v = pv.judge(lambda level, e: out[level]["record"], j, steps=n_steps * substeps,
                         refine=refine) if row["finite"] else None
            row.update(verdict=None if v is None else v.verdict,
                       margin=None if v is None else v.margin)
            rows.append(row)
        return sw.Table(rows)

    def _fastest_mode(self):
        if not hasattr(self, "_lam"):
            object.__setattr__(self, "_lam", self.diagnostics()["fastest_mode"])
        return self._lam

    def diagnostics(self, params=None):
        """solve_margin, leak, tail_weight, the spectral abscissae (max Re λ, < 0:
        exponential) of the target error dynamics and of the target locked system, and
        ``fastest_mode`` (max |λ| of the closed loop, whose spectrum is the union of the
        two targets': pick the step so that ``h · fastest_mode`` is well inside RK4's
        stability region, say < 0.5)."""
        params = self.params if params is None else params
        a = _prepare(self, _null_efforts(self.p), params)
        out = {k: float(v) for k, v in a.diag.items() if k != "implicit"}
        tg = a.targets
        ee = np.linalg.eigvals(np.linalg.solve(np.asarray(tg["Ne"]), np.asarray(tg["Oe"])))
        el = np.linalg.eigvals(np.linalg.solve(np.asarray(tg["NL"]), np.asarray(tg["OL"])))
        out["coordination_rate"] = float(np.max(ee.real))
        out["locked_rate"] = float(np.max(el.real))
        out["fastest_mode"] = float(max(np.max(np.abs(ee)), np.max(np.abs(el))))
        return out


def _prepare(ctl, efforts, params, variants=frozenset()):
    """``Cascade.prepare``; ``variants``: printed forms for the tests (``VARIANTS``)."""
    xp = _ns(params)
    if xp is np:
        params = jax.tree_util.tree_map(lambda v: np.asarray(v, float), params)
    ctl._check_shapes(params)
    pm = plant_matrices(params)
    d = decomposition(params)
    ops = ctl.ops(params, pm)
    m, n, p, r = ctl.m, ctl.n, ctl.p, ctl.r
    if n < m:  # u2 explicit, then u1 (implicit in itself)
        c = coordination_chain(params, ops, {}, variants, d)
        laws, marg2, lk2, _ = _solve_group({2: c["final"]}, ops)
        lck = locked_chain(params, ops, laws, r, variants, d)
        l1, marg1, lk1, Amat = _solve_group({1: lck["final"]}, ops)
        laws.update(l1)
    elif n > m:  # u1 explicit, then u2 (implicit in itself)
        lck = locked_chain(params, ops, {}, r, variants, d)
        laws, marg1, lk1, _ = _solve_group({1: lck["final"]}, ops)
        c = coordination_chain(params, ops, laws, variants, d)
        l2, marg2, lk2, Amat = _solve_group({2: c["final"]}, ops)
        laws.update(l2)
    else:  # n = m: joint
        c = coordination_chain(params, ops, {}, variants, d)
        lck = locked_chain(params, ops, {}, r, variants, d)
        laws, marg1, lk1, Amat = _solve_group({1: lck["final"], 2: c["final"]}, ops)
        marg2, lk2 = marg1, lk1
    leak = xp.max(xp.stack([c["leak"], lck["leak"], lk1, lk2]))
    Z = xp.concatenate([z.MQ for z in lck["zeta"]])
    Ep = xp.concatenate([z.MQ for z in c["eps"]])
    U = xp.concatenate([laws[1].MQ, laws[2].MQ])
    S = ops.S
    beta = ctl._beta(params, d)
    NL, OL = ctl.locked_system(params, d)
    Ne, Oe = ctl.error_system(params, d)
    w = xp.concatenate([xp.ones(r * p), beta * xp.ones((m - r) * p)])
    Psi = d["Psi"]
    # the closed loop in one matrix: [s'; u1; u2; zeta; eps] = F [s; W]
    AEB = ops.AEB
    B = AEB[:, S + 2 * p:]
    sel_T = np.zeros((2 * p, S + ops.nW))
    sel_T[:, S:S + 2 * p] = np.eye(2 * p)
    ds = xp.concatenate([AEB[:, :S], xp.zeros((S, ops.nW))], axis=1) + AEB[:, S:S + 2 * p] \
        @ sel_T + B @ U
    targets = dict(NL=NL, OL=OL, Ne=Ne, Oe=Oe, w=w,
                   Qz=-0.5 * (w[:, None] * OL + (w[:, None] * OL).T),
                   Qe=-0.5 * (Oe + Oe.T),
                   TE=xp.concatenate([Psi.T, Psi.T - xp.eye(p)], axis=1),
                   F=xp.concatenate([ds, U, Z, Ep]))
    diag = dict(solve_margin=xp.minimum(marg1, marg2), leak=leak, implicit=Amat,
                tail_weight=beta)
    return Prepared(params, efforts, pm, U[:p, :S], U[:p, S:], U[p:, :S], U[p:, S:],
                    Z[:, :S], Z[:, S:], Ep[:, :S], Ep[:, S:], targets, diag)


@functools.lru_cache(maxsize=64)
def _records_jit(ctl, n_steps, dt):
    """One compiled run -> both Records, per (controller, horizon, step)."""

    def fn(args, state0, substeps):
        tr = ctl.simulate(args, state0, n_steps, dt=dt, substeps=substeps)
        return {k: ctl.record(tr, args, k) for k in ("teleop", "locked")}

    return jax.jit(fn, static_argnums=2)


def _null_efforts(p):
    return Sinusoids(np.zeros((1, p)), np.zeros(1), np.zeros((1, p)), np.zeros(p),
                     np.zeros((1, p)), np.zeros(1), np.zeros((1, p)), np.zeros(p))


def _tridiag(diss, cpl, p):
    xp = _ns(diss, cpl)
    return _chain_matrix(xp.stack(diss), xp.stack(cpl) if cpl else xp.zeros((0, p, p)))


def build(params, locked="m-order", *, tail_weight="auto", check=True):
    """The chapter-6 controller for ``params`` (a ``CascadeParams``; m, n, p from its
    shapes). ``locked``: 'm-order' (theorem 10), '2nd-order' (theorem 11) or the number of
    locked blocks r in 1..m. ``tail_weight``: β of the storage for r < m ('auto' = 2β*,
    exactly passive; 'thesis' = 1; or a number > 0). ``check``: with concrete params, refuse
    an ill-posed design (singular implicit control equation or coordinate map)."""
    if not isinstance(params, CascadeParams):
        raise TypeError(f"build: params: expected CascadeParams, got {type(params).__name__}")
    m, n, p = params.m, params.n, params.p
    if params.coord_damping is None or params.locked_damping is None:
        params = dataclasses.replace(params)  # fills the default damping
    r = _locked_index(locked, m)
    if not (tail_weight in ("auto", "thesis") or (isinstance(tail_weight, (int, float))
                                                    and tail_weight > 0)):
        raise ValueError(f"build: tail_weight: expected 'auto', 'thesis' or a number > 0, "
                         f"got {tail_weight!r}")
    ctl = Cascade(m, n, p, r, max(m, n), tail_weight, params)
    if check and np.ndim(params.N1) == 3 and not isinstance(params.N1, jax.core.Tracer):
        a = _prepare(ctl, _null_efforts(p), params)
        margin = float(a.diag["solve_margin"])
        cond = float(np.linalg.cond(np.concatenate([np.asarray(a.Pe), np.asarray(a.Pz)])))
        if not margin > 1e-9 or not cond < 1e12:
            raise ValueError(f"build: params: ill-posed design (implicit control equation "
                             f"margin {margin:.3g}, coordinate map condition {cond:.3g})")
    return ctl
