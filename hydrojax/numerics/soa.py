"""Structure-of-arrays evaluation: a function's jaxpr re-run one scalar element at a time.

Why. Under ``vmap`` every small state vector of the model (2 strokes, 2 spool positions,
3 links …) becomes a ``(batch, 2)`` array: XLA's CPU backend then emits loops whose
innermost axis has length 2 or 3 — concatenations, slices and index arithmetic in every
fused kernel — and nothing vectorises across the batch. Evaluating the same program with
every array held as a grid of scalars (each scalar a ``(batch,)`` vector under ``vmap``)
leaves only elementwise arithmetic on contiguous batch vectors, fused into kernels that
LLVM vectorises (docs/sweep.md, "Where the time goes").

How. ``evaluate(fn, *args)`` traces ``fn`` to a jaxpr and interprets it with every
value a numpy object array of 0-d JAX values: elementwise primitives are bound once
per element; ``broadcast_in_dim``, ``reshape``, ``slice``, ``split``, ``concatenate``,
``stack``, ``transpose``, ``pad`` … only rearrange the grid (free at trace time); ``reduce_*`` and
``dot_general`` are written out as sums of products; nested ``jit``, ``custom_jvp`` /
``custom_vjp`` calls (their primal function: derivatives of the result follow the
primal's operations, not the custom rule), ``checkpoint`` (kept, around the element
function), ``scan`` without ``xs``/``ys`` (``fori_loop``) and ``while`` are interpreted
recursively with element-tuple carries. ``scan(f, init, xs)`` is ``lax.scan`` with the
body so evaluated and the carry held as a tuple of scalars between iterations.

Results are the same operations on the same values (reductions are summed left to right,
as XLA may not): equal to the array evaluation to rounding (tested to 1e-12).

Containment. The interpreter reads jaxprs, whose primitives and params change between JAX
releases, so it runs only on the releases in ``TESTED`` (elsewhere ``scan`` and
``evaluate`` are ``lax.scan`` and the function itself, with a warning). An equation it has
no rule for (``gather``, ``dynamic_slice``, ``cond``, a scan with ``xs`` …) is bound as the
original primitive on whole arrays (``jax.core.eval_jaxpr``'s way, a ``UserWarning`` once
per primitive): slower, never wrong. ``custom_jvp``/``custom_vjp`` calls keep their rules:
the primal is interpreted element by element inside a ``custom_jvp``/``custom_vjp`` whose
derivative is JAX's derivative of the original call.
"""

import contextlib
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

# Primitives applied element by element (operands broadcast as numpy does).
ELEMENTWISE = frozenset("""
abs acos acosh add add_any and asin asinh atan atan2 atanh cbrt ceil clamp convert_element_type
copy cos cosh digamma div eq erf erf_inv erfc exp exp2 expm1 floor ge gt imag integer_pow
is_finite le lgamma log log1p logistic lt max min mul ne neg nextafter not or pow real
reduce_precision rem round rsqrt select_n sign sin sinh sqrt square sub tan tanh xor
""".split())
TESTED = ((0, 10), (0, 11))  # [low, high) jax (major, minor) whose jaxprs this reads, tested
_WARNED = set()
_FOLD = {"reduce_sum": lax.add, "reduce_max": lax.max, "reduce_min": lax.min,
         "reduce_prod": lax.mul, "reduce_and": lax.bitwise_and, "reduce_or": lax.bitwise_or}


# --- element grids ----------------------------------------------------------------------

def split(tree):
    """The leaves of ``tree`` as one flat tuple of 0-d arrays (row-major per leaf)."""
    out = []
    for leaf in jax.tree_util.tree_leaves(tree):
        a = jnp.asarray(leaf)
        out.extend(a[idx] for idx in np.ndindex(a.shape))
    return tuple(out)


