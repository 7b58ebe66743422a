"""The interconnection lemma (Lemma 1, eq. (2.3); Li and Krishnaswamy, 2001), executable.

Two two-ports (Fig. 2.1): Pi1 passive w.r.t. ``s1 = u1.y1 + gamma1 u2.y2`` and Pi2 passive
w.r.t. ``s2 = -u1'.y1' + gamma2 u2'.y2'`` (primes: Pi2's ports), coupled by
``u1' := y2`` and ``u2 := y1'``. Then ``s1 + gamma1 s2 = u1.y1 + gamma1 gamma2 u2'.y2'``
(the coupled terms ``gamma1 y1'.y2`` cancel), so the cascade is passive w.r.t. (2.3) with
storage ``W1 + gamma1 W2``: the power scaling of a cascade is the *product* of the blocks'.

Two-port protocol (duck-typed; every block here is a ``pytree_dataclass``): ``LEFT`` (+1 for
a Pi1-type block, -1 for Pi2-type), ``gamma`` (power scaling of the right port),
``rate(x, u1, u2)``, outputs ``y1(x, u1, u2)`` and ``y2(x, u1, u2)``, ``storage(x)``,
``dissipation(x, u1, u2)`` (``s - dW/dt >= 0``), ``zero_state()``, and two static flags for
well-posedness of the loop ``u1' = y2(u2)``, ``u2 = y1'(u1')``: ``Y2_USES_U2`` (Pi1's y2 has
feedthrough from u2) and ``Y1_USES_U1`` (Pi2's y1 has feedthrough from u1'). At least one
of the two must be False; the output without feedthrough is evaluated first, with None
for the input it does not use. Port values are arrays or pytrees; ``.`` is the sum of
elementwise products over leaves.

Blocks: ``Mass`` (Pi1), ``SpringDamperMass`` (Pi2) with power scalings, and the thesis's
slave blocks ``ValveBlock`` (Pi1, (3.13)), ``ActuatorBlock`` (Pi2, (3.19)), ``BackhoeBlock``
(Pi2, (3.24)), whose cascade ``cascade(cascade(valve, actuator), backhoe)`` is the slave of
Fig. 3.1 (``hydrojax.plant.models.slave``). ``simulate`` integrates a cascade with the supply
integrals in the same scan; ``pointwise_excess`` checks ``dW/dt - s <= 0`` by ``jax.jvp``.
"""

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics import integrate
from hydrojax.numerics.solvers import RK4, Checkpointed
from hydrojax.plant.models import actuator, backhoe, valve
from hydrojax.plant.params import Params, check_field, pytree_dataclass


