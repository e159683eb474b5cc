"""The structure of method 'bnb' (issue 26): one search loop, each rule once, named interfaces.

Read from the sources with :mod:`ast` (nothing is compiled): no function under
``hybridmpc/methods/bnb/`` takes more than :data:`MAX_PARAMS` parameters except the listed ones
still to be narrowed, one best-first loop in the package, the shared tolerances defined in one
place.
"""

from __future__ import annotations

import ast
import pathlib

import hybridmpc

BNB = pathlib.Path(hybridmpc.__file__).parent / "methods" / "bnb"
MAX_PARAMS = 12
#: Functions still wider than MAX_PARAMS (issue 26, left): the Goldfarb-Idnani solver's internals,
#: which take its work arrays one by one (pinned signatures in ``kernel._compile_search``). The
#: list may only shrink.
WIDE = {("activeset.py", "_solve_in"), ("activeset.py", "resume"), ("activeset.py", "_loop_and_finish"),
        ("gisteps.py", "_main_loop"), ("gisteps.py", "_add_row")}


def _functions():
    for path in sorted(BNB.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None) \
                    + (a.kwarg is not None)
                yield path.name, node.name, count


def test_no_function_takes_more_than_twelve_parameters():
    wide = {(f, name) for f, name, count in _functions() if count > MAX_PARAMS}
    assert wide <= WIDE, sorted(wide - WIDE)
    counts = {(f, name): count for f, name, count in _functions()}
    assert counts[("kernel.py", "search")] <= 4 and counts[("nodes.py", "node_qp")] <= MAX_PARAMS
    assert counts[("tree.py", "child_bounds")] <= MAX_PARAMS and counts[("tree.py", "match")] <= MAX_PARAMS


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
