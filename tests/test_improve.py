"""Improving a feasible answer in 'bnb' (:mod:`hybridmpc.methods.bnb.improve`): the modes the true
system follows after a stopped search, and the option ``improve`` (windows of stages searched
exactly around the first incumbent)."""

from __future__ import annotations

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.bench.problems import sample_instances


def _state(index):
    """The ``index``-th state of the harness's ball-and-paddle instances."""
    return np.asarray(sample_instances(6, problem="ball_and_paddle")[index].x0)


def _sequence_cost(problem, theta, modes):
    """The condensed QP (16)-(17) of ``modes`` (1-based) solved by Clarabel: its optimal value (inf
    when infeasible, also where rows without a free input, e.g. x_0's region, exclude it)."""
    from hybridmpc.condense import condenser
    from hybridmpc.qp import solve_qp

    qp = condenser(problem).qp(tuple(int(m) - 1 for m in modes))
    if not qp.admits(theta):
        return np.inf
    res = solve_qp(qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta), solver="clarabel")
    return res.value + qp.offset(theta)


def test_a_stopped_answer_follows_the_true_systems_cheaper_modes():
    # ball and paddle, set state 2 at N = 5: the QP of [3, 4, 2, 2, 2] (8.4996) ends its stage-1 plan on
    # the boundary where sliding (mode 4) meets sticking (1) with the same dynamics; the true
    # system sticks, and the QP of [3, 1, 2, 2, 2] is the optimum (8.2928)
    problem = hm.examples.ball_and_paddle(5)
    x0 = _state(2)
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
    from hybridmpc.methods.bnb.improve import follow_modes
    from hybridmpc.methods.bnb.method import problem_cache

    problem = hm.examples.ball_and_paddle(5)
    x0 = _state(2)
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


def test_improve_reaches_the_optimum_from_a_poor_incumbent():
    # set state 5 at N = 5: the incumbent [2, 1, 3, 2, 2] (QP 18.028) followed is [2, 1, 1, 2, 2]
    # (17.667); windows of two stages reach the optimum [3, 1, 3, 2, 2] (11.758) before the search
    problem = hm.examples.ball_and_paddle(5)
    x0 = _state(5)
    theta = problem.theta(x0)
    poor = [2, 1, 3, 2, 2]
    exact = problem.solve(x0, method="bnb")
    followed = problem.solve(x0, method="bnb", incumbent=poor, max_nodes=1, improve=False)
    improved = problem.solve(x0, method="bnb", incumbent=poor, max_nodes=1, improve=True)
    assert followed.status == improved.status == "user_limit" and exact.status == "optimal"
    assert followed.extra["improve"] is None
    assert followed.cost > exact.cost * 1.4  # (17.667 against 11.758)
    done = improved.extra["improve"]
    assert done.start == pytest.approx(_sequence_cost(problem, theta, poor), rel=1e-7)
    assert done.complete and done.sweeps >= 2 and done.windows == done.sweeps * 4
    assert improved.cost == pytest.approx(exact.cost, rel=1e-7) and done.value == pytest.approx(exact.cost, rel=1e-7)
    assert improved.cost == pytest.approx(_sequence_cost(problem, theta, improved.modes), rel=1e-7)
    assert [m + 1 for m in done.sequence] == improved.modes.tolist()
    # a window as wide as the horizon is the whole search: one sweep finds the optimum, the second
    # confirms it
    wide = problem.solve(x0, method="bnb", incumbent=poor, max_nodes=1, improve=9)
    assert wide.cost == pytest.approx(exact.cost, rel=1e-7) and wide.extra["improve"].windows == 2


def test_improve_leaves_an_infeasible_incumbent_to_the_search():
    problem = hm.examples.ball_and_paddle(5)
    x0 = _state(5)
    ceiling = [5, 5, 5, 5, 5]  # the ball sticking on the ceiling from the start: infeasible
    assert not np.isfinite(_sequence_cost(problem, problem.theta(x0), ceiling))
    exact = problem.solve(x0, method="bnb")
    sol = problem.solve(x0, method="bnb", incumbent=ceiling, improve=True)
    assert sol.status == "optimal" and sol.cost == pytest.approx(exact.cost, rel=1e-9)
    done = sol.extra["improve"]
    assert done.start == done.value == np.inf and done.windows == 0 and not done.complete


