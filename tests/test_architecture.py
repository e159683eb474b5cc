"""The package's structure (docs/architecture.md): layers that only point down, no import cycle,
modules of at most 600 lines, and no solver package loaded by ``import hybridmpc`` or the CLI's help."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import pytest

PKG = pathlib.Path(__file__).resolve().parents[1] / "hybridmpc"
HEAVY = ("cvxpy", "pyscipopt", "numba", "gurobipy", "highspy", "dask")

#: Each module's layer, lowest first (docs/architecture.md). A module may import its own layer
#: or a lower one; a package's modules share the layer of the package.
LAYERS = {
    "base": ("errors", "status", "_validate", "_compile"),
    "systems": ("systems", "plant", "boundaries", "terminal"),
    "problem": ("solution", "problem", "examples"),
    "formulations": ("stages", "condense", "mld", "bounds", "relaxation", "probing", "diving"),
    "backends": ("qp", "backends"),
    "methods": ("methods",),
    "control": ("control", "svd_control"),
    "simulate": ("simulate", "plotting"),
    "applications": ("bench", "reproduce", "cli"),
}
ORDER = {name: i for i, name in enumerate(LAYERS)}


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for f in PKG.rglob("*.py"):
        parts = f.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


MODULES = _modules()


def _layer(module: str) -> str | None:
    top = module.split(".")[1] if "." in module else ""
    for layer, names in LAYERS.items():
        if top in names:
            return layer
    return None


def _imports(module: str) -> set[str]:
    """Every hybridmpc module that ``module`` imports, at module level or inside a function."""
    f = MODULES[module]
    base = module if f.name == "__init__.py" else module.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(f.read_text())):
        targets = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")[: len(base.split(".")) - node.level + 1]
                target = ".".join(parts + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            targets = [f"{target}.{a.name}" for a in node.names] + [target]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        for t in targets:
            while t and t not in MODULES and "." in t:
                t = t.rsplit(".", 1)[0]
            # the package itself (hybridmpc) and a module's own parent packages do not count
            if t in MODULES and t != module and t != "hybridmpc" and not module.startswith(t + "."):
                out.add(t)
    return out


GRAPH = {m: _imports(m) for m in MODULES}


def test_every_module_has_a_layer():
    missing = sorted(m for m in MODULES if m != "hybridmpc" and _layer(m) is None)
    assert not missing, f"modules without a layer in LAYERS (add them, and to docs/architecture.md): {missing}"


def test_imports_only_point_down():
    upward = [(m, t) for m, ts in GRAPH.items() if m != "hybridmpc" for t in ts
              if ORDER[_layer(t)] > ORDER[_layer(m)]]
    assert not upward, f"imports that point up a layer: {sorted(upward)}"


def test_no_import_cycle():
    # depth-first search for a back edge
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(v: str, path: list[str]) -> bool:
        state[v] = 1
        for w in sorted(GRAPH[v]):
            if state.get(w) == 1:
                cycle.extend(path[path.index(w):] + [w] if w in path else [v, w])
                return True
            if w not in state and visit(w, path + [w]):
                return True
        state[v] = 2
        return False

    for v in sorted(GRAPH):
        if v not in state and visit(v, [v]):
            break
    assert not cycle, f"import cycle: {' -> '.join(cycle)}"


def test_modules_are_at_most_600_lines():
    long = {m: n for m, f in MODULES.items() if (n := len(f.read_text().splitlines())) > 600}
    assert not long, f"modules over 600 lines: {long}"


def test_module_docstrings_name_their_layer():
    missing = []
    for m, f in MODULES.items():
        doc = ast.get_docstring(ast.parse(f.read_text())) or ""
        layer = _layer(m)
        if m == "hybridmpc" or layer is None:
            continue
        words = {"base": ("base",), "applications": ("bench", "top", "command line", "application")}.get(
            layer, (layer.rstrip("s"),))
        if not any(w in doc.lower() for w in words):
            missing.append(m)
    assert not missing, f"module docstrings that do not say their layer: {sorted(missing)}"


@pytest.mark.parametrize("code", [
    "import hybridmpc",
    "import hybridmpc.cli as c\ntry:\n    c.main(['--help'])\nexcept SystemExit:\n    pass",
    "import hybridmpc.cli as c\ntry:\n    c.main(['bench', '--help'])\nexcept SystemExit:\n    pass",
], ids=["import", "cli-help", "bench-help"])
def test_no_solver_package_is_loaded_until_needed(code):
    probe = f"{code}\nimport sys\nprint('loaded:', *[m for m in {HEAVY!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines()[-1] == "loaded:"
