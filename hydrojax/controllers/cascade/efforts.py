"""The exogenous efforts T1(t), T2(t) at the two ports and their jets (the laws need
their derivatives)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.plant.params import check_field, pytree_dataclass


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


def _null_efforts(p):
    return Sinusoids(np.zeros((1, p)), np.zeros(1), np.zeros((1, p)), np.zeros(p),
                     np.zeros((1, p)), np.zeros(1), np.zeros((1, p)), np.zeros(p))
