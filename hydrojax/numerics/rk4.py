"""The classical RK4 scheme and its sample loop: ``advance`` integrates one sample of a
zero-order-held input with sub-steps, ``sample_loop`` scans it over the samples. The
layer below ``integrate`` (which adds checks, the discrete adjoint and the ``Trajectory``)
and ``adjoint`` (which differentiates these steps stage by stage)."""

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree


def floating(x):
    """Whether a leaf is floating point (what is differentiated and tied)."""
    return jnp.issubdtype(jnp.result_type(x), jnp.floating)


def tie(init, *refs):
    """``init`` with the same values, made to depend on the floating leaves of ``refs``.

    A loop carry that starts independent of the parameters but is updated from them is
    traced twice by each of JAX's scan rules — ``vmap`` (is the carry batched?), ``jvp``
    (does it have a tangent?), partial evaluation (is it known?) — once to find out, once
    more with the answer; nested loops multiply the passes. Tied to the parameters it
    will depend on, the first pass is the last (``docs/performance.md``, "The tied
    initial state"). Each floating leaf gains ``+ z``, where ``z = where(False, sum(refs), -0.0)``:
    ``x + (-0.0)`` is ``x`` bit for bit (NaN, inf and -0.0 included), ``z`` is batched
    whenever a ref is, and its derivative is exactly zero whatever the refs hold. For a
    simulation's initial carry, evaluated once, not for a hot loop's carry."""
    leaves = [x for x in jax.tree_util.tree_leaves(refs) if floating(x)]
    if not leaves:
        return init
    z = jnp.where(False, sum(jnp.sum(x) for x in leaves), -0.0)
    return jax.tree_util.tree_map(lambda x: x + z.astype(x.dtype) if floating(x) else x, init)


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


# classical RK4's tableau: z_{i+1} = y + RK4_A[i] h k_i at t + RK4_A[i] h, and
# y' = y + h sum_i RK4_B[i] k_i (rk4_stages; adjoint.py differentiates it stage by stage)
RK4_A = (0.5, 0.5, 1.0)
RK4_B = (1 / 6, 1 / 3, 1 / 3, 1 / 6)


def rk4_stages(field, t, y, u, args, h):
    """``rk4_step``'s inlined stages: the next state and the four points ``(t_i, z_i)`` at
    which the field was evaluated, ``k_i = field(t_i, z_i)``. With ``z_1 = y``,
    ``z_2 = y + h/2 k_1``, ``z_3 = y + h/2 k_2``, ``z_4 = y + h k_3`` and
    ``y' = y + h/6 (k_1 + 2 k_2 + 2 k_3 + k_4)`` (``RK4_A``, ``RK4_B``)."""
    z, k, ts = [y], [field(t, y, u, args)], [t]
    for a in RK4_A:
        ts.append(t + a * h)
        z.append(_axpy(a * h, k[-1], y))
        k.append(field(ts[-1], z[-1], u, args))
    y1 = jax.tree_util.tree_map(
        lambda yi, a, b, c, d: yi + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d), y, *k)
    return y1, tuple(zip(ts, z))


def rk4_step(field, t, y, u, args, h, stage_loop=False):
    """One classical Runge-Kutta step of size h.

    ``stage_loop=True`` runs the four stages as a loop over one evaluation of ``field``
    (``lax.fori_loop``; the tableau's coefficients picked from the stage index with
    ``where``, so that ``soa.evaluate`` runs it too) instead of four inlined copies, with
    the same operations in the same order (equal to rounding, 1e-14 in the tests). The
    compiled step is then a quarter of the code, which pays for the large closed-loop
    field run one trajectory at a time; small fields, batched structure-of-arrays runs and
    reverse mode run the inlined stages (``docs/performance.md``, "The stage loop and the
    packed state")."""
    if not stage_loop:
        return rk4_stages(field, t, y, u, args, h)[0]

    def stage(i, carry):
        yi, acc = carry
        node = jnp.where(i == 0, 0.0, jnp.where(i == 3, h, 0.5 * h))  # 0, h/2, h/2, h
        k = field(t + node, yi, u, args)
        w = jnp.where((i == 0) | (i == 3), 1.0, 2.0)  # ((k1 + 2 k2) + 2 k3) + k4, 0 + k1 = k1
        return _axpy(jnp.where(i == 2, h, 0.5 * h), k, y), _axpy(w, k, acc)

    zero = jax.tree_util.tree_map(jnp.zeros_like, y)
    _, acc = jax.lax.fori_loop(0, 4, stage, (y, zero))
    return jax.tree_util.tree_map(lambda yi, s: yi + (h / 6.0) * s, y, acc)


def advance(field, t, y, u, args, dt, substeps, checkpoint=False, stage_loop=False):
    """Integrate one sample of length dt with ``substeps`` RK4 steps, u held
    (``checkpoint``: each RK4 step under ``jax.checkpoint``, module docstring;
    ``stage_loop``: as ``rk4_step``)."""
    h = dt / substeps

    def sub(i, yi):
        return rk4_step(field, t + i * h, yi, u, args, h, stage_loop)

    return jax.lax.fori_loop(0, substeps, jax.checkpoint(sub) if checkpoint else sub, y)


