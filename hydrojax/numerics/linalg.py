"""Closed-form small linear algebra. The teleoperator's matrices are 2x2 (two teleoperated
links); closed forms avoid a LAPACK call per use inside the scan body, which dominates the
cost of nested forward-mode derivatives on CPU, and the compilation of one per use.
``inv`` has closed forms up to 3x3 and takes an array namespace (``xp=numpy`` for concrete
design algebra that should compile nothing); ``solve``/``inv`` fall back to
``xp.linalg`` for other sizes."""

import jax.numpy as jnp


def det2(A):
    return A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]


def inv(A, xp=jnp):
    """Inverse of (a stack of) square matrices: closed forms for 1x1, 2x2 and 3x3."""
    A = xp.asarray(A)
    p = A.shape[-1]
    if A.shape[-2] != p or p > 3:
        return xp.linalg.inv(A)
    if p == 1:
        return 1.0 / A
    if p == 2:
        adj = xp.stack([xp.stack([A[..., 1, 1], -A[..., 0, 1]], -1),
                        xp.stack([-A[..., 1, 0], A[..., 0, 0]], -1)], -2)
        return adj / det2(A)[..., None, None]
    r0, r1, r2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
    c = xp.stack([xp.cross(r1, r2), xp.cross(r2, r0), xp.cross(r0, r1)], -1)
    return c / xp.sum(r0 * c[..., :, 0], axis=-1)[..., None, None]


def solve_entries(A, b):
    """Cramer's rule for a 2x2 system given as nested tuples of scalars ``A[k][j]``, ``b[k]``."""
    (a00, a01), (a10, a11) = A
    d = a00 * a11 - a01 * a10
    return jnp.stack([a11 * b[0] - a01 * b[1], a00 * b[1] - a10 * b[0]]) / d


def solve(A, b):
    if A.shape[-2:] != (2, 2) or b.ndim != 1:
        return jnp.linalg.solve(A, b)
    return solve_entries(((A[0, 0], A[0, 1]), (A[1, 0], A[1, 1])), (b[0], b[1]))


# Products of the teleoperator's small matrices, unrolled over the (2- or 3-long) contracted
# axis: only slices, multiplies and adds, which XLA fuses with their neighbours — no
# dot_general (XLA's CPU backend runs a vmapped batch of 2x2 dots matrix by matrix) and
# no reduce (each one ends a fusion). docs/sweep.md measures what that buys.


def _contract(terms, empty):
    if not terms:
        return empty()
    out = terms[0]
    for t_ in terms[1:]:
        out = out + t_
    return out


def T(A):
    """Transpose of the last two axes."""
    return jnp.swapaxes(A, -1, -2)


def mm(A, B):
    """``A @ B``."""
    return _contract([A[..., :, k, None] * B[..., None, k, :] for k in range(A.shape[-1])],
                     lambda: jnp.zeros(A.shape[:-1] + B.shape[-1:]))


def mv(A, x):
    """``A @ x``."""
    return _contract([A[..., :, k] * x[..., None, k] for k in range(A.shape[-1])],
                     lambda: jnp.zeros(A.shape[:-1]))


def vm(x, A):
    """``x @ A``."""
    return _contract([x[..., k, None] * A[..., k, :] for k in range(A.shape[-2])],
                     lambda: jnp.zeros(A.shape[:-2] + A.shape[-1:]))


def dot(x, y):
    """``x @ y`` of vectors."""
    return _contract([x[..., k] * y[..., k] for k in range(x.shape[-1])],
                     lambda: jnp.zeros(x.shape[:-1]))


def quad(x, A, y):
    """``x @ A @ y``."""
    return dot(x, mv(A, y))
