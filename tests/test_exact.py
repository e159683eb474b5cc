"""Exactness: MIQP and enumeration agree; returned inputs are feasible through the true backlash."""

import numpy as np
import pytest
from helpers import random_states

import hybridmpc as hm
from hybridmpc.bounds import big_m
from hybridmpc.examples import saturated_input, seron2005, two_mode_pwa
from hybridmpc.methods.miqp import model

REL = 1e-6


def assert_feasible(problem, x0, u_prev, sol):
    """Re-simulate through the true system: rate limit (10), terminal constraint (12)."""
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    du = np.diff(np.r_[u_prev, sol.inputs])
    assert np.max(np.abs(du)) <= problem.rate_limit + 1e-7
    if problem.terminal is not None:
        assert np.max(np.abs(problem.terminal @ ev.states[-1])) <= 1e-6
    lo, hi = problem.input_bounds
    assert np.all(sol.inputs >= lo - 1e-7) and np.all(sol.inputs <= hi + 1e-7)
    assert ev.cost == pytest.approx(sol.cost, rel=1e-9)


# the default tier: 12 states at N = 2, the first 6 of the same 12 at N = 3..5 (a SCIP solve takes
# 0.3 s there: 12 states were 20 s); 200 states at N = 4, 5 in the slow tier
@pytest.mark.parametrize("N, n, seed", [(2, 12, 14), (3, 6, 15), (4, 6, 16), (5, 6, 17),
                                        pytest.param(4, 200, 204, marks=pytest.mark.slow),
                                        pytest.param(5, 200, 205, marks=pytest.mark.slow)])
def test_miqp_equals_enumeration_on_random_states(N, n, seed, paper_problems):
    problem = paper_problems[N]
    for x0, u_prev in random_states(problem, n, seed=seed):
        e = problem.solve(x0, u_prev, method="enumerate")
        m = problem.solve(x0, u_prev, method="miqp")
        assert m.cost == pytest.approx(e.cost, rel=REL, abs=1e-9), (x0, u_prev)
        assert e.status == m.status == "optimal"
        assert_feasible(problem, x0, u_prev, e)
        assert_feasible(problem, x0, u_prev, m)
        assert len(e.inputs) == N and set(e.modes) <= {1, 2, 3}


def test_miqp_equals_enumeration_at_n6():
    problem = seron2005(6)
    for x0, u_prev in random_states(problem, 4, seed=6):
        e = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
        m = problem.solve(x0, u_prev, method="miqp")
        assert m.cost == pytest.approx(e.cost, rel=REL, abs=1e-9), (x0, u_prev)
        assert_feasible(problem, x0, u_prev, m)


@pytest.mark.parametrize("make", [lambda: two_mode_pwa(4), lambda: saturated_input(4)],
                         ids=["two_mode_pwa", "saturated_input"])
def test_miqp_equals_enumeration_on_other_pwa_systems(make):
    problem = make()
    rng = np.random.default_rng(7)
    for _ in range(15):
        x0 = rng.uniform(-2, 2, problem.system.nx)
        u_prev = rng.uniform(-0.5, 0.5)
        e = problem.solve(x0, u_prev, method="enumerate")
        m = problem.solve(x0, u_prev, method="miqp")
        assert m.cost == pytest.approx(e.cost, rel=REL, abs=1e-9)
        assert_feasible(problem, x0, u_prev, e)
        assert_feasible(problem, x0, u_prev, m)


def test_pruning_does_not_change_the_optimum(paper_problems):
    problem = paper_problems[4]
    for x0, u_prev in random_states(problem, 10, seed=11):
        a = problem.solve(x0, u_prev, method="enumerate", prune=True)
        b = problem.solve(x0, u_prev, method="enumerate", prune=False)
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
        assert b.n_pruned + b.n_qp == b.n_sequences == 81
        assert a.n_qp + a.n_pruned == 81


def test_pruning_drops_infeasible_prefixes():
    problem = seron2005(4)
    # far from the dead zone: u_0 in [0.5, 2.5] cannot push down (u <= z + l = 0.2)
    sol = problem.solve([0.5, 0.0, 0.0], 1.5, method="enumerate")
    assert sol.n_pruned > 0
    assert sol.n_qp + sol.n_pruned == sol.n_sequences


def test_daqp_leaf_solver_agrees(paper_problems):
    problem = paper_problems[3]
    for x0, u_prev in random_states(problem, 10, seed=3):
        a = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
        b = problem.solve(x0, u_prev, method="enumerate")
        assert a.cost == pytest.approx(b.cost, rel=1e-7)


def test_restrictions_never_lower_the_optimum(paper_problems):
    problem = paper_problems[4]
    restricted = problem.restricted()
    last_only = problem.restricted(no_deadzone=False)
    for x0, u_prev in random_states(problem, 10, seed=5):
        exact = problem.solve(x0, u_prev).cost
        try:
            assert last_only.solve(x0, u_prev).cost >= exact * (1 - 1e-9)
            assert restricted.solve(x0, u_prev).cost >= exact * (1 - 1e-9)
        except hm.InfeasibleError:
            pass


@pytest.mark.parametrize("method", ["enumerate", "miqp"])
def test_unreachable_terminal_constraint_raises(method):
    problem = seron2005(5)
    with pytest.raises(hm.InfeasibleError, match=r"z_N .* > 0") as info:
        problem.solve([10.0, 0.0, 0.0], 10.3, method=method)
    np.testing.assert_allclose(info.value.x0, [10.0, 0.0, 0.0])
    assert info.value.u_prev == 10.3


def test_mld_model_is_dpp_and_resolve_matches_fresh_model(paper_problems):
    problem = paper_problems[3]
    mld = model(problem)
    assert mld.problem.is_dpp()
    states = random_states(problem, 3, seed=21)
    costs = [problem.solve(x0, u, method="miqp").cost for x0, u in states]
    assert model(problem) is mld  # built once
    for (x0, u), c in zip(states, costs):
        fresh = seron2005(3)
        assert fresh.solve(x0, u, method="miqp").cost == pytest.approx(c, rel=1e-7)


def test_big_m_constants_are_inspectable_and_valid(paper_problems):
    problem = paper_problems[4]
    for x0, u_prev in random_states(problem, 10, seed=9):
        theta = problem.theta(x0, u_prev)
        bm = big_m(problem, theta)
        sol = problem.solve(x0, u_prev)
        # the optimal trajectory lies inside the boxes the constants come from
        assert np.all(sol.inputs >= bm.u_lo - 1e-9) and np.all(sol.inputs <= bm.u_hi + 1e-9)
        assert np.all(sol.states >= bm.x_lo - 1e-9) and np.all(sol.states <= bm.x_hi + 1e-9)
        frame = bm.to_frame()
        assert set(frame.columns) == {"stage", "mode", "kind", "row", "M"}
        assert np.all(np.isfinite(frame.M)) and np.all(frame.M >= 0)


def test_gurobi_when_installed(paper_problems):
    from hybridmpc.methods.miqp import installed_miqp_solvers

    if "GUROBI" not in installed_miqp_solvers():
        pytest.skip("gurobipy not installed")
    problem = paper_problems[3]
    for x0, u_prev in random_states(problem, 5, seed=2):
        g = problem.solve(x0, u_prev, method="miqp", solver="GUROBI")
        e = problem.solve(x0, u_prev, method="enumerate")
        assert g.cost == pytest.approx(e.cost, rel=REL)
