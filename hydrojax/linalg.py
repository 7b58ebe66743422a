"""Closed-form 2x2 linear algebra. The teleoperator's matrices are 2x2 (two teleoperated
links); closed forms avoid a LAPACK call per use inside the scan body, which dominates the
cost of nested forward-mode derivatives on CPU. ``solve``/``inv`` fall back to
``jnp.linalg`` for other sizes."""

import jax.numpy as jnp


def det2(A):
    return A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]


def inv(A):
    if A.shape[-2:] != (2, 2):
        return jnp.linalg.inv(A)
    d = det2(A)
    adj = jnp.stack([jnp.stack([A[..., 1, 1], -A[..., 0, 1]], -1),
                     jnp.stack([-A[..., 1, 0], A[..., 0, 0]], -1)], -2)
    return adj / d[..., None, None]


def solve(A, b):
    if A.shape[-2:] != (2, 2) or b.ndim != 1:
        return jnp.linalg.solve(A, b)
    d = det2(A)
    return jnp.stack([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / d