def dot(a, b):
    """Sum over pytree leaves of elementwise products (the port pairing ``u.y``)."""
    return sum(jnp.sum(x * y) for x, y in
               zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def _zeros_like(tree):
    return jax.tree_util.tree_map(jnp.zeros_like, tree)


def _mat(a):
    """A (p,) parameter is the diagonal matrix; a (p, p) one is used as is."""
    a = jnp.asarray(a)
    return jnp.diag(a) if a.ndim == 1 else a


def _check_psd(obj, name, strict):
    v = check_field(obj, name)
    if v.ndim == 1:
        ev = v
    elif v.ndim == 2 and v.shape[0] == v.shape[1]:
        if not np.allclose(v, v.T, rtol=1e-12, atol=0.0):
            raise ValueError(f"{type(obj).__name__}.{name}: expected a symmetric matrix")
        ev = np.linalg.eigvalsh(v)
    else:
        raise ValueError(f"{type(obj).__name__}.{name}: expected shape (p,) (diagonal) or "
                         f"(p, p), got {v.shape}")
    bad = np.any(ev <= 0) if strict else np.any(ev < 0)
    if bad:
        kind = "positive definite" if strict else "positive semidefinite"
        raise ValueError(f"{type(obj).__name__}.{name}: expected {kind}, eigenvalues "
                         f"{np.asarray(ev).tolist()}")
    return v.shape[0]


def _check_block(obj, spd, psd):
    sizes = {_check_psd(obj, n, True) for n in spd} | {_check_psd(obj, n, False) for n in psd}
    if len(sizes) != 1:
        raise ValueError(f"{type(obj).__name__}.{spd[0]}: expected every matrix of the same "
                         f"size p, got sizes {sorted(sizes)}")
    check_field(obj, "gamma", low=0.0, shape=())


# --- example blocks with power scaling ---------------------------------------------------------


@pytree_dataclass
class Mass:
    """Pi1: ``M v' = u1 + gamma u2 - B v``, ``y1 = y2 = v``, ``W1 = 1/2 v^T M v``.

    ``dW1/dt = v.(u1 + gamma u2) - v^T B v = s1 - v^T B v``: passive w.r.t.
    ``s1 = u1.y1 + gamma u2.y2`` (Lemma 1) for ``B >= 0``. ``M`` (> 0), ``B`` (>= 0):
    (p,) diagonals or (p, p) symmetric; ``gamma > 0``. y2 = v has no feedthrough."""

    M: Any
    B: Any
    gamma: Any

    LEFT = 1
    Y2_USES_U2 = False
    Y1_USES_U1 = False

    def _validate(self):
        _check_block(self, ("M",), ("B",))

    def zero_state(self):
        return jnp.zeros(jnp.shape(self.M)[0])

    def rate(self, v, u1, u2):
        return jnp.linalg.solve(_mat(self.M), u1 + self.gamma * u2 - _mat(self.B) @ v)

    def y1(self, v, u1, u2):
        return v

    def y2(self, v, u1, u2):
        return v

    def storage(self, v):
        return 0.5 * v @ _mat(self.M) @ v

    def dissipation(self, v, u1, u2):
        return v @ _mat(self.B) @ v


class SDMState(NamedTuple):
    d: jax.Array  # spring deflection
    v2: jax.Array  # velocity of the right-hand mass


@pytree_dataclass
class SpringDamperMass:
    """Pi2: spring K and damper C from the left port's velocity ``u1`` to a mass M2,
    ``d' = u1 - v2``, ``f = K d + C (u1 - v2)``, ``y1 = -f``, ``M2 v2' = f + gamma u2``,
    ``y2 = v2``, ``W2 = 1/2 d^T K d + 1/2 v2^T M2 v2``.

    With ``r = u1 - v2`` and ``K d = f - C r``:
    ``dW2/dt = (K d).r + v2.(f + gamma u2) = f.u1 - r^T C r + gamma u2.v2
    = s2 - r^T C r``, ``s2 = -u1.y1 + gamma u2.y2`` (Lemma 1). ``K``, ``M2`` > 0, ``C`` >= 0.
    y1 has feedthrough from u1 (the damper), y2 none."""

    K: Any
    C: Any
    M2: Any
    gamma: Any

    LEFT = -1
    Y2_USES_U2 = False
    Y1_USES_U1 = True

    def _validate(self):
        _check_block(self, ("K", "M2"), ("C",))

    def zero_state(self):
        z = jnp.zeros(jnp.shape(self.K)[0])
        return SDMState(z, z)

    def _force(self, x, u1):
        return _mat(self.K) @ x.d + _mat(self.C) @ (u1 - x.v2)

    def rate(self, x, u1, u2):
        f = self._force(x, u1)
        return SDMState(u1 - x.v2, jnp.linalg.solve(_mat(self.M2), f + self.gamma * u2))

    def y1(self, x, u1, u2):
        return -self._force(x, u1)

    def y2(self, x, u1, u2):
        return x.v2

    def storage(self, x):
        return 0.5 * x.d @ _mat(self.K) @ x.d + 0.5 * x.v2 @ _mat(self.M2) @ x.v2

    def dissipation(self, x, u1, u2):
        r = u1 - x.v2
        return r @ _mat(self.C) @ r


# --- the thesis's slave blocks (Fig. 3.1) as two-ports with unit scaling ----------------------


class _SlaveBlock:
    """Shared by the slave's blocks: unit power scaling, per-link arrays at rest."""

    @property
    def gamma(self):
        return 1.0

    def _zeros(self):
        return jnp.zeros_like(jnp.asarray(self.params.actuator.A1))

    def zero_state(self):
        return (self._zeros(), self._zeros())


@pytree_dataclass
class ValveBlock(_SlaveBlock):
    """Passified valve (3.17) as Pi1 of (3.13): state xv; ``u1 = Fx``, ``y1 = (KQ/Gamma) xv``,
    ``u2 = (P1, P2)``, ``y2 = -(Q1, Q2)``; ``s1 = u1.y1 + u2.y2 = (KQ/Gamma) Fx xv - P.Q``.
    The flows depend on FL = A1 P1 - A2 P2, so y2 has feedthrough from u2."""

    params: Params

    LEFT = 1
    Y2_USES_U2 = True
    Y1_USES_U1 = False

    def zero_state(self):
        return self._zeros()

    def _FL(self, u2):
        return actuator.load_force(u2[0], u2[1], self.params.actuator)

    def rate(self, xv, u1, u2):
        return valve.spool_rate(xv, u1, self._FL(u2), self.params.valve)

    def y1(self, xv, u1, u2):
        return self.params.valve.KQ / self.params.valve.Gamma * xv

    def y2(self, xv, u1, u2):
        p = self.params
        Q1, Q2 = valve.flows(xv, self._FL(u2), p.valve, p.actuator, p.smoothing)
        return (-Q1, -Q2)

    def storage(self, xv):
        return valve.storage(xv, self.params.valve)

    def dissipation(self, xv, u1, u2):
        p = self.params
        return valve.dissipation(xv, self._FL(u2), p.valve, p.actuator, p.smoothing)


@pytree_dataclass
class ActuatorBlock(_SlaveBlock):
    """Compressible cylinder (3.18) as Pi2 of (3.19): state (P1, P2); ``u1 = -(Q1, Q2)``,
    ``y1 = (P1, P2)``, ``u2 = x'``, ``y2 = -FL``; ``s2 = -u1.y1 + u2.y2 = P.Q - FL x'``.
    Lossless; both outputs are functions of the state alone."""

    params: Params

    LEFT = -1
    Y2_USES_U2 = False
    Y1_USES_U1 = False

    def rate(self, P, u1, u2):
        return actuator.pressure_rates(P[0], P[1], -u1[0], -u1[1], u2,
                                       self.params.actuator)

    def y1(self, P, u1, u2):
        return P

    def y2(self, P, u1, u2):
        return -actuator.load_force(P[0], P[1], self.params.actuator)

    def storage(self, P):
        return actuator.storage(P[0], P[1], self.params.actuator)

    def dissipation(self, P, u1, u2):
        return jnp.zeros(())


@pytree_dataclass
class BackhoeBlock(_SlaveBlock):
    """Boom-locked backhoe (3.23) as Pi2 of (3.24): state (x, x'); ``u1 = -FL``, ``y1 = x'``,
    ``u2 = -Fe``, ``y2 = x'``; ``s2 = -u1.y1 + u2.y2 = x'^T (FL - Fe)``."""

    params: Params

    LEFT = -1
    Y2_USES_U2 = False
    Y1_USES_U1 = False

    def rate(self, s, u1, u2):
        x, xd = s
        p = self.params
        return xd, backhoe.acceleration(x, xd, -u1, -u2, p.backhoe, p.smoothing)

    def y1(self, s, u1, u2):
        return s[1]

    def y2(self, s, u1, u2):
        return s[1]

    def storage(self, s):
        return backhoe.storage(s[0], s[1], self.params.backhoe)

    def dissipation(self, s, u1, u2):
        return backhoe.dissipation(s[1], self.params.backhoe, self.params.smoothing)


# --- the cascade -----------------------------------------------------------------------------


@pytree_dataclass
class CascadeInterconnection:
    """Pi1 -> Pi2 of Fig. 2.1 (``u1' = y2``, ``u2 = y1'``): a Pi1-type two-port with
    ``gamma = gamma1 gamma2`` and storage ``W1 + gamma1 W2`` (Lemma 1). State ``(x1, x2)``,
    ports ``u1`` (Pi1's) and ``u2`` (Pi2's). Build it with ``cascade``."""

    pi1: Any
    pi2: Any

    LEFT = 1
    # conservative: a nested cascade may pass its inputs through the internal loop
    Y2_USES_U2 = True
    Y1_USES_U1 = True

    @property
    def gamma(self):
        return self.pi1.gamma * self.pi2.gamma

    def zero_state(self):
        return (self.pi1.zero_state(), self.pi2.zero_state())

    def internal(self, x, u1, u2):
        """Solve the coupling: (Pi1's u2, Pi2's u1) = (y1', y2) at (x, u1, u2). The output
        without feedthrough is evaluated first, its unused input passed as None."""
        x1, x2 = x
        if not self.pi1.Y2_USES_U2:  # e.g. Mass -> SpringDamperMass (damper feedthrough)
            y2 = self.pi1.y2(x1, u1, None)
            y1p = self.pi2.y1(x2, y2, u2)
        else:  # e.g. ValveBlock -> ActuatorBlock (pressures are states)
            y1p = self.pi2.y1(x2, None, u2)
            y2 = self.pi1.y2(x1, u1, y1p)
        return y1p, y2

    def rate(self, x, u1, u2):
        y1p, y2 = self.internal(x, u1, u2)
        return (self.pi1.rate(x[0], u1, y1p), self.pi2.rate(x[1], y2, u2))

    def y1(self, x, u1, u2):
        y1p, _ = self.internal(x, u1, u2)
        return self.pi1.y1(x[0], u1, y1p)

    def y2(self, x, u1, u2):
        _, y2 = self.internal(x, u1, u2)
        return self.pi2.y2(x[1], y2, u2)

    def storage_parts(self, x):
        return self.pi1.storage(x[0]), self.pi2.storage(x[1])

    def storage(self, x):
        """W1 + gamma1 W2 (Lemma 1)."""
        W1, W2 = self.storage_parts(x)
        return W1 + self.pi1.gamma * W2

    def dissipation(self, x, u1, u2):
        """D1 + gamma1 D2 = s - dW/dt."""
        y1p, y2 = self.internal(x, u1, u2)
        return (self.pi1.dissipation(x[0], u1, y1p)
                + self.pi1.gamma * self.pi2.dissipation(x[1], y2, u2))


def supply(block, u1, y1, u2, y2, gamma=None):
    """Lemma 1's supply ``LEFT u1.y1 + gamma u2.y2`` (W): s1 for a Pi1-type block, s2 for
    Pi2, (2.3) for a cascade. ``gamma`` overrides the block's (to test wrong scalings)."""
    g = block.gamma if gamma is None else gamma
    return block.LEFT * dot(u1, y1) + g * dot(u2, y2)


def cascade(pi1, pi2):
    """The interconnection of Fig. 2.1, ``u1(Pi2) := y2(Pi1)``, ``u2(Pi1) := y1(Pi2)``:
    passive w.r.t. (2.3), ``u1.y1 + gamma1 gamma2 u2'.y2'``, with storage W1 + gamma1 W2."""
    if getattr(pi1, "LEFT", None) != 1:
        raise ValueError(f"cascade: pi1: expected a Pi1-type two-port (LEFT = +1, supply "
                         f"u1.y1 + gamma u2.y2), got {type(pi1).__name__}")
    if getattr(pi2, "LEFT", None) != -1:
        raise ValueError(f"cascade: pi2: expected a Pi2-type two-port (LEFT = -1, supply "
                         f"-u1.y1 + gamma u2.y2), got {type(pi2).__name__}")
    if pi1.Y2_USES_U2 and pi2.Y1_USES_U1:
        raise ValueError(f"cascade: pi2: {type(pi1).__name__}.y2 depends on its u2 and "
                         f"{type(pi2).__name__}.y1 on its u1: the loop is algebraic "
                         "(not well posed)")
    return CascadeInterconnection(pi1, pi2)


def _wrong_gammas(system, gamma_supply, gamma_storage):
    """Defaults of the alternative (wrong) scaling: supply gamma1 + gamma2, storage W1 + W2."""
    if not isinstance(system, CascadeInterconnection):
        raise ValueError(f"system: expected a CascadeInterconnection (from cascade()), got "
                         f"{type(system).__name__}")
    if gamma_supply is None:
        gamma_supply = system.pi1.gamma + system.pi2.gamma
    if gamma_storage is None:
        gamma_storage = 1.0
    return gamma_supply, gamma_storage


def storages(system, x, gamma_storage=None):
    """(W, W_alt) = (W1 + gamma1 W2, W1 + gamma_storage W2) at state x (J)."""
    _, gw = _wrong_gammas(system, 0.0, gamma_storage)
    W1, W2 = system.storage_parts(x)
    return W1 + system.pi1.gamma * W2, W1 + gw * W2


def supplies(system, x, u1, u2, gamma_supply=None):
    """(s, s_alt) = (u1.y1 + gamma1 gamma2 u2.y2, u1.y1 + gamma_supply u2.y2) (W)."""
    gs, _ = _wrong_gammas(system, gamma_supply, None)
    p1 = dot(u1, system.y1(x, u1, u2))
    p2 = dot(u2, system.y2(x, u1, u2))
    return p1 + system.gamma * p2, p1 + gs * p2


# --- simulation with the supply integrated in the same scan ----------------------------------


class CascadeRun(NamedTuple):
    t: jax.Array  # (n + 1,) sample times (s)
    x: Any  # state trajectory
    supply_integral: jax.Array  # int s of (2.3) (J)
    storage: jax.Array  # W1 + gamma1 W2 (J)
    deficit: jax.Array  # W(t) - W(0) - int s <= 0 by Lemma 1 (J)
    alt_supply_integral: jax.Array  # int u1.y1 + gamma_supply u2.y2 (J)
    alt_storage: jax.Array  # W1 + gamma_storage W2 (J)
    alt_deficit: jax.Array  # the same balance for the alternative scaling (J)
    finite: jax.Array


def _augmented_field(t, y, u, args):
    system, gs = args
    x, _ = y
    u1, u2 = u
    s, s_alt = supplies(system, x, u1, u2, gs)
    return system.rate(x, u1, u2), jnp.stack([s, s_alt])


def simulate(system, u1, u2, x0=None, *, dt=integrate.SAMPLE_DT, substeps=4,
             gamma_supply=None, gamma_storage=None) -> CascadeRun:
    """Integrate the cascade under held input histories ``u1`` (Pi1's left port) and ``u2``
    (Pi2's right port), leading axis = sample, with ``integrate.simulate`` (RK4, ``substeps``
    per sample); the two supply integrals are extra states of the same scan, so the energy
    balance is integrated to the same order as the dynamics. ``gamma_supply`` and
    ``gamma_storage`` give the alternative scaling compared with the lemma's
    (``gamma1 gamma2`` and ``gamma1``); defaults ``gamma1 + gamma2`` and 1."""
    gs, gw = _wrong_gammas(system, gamma_supply, gamma_storage)
    x0 = system.zero_state() if x0 is None else x0
    return _simulate(system, u1, u2, x0, gs, gw, dt=dt, substeps=substeps)


def _storage_traj(system, xs, gw):
    return jax.vmap(lambda x: storages(system, x, gw))(xs)


@functools.partial(jax.jit, static_argnames=("dt", "substeps"))
def _simulate(system, u1, u2, x0, gs, gw, *, dt, substeps):
    traj = integrate.simulate(_augmented_field, (x0, jnp.zeros(2)), (system, gs), (u1, u2), dt=dt,
                              solver=RK4(substeps), adjoint=Checkpointed(samples=False,
                                                                         substeps=False))
    xs, S = traj.y
    W, W_alt = _storage_traj(system, xs, gw)
    return CascadeRun(traj.t, xs, S[:, 0], W, W - W[0] - S[:, 0], S[:, 1], W_alt,
                      W_alt - W_alt[0] - S[:, 1], traj.finite)


def band_limited(key, n, shape, *, dt=integrate.SAMPLE_DT, f_max=5.0, n_terms=8,
                 amplitude=1.0):
    """A random band-limited input history, (n, *shape): per component a sum of
    ``n_terms`` sinusoids with frequencies uniform in (0, f_max] Hz, random phases and
    normal amplitudes of rms ``amplitude``."""
    if not f_max > 0:
        raise ValueError(f"band_limited: f_max: expected a positive frequency (Hz), got {f_max}")
    shape = tuple(shape)
    kf, kp, ka = jax.random.split(key, 3)
    f = jax.random.uniform(kf, (n_terms,) + shape, minval=1e-3 * f_max, maxval=f_max)
    ph = jax.random.uniform(kp, (n_terms,) + shape, maxval=2 * jnp.pi)
    a = jax.random.normal(ka, (n_terms,) + shape) * amplitude * jnp.sqrt(2.0 / n_terms)
    t = dt * jnp.arange(n).reshape((n,) + (1,) * (len(shape) + 1))
    return jnp.sum(a * jnp.sin(2 * jnp.pi * f * t + ph), axis=1)


# --- pointwise check ------------------------------------------------------------------------------


def dissipation_excess(field, storage, supply_rate, x, u):
    """``(dW/dt - s, |dW/dt| + |s|)`` at one point, with dW/dt = <grad W, field> by jax.jvp.
    Passivity w.r.t. s with storage W needs the first to be <= 0 (roundoff: the second)."""
    dW = jax.jvp(storage, (x,), (field(x, u),))[1]
    s = supply_rate(x, u)
    return dW - s, jnp.abs(dW) + jnp.abs(s)


class PointwiseCheck(NamedTuple):
    max_rel_excess: jax.Array  # max over points of (dW/dt - s) / (|dW/dt| + |s| + tiny)
    max_rel_excess_alt: jax.Array  # the same for the alternative scaling
    witness: Any  # (x, u1, u2) at the alternative's worst point


def random_like(key, tree, scale=1.0):
    """A pytree like ``tree`` with independent normal leaves of standard deviation scale."""
    leaves, tdef = jax.tree_util.tree_flatten(tree)
    keys = jax.random.split(key, len(leaves))
    return jax.tree_util.tree_unflatten(
        tdef, [scale * jax.random.normal(k, (jnp.shape(v))) for k, v in zip(keys, leaves)])


def check_lemma(system, key, n=1000, *, state_scale=1.0, input_scale=1.0, u1_like=None,
                u2_like=None, gamma_supply=None, gamma_storage=None) -> PointwiseCheck:
    """Lemma 1 pointwise: ``dW/dt - s <= 0`` at n random (state, input) points (normal, of
    the given scales; vmapped), for the lemma's (W1 + gamma1 W2, (2.3)) and the alternative
    scaling. ``u1_like``/``u2_like`` give the port shapes (default: Pi1's state)."""
    gs, gw = _wrong_gammas(system, gamma_supply, gamma_storage)
    x_like = system.zero_state()
    u1_like = system.pi1.zero_state() if u1_like is None else u1_like
    u2_like = system.pi1.zero_state() if u2_like is None else u2_like
    kx, k1, k2 = jax.random.split(key, 3)
    batch = jax.tree_util.tree_map(lambda v: jnp.zeros((n,) + jnp.shape(v)), x_like)
    xs = random_like(kx, batch, state_scale)
    u1 = input_scale * jax.random.normal(k1, (n,) + jnp.shape(u1_like))
    u2 = input_scale * jax.random.normal(k2, (n,) + jnp.shape(u2_like))
    return _check(system, xs, u1, u2, gs, gw)


@jax.jit
def _check(system, xs, u1, u2, gs, gw):
    def one(x, a, b):
        def field(x, u):
            return system.rate(x, *u)
        ex, sc = dissipation_excess(field, lambda z: storages(system, z, gw)[0],
                                    lambda z, u: supplies(system, z, *u, gs)[0], x, (a, b))
        ex_alt, sc_alt = dissipation_excess(field, lambda z: storages(system, z, gw)[1],
                                            lambda z, u: supplies(system, z, *u, gs)[1],
                                            x, (a, b))
        return ex / (sc + 1e-300), ex_alt / (sc_alt + 1e-300)

    rel, rel_alt = jax.vmap(one)(xs, u1, u2)
    k = jnp.argmax(rel_alt)
    pick = jax.tree_util.tree_map(lambda v: v[k], (xs, u1, u2))
    return PointwiseCheck(jnp.max(rel), jnp.max(rel_alt), pick)
