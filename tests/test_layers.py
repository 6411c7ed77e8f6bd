"""The package's import graph: layers that read top to bottom, no import running up, no cycle.

An AST walk over fdp_lite/ (no module is imported): every `import` / `from ... import` of a
fdp_lite module, at the top of a file or inside a function, is an edge. Each module belongs to
one layer; an edge may stay in its layer or go down, never up, and the graph between modules
has no cycle.
"""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "fdp_lite"

# bottom to top; a module's layer is that of its first path part under fdp_lite/
LAYERS = {
    "core": {"__init__", "budget", "settings", "stats", "paths", "report", "diffusion", "normalizer", "nets"},
    "policies": {"policies", "checkpoint"},
    "worlds": {"envs", "vecenv", "toy2d", "tasks2d"},
    "data": {"data"},  # demonstrations are collected from the worlds' experts: data above envs, never below
    "loops": {"train", "evaluate", "pipeline", "policy2d", "adapt", "analysis", "bench", "exercises"},
    "studies": {"studies"},
    "pictures": {"viz"},
    "face": {"cli", "course", "grade", "__main__"},
}
ORDER = list(LAYERS)


def module_name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module):
    """The layer of a module name ('fdp_lite.data.windows' -> 'worlds and data')."""
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    for layer, members in LAYERS.items():
        if top in members:
            return layer
    raise AssertionError(f"module {module}: got no layer, expected its file to be listed in LAYERS")


def imports(path):
    """The fdp_lite modules a file imports: (imported module, line) pairs."""
    module = module_name(path)
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[: len(package) - node.level + 1]) if node.level else ""
            head = ".".join(p for p in (base, node.module or "") if p)
            # `from . import x` imports the module head.x when it is one
            names = [f"{head}.{a.name}" if _is_module(f"{head}.{a.name}") else head for a in node.names]
        else:
            continue
        found += [(_existing(n), node.lineno) for n in names if n == "fdp_lite" or n.startswith("fdp_lite.")]
    return found


def _is_module(name):
    rel = Path(*name.split(".")[1:])
    return (PACKAGE / rel).with_suffix(".py").exists() or (PACKAGE / rel / "__init__.py").exists()


def _existing(name):
    """The longest prefix of a dotted name that is a module (drops imported function names)."""
    parts = name.split(".")
    while len(parts) > 1 and not _is_module(".".join(parts)):
        parts.pop()
    return ".".join(parts)


def graph():
    edges = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        edges[module_name(path)] = (path, imports(path))
    return edges


def upward_imports(edges):
    bad = []
    for module, (path, targets) in edges.items():
        for target, line in targets:
            if ORDER.index(layer_of(target)) > ORDER.index(layer_of(module)):
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {module} ({layer_of(module)}) imports "
                           f"{target} ({layer_of(target)})")
    return bad


def cycles(edges):
    """Every cycle found by a depth-first walk (as 'a -> b -> a' strings)."""
    adjacent = {m: sorted({t for t, _ in targets if t != m and t in edges and not _is_parent(t, m)})
                for m, (_, targets) in edges.items()}
    state, stack, found = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in adjacent[m]:
            if state.get(n) == "open":
                found.append(" -> ".join(stack[stack.index(n):] + [n]))
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(adjacent):
        if m not in state:
            visit(m)
    return found


def _is_parent(package, module):
    # a module importing its own package's __init__ (e.g. for a sibling) is not a cycle with it
    return module.startswith(package + ".")


def test_every_module_has_a_layer():
    for module in graph():
        layer_of(module)


def test_no_module_imports_a_higher_layer():
    bad = upward_imports(graph())
    assert not bad, "imports that run up the layers:\n" + "\n".join(bad)


def test_the_import_graph_has_no_cycle():
    found = cycles(graph())
    assert not found, "import cycles:\n" + "\n".join(found)


def test_the_checks_can_fail(tmp_path, monkeypatch):
    """A tiny package with upward imports and a cycle: both checks report them."""
    pkg = tmp_path / "fdp_lite"
    (pkg / "envs").mkdir(parents=True)
    (pkg / "data").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "budget.py").write_text("from .viz import x\n")  # core -> pictures: up
    (pkg / "viz.py").write_text("x = 1\n")
    (pkg / "envs" / "__init__.py").write_text("")
    (pkg / "envs" / "a.py").write_text("from . import b\n")
    (pkg / "envs" / "b.py").write_text("def f():\n    from .a import g\n")  # a -> b -> a, one of them lazy
    (pkg / "envs" / "c.py").write_text("def f():\n    from ..data.demos import Demos\n")  # worlds -> data: up
    (pkg / "data" / "__init__.py").write_text("")
    (pkg / "data" / "demos.py").write_text("Demos = 1\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", pkg)
    edges = graph()
    assert any("fdp_lite.budget (core) imports fdp_lite.viz (pictures)" in b for b in upward_imports(edges))
    assert any("fdp_lite.envs.c (worlds) imports fdp_lite.data.demos (data)" in b for b in upward_imports(edges))
    assert any("fdp_lite.envs.a -> fdp_lite.envs.b -> fdp_lite.envs.a" in c for c in cycles(edges))


def test_light_imports_stay_light():
    """The package, the suites, the data modules and the command line import without dm_control,
    MetaWorld or (for the package, the suites and the command line) torch."""
    import subprocess
    import sys

    code = ("import sys, fdp_lite, fdp_lite.envs, fdp_lite.cli; fdp_lite.envs.suites(); "
            "heavy = {'torch'} & set(sys.modules); import fdp_lite.data; "
            "heavy |= {'dm_control', 'metaworld'} & set(sys.modules); sys.exit(str(heavy) if heavy else 0)")
    result = subprocess.run([sys.executable, "-c", code], timeout=120, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
