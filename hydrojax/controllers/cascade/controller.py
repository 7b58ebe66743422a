"""The chapter-6 controller (``Cascade``, ``build``): the laws, the closed loop, the
targets and the storages."""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.controllers.cascade.decomposition import (
    _block_diag,
    _tridiag,
    decomposition,
    plant_matrices,
)
from hydrojax.controllers.cascade.efforts import _null_efforts
from hydrojax.controllers.cascade.params import CascadeParams, _mnp, damping, ns
from hydrojax.controllers.cascade.signals import Ops, _solve_group, coordination_chain, locked_chain
from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import RK4

LEDGER = ("teleop_supply", "locked_supply", "control_supply", "locked_dissipation",
          "coordination_dissipation", "error_port")
DESIGNS = {"m-order": "theorem 10, (6.20)-(6.30)", "2nd-order": "theorem 11, (6.34)-(6.44)"}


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
    # max |lambda| of the closed loop at the built params (``diagnostics``), set by ``build``
    fastest_mode: Any = dataclasses.field(default=None, compare=False, hash=False, repr=False)

    # -- the laws -------------------------------------------------------------------------

    def ops(self, params, pm=None):
        xp = ns(params)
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
        xp = ns(params)
        params = self.params if params is None else params
        n, p = self.n, self.p
        d = decomposition(params) if d is None else d
        Gam, _ = damping(params)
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
        xp = ns(params)
        params = self.params if params is None else params
        m, p, r = self.m, self.p, self.r
        d = decomposition(params) if d is None else d
        _, Lam = damping(params)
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
        xp = ns(params)
        if self.r == self.m or self.tail_weight == "thesis":
            return xp.asarray(1.0)
        if self.tail_weight != "auto":
            return xp.asarray(float(self.tail_weight))
        d = decomposition(params) if d is None else d
        _, Lam = damping(params)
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
        lam = self.fastest_mode
        if lam is not None and lam * dt / substeps > 2.5:
            warnings.warn(f"Cascade.simulate: h = dt/substeps = {dt / substeps:g} s times the "
                          f"fastest closed-loop mode {lam:.4g} 1/s is {lam * dt / substeps:.3g}"
                          " > 2.5: outside RK4's stability region; use more substeps",
                          stacklevel=2)
        return integrate.simulate(self.field, state0, args, None, dt=dt, n_steps=n_steps,
                                  solver=RK4(substeps))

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
    xp = ns(params)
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
        G, Lam = damping(params)  # zeros where not given: stacks a sweep can scale
        params = dataclasses.replace(params, coord_damping=G, locked_damping=Lam)
    r = _locked_index(locked, m)
    if not (tail_weight in ("auto", "thesis") or (isinstance(tail_weight, (int, float))
                                                    and tail_weight > 0)):
        raise ValueError(f"build: tail_weight: expected 'auto', 'thesis' or a number > 0, "
                         f"got {tail_weight!r}")
    ctl = Cascade(m, n, p, r, max(m, n), tail_weight, params)
    concrete = np.ndim(params.N1) == 3 and not isinstance(params.N1, jax.core.Tracer)
    if concrete:
        ctl = dataclasses.replace(ctl, fastest_mode=ctl.diagnostics()["fastest_mode"])
    if check and concrete:
        a = _prepare(ctl, _null_efforts(p), params)
        margin = float(a.diag["solve_margin"])
        cond = float(np.linalg.cond(np.concatenate([np.asarray(a.Pe), np.asarray(a.Pz)])))
        if not margin > 1e-9 or not cond < 1e12:
            raise ValueError(f"build: params: ill-posed design (implicit control equation "
                             f"margin {margin:.3g}, coordinate map condition {cond:.3g})")
    return ctl
