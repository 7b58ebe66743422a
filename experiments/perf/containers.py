"""The container idioms side by side in one process (docs/modules.md, "Containers and
updates"): flatten, unflatten and one-field update of a Params-sized tree.

``python -m experiments.perf.containers``"""
import dataclasses
import timeit
import typing

import equinox as eqx
import jax
import numpy as np

import hydrojax as hj
from hydrojax.plant.params import pytree_dataclass

N = 12  # fields per node, like ValveParams
names = [f"f{i}" for i in range(N)]
NT = typing.NamedTuple("NT", [(n, typing.Any) for n in names])
def mk_dc():
    ns = {"__annotations__": {n: typing.Any for n in names}}
    return pytree_dataclass(type("DC", (), ns))
DC = mk_dc()
EQ = type("EQ", (eqx.Module,), {"__annotations__": {n: typing.Any for n in names}})
vals = [np.float64(i) for i in range(N)]
def tree(cls):  # 6 nodes of 12 leaves under one root of the same kind (~Params)
    kids = [cls(*vals) for _ in range(6)] + [np.float64(0.0)] * (N - 6)
    return cls(*kids)


def main():
    hj.configure()
    res = {}
    for name, cls in (("NamedTuple", NT), ("pytree_dataclass", DC), ("eqx.Module", EQ)):
        t = tree(cls)
        leaves, td = jax.tree_util.tree_flatten(t)
        fl = min(timeit.repeat(lambda t=t: jax.tree_util.tree_flatten(t), number=2000, repeat=5))
        un = min(timeit.repeat(lambda td=td, leaves=leaves: jax.tree_util.tree_unflatten(
            td, leaves), number=2000, repeat=5))
        fl, un = fl / 2000, un / 2000
        up = {"NamedTuple": lambda t=t: t._replace(f0=1.0),
              "pytree_dataclass": lambda t=t: dataclasses.replace(t, f0=1.0),
              "eqx.Module": lambda t=t: eqx.tree_at(lambda x: x.f0, t, 1.0)}[name]
        upd = min(timeit.repeat(up, number=2000, repeat=5)) / 2000
        res[name] = (fl * 1e6, un * 1e6, upd * 1e6)
    print("| container | flatten (µs) | unflatten (µs) | one-field update (µs) |")
    print("| --- | --- | --- | --- |")
    for k, (a, b, c) in res.items():
        print(f"| {k} | {a:.1f} | {b:.1f} | {c:.1f} |")


if __name__ == "__main__":
    main()
