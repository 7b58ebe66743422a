"""Which parameters a fit moves, and how: dotted paths into a parameter pytree, grouped as
the thesis groups them, mapped to an unconstrained, nominally scaled vector.

The pytree may be hydrojax's ``Params``, or a user's own: a dict with string keys, a
NamedTuple or a dataclass, nested as deep as it likes (``hydrojax.numerics.paths``).

Transforms (per path): ``"positive"`` ``p = p0·exp(z)`` (flow gains, poles, inertias,
frictions, volumes and β are positive), ``"box"`` ``p = lo + (hi − lo)·σ(z)`` with bounds,
``"signed"`` ``p = p0 + s·z`` for a parameter of either sign (an offset, a bias), with the
scale ``s`` = ``|p0|``, or 1 where ``p0 = 0``, unless given (``scales``). ``"free"`` is
another name for ``"signed"``. The default, ``"auto"``, is ``"positive"`` where every entry
of the nominal is > 0 and ``"signed"`` elsewhere, so a nominal of zero never freezes a
parameter. ``z = 0`` is the nominal ``p0``, so every entry of z is O(1) whatever the
parameter's unit — the scaling Gauss–Newton and Adam need. Paths not listed are frozen at
their values in the base pytree.
"""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.numerics.paths import get, put, put_traced  # noqa: F401  (re-exported)

GROUPS = {
    "valve": ("valve.KQ", "valve.Omega1", "valve.Omega12"),
    "actuator": ("actuator.beta", "actuator.V1", "actuator.V2"),
    "inertia": ("backhoe.phi", "backhoe.psi"),
    "friction": ("backhoe.coulomb", "backhoe.viscous"),
}
GROUPS["all"] = sum(GROUPS.values(), ())
# not in "all": the thesis's fluid has none, and a fit of it starts from a positive fraction
GROUPS["fluid"] = ("actuator.air",)
#: paths whose nominal must be positive to be fitted (their "auto" transform is "positive")
POSITIVE = {"actuator.air": "an entrained-air fraction is fitted from a positive start "
                            "(hydrojax.plant.params.with_fluid(params, 'air'), --fluid air)"}
TRANSFORMS = ("auto", "positive", "box", "signed", "free")


def paths_of(groups):
    """Expand group names (``GROUPS``) and dotted paths into a tuple of paths."""
    out = []
    for g in groups:
        for p in GROUPS.get(g, (g,)):
            if p not in out:
                out.append(p)
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Space:
    """The free parameters: ``paths``, per-path ``transform`` (resolved: positive, box or
    signed), ``bounds`` (for "box"), ``scales`` (for "signed"), and the nominal values
    ``nominal`` (a pytree like the base). Build with ``space``."""

    paths: tuple
    transforms: tuple
    bounds: tuple
    nominal: Any
    sizes: tuple
    scales: tuple = ()

    @property
    def size(self):
        return int(sum(self.sizes))

    def names(self):
        """One name per entry of z: ``path[i]`` for per-link arrays."""
        out = []
        for p, n in zip(self.paths, self.sizes):
            out += [p] if n == 1 and np.ndim(get(self.nominal, p)) == 0 else [
                f"{p}[{i}]" for i in range(n)]
        return out

    def to_params(self, z, base=None):
        """The parameter pytree at z (base: the pytree the frozen values come from)."""
        base = self.nominal if base is None else base
        k = 0
        for p, tf, b, n in zip(self.paths, self.transforms, self.bounds, self.sizes):
            p0 = jnp.asarray(get(self.nominal, p), dtype=float)
            zi = z[k:k + n].reshape(p0.shape)
            k += n
            if tf == "positive":
                v = p0 * jnp.exp(zi)
            elif tf == "signed":
                v = p0 + self._scale(p) * zi
            else:
                lo, hi = b
                v = lo + (hi - lo) * jax.nn.sigmoid(zi)
            base = put_traced(base, p, v)
        return base

    def to_z(self, params):
        """z of a parameter pytree (the inverse of ``to_params``)."""
        out = []
        for p, tf, b in zip(self.paths, self.transforms, self.bounds):
            v = np.asarray(get(params, p), dtype=float)
            p0 = np.asarray(get(self.nominal, p), dtype=float)
            if tf == "positive":
                if np.any(v <= 0):
                    raise ValueError(f"{p}: a positive parameter, got {v.tolist()}")
                out.append(np.log(v / p0).ravel())
            elif tf == "signed":
                out.append(((v - p0) / self._scale(p)).ravel())
            else:
                lo, hi = b
                if np.any((v <= lo) | (v >= hi)):
                    raise ValueError(f"{p}: expected values inside ({lo}, {hi}), got "
                                     f"{v.tolist()}")
                u = (v - lo) / (hi - lo)
                out.append(np.log(u / (1 - u)).ravel())
        return jnp.asarray(np.concatenate(out))

    def _scale(self, path):
        return np.asarray(self.scales[self.paths.index(path)], dtype=float)

    def values(self, z):
        """``name -> value`` for each entry of z."""
        params = self.to_params(z)
        vals = np.concatenate([np.asarray(get(params, p), dtype=float).ravel()
                               for p in self.paths])
        return dict(zip(self.names(), vals.tolist()))


