"""The structure of method 'bnb': one search loop, each rule once, named interfaces.

Read from the sources with :mod:`ast` (nothing is compiled): no function under
``hybridmpc/methods/bnb/`` or ``hybridmpc/backends/`` takes more than :data:`MAX_PARAMS`
parameters, one best-first loop in the package, the shared tolerances defined in one place.
"""

from __future__ import annotations

import ast
import pathlib

import hybridmpc

PKG = pathlib.Path(hybridmpc.__file__).parent
BNB = PKG / "methods" / "bnb"
BACKENDS = PKG / "backends"
MAX_PARAMS = 12


def _functions():
    for path in sorted(BNB.glob("*.py")) + sorted(BACKENDS.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None) \
                    + (a.kwarg is not None)
                yield path.name, node.name, count


def test_no_function_takes_more_than_twelve_parameters():
    """The search, the node QPs and the active-set solver pass named bundles (the tables, a
    :class:`hybridmpc.backends.activeset.QP` and its ``Workspace``), not their arrays one by one."""
    wide = sorted((f, name, count) for f, name, count in _functions() if count > MAX_PARAMS)
    assert not wide, wide
    counts = {(f, name): count for f, name, count in _functions()}
    # (theta, seeds, limits, the tables as one packed bundle F, I, L: .packing, its callees' addresses,
    # the live counters of .progress)
    assert counts[("kernel.py", "search")] <= 8


def test_the_active_set_solver_is_a_backend():
    """The Goldfarb-Idnani solver lives in ``hybridmpc/backends`` (usable by other methods), and
    the search pins its callees' signatures from example arguments, not from typed lists."""
    assert (BACKENDS / "activeset.py").exists() and not (BNB / "activeset.py").exists()
    assert not (BNB / "gisteps.py").exists()
    assert "nbt.float64[" not in (BNB / "kernel.py").read_text()


def test_one_search_loop():
    users = sorted(p.name for p in BNB.glob("*.py") if "heapq" in p.read_text())
    assert users == ["kernel.py"]
    assert not (BNB / "search.py").exists()


def test_each_tolerance_is_defined_once():
    for name in ("PRUNE_TOL", "COST_TOL"):
        defined = [p.name for p in BNB.glob("*.py")
                   for node in ast.walk(ast.parse(p.read_text())) if isinstance(node, ast.Assign)
                   for t in node.targets if isinstance(t, ast.Name) and t.id == name]
        assert defined == ["rules.py"], (name, defined)
    for module in ("method.py", "compiled_step.py", "kernel.py"):
        text = (BNB / module).read_text()
        assert "1e-7" not in text and "prune_tol * max(" not in text, module
