"""Batched sweeps over ρ, gains, plant parameters and model mismatch (``hydrojax sweep``).

A sweep is a ``Design`` — named axes and an (n, d) array of points, on a grid or a
Latin-hypercube random design — evaluated by one jitted, vmapped closed-loop simulation
per chunk of points. Each point yields one row of a tidy table: its design values, the
coordination-error statistics, the locked-system force range and the peak pressures
(``teleop.metrics``), and the passivity verdict and margin of [passivity]
(``passivity.verify``: the run at the base step and at step/refine, ``verdict.assess``).

Axes are dotted paths into ``teleop.Setup`` (``hydrojax.numerics.paths``): ``gains.rho``,
``gains.KE[1]``, ``params.valve.KQ``, ``estimate.backhoe.phi`` …; a bare gain name
(``rho``, ``alpha``, ``BE``, ``Lambda0``) means ``gains.<name>``; ``mismatch.<factor>``
(``inertia``, ``friction``, ``volume``, ``flow``) makes the controller's estimate
``teleop.mismatched_estimate(params, <factor>=value)`` of the (possibly swept) plant,
the other factors exact. A value set on a per-link leaf without ``[i]`` sets every link.

Batch layout. The simulation is vmapped over points inside one jit, so every operation of
the loop body acts on a whole chunk at once (``docs/sweep.md`` measures what that buys).

Scale-out. ``devices`` (default: all of ``jax.devices()``) form a 1-D mesh ``("batch",)``;
each chunk is a global array sharded over it (``NamedSharding``), the points are
independent, so the partitioned program needs no communication. JAX's CPU backend has one
device unless asked before it starts; ``hydrojax.numerics.runtime.cpu_devices_per_core()``
right after ``import jax`` asks for one per core, as ``hydrojax sweep`` does. Under
``jax.distributed.initialize`` the mesh spans every process's devices, each process feeds
its own shards, and the rows are gathered to every process; process 0 writes the files.

Chunks and resume. With ``out``, each chunk's rows are written (atomically) to
``out/chunks/<k>.json`` as soon as they are computed, next to ``out/spec.json`` that
identifies the sweep; a rerun with the same spec loads the finished chunks and computes the
rest, a different spec in the same folder is refused. The final table is ``sweep.csv`` and
``sweep.json``.
"""

import dataclasses
import hashlib
import itertools
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from hydrojax import teleop
from hydrojax.controllers import bondgraph
from hydrojax.io import atomic
from hydrojax.numerics import compiler, integrate, paths, solvers
from hydrojax.passivity import cascade as pcascade
from hydrojax.passivity import verify

MISMATCH = ("inertia", "friction", "volume", "flow")


