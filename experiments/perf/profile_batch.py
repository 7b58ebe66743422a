"""Where a batched sweep spends its time: XLA's per-kernel profile of the closed loop
(``bench_sweep``'s program: 2nd-order locked controller sampled at 1 kHz, 10 RK4 sub-steps
per sample), attributed to the model functions that produced each fused kernel.

Each fused kernel's time (from a ``jax.profiler`` trace) is charged to the source
function that contributed most of its operations (from the stack frames XLA keeps in the
compiled HLO), and split by how often it ran: once per RK4 sub-step (the vector field)
or once per sample (the controller). Prints a table (stderr) and one JSON object (stdout).
Quote shares, not times: the machine is shared.

Run: ``python experiments/perf/profile_batch.py [batch] [seconds] [--depth N]``.
"""

import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile

import jax
import jax.numpy as jnp

from experiments import bench_sweep


def _table(txt, name):
    m = re.search(r"\n" + name + r"\n(.*?)\n\n", txt, re.S)
    return m.group(1).splitlines() if m else []


def _frames(txt):
    """stack_frame_id -> tuple of (file, function, line), outermost first."""
    files = {int(a): b.strip('"').rsplit("/", 1)[-1].removesuffix(".py")
             for a, b in (ln.split(" ", 1) for ln in _table(txt, "FileNames"))}
    funcs = {int(a): b.strip('"')
             for a, b in (ln.split(" ", 1) for ln in _table(txt, "FunctionNames"))}
    locs = {}
    for ln in _table(txt, "FileLocations"):
        m = re.match(r"(\d+) \{file_name_id=(\d+) function_name_id=(\d+) line=(\d+)", ln)
        locs[int(m[1])] = (files[int(m[2])], funcs[int(m[3])], int(m[4]))
    parent = {}
    for ln in _table(txt, "StackFrames"):
        m = re.match(r"(\d+) \{file_location_id=(\d+)(?: parent_frame_id=(\d+))?", ln)
        parent[int(m[1])] = (int(m[2]), int(m[3]) - 1 if m[3] else 0)  # parent ids are 1-based

    cache = {}

    def chain(fid):
        if fid not in cache:
            out, f = [], fid
            while f and len(out) < 200:
                loc, f = parent[f]
                out.append(locs[loc])
            cache[fid] = tuple(reversed(out))
        return cache[fid]

    return chain


def _owner(chain, depth):
    """The model functions below the last closed-loop (teleop) frame."""
    idx = [i for i, (f, _, _) in enumerate(chain) if f == "teleop"]
    tail = chain[idx[-1] + 1:] if idx else chain[-depth:]
    names = [f"{f}.{fn}" for f, fn, _ in tail if not fn.startswith("<")]
    return " > ".join(names[:depth]) or "integrator (RK4 stages, state updates)"


def attribute(hlo, kernel_us, depth=2):
    """{(runs, owner): microseconds} from the compiled HLO text and per-kernel totals."""
    chain = _frames(hlo)
    calls = dict(re.findall(r"%([\w.-]+) = \S+ fusion\(.*?calls=%([\w.-]+)", hlo))
    bodies = {m[1]: m[0] for m in re.finditer(r"\n%([\w.-]+) \(.*?\n}", hlo, re.S)}
    out = collections.Counter()
    for name, (us, runs) in kernel_us.items():
        ids = re.findall(r"stack_frame_id=(\d+)", bodies.get(calls.get(name, ""), ""))
        owners = collections.Counter(_owner(chain(int(i)), depth) for i in ids)
        out[(runs, owners.most_common(1)[0][0] if owners else name)] += us
    return out


def profile(batch=256, seconds=0.02, depth=2):
    fn = bench_sweep._batched(seconds)
    vals = jnp.linspace(6.0, 18.0, batch).reshape(batch, 1)
    hlo = fn.lower(vals).compile().as_text()
    jax.block_until_ready(fn(vals))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            jax.block_until_ready(fn(vals))
        path = glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)[0]
        events = json.load(gzip.open(path))["traceEvents"]
    totals, runs = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(("$", "Thunk")):
            totals[e["name"]] += e.get("dur", 0.0)
            runs[e["name"]] += 1
    per = attribute(hlo, {n: (totals[n], runs[n]) for n in totals}, depth)
    samples = round(seconds / 1e-3)
    total = sum(per.values())
    rows = [{"per": {samples: "sample", 10 * samples: "sub-step"}.get(r, f"{r} runs"),
             "owner": k, "share": us / total, "us_per_trajectory_per_run": us / r / batch}
            for (r, k), us in per.most_common()]
    return {"batch": batch, "seconds": seconds, "kernels": len(totals), "rows": rows}


def main(argv):
    depth = int(argv[argv.index("--depth") + 1]) if "--depth" in argv else 2
    args = [a for i, a in enumerate(argv) if not a.startswith("--")
            and (i == 0 or argv[i - 1] != "--depth")]
    out = profile(int(args[0]) if args else 256, float(args[1]) if len(args) > 1 else 0.02,
                  depth)
    print(f"{'share':>6}  {'per':>8}  {'us/traj/run':>11}  owner", file=sys.stderr)
    for r in out["rows"]:
        if r["share"] >= 0.005:
            print(f"{100 * r['share']:5.1f}%  {r['per']:>8}  {r['us_per_trajectory_per_run']:11.3f}"
                  f"  {r['owner']}", file=sys.stderr)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
