"""Benchmark: the sampled loop's state carried as a pytree of leaves against packed
(``rk4.sample_loop(flat=True)``: one vector of the read leaves, the unread ledger apart),
and against everything in one vector, ledger included; diffrax's loop beside them.

One trajectory of the kinematic controller's 1 kHz sampled law, ``substeps`` RK4
sub-steps, the array layout's stage loop, the setup as constants (``forward_sampled``'s
program), for three outputs: every state (what ``teleop.simulate`` returns), the strokes
only, and the strokes and the ledger (what a loss reads). Each program is compiled once,
then all run in ``rounds`` alternating rounds. Prints a table (stderr) and one JSON object
(stdout), written to ``experiments/out/bench_packed.json``. Quote the ratios.
Run: ``python -m experiments.perf.bench_packed [seconds] [rounds] [substeps]``.
"""

import json
import sys

import jax
import numpy as np

from experiments._common import alternating, write_json
from hydrojax import teleop
from hydrojax.numerics import compiler, integrate, rk4

OUTPUTS = {"all": lambda y: y, "x": lambda y: y.slave.x,
           "x_ledger": lambda y: (y.slave.x, y.ledger)}
CARRY = {"pytree": {"flat": False}, "packed": {"flat": True, "unread": teleop.UNREAD},
         "one_vector": {"flat": True}}


def main(seconds=3.0, rounds=7, substeps=3):
    jax.config.update("jax_enable_x64", True)
    from experiments.bench_sampled import _diffrax_loop

    ctrl = teleop.Controller(kind="kinematic", passivation=None)
    setup = teleop.make_setup(ctrl)
    n = round(seconds / integrate.SAMPLE_DT)
    law = teleop.sampled_control(ctrl)
    X0 = teleop.initial_state(setup)

    def plant(t, X, u, s):
        return teleop.field(t, X, u, (ctrl, s))

    def program(out, carry):
        f = compiler.jit(lambda: OUTPUTS[out](rk4.sample_loop(
            plant, X0, setup, None, n, integrate.SAMPLE_DT, substeps, 0.0, control=law,
            stage_loop=True, **CARRY[carry])))
        return lambda: f()

    progs = {f"{o}/{c}": program(o, c) for o in OUTPUTS for c in CARRY}
    dfx = compiler.jit(_diffrax_loop(ctrl, seconds, substeps))
    progs["all/diffrax"] = lambda: dfx(setup)
    ends = {k: np.asarray(jax.tree_util.tree_leaves(f())[0][min(n, 200) - 1])
            for k, f in progs.items() if k.startswith("all/") and k != "all/diffrax"}
    times = alternating(progs, rounds=rounds)
    best = {k: min(v) for k, v in times.items()}
    ratios = {o: {c: best[f"{o}/{c}"] / best[f"{o}/pytree"] for c in CARRY} for o in OUTPUTS}
    out = {"seconds": seconds, "rounds": rounds, "substeps": substeps,
           "program": "kinematic sampled law, array layout (stage loop), setup as constants",
           "rounds_s": times, "best_s": best, "over_pytree": ratios,
           "packed_over_diffrax": best["all/packed"] / best["all/diffrax"],
           "pytree_over_diffrax": best["all/pytree"] / best["all/diffrax"],
           "same_first_leaf_at_sample_200": bool(all(
               np.allclose(e, ends["all/pytree"], rtol=1e-12, atol=0) for e in ends.values()))}
    print(f"{'output/carry':<22}{'best s':>8}{'/pytree':>9}   rounds", file=sys.stderr)
    for k, v in times.items():
        o, c = k.split("/")
        r = f"{ratios[o][c]:9.3f}" if c in CARRY else " " * 9
        print(f"{k:<22}{best[k]:8.3f}{r}   " + " ".join(f"{x:.3f}" for x in v),
              file=sys.stderr)
    print(f"hydrojax / diffrax, every state: pytree {out['pytree_over_diffrax']:.3f}, "
          f"packed {out['packed_over_diffrax']:.3f}", file=sys.stderr)
    write_json("bench_packed", out)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    a = [float(x) for x in sys.argv[1:]]
    main(a[0] if a else 3.0, int(a[1]) if len(a) > 1 else 7, int(a[2]) if len(a) > 2 else 3)
