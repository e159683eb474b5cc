"""The proven gap of method 'bnb': a search stopped by a limit returns its best answer with the
relative gap to the least bound of the nodes it left open, a valid lower bound on the optimum."""

from __future__ import annotations

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.bench.problems import sample_instances
from hybridmpc.methods.bnb import BnBSolver
from hybridmpc.methods.bnb.rules import PRUNE_TOL, proven_gap


def test_proven_gap_rule():
    assert proven_gap(2.0, 1.5) == pytest.approx(0.25)
    assert proven_gap(2.0, 2.0) == 0.0 and proven_gap(2.0, 2.5) == 0.0
    assert proven_gap(2.0, -np.inf) == np.inf and proven_gap(np.inf, 1.0) == np.inf
    assert proven_gap(0.0, -1e-3) == np.inf


def _states(n):
    return [(np.asarray(i.x0), i.u_prev) for i in sample_instances(n, seed=3)]


@pytest.mark.parametrize("call", ["front door", "BnBSolver"])
def test_a_stopped_search_proves_a_bound_below_the_optimum(call):
    problem = hm.examples.seron2005(7)
    exact_solver, limited_solver = BnBSolver(problem), BnBSolver(problem, max_nodes=3)
    seen = {"stopped": 0, "finite gap": 0}
    for x0, u_prev in _states(12):
        if call == "front door":
            exact = problem.solve(x0, u_prev, method="bnb")
            limited = problem.solve(x0, u_prev, method="bnb", max_nodes=3)
        else:
            exact, limited = exact_solver(x0, u_prev), limited_solver(x0, u_prev)
        assert exact.status == "optimal" and 0.0 <= exact.extra["gap"] <= 2 * PRUNE_TOL
        gap = limited.extra["gap"]
        assert gap >= 0.0
        if limited.status == "optimal":
            assert gap <= 2 * PRUNE_TOL
            continue
        seen["stopped"] += 1
        assert limited.status == "user_limit" and limited.cost >= exact.cost * (1 - 1e-9)
        if gap < np.inf:
            seen["finite gap"] += 1
            bound = limited.extra["qp_value"] * (1.0 - gap)
            assert bound <= exact.extra["qp_value"] * (1.0 + 1e-9) + 1e-12
    assert seen["stopped"] >= 3 and seen["finite gap"] >= 3, seen


def test_a_search_stopped_before_its_root_proves_nothing():
    problem = hm.examples.seron2005(6)
    x0, u_prev = [0.3, -1.2, 0.8], -0.2
    exact = problem.solve(x0, u_prev, method="bnb")
    timed = problem.solve(x0, u_prev, method="bnb", time_limit=1e-9, incumbent=exact.modes)
    assert timed.status == "user_limit" and timed.extra["gap"] == np.inf

