"""A command's first run against its rerun, each in a fresh process (README, "Command
line"): per round, an empty cache folder, the first run (traces, compiles, stores), then the
identical command again (loads the stored program and the compiled executable). Rounds
alternate first and rerun, so the ratio is taken under the same machine load. Prints a
table and JSON.

Run: ``python -m experiments.perf.cli_rerun [rounds] [-- hydrojax arguments]`` (default 3
rounds of ``simulate --controller kinematic --duration 0.5 --json``).
"""

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

DEFAULT = ["simulate", "--controller", "kinematic", "--duration", "0.5", "--json"]


def _timed(argv, env):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hydrojax.cli", *argv], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def measure(rounds=3, argv=DEFAULT):
    """Per round, first run and rerun (s) and their ratio; the median and largest ratio."""
    rows = []
    for _ in range(rounds):
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "HYDROJAX_CACHE_DIR": cache}
            first = _timed(argv, env)
            rerun = _timed(argv, env)
        rows.append({"first_s": first, "rerun_s": rerun, "ratio": rerun / first})
    ratios = [r["ratio"] for r in rows]
    out = {"command": "hydrojax " + " ".join(argv), "rounds": rows,
           "ratio_median": statistics.median(ratios), "ratio_max": max(ratios),
           "goal": "rerun <= 0.2 x first"}
    return out


def main(rounds=3, argv=DEFAULT):
    out = measure(rounds, argv)
    rows = out["rounds"]
    print(f"{'round':>5} {'first s':>8} {'rerun s':>8} {'ratio':>6}")
    for i, r in enumerate(rows):
        print(f"{i:>5} {r['first_s']:8.2f} {r['rerun_s']:8.2f} {r['ratio']:6.3f}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    extra = args[args.index("--") + 1:] if "--" in args else DEFAULT
    head = args[:args.index("--")] if "--" in args else args
    main(int(head[0]) if head else 3, extra)