def test_improve_stops_at_the_time_limit():
    problem = hm.examples.ball_and_paddle(5)
    x0 = _state(5)
    sol = problem.solve(x0, method="bnb", incumbent=[2, 1, 3, 2, 2], improve=True, time_limit=1e-9)
    done = sol.extra["improve"]
    assert sol.status == "user_limit" and not done.complete and done.windows == 0
    assert sol.cost <= done.start * (1 + 1e-9)


def test_improve_needs_an_incumbent():
    problem = hm.examples.ball_and_paddle(3)
    with pytest.raises(hm.ModelError, match=r"improve: improves an incumbent; give one \(incumbent= a mode "
                                            r"sequence, or 'dive'\)"):
        problem.solve(_state(2), method="bnb", improve=True)
    assert problem.solve(_state(2), method="bnb", improve=False).extra["improve"] is None


@pytest.mark.parametrize("bad", [0, -2, 1.5, "yes"])
def test_improve_option_is_checked(bad):
    problem = hm.examples.ball_and_paddle(3)
    with pytest.raises(hm.ModelError, match=r"improve: expected True, False or a window width \(a positive integer\)"):
        problem.solve(_state(2), method="bnb", improve=bad)


@pytest.mark.parametrize("name", sorted(hm.examples.PROBLEMS))
def test_improve_against_enumeration(name):
    """On every problem of the set at N = 3 (4 with at most 3 modes): from the dearest feasible sequence an improved
    answer is never below enumeration's optimum and its reported modes' QP is its cost; a window as
    wide as the horizon is the whole search and finds the optimum."""
    from hybridmpc.condense import condenser

    problem = hm.examples.problem(name, 3)
    if problem.system.n_modes <= 3:  # (at N = 3 the set's first states have one feasible sequence on some)
        problem = hm.examples.problem(name, 4)
    ran = 0
    for inst in sample_instances(5, problem=name):
        x0, u_prev = np.asarray(inst.x0), inst.u_prev
        try:
            exact = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
        except hm.InfeasibleError:
            continue
        theta = problem.theta(x0, u_prev)
        costs = {seq: _sequence_cost(problem, theta, [m + 1 for m in seq])
                 for seq in condenser(problem).sequences()}
        feasible = sorted((c, seq) for seq, c in costs.items() if np.isfinite(c))
        # the dearest feasible sequence that is not an optimum: a poor incumbent
        start = [m + 1 for m in feasible[-1][1]] if feasible and feasible[-1][0] > exact.cost * (1 + 1e-6) else None
        if start is None:
            continue
        ran += 1
        for width in (True, problem.horizon):
            sol = problem.solve(x0, u_prev, method="bnb", incumbent=start, max_nodes=1, improve=width)
            assert sol.cost >= exact.cost * (1 - 1e-7) - 1e-9, (name, inst.index, width)
            assert sol.cost == pytest.approx(_sequence_cost(problem, theta, sol.modes), rel=1e-6, abs=1e-9)
            if width == problem.horizon:
                assert sol.cost == pytest.approx(exact.cost, rel=1e-6, abs=1e-9), (name, inst.index)
    if not ran:  # (the guard against a test that checks nothing)
        pytest.skip(f"{name}: at these states every feasible sequence is optimal, nothing to improve")


def test_improve_is_logged(caplog):
    problem = hm.examples.ball_and_paddle(5)
    with caplog.at_level("INFO", logger="hybridmpc.methods.bnb"):
        problem.solve(_state(5), method="bnb", incumbent=[2, 1, 3, 2, 2], max_nodes=1, improve=True)
    lines = [r.getMessage() for r in caplog.records if r.name == "hybridmpc.methods.bnb"]
    assert any(m.startswith("bnb: improve 18.0278 -> 11.758 in ") and "windows of 2 stages" in m for m in lines), lines