def space(nominal, groups, transforms=None, bounds=None, scales=None):
    """A ``Space`` over ``groups`` (names in ``GROUPS`` or dotted paths) around the
    ``nominal`` pytree; ``transforms``/``bounds``/``scales``: dicts path -> transform
    (default ``"auto"``) / (lo, hi) / the scale of a ``"signed"`` one (module docstring)."""
    paths = paths_of(groups)
    transforms = transforms or {}
    bounds = bounds or {}
    scales = scales or {}
    for name, given in (("transforms", transforms), ("bounds", bounds), ("scales", scales)):
        if not isinstance(given, dict):
            raise ValueError(f"space: {name}: expected a dict path -> value, got "
                             f"{type(given).__name__}")
        extra = [p for p in given if p not in paths]
        if extra:
            raise ValueError(f"space: {name}: {extra[0]!r} is not one of the fitted paths "
                             f"{list(paths)}")
    tfs, bds, scs, sizes = [], [], [], []
    for p in paths:
        v = np.asarray(get(nominal, p), dtype=float)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{p}: the nominal value must be finite, got {v.tolist()}")
        tf = transforms.get(p, "auto")
        if tf not in TRANSFORMS:
            raise ValueError(f"transform for {p!r}: expected one of {TRANSFORMS}, got {tf!r}")
        if tf == "auto" and p in POSITIVE and not np.all(v > 0):
            raise ValueError(f"{p}: the nominal value must be > 0, got {v.tolist()}: "
                             f"{POSITIVE[p]}")
        if tf == "auto":
            tf = "positive" if np.all(v > 0) else "signed"
        tf = "signed" if tf == "free" else tf
        if tf == "positive" and np.any(v <= 0):
            raise ValueError(f"{p}: the nominal value must be > 0 for a 'positive' "
                             f"transform, got {v.tolist()}; give it 'signed' or 'box'")
        if tf == "box" and p not in bounds:
            raise ValueError(f"{p}: a 'box' transform needs bounds (lo, hi)")
        sc = np.asarray(scales[p], dtype=float) if p in scales else \
            np.where(v != 0, np.abs(v), 1.0)
        if np.any(~(sc > 0)) or not np.all(np.isfinite(sc)):
            raise ValueError(f"{p}: scale: expected positive finite numbers, got "
                             f"{np.asarray(sc).tolist()}")
        tfs.append(tf)
        bds.append(tuple(bounds.get(p, (None, None))))
        scs.append(np.broadcast_to(sc, v.shape).copy())
        sizes.append(int(v.size))
    return Space(paths, tuple(tfs), tuple(bds), nominal, tuple(sizes), tuple(scs))
