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


def _headings(path):
    """The headings of a markdown file, and the bold titles of its list items (a design
    note may be an item: ``7. **Each sine once.**``), with backticks dropped."""
    with open(path) as f:
        text = f.read()
    found = {m.group(1).strip() for m in re.finditer(r"^#+ (.+)$", text, re.M)}
    found |= {m.group(1).strip().rstrip(".:") for m in re.finditer(
        r"^\s*(?:[*-]|\d+\.) \*\*(.+?)\*\*", text, re.M)}
    return {h.replace("`", "") for h in found}


# ``docs/performance.md``, "The stage loop": a file and a heading, across line breaks
_LINK = re.compile(r"docs/([\w-]+\.md)\W{0,4}, \"([^\"]+)\"")


def test_docstrings_link_to_headings_that_exist():
    """Every ``docs/X.md, "Heading"`` in the code names a heading (or a bold item) of X: the
    docstrings link to the design notes by heading, and a renamed heading breaks them."""
    bad, seen = [], 0
    for pkg in ("hydrojax", "identification", "experiments", "examples"):
        for d, _, files in os.walk(os.path.join(ROOT, pkg)):
            for name in files:
                if not name.endswith(".py"):
                    continue
                path = os.path.join(d, name)
                with open(path) as f:
                    text = re.sub(r"\s*\n\s*(?:#\s*)?", " ", f.read())
                for doc, heading in _LINK.findall(text):
                    seen += 1
                    target = os.path.join(ROOT, "docs", doc)
                    known = _headings(target) if os.path.exists(target) else set()
                    if not any(h == heading or h.startswith((heading + ",", heading + ":"))
                               for h in known):
                        bad.append(f"{os.path.relpath(path, ROOT)}: docs/{doc}, {heading!r}")
    assert seen > 20, seen  # the pattern still finds the links
    assert not bad, "links to no heading:\n" + "\n".join(bad)