def initialize_distributed(coordinator, num_processes, process_id):
    """``jax.distributed.initialize`` for a sweep over several processes or hosts (CPU
    processes gather their rows over gloo); call it before anything else touches JAX."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU only; GPUs: NCCL
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)


def canonical(name):
    """The full path of an axis name (``"rho"`` -> ``"gains.rho"``)."""
    head = paths.split(name)[0].split(".")[0]
    if head in ("gains", "params", "estimate", "scenario", "mismatch"):
        if head == "mismatch" and name.partition(".")[2] not in MISMATCH:
            raise ValueError(f"sweep axis {name!r}: expected mismatch.<factor> with factor "
                             f"one of {MISMATCH}")
        return name
    return "gains." + name


@dataclasses.dataclass(frozen=True)
class Design:
    """Points of a sweep: ``names`` (axis paths) and ``values`` (n, len(names))."""

    names: tuple
    values: np.ndarray

    def __post_init__(self):
        v = np.asarray(self.values, dtype=float)
        if v.ndim != 2 or v.shape[1] != len(self.names) or v.shape[0] == 0:
            raise ValueError(f"Design.values: expected shape (n >= 1, {len(self.names)}), "
                             f"got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("Design.values: NaN or inf in the design points")
        names = tuple(canonical(n) for n in self.names)
        if len(set(names)) != len(names):
            raise ValueError(f"Design.names: duplicate axes in {self.names} ({names})")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "values", v)

    def __len__(self):
        return self.values.shape[0]

    def point(self, i):
        return dict(zip(self.names, self.values[i].tolist()))


def grid(axes):
    """The Cartesian product of ``axes`` (name -> values); the first axis varies slowest."""
    if not axes:
        raise ValueError("grid: axes: expected at least one axis")
    names = tuple(axes)
    vals = [np.atleast_1d(np.asarray(v, dtype=float)) for v in axes.values()]
    return Design(names, np.array(list(itertools.product(*vals)), dtype=float))


def random(n, ranges, seed=0, log=()):
    """A Latin-hypercube design of ``n`` points over ``ranges`` (name -> (lo, hi)); axes
    in ``log`` are sampled uniformly in log space."""
    from scipy.stats import qmc

    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"random: n: expected a positive integer, got {n!r}")
    names = tuple(ranges)
    lo = np.array([float(ranges[k][0]) for k in names])
    hi = np.array([float(ranges[k][1]) for k in names])
    log = {canonical(k) for k in log}
    unknown = log - {canonical(k) for k in names}
    if unknown:
        raise ValueError(f"random: log: {sorted(unknown)} are not axes of the ranges")
    for k, a, b in zip(names, lo, hi):
        if not a < b:
            raise ValueError(f"random: ranges[{k!r}]: expected lo < hi, got ({a}, {b})")
        if canonical(k) in log and a <= 0:
            raise ValueError(f"random: ranges[{k!r}]: a log axis needs lo > 0, got {a}")
    u = qmc.LatinHypercube(d=len(names), seed=seed).random(n)
    islog = np.array([canonical(k) in log for k in names])
    v = np.where(islog, np.exp(np.log(np.where(islog, lo, 1.0))
                               + u * np.log(np.where(islog, hi / lo, np.e))),
                 lo + u * (hi - lo))
    return Design(names, v)


def parse_axis(text):
    """``"rho=6:18:5"`` (linspace START:STOP:N) or ``"KE[0]=1e4,2e4"`` (a list)."""
    name, eq, spec = text.partition("=")
    if not eq or not spec:
        raise ValueError(f"sweep axis {text!r}: expected NAME=START:STOP:N or NAME=V1,V2,…")
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            vals = np.linspace(float(a), float(b), int(n))
            if int(n) < 1:
                raise ValueError
        else:
            vals = np.array([float(v) for v in spec.split(",")])
    except ValueError:
        raise ValueError(f"sweep axis {text!r}: expected NAME=START:STOP:N (N >= 1) or "
                         "NAME=V1,V2,… with numbers") from None
    return name.strip(), vals


def check(setup, design):
    """Every axis addresses a leaf of ``setup`` and its extreme values are accepted by the
    leaf's dataclass (``ValueError`` naming the axis and the field)."""
    setup = _placed_where_swept(setup, design.names)
    for k, name in enumerate(design.names):
        lo, hi = design.values[:, k].min(), design.values[:, k].max()
        if name.startswith("mismatch."):
            if lo <= 0:
                raise ValueError(f"sweep axis {name!r}: expected factors > 0, got {lo}")
            continue
        base, i = paths.split(name)
        old = np.asarray(paths.get(setup, base), dtype=float)
        for v in (lo, hi):
            try:
                paths.put(setup, name, v if i is not None else np.full(old.shape, v))
            except ValueError as e:
                raise ValueError(f"sweep axis {name!r} = {v}: {e}") from None
    if any(n.startswith("mismatch.") for n in design.names) and any(
            n.startswith("estimate.") for n in design.names):
        raise ValueError("sweep: mismatch.* and estimate.* axes both set the controller's "
                         "estimate; use one or the other")


def _placed_where_swept(setup, names):
    """An axis on ``gains.KE`` or ``gains.BE`` moves values that are otherwise placed from
    the plant: the base setup's placed values are written in first (the other entries of
    the moved gain keep them for every point)."""
    g = setup.gains
    if isinstance(g, bondgraph.BondgraphGains) and (g.KE is None or g.BE is None) and any(
            paths.split(n)[0] in ("gains.KE", "gains.BE") for n in names):
        setup = dataclasses.replace(setup, gains=bondgraph.place(g, setup.estimate))
    return setup


