"""The package's import graph: its folders are the layers, every import points down them,
and there are no cycles, experiments/ included (lazy imports inside functions count too)."""

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("hydrojax", "identification", "experiments")

# hydrojax's layers are its subpackages, lowest first: a module may import its own layer's
# and lower layers' modules only. ``teleop`` is the one layer that is a single module.
LAYERS = ("numerics", "io", "plant", "controllers", "teleop", "passivity",
          ("studies", "identification"), "cli")
TOP_LEVEL = {"__init__.py", "teleop.py"}  # the files hydrojax/ holds beside its layers
LAYER_OF = {}
for _i, _group in enumerate(LAYERS):
    for _name in (_group,) if isinstance(_group, str) else _group:
        LAYER_OF["identification" if _name == "identification" else f"hydrojax.{_name}"] = _i
LAYER_OF["experiments"] = len(LAYERS)  # scripts above the library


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
    parts = name.split(".")
    for k in (".".join(parts[:2]), parts[0]):
        if k in LAYER_OF:
            return LAYER_OF[k]
    return None


GRAPH = {m: _imports(m, p, _modules()) for m, p in _modules().items()}


def test_the_folders_are_the_layers():
    """hydrojax/ holds its layers' folders and the files in TOP_LEVEL, nothing else; every
    layer named exists, so the list and the tree cannot drift apart."""
    here = os.path.join(ROOT, "hydrojax")
    entries = {e for e in os.listdir(here) if not e.startswith((".", "__pycache__"))}
    folders = {e for e in entries if os.path.isdir(os.path.join(here, e))}
    named = {k.split(".")[1] for k in LAYER_OF if k.startswith("hydrojax.")}
    assert entries - folders == TOP_LEVEL, f"top-level files: {sorted(entries - folders)}"
    assert folders == named - {"teleop"}, (
        f"folders with no layer: {sorted(folders - named)}; layers with no folder: "
        f"{sorted(named - folders - {'teleop'})}")
    for f in folders:
        assert os.path.exists(os.path.join(here, f, "__init__.py")), f"{f}/ is not a package"


def test_every_module_has_a_layer():
    missing = sorted(m for m in GRAPH if m != "hydrojax" and _layer(m) is None)
    assert not missing, f"modules with no layer in LAYERS: {missing}"


def test_imports_point_down():
    # the package root re-exports the public API: it sits above everything
    up = sorted((m, d) for m, deps in GRAPH.items() if m != "hydrojax" for d in deps
                if d != "hydrojax" and _layer(d) > _layer(m))
    assert GRAPH["hydrojax.numerics.integrate"], "the walk sees imports"
    assert not up, "upward imports: " + ", ".join(f"{m} -> {d}" for m, d in up)
    users = ("hydrojax.cli", "experiments")  # the library's own modules import their layers
    assert not any("hydrojax" in deps for m, deps in GRAPH.items() if m != "hydrojax"
                   and not m.startswith(users)), "only the CLI imports the root"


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
    f.write_text("def f():\n    from hydrojax.studies import sweep\n")
    assert _imports("hydrojax.plant.models.fake", str(f), _modules()) == {
        "hydrojax.studies.sweep"}
    assert _layer("hydrojax.studies.sweep") > _layer("hydrojax.plant.models.fake")
