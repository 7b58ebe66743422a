"""Every fenced Python block of README.md and docs/*.md runs as pasted, alone, in a fresh
interpreter (in an empty folder: what it writes stays there). Under ``-m slow``: each
compiles a closed loop or a fit of its own."""

import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FILES = ["README.md"] + sorted(os.path.join("docs", f) for f in os.listdir(
    os.path.join(ROOT, "docs")) if f.endswith(".md"))


def _blocks():
    out = []
    for rel in FILES:
        with open(os.path.join(ROOT, rel)) as f:
            text = f.read()
        for m in re.finditer(r"^```python\n(.*?)^```", text, re.S | re.M):
            line = text[:m.start()].count("\n") + 1
            # each compiles a closed loop or a fit in a fresh interpreter: 30 s to minutes
            out.append(pytest.param(m.group(1), id=f"{rel}:{line}", marks=[pytest.mark.slow]))
    return out


def test_every_doc_has_its_blocks_found():
    assert len(_blocks()) >= 4


@pytest.mark.parametrize("code", _blocks())
def test_python_block_runs_as_pasted(code, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_X64", "XLA_FLAGS")}
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, text=True,
                       capture_output=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