def apply(setup, names, v, model="perfect"):
    """The setup at one design point ``v`` (traced; ``names`` canonical).

    The controller's estimate follows the swept plant: ``mismatch.*`` factors give
    ``teleop.mismatched_estimate(plant, factor=value)`` with the other factors exact (1);
    otherwise, when ``params.*`` axes move the plant and no ``estimate.*`` axis is given,
    the estimate is rebuilt from it as ``model`` says (``"perfect"``: the plant itself,
    ``"imperfect"``: ``mismatched_estimate(plant)``, the thesis's (5.39) defaults)."""
    factors = {}
    setup = _placed_where_swept(setup, names)
    for k, name in enumerate(names):
        if name.startswith("mismatch."):
            factors[name.partition(".")[2]] = v[k]
            continue
        base, i = paths.split(name)
        old = paths.get(setup, base)
        val = v[k] if i is not None else jnp.broadcast_to(v[k], jnp.shape(old))
        setup = paths.put_traced(setup, name, val)
    if factors:
        exact = {f: 1.0 for f in MISMATCH}
        setup = dataclasses.replace(setup, estimate=teleop.mismatched_estimate(
            setup.params, **dict(exact, **factors)))
    elif any(n.startswith("params.") for n in names) and not any(
            n.startswith("estimate.") for n in names):
        est = setup.params if model == "perfect" else teleop.mismatched_estimate(setup.params)
        setup = dataclasses.replace(setup, estimate=est)
    return setup


@dataclasses.dataclass
class Table:
    """The sweep's rows (one dict per point; per-link metrics are lists)."""

    rows: list

    def __len__(self):
        return len(self.rows)

    def column(self, name):
        return np.array([r[name] for r in self.rows])

    def flat(self):
        """Rows with per-link lists spread over ``<name>_1``, ``<name>_2`` columns (empty
        for a diverged row's None)."""
        widths = {k: len(v) for r in self.rows for k, v in r.items() if isinstance(v, list)}
        out = []
        for r in self.rows:
            f = {}
            for k, v in r.items():
                if v is None and k in widths:
                    v = [None] * widths[k]
                if isinstance(v, list):
                    f.update({f"{k}_{j + 1}": x for j, x in enumerate(v)})
                else:
                    f[k] = v
            out.append(f)
        return out

    def to_csv(self, path):
        import csv
        import io

        flat = self.flat()
        cols = list(dict.fromkeys(k for r in flat for k in r))
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols)
        w.writeheader()
        w.writerows(flat)
        return atomic.write_text(path, buf.getvalue())

    def to_json(self, path):
        return atomic.write_json(path, {"rows": self.rows}, indent=1)


def sharded(fn, devices):
    """``call(values) -> outputs``: ``jax.vmap(fn)`` jitted with the batch axis sharded over
    ``devices`` (a 1-D mesh ``("batch",)``), fed from a host array (each process its own
    shards) and gathered back to every process as numpy."""
    from jax.experimental import multihost_utils

    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    shard = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    jitted = jax.jit(jax.vmap(fn), in_shardings=shard, out_shardings=shard,
                     compiler_options=compiler.options(batched=True))

    def call(values):
        g = jax.make_array_from_callback(values.shape, shard, lambda idx: values[idx])
        return jax.tree_util.tree_map(
            lambda a: np.asarray(a) if a.is_fully_addressable
            else multihost_utils.process_allgather(a, tiled=True), jitted(g))

    return call


_EVALUATORS = {}  # compiled chunk programs of this process, newest last
_KEEP = 4


def _setup_key(setup):
    """Hashable identity of a setup's values (they are compiled in as constants)."""
    return jax.tree_util.tree_structure(setup), paths.fingerprint(setup)


def _evaluator(controller, setup, names, duration, substeps, refine, passivity, E0, supply,
               devices, layout="soa"):
    """``_compile_evaluator``'s function, kept per process: a second ``run`` of the same
    sweep (a resume, another design on the same axes) reuses its compiled programs; the
    last ``_KEEP`` are kept."""
    key = (controller, _setup_key(setup), tuple(names), float(duration), int(substeps),
           int(refine), bool(passivity), tuple(map(float, E0)), supply, tuple(devices),
           layout)
    fn = _EVALUATORS.pop(key, None) or _compile_evaluator(
        controller, setup, names, duration, substeps, refine, passivity, E0, supply, devices,
        layout)
    _EVALUATORS[key] = fn
    while len(_EVALUATORS) > _KEEP:
        del _EVALUATORS[next(iter(_EVALUATORS))]
    return fn


