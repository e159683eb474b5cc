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


def _sequence_cost(problem, theta, modes):
    """The condensed QP (16)-(17) of ``modes`` (1-based) solved by Clarabel: its optimal value."""
    from hybridmpc.condense import condenser
    from hybridmpc.qp import solve_qp

    qp = condenser(problem).qp(tuple(int(m) - 1 for m in modes))
    res = solve_qp(qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta), solver="clarabel")
    return res.value + qp.offset(theta)


def test_a_stopped_answer_follows_the_true_systems_cheaper_modes():
    # ball and paddle, set state 2 at N = 5: the QP of [3, 4, 2, 2, 2] (8.4996) ends its stage-1 plan on
    # the boundary where sliding (mode 4) meets sticking (1) with the same dynamics; the true
    # system sticks, and the QP of [3, 1, 2, 2, 2] is the optimum (8.2928)
    problem = hm.examples.ball_and_paddle(5)
    x0 = np.asarray(sample_instances(3, problem="ball_and_paddle")[2].x0)
    theta = problem.theta(x0)
    planned = [3, 4, 2, 2, 2]
    limited = problem.solve(x0, method="bnb", incumbent=planned, time_limit=1e-9)
    exact = problem.solve(x0, method="bnb")
    assert limited.status == "user_limit" and exact.status == "optimal"
    assert limited.extra["incumbent_value"] == pytest.approx(_sequence_cost(problem, theta, planned), rel=1e-7)
    assert limited.extra["follow_qps"] >= 1
    assert limited.modes.tolist() == exact.modes.tolist() == [3, 1, 2, 2, 2]
    assert limited.cost < limited.extra["incumbent_value"] * (1 - 1e-3)
    assert limited.cost == pytest.approx(exact.cost, rel=1e-7)
    assert limited.cost == pytest.approx(_sequence_cost(problem, theta, limited.modes), rel=1e-7)
    assert limited.violation <= problem.feasibility_tol(x0, None)
    assert exact.extra["follow_qps"] == 0  # (proven optimal: nothing to follow)


def test_follow_modes_keeps_an_answer_whose_modes_the_true_system_follows():
    from hybridmpc.methods.bnb.method import follow_modes, problem_cache

    problem = hm.examples.ball_and_paddle(5)
    x0 = np.asarray(sample_instances(3, problem="ball_and_paddle")[2].x0)
    theta = problem.theta(x0)
    tree = problem_cache(problem)
    optimum = (2, 0, 1, 1, 1)
    value, inputs, _ = tree.resolve(theta, optimum, "lifted")
    seq, _, v, steps, backend = follow_modes(tree, theta, optimum, inputs, value, "lifted")
    assert (seq, v, steps, backend) == (optimum, value, 0, None)
    start = (2, 3, 1, 1, 1)
    value, inputs, _ = tree.resolve(theta, start, "lifted")
    seq, _, v, steps, backend = follow_modes(tree, theta, start, inputs, value, "lifted")
    assert seq == optimum and v < value and steps >= 1 and backend is not None