class Packing:
    """A state pytree as ``(v, rest)``: ``v`` one vector of the leaves the field reads,
    ``rest`` the ``unread`` leaves as they are (ones that only accumulate, such as an
    energy ledger: carried apart, XLA drops them from a loop whose caller does not use
    them). ``Packing.fits(y0, unread)``: whether the read leaves share one floating dtype
    (``ravel_pytree`` would otherwise cast)."""

    def __init__(self, y0, unread=None):
        leaves, self.treedef = jax.tree_util.tree_flatten(y0)
        self.unread = ([False] * len(leaves) if unread is None
                       else [bool(b) for b in jax.tree_util.tree_leaves(unread)])
        self._unravel = ravel_pytree(self._split(leaves)[0])[1]

    @staticmethod
    def fits(y0, unread=None):
        leaves = jax.tree_util.tree_leaves(y0)
        mask = [False] * len(leaves) if unread is None else jax.tree_util.tree_leaves(unread)
        read = [x for x, u in zip(leaves, mask) if not u]
        return (len(mask) == len(leaves) and bool(read) and all(floating(x) for x in read)
                and len({jnp.result_type(x) for x in read}) == 1)

    def _split(self, leaves):
        return ([x for x, u in zip(leaves, self.unread) if not u],
                [x for x, u in zip(leaves, self.unread) if u])

    def pack(self, y):
        read, rest = self._split(jax.tree_util.tree_leaves(y))
        return ravel_pytree(read)[0], rest

    def unpack(self, packed):
        v, rest = packed
        read, rest = iter(self._unravel(v)), iter(rest)
        return jax.tree_util.tree_unflatten(
            self.treedef, [next(rest) if u else next(read) for u in self.unread])


def sample_loop(field, y0, args, inputs, n, dt, substeps, t0, ck_sub=False, ck_sample=False,
                control=None, c0=None, stage_loop=False, scan=jax.lax.scan, flat=False,
                unread=None, control_log=None):
    """The states after each of the n samples (leading axis n): the one sample loop behind
    ``integrate.simulate`` and ``teleop.simulate``.

    Sample k starts at ``t = t0 + k dt`` and holds ``u`` over ``substeps`` RK4 steps: ``u``
    is ``inputs[k]`` or, given ``control``, a sampled-data controller's output
    ``control(k, t, y, inputs[k], c, args) -> (u, c')`` computed from the state at the
    sample instant (``c``: the controller's own state, starting at ``c0``);
    ``control_log(c) -> pytree``, if given, is logged after each sample's control, and the
    result is then ``(states, logs)``, both with leading axis n.
    ``ck_sub``/``ck_sample``: checkpoint each RK4 step / each sample; ``stage_loop``: as
    ``rk4_step``; ``scan``: ``lax.scan`` or a drop-in (``soa.scan``).

    ``flat=True`` (where ``Packing.fits(y0, unread)``) carries the state through the loops
    as one vector of the leaves the field reads, and the ``unread`` leaves (a pytree of
    bools shaped like the state; those that only accumulate) apart (``Packing``); the field
    and the controller still see the pytree. Each RK4 combination is then one kernel, not
    one per leaf, and the loops copy one buffer (``docs/performance.md``, "The stage loop
    and the packed state"). The arithmetic is the same, element by element."""
    packing = Packing(y0, unread) if flat and Packing.fits(y0, unread) else None
    if packing is not None:
        y0 = packing.pack(y0)
        field, control = _packed(field, control, packing)

    def sample(carry, k_u):
        y, c = carry
        k, u = k_u
        t = t0 + k.astype(float) * dt  # float, explicitly: the tests run strict promotion
        if control is not None:
            u, c = control(k, t, y, u, c, args)
        return advance(field, t, y, u, args, dt, substeps, ck_sub, stage_loop), c

    if ck_sample:
        sample = jax.checkpoint(sample)

    def body(carry, k_u):
        carry = sample(carry, k_u)
        if control_log is None:
            return carry, carry[0]
        return carry, (carry[0], control_log(carry[1]))

    _, ys = scan(body, tie((y0, c0), args, inputs), (jnp.arange(n), inputs))
    logs = None
    if control_log is not None:
        ys, logs = ys
    ys = ys if packing is None else jax.vmap(packing.unpack)(ys)
    return ys if control_log is None else (ys, logs)


def _packed(field, control, packing):
    """``field`` and ``control`` taking the state packed (``Packing``)."""
    def field_p(t, y, u, args):
        return packing.pack(field(t, packing.unpack(y), u, args))

    if control is None:
        return field_p, None
    return field_p, lambda k, t, y, u, c, args: control(k, t, packing.unpack(y), u, c, args)
