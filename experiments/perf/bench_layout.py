"""Benchmark: the batch layout on a toy RK4 loop (2-vectors, as the model's states are).

Three versions of one field, side by side in one process, at batch 1 and 256: the array
code under ``vmap`` (state ``(batch, 2, 2)``), the same array code run through
``soa.scan`` (every element a ``(batch,)`` vector), and the field written by hand on
scalars. Shows what the structure-of-arrays layout buys when nothing else costs
(docs/sweep.md, "Where the time goes"). Prints a table (stderr) and JSON (stdout).
Run: ``python -m experiments.perf.bench_layout``.
"""

import json
import sys

import jax
import jax.numpy as jnp

from experiments._common import best_of
from hydrojax.numerics import integrate, soa

H, STEPS = 1e-3, 4


def field(y, p):
    x, v = y[0], y[1]
    a = (-p[0] * jnp.stack([x[0] + 0.1 * x[1] ** 2, x[1] - 0.1 * x[0] * x[1]]) - p[1] * v
         + 0.01 * jnp.stack([x[1] * v[0], x[0] * v[1]]))
    return jnp.stack([v, a / (1.0 + x**2)])


def field_scalars(y, p):
    x0, x1, v0, v1 = y
    a0 = -p[0] * (x0 + 0.1 * x1 * x1) - p[1] * v0 + 0.01 * x1 * v0
    a1 = -p[0] * (x1 - 0.1 * x0 * x1) - p[1] * v1 + 0.01 * x0 * v1
    return (v0, v1, a0 / (1.0 + x0 * x0), a1 / (1.0 + x1 * x1))


def _rk4(f, y, p):
    for _ in range(STEPS):
        y = integrate.rk4_step(lambda t, y, u, p: f(y, p), 0.0, y, None, p, H)
    return y


def run(version, n):
    def fn(p):
        def body(y, _):
            f = field_scalars if version == "scalars" else field
            return _rk4(f, y, p), None

        y0 = (jnp.asarray(0.3),) * 4 if version == "scalars" else jnp.full((2, 2), 0.3)
        scan = soa.scan if version == "soa" else jax.lax.scan
        return scan(body, y0, jnp.arange(n))[0]

    return fn


def main(n=4000, batch=256):
    p1 = jnp.array([1.0, 0.1])
    pb = jnp.stack([jnp.linspace(0.5, 2.0, batch), jnp.full(batch, 0.1)], axis=1)
    rows = []
    for version in ("array", "soa", "scalars"):
        fn = run(version, n)
        t1 = best_of(jax.jit(fn), p1, repeat=5)
        tb = best_of(jax.jit(jax.vmap(fn)), pb, repeat=5) / batch
        rows.append({"version": version, "single_s": t1, "s_per_trajectory": tb,
                     "speedup": t1 / tb})
    base = rows[0]["single_s"]
    for r in rows:
        r["speedup_over_array_single"] = base / r["s_per_trajectory"]
    print(f"{'version':>8}{'single ms':>11}{'batch ms/traj':>15}{'ratio':>7}{'vs array 1':>12}",
          file=sys.stderr)
    for r in rows:
        print(f"{r['version']:>8}{1e3 * r['single_s']:>11.2f}{1e3 * r['s_per_trajectory']:>15.3f}"
              f"{r['speedup']:>7.1f}{r['speedup_over_array_single']:>12.1f}", file=sys.stderr)
    out = {"batch": batch, "samples": n, "rows": rows}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