def _compile_evaluator(controller, setup, names, duration, substeps, refine, passivity, E0,
                       supply, devices, layout):
    """``fn(values) -> (metrics, records0, records1)`` for one chunk, jitted and sharded
    (compiled at its first call for each chunk shape)."""
    def one(v, level):
        s = apply(setup, names, v, controller.model)
        tr, rec, res = verify.member(controller, s, duration,
                                     substeps=substeps * refine**level, E0=E0, supply=supply,
                                     layout=layout)
        if level:
            return rec
        # without the verdict the records are not read: not returned, so not computed
        return dict(teleop.metrics(tr, s), ledger_residual=res), rec if passivity else None

    base = sharded(lambda v: one(v, 0), devices)
    fine = sharded(lambda v: one(v, 1), devices) if passivity else None

    def fn(values):
        m, r0 = base(values)
        return m, r0, fine(values) if passivity else None

    return fn


def _rows(design, lo, m, r0, r1, controller, duration, substeps, refine, n_valid):
    steps = int(round(duration / integrate.SAMPLE_DT)) * substeps
    recs = (r0, r1)
    rows = []
    for j in range(n_valid):
        row = design.point(lo + j)
        if "gains.rho" in row:
            row["rho"] = row["gains.rho"]
        row.update({k: (np.asarray(v[j]).tolist()) for k, v in m.items()})
        row["finite"] = bool(m["finite"][j])
        row["status"] = "ok" if row["finite"] else "diverged"
        if row["finite"]:
            row["diverged_at_s"] = None
        else:
            row = teleop.null_if_diverged(row)
            row["reason"] = teleop.divergence_reason(row["diverged_at_s"])
        if r1 is not None:
            fine_ok = all(np.all(np.isfinite(np.asarray(a[j]))) for a in (r1.supply, r1.storage))
            if row["finite"] and fine_ok:
                v = verify.judge(lambda level, e: recs[level], j, steps=steps, refine=refine,
                                 witness={"controller": dataclasses.asdict(controller),
                                          **design.point(lo + j), "duration": duration,
                                          "substeps": substeps})
                row.update(verdict=v.verdict, margin=v.margin, deficit=v.deficit,
                           tolerance=v.tolerance)
            else:
                row.update(verdict=None, margin=None, deficit=None, tolerance=None)
        rows.append(row)
    return rows


def _spec(controller, design, setup, duration, substeps, refine, passivity, E0, supply, chunk):
    leaves = [np.asarray(x).tolist() for x in jax.tree_util.tree_leaves(setup)]
    digest = hashlib.sha256(json.dumps([leaves, design.values.tolist()]).encode()).hexdigest()
    return {"controller": dataclasses.asdict(controller), "names": list(design.names),
            "points": len(design), "duration": duration, "substeps": substeps,
            "refine": refine, "passivity": passivity, "E0": list(map(float, E0)),
            "supply": supply, "chunk": chunk, "digest": digest}


def _read_json(path, what):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"sweep: {path}: {what} cannot be read ({type(e).__name__}: {e}); "
                         f"delete it to recompute") from None


def _read_chunk(path, design, lo, hi):
    """A finished chunk's rows, checked against the design: one row per point, in order,
    at the point's axis values."""
    rows = _read_json(path, "a finished chunk")
    if not (isinstance(rows, list) and len(rows) == hi - lo
            and all(isinstance(r, dict) for r in rows)):
        got = f"{len(rows)} rows" if isinstance(rows, list) else type(rows).__name__
        raise ValueError(f"sweep: {path}: a finished chunk holds {got}, expected {hi - lo} "
                         f"rows (points {lo} to {hi - 1}); delete it to recompute")
    for j, r in enumerate(rows):
        want = design.point(lo + j)
        if any(not isinstance(r.get(k), (int, float)) or not np.isclose(r[k], v, rtol=1e-12,
                                                                        atol=0)
               for k, v in want.items()):
            raise ValueError(f"sweep: {path}: row {j} is not point {lo + j} of this sweep "
                             f"({want}); delete it to recompute")
    return rows