def spec(tree):
    """What ``join`` needs to rebuild ``tree`` from ``split(tree)``."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple((jnp.shape(leaf), jnp.result_type(leaf)) for leaf in leaves)


def join(elems, tree_spec, lead=()):
    """Inverse of ``split``; with ``lead`` every element carries those leading axes (a
    scan's stacked outputs), which stay leading in each rebuilt leaf."""
    treedef, shapes = tree_spec
    leaves, i = [], 0
    for shape, dtype in shapes:
        n = math.prod(shape)
        part = elems[i:i + n]
        i += n
        if not n:
            leaves.append(jnp.zeros(tuple(lead) + tuple(shape), dtype))
        elif not shape:
            leaves.append(jnp.asarray(part[0], dtype))
        else:
            leaves.append(jnp.reshape(jnp.stack(part, axis=-1), tuple(lead) + tuple(shape)))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def _grid(x):
    """A value (array, tracer or numpy constant) as an object array of 0-d elements."""
    if isinstance(x, np.ndarray) and x.dtype == object:
        return x
    shape = np.shape(x)
    g = np.empty(shape, dtype=object)
    if isinstance(x, (np.ndarray, np.generic, int, float, bool)):
        a = np.asarray(x)
        for idx in np.ndindex(shape):
            g[idx] = a[idx]
    else:
        for idx in np.ndindex(shape):
            g[idx] = x[idx]
    return g


def _flat(grids):
    return tuple(e for g in grids for e in g.ravel())


def _unflat(elems, avals):
    out, i = [], 0
    for aval in avals:
        n = math.prod(aval.shape)
        g = np.empty(n, dtype=object)
        for k in range(n):
            g[k] = elems[i + k]
        out.append(g.reshape(aval.shape))
        i += n
    return out


def _cast(elems, avals):
    """Elements as the dtypes of ``avals`` (a scan's carry must keep its types)."""
    flat = [a.dtype for a in avals for _ in range(math.prod(a.shape))]
    return tuple(lax.convert_element_type(e, d) for e, d in zip(elems, flat))


# --- the interpreter ----------------------------------------------------------------------

def _elementwise(prim, grids, params):
    shape = np.broadcast_shapes(*(g.shape for g in grids))  # size-1 axes broadcast too
    grids = [np.broadcast_to(g, shape) for g in grids]
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        out[idx] = prim.bind(*[g[idx] for g in grids], **params)
    return out


def _fold(fn, g, axes):
    axes = tuple(sorted(axes))
    keep = [d for d in range(g.ndim) if d not in axes]
    if not all(g.shape[d] for d in axes):
        raise NotImplementedError("soa: reduction over an empty axis")
    moved = np.transpose(g, keep + list(axes)).reshape([g.shape[d] for d in keep] + [-1])
    out = np.empty(moved.shape[:-1], dtype=object)
    for idx in np.ndindex(out.shape):
        acc = moved[idx][0]
        for e in moved[idx][1:]:
            acc = fn(acc, e)
        out[idx] = acc
    return out


def _dot_general(lhs, rhs, dimension_numbers, **_):
    (lc, rc), (lb, rb) = dimension_numbers
    lf = [d for d in range(lhs.ndim) if d not in lc and d not in lb]
    rf = [d for d in range(rhs.ndim) if d not in rc and d not in rb]
    L = np.transpose(lhs, list(lb) + lf + list(lc))
    R = np.transpose(rhs, list(rb) + rf + list(rc))
    nb, nlf, nrf = len(lb), len(lf), len(rf)
    out_shape = L.shape[:nb] + L.shape[nb:nb + nlf] + R.shape[nb:nb + nrf]
    csize = math.prod(L.shape[nb + nlf:])
    if not csize:
        raise NotImplementedError("soa: dot_general over an empty contraction")
    L = L.reshape(L.shape[:nb + nlf] + (csize,))
    R = R.reshape(R.shape[:nb + nrf] + (csize,))
    out = np.empty(out_shape, dtype=object)
    for idx in np.ndindex(out_shape):
        b, i, j = idx[:nb], idx[nb:nb + nlf], idx[nb + nlf:]
        lv, rv = L[b + i], R[b + j]
        acc = lax.mul(lv[0], rv[0])
        for k in range(1, csize):
            acc = lax.add(acc, lax.mul(lv[k], rv[k]))
        out[idx] = acc
    return out


def _pad(g, pv, padding_config):
    for axis, (lo, hi, interior) in enumerate(padding_config):
        parts = []
        n = g.shape[axis]
        fill_shape = list(g.shape)
        fill_shape[axis] = 1
        fill = np.empty(fill_shape, dtype=object)
        for idx in np.ndindex(*fill_shape):
            fill[idx] = pv
        for i in range(n):
            parts.append(np.take(g, [i], axis=axis))
            if i < n - 1:
                parts.extend([fill] * interior)
        body = np.concatenate(parts, axis=axis) if parts else np.take(g, [], axis=axis)
        body = np.concatenate([fill] * max(lo, 0) + [body] + [fill] * max(hi, 0), axis=axis)
        start = -lo if lo < 0 else 0
        stop = body.shape[axis] + (hi if hi < 0 else 0)
        g = np.take(body, range(start, stop), axis=axis)
    return g


def _structural(name, grids, params):
    g = grids[0] if grids else None
    if name == "broadcast_in_dim":
        shape, dims = params["shape"], params["broadcast_dimensions"]
        expanded = [1] * len(shape)
        for i, d in enumerate(dims):
            expanded[d] = g.shape[i]
        return np.broadcast_to(g.reshape(expanded), shape).copy()
    if name == "reshape":
        return g.reshape(params["new_sizes"])
    if name == "squeeze":
        return np.squeeze(g, axis=tuple(params["dimensions"]))
    if name == "transpose":
        return np.transpose(g, params["permutation"])
    if name == "slice":
        strides = params["strides"] or (1,) * g.ndim
        return g[tuple(slice(a, b, s) for a, b, s in
                       zip(params["start_indices"], params["limit_indices"], strides))]
    if name == "concatenate":
        return np.concatenate(grids, axis=params["dimension"])
    if name == "stack":
        return np.stack(grids, axis=params["axis"])
    if name == "rev":
        return np.flip(g, axis=tuple(params["dimensions"]))
    if name == "pad":
        return _pad(g, grids[1][()], params["padding_config"])
    if name == "iota":
        shape, dim = params["shape"], params["dimension"]
        vals = np.broadcast_to(
            np.arange(shape[dim]).reshape([-1 if i == dim else 1 for i in range(len(shape))]),
            shape).astype(params["dtype"])
        return _grid(vals)
    if name == "dot_general":
        return _dot_general(*grids, **params)
    if name in _FOLD:
        return _fold(_FOLD[name], g, params["axes"])
    if name in ("reshard", "sharding_constraint"):  # placement only; each element a value
        return g  # (jnp.logaddexp's constant under a sweep's device mesh, for one)
    return None


def _call(fn_of_elems, grids, out_avals):
    return _unflat(fn_of_elems(*_flat(grids)), out_avals)


def _sub(closed):
    """A closed jaxpr as a function of flat elements."""
    consts = [_grid(c) for c in closed.consts]

    def fn(*elems):
        ins = _unflat(elems, [v.aval for v in closed.jaxpr.invars])
        return _flat(_eval(closed.jaxpr, consts, ins))

    return fn


def _open(jaxpr):
    return jcore.ClosedJaxpr(jaxpr, ())


def _loop(name, grids, params, out_avals):
    if name == "scan":
        nc, ncarry = params["num_consts"], params["num_carry"]
        if len(grids) != nc + ncarry or len(out_avals) != ncarry:
            return None  # a scan with xs or ys inside: bound on arrays (``_eqn``)
        body = _sub(params["jaxpr"])
        consts = _flat(grids[:nc])
        carry_avals = out_avals

        def step(c, _):
            return _cast(body(*consts, *c), carry_avals), None

        init = _cast(_flat(grids[nc:]), carry_avals)
        out, _ = lax.scan(step, init, None, length=params["length"],
                          reverse=params["reverse"], unroll=params["unroll"])
        return _unflat(out, carry_avals)
    # while
    cn, bn = params["cond_nconsts"], params["body_nconsts"]
    cond, body = _sub(params["cond_jaxpr"]), _sub(params["body_jaxpr"])
    cc, bc = _flat(grids[:cn]), _flat(grids[cn:cn + bn])
    out = lax.while_loop(lambda c: cond(*cc, *c)[0],
                         lambda c: _cast(body(*bc, *c), out_avals),
                         _cast(_flat(grids[cn + bn:]), out_avals))
    return _unflat(out, out_avals)


def _eqn(eqn, grids):
    name, params = eqn.primitive.name, eqn.params
    out_avals = [v.aval for v in eqn.outvars]
    if name in ELEMENTWISE:
        return [_elementwise(eqn.primitive, grids, params)]
    if name == "split":  # several outputs: consecutive pieces along one axis
        edges = np.cumsum((0,) + tuple(params["sizes"]))
        ax = params["axis"]
        return [np.take(grids[0], range(a, b), axis=ax) for a, b in zip(edges[:-1], edges[1:])]
    if name == "unstack":  # several outputs: the slices along one axis
        return list(np.moveaxis(grids[0], params["axis"], 0))
    out = _structural(name, grids, params)
    if out is not None:
        return [out]
    if name in ("jit", "pjit", "closed_call", "core_call"):
        inner = params.get("jaxpr") or params.get("call_jaxpr")
        inner = inner if hasattr(inner, "consts") else _open(inner)
        return _call(_sub(inner), grids, out_avals)
    if name in ("custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr"):
        inner = params.get("call_jaxpr") or params.get("fun_jaxpr")
        inner = inner if hasattr(inner, "consts") else _open(inner)
        return _custom(eqn, _sub(inner), grids, out_avals, name == "custom_jvp_call")
    if name in ("checkpoint", "remat", "remat2"):
        fn = jax.checkpoint(_sub(_open(params["jaxpr"])), prevent_cse=params["prevent_cse"],
                            policy=params.get("policy"))
        return _call(fn, grids, out_avals)
    if name in ("scan", "while"):
        out = _loop(name, grids, params, out_avals)
        if out is not None:
            return out
    if name not in _WARNED:
        _WARNED.add(name)
        warnings.warn(f"soa: primitive {name!r} has no structure-of-arrays rule; it is "
                      "evaluated on whole arrays (correct, slower: add a rule to "
                      "hydrojax/numerics/soa.py)", stacklevel=2)
    return _bound(eqn, grids, out_avals)


def _arrays(grids, avals):
    return [jnp.reshape(jnp.stack(list(g.ravel())), a.shape).astype(a.dtype) if g.size
            else jnp.zeros(a.shape, a.dtype) for g, a in zip(grids, avals)]


def _bind_original(eqn, *arrays):
    params = eqn.primitive.get_bind_params(eqn.params)  # as jax.core.eval_jaxpr binds
    subfuns, params = params if isinstance(params, tuple) else ((), params)  # jax < 0.5
    outs = eqn.primitive.bind(*subfuns, *arrays, **params)
    return list(outs) if eqn.primitive.multiple_results else [outs]


def _bound(eqn, grids, out_avals):
    """The equation as its own primitive on whole arrays, back to element grids."""
    ins = _arrays(grids, [v.aval for v in eqn.invars])
    return [_grid(o) for o in _bind_original(eqn, *ins)]


def _custom(eqn, fn_of_elems, grids, out_avals, jvp):
    """A custom-derivative call: the primal element by element, the derivative JAX's
    derivative of the original call on arrays (so the custom rule is the one applied)."""
    in_avals = [v.aval for v in eqn.invars]

    def primal(*arrays):
        elems = _flat([_grid(a) for a in arrays])
        return tuple(_arrays(_unflat(fn_of_elems(*elems), out_avals), out_avals))

    def original(*arrays):
        return tuple(_bind_original(eqn, *arrays))

    if jvp:
        f = jax.custom_jvp(primal)
        f.defjvp(lambda prim, tan: jax.jvp(original, prim, tan))
    else:
        f = jax.custom_vjp(primal)
        f.defvjp(lambda *a: (primal(*a), a), lambda a, ct: jax.vjp(original, *a)[1](ct))
    return [_grid(o) for o in f(*_arrays(grids, in_avals))]


def _source(eqn):
    """Bind under the original equation's source location, so compiled HLO metadata and
    profiles (experiments/perf/profile_batch.py) name the model's lines, not this module's."""
    try:
        from jax._src import source_info_util  # private; without it only metadata suffers
        return source_info_util.user_context(eqn.source_info.traceback,
                                             name_stack=eqn.source_info.name_stack)
    except (ImportError, AttributeError):
        return contextlib.nullcontext()


def _eval(jaxpr, consts, args):
    env = {}

    def read(v):
        return _grid(v.val) if isinstance(v, jcore.Literal) else env[v]

    for v, g in zip(jaxpr.constvars, consts):
        env[v] = g
    for v, g in zip(jaxpr.invars, args):
        env[v] = g
    for eqn in jaxpr.eqns:
        with _source(eqn):
            outs = _eqn(eqn, [read(v) for v in eqn.invars])
        for v, g in zip(eqn.outvars, outs):
            if not isinstance(v, jcore.DropVar):
                env[v] = g
    return [read(v) for v in jaxpr.outvars]


# --- public entry points --------------------------------------------------------------------

def supported():
    """Whether this JAX release is one the interpreter was tested on (``TESTED``)."""
    try:
        v = tuple(int(p) for p in jax.__version__.split(".")[:2])
    except ValueError:
        return False
    return TESTED[0] <= v < TESTED[1]


def _unsupported(where):
    if where not in _WARNED:
        _WARNED.add(where)
        warnings.warn(f"soa.{where}: jax {jax.__version__} is outside the tested range "
                      f"{TESTED}; using the array layout", stacklevel=3)


def evaluate(fn, *args):
    """``fn(*args)`` computed element by element (module docstring); same pytree out."""
    if not supported():
        _unsupported("evaluate")
        return fn(*args)
    closed, shape = jax.make_jaxpr(fn, return_shape=True)(*args)
    outs = _eval(closed.jaxpr, [_grid(c) for c in closed.consts],
                 [_grid(x) for x in jax.tree_util.tree_leaves(args)])
    return join(_flat(outs), spec(shape))


def scan(f, init, xs, length=None):
    """``lax.scan(f, init, xs)`` with ``f`` evaluated element by element and the carry held
    between iterations as a tuple of scalars (the structure-of-arrays layout)."""
    if not supported():
        _unsupported("scan")
        return lax.scan(f, init, xs, length=length)
    x0 = jax.tree_util.tree_map(lambda a: a[0], xs)
    closed, (c_shape, y_shape) = jax.make_jaxpr(f, return_shape=True)(init, x0)
    consts = [_grid(c) for c in closed.consts]
    c_avals = jax.tree_util.tree_leaves(c_shape)
    n_carry = sum(math.prod(a.shape) for a in c_avals)
    in_avals = [v.aval for v in closed.jaxpr.invars]

    def body(c, x):
        out = _flat(_eval(closed.jaxpr, consts, _unflat(c + split(x), in_avals)))
        return _cast(out[:n_carry], c_avals), out[n_carry:]

    c, ys = lax.scan(body, _cast(split(init), c_avals), xs, length=length)
    n = length if length is not None else jax.tree_util.tree_leaves(xs)[0].shape[0]
    return join(c, spec(c_shape)), join(ys, spec(y_shape), lead=(n,))
