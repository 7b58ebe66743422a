"""Chapter 6: passive teleoperation of cascades of first-order passive p-DOF blocks.

Modules: ``params`` (the block matrices), ``efforts`` (T1, T2 and their jets),
``decomposition`` ((6.2)-(6.11) and the plant), ``signals`` (exact linear signals and the
laws' chains), ``controller`` (``Cascade``, ``build``). Passivity verdicts of a run are
``hydrojax.passivity.cascade``; sweeps ``hydrojax.studies.sweep.cascade``.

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

from hydrojax.controllers.cascade.controller import (
    DESIGNS,
    LEDGER,
    Cascade,
    CascadeState,
    Prepared,
    _prepare,  # noqa: F401  (the tests evaluate the printed variants with it)
    build,
)
from hydrojax.controllers.cascade.decomposition import (
    decomposition,
    plant_matrices,
    psi,
    to_transformed,
    transformed_system,
)
from hydrojax.controllers.cascade.efforts import (
    FunctionEfforts,
    Sinusoids,
    random_sinusoids,
    sinusoids,
)
from hydrojax.controllers.cascade.params import MAX_BLOCKS, CascadeParams, damping, random_params
from hydrojax.controllers.cascade.signals import VARIANTS, Ops, Sig, lie

__all__ = [
    "DESIGNS", "LEDGER", "MAX_BLOCKS", "VARIANTS", "Cascade", "CascadeParams", "CascadeState",
    "FunctionEfforts", "Ops", "Prepared", "Sig", "Sinusoids", "build", "damping",
    "decomposition", "lie", "plant_matrices", "psi", "random_params", "random_sinusoids",
    "sinusoids", "to_transformed", "transformed_system",
]
