"""The package's import graph: every import points down the layers, and there are no
cycles (lazy imports inside functions count too)."""

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("hydrojax", "identification")

# lowest first; a module may import its own layer's and lower layers' modules only
LAYERS = (
    ("hydrojax.runtime", "hydrojax.compiler"),
    ("hydrojax.params",),
    ("hydrojax.smooth", "hydrojax.trig", "hydrojax.linalg", "hydrojax.paths", "hydrojax.soa",
     "hydrojax.rk4", "hydrojax.adaptive", "hydrojax.adjoint", "hydrojax.integrate",
     "hydrojax.units", "hydrojax.logs", "hydrojax.atomic"),
    ("hydrojax.models",),
    ("hydrojax.environment", "hydrojax.rig", "hydrojax.plant"),
    ("hydrojax.controllers",),
    ("hydrojax.teleop", "hydrojax.plant_report", "hydrojax.slave_demo"),
    ("hydrojax.passivity", "hydrojax.synthetic_logs"),
    ("hydrojax.sweep", "identification", "hydrojax.plots"),
    ("hydrojax.cli", "hydrojax.cli_checks", "hydrojax.cli_programs",
     "hydrojax.cli_plant"),
)


def _modules():
    mods = {}
    for pkg in PACKAGES:
        for d, _, files in os.walk(os.path.join(ROOT, pkg)):
            for f in files:
                if f.endswith(".py"):
                    path = os.path.join(d, f)
                    name = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    mods[name.removesuffix(".__init__")] = path
    return mods


def _imports(name, path, mods):
    pkg = name if path.endswith("__init__.py") else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                       for a in node.names]
        else:
            continue
        out |= {t for t in targets if t.split(".")[0] in PACKAGES and t != name}
    return out


def _layer(name):
    best = None
    for i, group in enumerate(LAYERS):
        for prefix in group:
            if name == prefix or name.startswith(prefix + "."):
                if best is None or len(prefix) > best[1]:
                    best = (i, len(prefix))
    return None if best is None else best[0]


GRAPH = {m: _imports(m, p, _modules()) for m, p in _modules().items()}


def test_every_module_has_a_layer():
    missing = sorted(m for m in GRAPH if m != "hydrojax" and _layer(m) is None)
    assert not missing, f"modules with no layer in LAYERS: {missing}"


def test_imports_point_down():
    # the package root re-exports the public API: it sits above everything
    up = sorted((m, d) for m, deps in GRAPH.items() if m != "hydrojax" for d in deps
                if d != "hydrojax" and _layer(d) > _layer(m))
    assert not up, "upward imports: " + ", ".join(f"{m} -> {d}" for m, d in up)
    assert not any("hydrojax" in deps for m, deps in GRAPH.items() if m != "hydrojax"
                   and not m.startswith("hydrojax.cli")), "only the CLI imports the root"


def test_no_cycles():
    # a package's __init__ importing its submodules is not a cycle through the package
    def deps(m):
        return {d for d in GRAPH.get(m, ()) if not m.startswith(d + ".")}

    state = {}

    def visit(m, stack):
        state[m] = "open"
        for d in deps(m):
            if state.get(d) == "open":
                cyc = stack[stack.index(d):] + [d]
                pytest.fail("import cycle: " + " -> ".join(cyc))
            if d not in state:
                visit(d, stack + [d])
        state[m] = "done"

    for m in sorted(GRAPH):
        if m not in state:
            visit(m, [m])


def test_the_checker_sees_an_upward_import(tmp_path):
    """The walk is real: a lazy upward import inside a function is found."""
    f = tmp_path / "mod.py"
    f.write_text("def f():\n    from hydrojax import sweep\n")
    assert _imports("hydrojax.models.fake", str(f), _modules()) == {"hydrojax.sweep"}
    assert _layer("hydrojax.sweep") > _layer("hydrojax.models.fake")
