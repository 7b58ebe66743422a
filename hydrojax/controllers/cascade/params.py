"""The block matrices of (6.1) (``CascadeParams``) and random well-posed cascades;
``ns``, the design algebra's array namespace."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.plant.params import check_field, pytree_dataclass

MAX_BLOCKS = 8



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

    _optional = ("coord_damping", "locked_damping")  # None: 0, the thesis's (``damping``)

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
        for name, k in (("coord_damping", n), ("locked_damping", m)):
            if getattr(self, name) is not None:
                _blocks(self, name, k, p, kind="psd")


def ns(*trees):
    """The array namespace for the design algebra: NumPy for concrete inputs (no
    compilation: preparing a controller takes about a millisecond), jax.numpy when any leaf is
    traced (under jit, vmap, grad)."""
    leaves = jax.tree_util.tree_leaves(trees)
    return jnp if any(isinstance(v, jax.core.Tracer) for v in leaves) else np

def damping(params):
    """(Γ, Λ): the given damping stacks, zeros where not given."""
    xp = ns(params)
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
