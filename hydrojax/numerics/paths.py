"""Dotted paths into parameter pytrees: ``"valve.KQ"`` in a ``Params``,
``"gains.rho"`` or ``"estimate.backhoe.phi[1]"`` in a ``teleop.Setup``. One addressing
scheme for everything that moves a leaf: identification's parameter spaces and the sweeps.
The nodes may be dataclasses (registered as pytrees or not), NamedTuples or dicts with
string keys, so a user's own parameter pytree works as it is.

A trailing ``[i]`` addresses one entry of a per-link array (``valve.KQ[0]``: the stick's).
"""

import dataclasses
import hashlib
import re

import jax
import jax.numpy as jnp
import numpy as np

_INDEX = re.compile(r"^(?P<path>[A-Za-z_][\w.]*?)(\[(?P<i>\d+)\])?$")


def _fields(obj):
    if isinstance(obj, dict):
        return [k for k in obj if isinstance(k, str)]
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj)]
    return list(getattr(obj, "_fields", ()))  # NamedTuple


def _child(obj, name):
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def split(path):
    """``"a.b[2]" -> ("a.b", 2)``; ``"a.b" -> ("a.b", None)``."""
    m = _INDEX.match(path) if isinstance(path, str) else None
    if m is None:
        raise ValueError(f"parameter path {path!r}: expected dotted names with an optional "
                         "[index], e.g. 'valve.KQ' or 'gains.rho' or 'valve.KQ[0]'")
    return m["path"], None if m["i"] is None else int(m["i"])


def get(tree, path):
    """The leaf (or entry) at ``path``; ``ValueError`` naming the missing field."""
    base, i = split(path)
    obj = tree
    for part in base.split("."):
        names = _fields(obj)
        if part not in names:
            raise ValueError(f"parameter path {path!r}: no field {part!r} in "
                             f"{type(obj).__name__} (fields: {', '.join(names) or 'none'})")
        obj = _child(obj, part)
    if i is None:
        return obj
    n = np.size(obj)
    if np.ndim(obj) != 1 or i >= n:
        raise ValueError(f"parameter path {path!r}: index {i} out of range for a leaf of "
                         f"shape {np.shape(obj)}")
    return obj[i]


def _replace(obj, **kw):
    if isinstance(obj, dict):
        return {**obj, **kw}
    return dataclasses.replace(obj, **kw) if dataclasses.is_dataclass(obj) else obj._replace(**kw)


def put(tree, path, value):
    """A copy of ``tree`` with the leaf (or entry) at ``path`` set to ``value`` (validated
    by the dataclasses' constructors when concrete)."""
    get(tree, path)
    base, i = split(path)
    if i is not None:
        value = jnp.asarray(get(tree, base), dtype=float).at[i].set(value)
    head, _, rest = base.partition(".")
    if not rest:
        return _replace(tree, **{head: value})
    return _replace(tree, **{head: put(_child(tree, head), rest, value)})


def put_traced(tree, path, value):
    """``put`` without constructor validation (``value`` may be a tracer, or transiently out
    of range inside an optimiser step): nodes are rebuilt by JAX's unflattening."""
    get(tree, path)
    base, i = split(path)
    if i is not None:
        value = jnp.asarray(get(tree, base), dtype=float).at[i].set(value)
    return _put_unvalidated(tree, base.split("."), value)


def _put_unvalidated(node, parts, value):
    child = _child(node, parts[0])
    new = value if len(parts) == 1 else _put_unvalidated(child, parts[1:], value)
    children, treedef = jax.tree_util.tree_flatten(node, is_leaf=lambda x: x is not node)
    if isinstance(node, dict) or treedef.num_leaves == 1 and children[0] is node:
        return _replace(node, **{parts[0]: new})  # a dict, or a dataclass JAX doesn't know
    children[_fields(node).index(parts[0])] = new
    return jax.tree_util.tree_unflatten(treedef, children)


def fingerprint(tree):
    """sha256 (hex) of a pytree's structure and leaf values: the identity of a parameter
    set compiled into a program as constants."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    h = hashlib.sha256(str(treedef).encode())
    for x in leaves:
        a = np.asarray(x)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()