def _progress_stderr(done, total, elapsed):
    """One line per chunk (lines, not a carriage return: readable in a log file)."""
    eta = elapsed / max(done, 1) * (total - done)
    print(f"sweep: {done}/{total} points, {elapsed:.0f} s elapsed, ~{eta:.0f} s left",
          file=sys.stderr, flush=True)


def run(controller: teleop.Controller, design: Design, duration: float, *,
        setup: teleop.Setup | None = None, chunk: int = 256, out: str | None = None,
        passivity: bool = True, refine: int = 2, solver: solvers.RK4 = solvers.RK4(),
        E0=(0.0, 0.0), supply: str = "default", devices=None, progress=None,
        stop_after: int | None = None, layout: str = "soa") -> "Table":
    """Evaluate every point of ``design``.

    Args:
        controller: the law, static (``teleop.Controller``).
        design: the points (``grid`` or ``random``).
        duration: simulated seconds per point, > 0.
        setup: the base setup the points change (default ``teleop.make_setup(controller)``).
        chunk: points per jitted call (padded to a multiple of the device count, the last
            chunk to the others' size).
        out: folder for the chunk files, ``spec.json``, ``sweep.csv``/``sweep.json``
            (resumes there).
        passivity: False skips the refined run and the verdict.
        refine: the verdict's step refinement (the refined run has ``refine`` times the
            sub-steps).
        solver: ``RK4(substeps)`` (the verdict refines its sub-steps).
        E0, supply: as ``passivity.verify.member``.
        devices: the devices the batch is sharded over (default: all).
        progress: ``progress(done, total, elapsed_s)`` after each chunk (``True``: a line on
            stderr).
        stop_after: return after that many newly computed chunks (a partial table).
        layout: ``teleop.simulate``'s (``"soa"``, the default, vectorises across the batch).

    Returns:
        A ``Table`` of one row per point.

    Raises:
        TypeError: ``solver`` is not an ``RK4``.
        ValueError: a bad ``duration``, ``chunk`` or ``layout``, a design that does not fit
            the setup, or an ``out`` folder that holds another sweep.
    """
    teleop.check_layout(layout, "sweep")
    if not isinstance(solver, solvers.RK4):
        raise TypeError(f"sweep: solver: expected hydrojax.RK4(substeps), got {solver!r}")
    substeps = solver.substeps
    if not duration > 0:
        raise ValueError(f"sweep: duration: expected a positive time (s), got {duration!r}")
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"sweep: chunk: expected a positive integer, got {chunk!r}")
    setup = _placed_where_swept(setup or teleop.make_setup(controller), design.names)
    check(setup, design)
    devices = list(devices or jax.devices())
    nd = len(devices)
    progress = _progress_stderr if progress is True else progress
    writer = jax.process_index() == 0
    spec = _spec(controller, design, setup, duration, substeps, refine, passivity, E0,
                 supply, chunk)
    if out is not None:
        os.makedirs(os.path.join(out, "chunks"), exist_ok=True)
        spec_path = os.path.join(out, "spec.json")
        if os.path.exists(spec_path):
            old = _read_json(spec_path, "the sweep's spec")
            if old != spec:
                diff = sorted(k for k in spec if old.get(k) != spec[k])
                raise ValueError(f"sweep: out: {out!r} holds a different sweep (differs in "
                                 f"{', '.join(diff)}); use another folder or delete it")
        elif writer:
            atomic.write_json(spec_path, spec)
    fn = None
    rows, t0, computed = [], time.perf_counter(), 0
    n_chunks = -(-len(design) // chunk)
    chunk_path = [None if out is None else os.path.join(out, "chunks", f"{k:06d}.json")
                  for k in range(n_chunks)]
    done = np.array([p is not None and os.path.exists(p) for p in chunk_path])
    if jax.process_count() > 1:  # one view of the folder, or the collectives would hang
        from jax.experimental import multihost_utils

        done = np.asarray(multihost_utils.broadcast_one_to_all(done)).astype(bool)
    for k in range(n_chunks):
        lo, hi = k * chunk, min((k + 1) * chunk, len(design))
        path = chunk_path[k]
        if done[k]:
            rows += _read_chunk(path, design, lo, hi)
        else:
            if stop_after is not None and computed >= stop_after:
                break
            fn = fn or _evaluator(controller, setup, design.names, duration, substeps,
                                  refine, passivity, E0, supply, devices, layout)
            vals = design.values[lo:hi]
            # every call the same shape (one compile), a whole number of points per device
            pad = chunk + (-chunk % nd) - (hi - lo)
            vals = np.concatenate([vals, np.repeat(vals[-1:], pad, axis=0)]) if pad else vals
            m, r0, r1 = fn(vals)
            new = _rows(design, lo, m, r0, r1, controller, duration, substeps, refine, hi - lo)
            if path is not None and writer:
                atomic.write_json(path, new)
            rows += new
            computed += 1
        if progress:
            progress(len(rows), len(design), time.perf_counter() - t0)
    table = Table(rows)
    if out is not None and writer and len(rows) == len(design):
        table.to_csv(os.path.join(out, "sweep.csv"))
        table.to_json(os.path.join(out, "sweep.json"))
    return table


def cascade(ctl, efforts, design, state0, n_steps, *, dt=1e-2, substeps=2, refine=2):
    """Evaluate a design (``grid``/``random``) on the chapter-6 controller ``ctl`` (a
    ``controllers.cascade.Cascade``) with exogenous ``efforts``. Its axes are dotted paths
    into ``CascadeParams`` — a stack (``"coord_damping"``) or one block (``"L[1]"``) — each
    value a factor *scaling* that leaf or block (matrices have no scalar value to set). One
    jitted vmapped call per step level; per point the max and final |e| = |x1 - y1| and the
    passivity verdict w.r.t. (6.13) with storage W_L + V (``verify.judge``: base step and
    step/refine). Returns a ``Table``."""
    base = ctl.params
    # sweep.Design files bare names under teleop's "gains."; CascadeParams has no such
    # field, so the prefix is dropped
    names = [nm[6:] if nm.startswith("gains.") else nm for nm in design.names]
    for name in names:
        path, i = paths.split(name)
        leaf = np.shape(paths.get(base, path))
        if i is not None and not 0 <= i < leaf[0]:
            raise ValueError(f"sweep.cascade: axis {name!r}: block index out of range "
                             f"(the stack has {leaf[0]} blocks)")

    def at(v):
        q = base
        for k, name in enumerate(names):
            path, i = paths.split(name)
            leaf = jnp.asarray(paths.get(q, path), dtype=float)
            leaf = leaf * v[k] if i is None else leaf.at[i].multiply(v[k])
            q = paths.put_traced(q, path, leaf)
        return q

    def one(v, sub):
        a = ctl.prepare(efforts, at(v))
        tr = ctl.simulate(a, state0, n_steps, dt=dt, substeps=sub)
        e = jnp.sqrt(jnp.sum((tr.y.x[:, 0] - tr.y.y[:, 0]) ** 2, axis=-1))
        return {"max_abs_e": jnp.max(e), "final_abs_e": e[-1], "finite": tr.finite,
                "record": pcascade.record(ctl, tr, a, "teleop")}

    vals = jnp.asarray(design.values, dtype=float)
    out = [compiler.jit(jax.vmap(lambda v, s=substeps * refine**lv: one(v, s)),
                        batched=True)(vals)
           for lv in (0, 1)]
    rows = []
    for j in range(len(design)):
        row = {nm: float(design.values[j, k]) for k, nm in enumerate(names)}
        row.update({k: float(out[0][k][j]) for k in ("max_abs_e", "final_abs_e")},
                   finite=bool(out[0]["finite"][j]))
        v = verify.judge(lambda level, e: out[level]["record"], j, steps=n_steps * substeps,
                     refine=refine) if row["finite"] else None
        row.update(verdict=None if v is None else v.verdict,
                   margin=None if v is None else v.margin)
        rows.append(row)
    return Table(rows)
