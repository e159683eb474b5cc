"""Working units (HorizonProblem.unit): a problem far from order one is solved in scaled units.

The map ``x -> x / s``, ``u -> u / s`` takes the problem (7)-(14) onto :meth:`HorizonProblem.scaled`
with the optimal value divided by ``s^2`` and the same mode sequence; ``solve`` uses it when the
data or the state are far from one (HorizonProblem.unit_for) and re-simulates the answer in the
caller's units.
"""

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.examples import saturated_input, seron2005, two_mode_pwa
from hybridmpc.methods import prepare

STATES = {3: [(np.array([0.1, 1.0, 1.0]), 0.05), (np.array([-0.3, -1.5, 0.7]), 0.2)],
          2: [(np.array([1.0, -0.5]), 0.1), (np.array([-0.7, 0.9]), -0.2)]}


@pytest.mark.parametrize("make", [lambda: seron2005(3), lambda: two_mode_pwa(3), lambda: saturated_input(3)],
                         ids=["backlash", "two-mode", "saturation"])
@pytest.mark.parametrize("s", [1e-3, 7.0])
def test_scaled_problem_has_the_scaled_optimum(make, s):
    problem = make()
    scaled = problem.scaled(s)
    assert scaled.unit == 1.0 and scaled.working is scaled
    for x0, u_prev in STATES[problem.system.nx]:
        ref = problem.solve(x0, u_prev, method="enumerate")
        sol = scaled.solve(x0 / s, u_prev / s, method="enumerate")
        assert sol.cost * s ** 2 == pytest.approx(ref.cost, rel=1e-7)
        # the same trajectory (the mode labels can differ where it touches a region boundary)
        np.testing.assert_allclose(sol.inputs * s, ref.inputs, rtol=1e-5, atol=1e-7)


def _scaled_paper(s: float, rate: float = 1.0, **kw) -> hm.HorizonProblem:
    """The Section 4 problem with its backlash scaled by ``s`` (and the rate limit ``rate * s``)."""
    bl = hm.Backlash(1.0, 0.3 * s, -0.3 * s)
    return hm.HorizonProblem(hm.BacklashSystem(hm.examples.seron2005_plant(), bl), 3, np.eye(3), 0.01, rate * s, **kw)


def test_auto_unit_follows_the_state_and_the_data_not_the_rate_limit():
    paper = seron2005(3)
    assert paper.unit == 1.0 and paper.working is paper and paper.data_scale == pytest.approx(0.3)
    for rate in (1.0, 50.0, 1 / 60, 1e-4, 1e3, 1e6):
        assert seron2005(3, rate_limit=rate).unit == 1.0, rate  # a rate limit bounds no state
    small = _scaled_paper(1e-4)
    assert small.unit == 2.0 ** -15  # the backlash's crossings, 3e-5
    theta = small.theta(np.array([0.1, 1.0, 1.0]) * 1e-4, 0.05e-4)
    assert small.unit_for(theta) == 2.0 ** -13  # the state, 1e-4, is larger than the data
    assert small.unit_for(small.theta([0.0, 1.0, 1.0], 0.0)) == 1.0  # a state of order one
    assert small.replace(system=seron2005(3).system).unit == 1.0  # 'auto' is re-derived, not copied
    assert _scaled_paper(1e-4, unit=None).unit_for(theta) == 1.0
    assert seron2005(3, unit=0.25).unit_for(theta) == 0.25
    w = small.working
    assert w.rate_limit == pytest.approx(1e-4 / 2.0 ** -15) and w.system.backlash.right == 0.3e-4 / 2.0 ** -15


def test_solutions_come_back_in_the_callers_units():
    s = 1e-4
    problem = hm.HorizonProblem(hm.BacklashSystem(hm.examples.seron2005_plant(), hm.Backlash(1.0, 0.3 * s, -0.3 * s)),
                                3, np.eye(3), 0.01, 1.0 * s)
    x0, u_prev = np.array([0.1, 1.0, 1.0]) * s, 0.05 * s
    ref = seron2005(3).solve(x0 / s, u_prev / s, method="bnb")
    for method in ("enumerate", "bnb", "svd"):
        sol = problem.solve(x0, u_prev, method=method)
        assert sol.extra["unit"] == problem.unit_for(problem.theta(x0, u_prev)) == 2.0 ** -13
        ev = problem.evaluate(x0, u_prev, sol.inputs)
        assert ev.cost == sol.cost and ev.violation == sol.violation <= problem.feasibility_tol(x0, u_prev)
        np.testing.assert_allclose(sol.states, ev.states)
        if method != "svd":
            assert sol.cost == pytest.approx(ref.cost * s ** 2, rel=1e-7)
    # the tolerance is relative to the unit (2^-13 here), not to 1
    assert problem.feasibility_tol(x0, u_prev) == pytest.approx(1e-6 * 2.0 ** -13)


def test_unscaled_interior_point_qps_are_wrong_and_the_library_recovers():
    """Why the unit (and enumeration's DAQP polish) exist: at data scale 1e-4 Clarabel's absolute
    tolerances stop the sequence QPs early (measured: relative cost errors of 3e-5 .. 7e-4); the
    working unit makes them exact, and without it (unit=None) the polish of the winner does (and
    ``solve_qp`` itself, which solves a small answer again at its own scale)."""
    from hybridmpc.condense import condenser
    from hybridmpc.qp import _clarabel_once, solve_qp

    s = 1e-4
    make = lambda unit: hm.HorizonProblem(  # noqa: E731
        hm.BacklashSystem(hm.examples.seron2005_plant(), hm.Backlash(1.0, 0.3 * s, -0.3 * s)),
        3, np.eye(3), 0.01, 1.0 * s, unit=unit)
    x0, u_prev = np.array([-0.3, -1.5, 0.7]) * s, 0.2 * s
    exact = seron2005(3).solve(x0 / s, u_prev / s, method="enumerate").cost * s ** 2
    scaled = make("auto").solve(x0, u_prev, method="enumerate")
    raw_problem = make(None)
    raw = raw_problem.solve(x0, u_prev, method="enumerate")
    assert scaled.cost == pytest.approx(exact, rel=1e-8)
    assert raw.cost == pytest.approx(exact, rel=1e-8) and raw.extra["polished"]
    qp = condenser(raw_problem).qp(tuple(raw.modes - 1))
    theta = raw_problem.theta(x0, u_prev)
    data = qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta)
    once = _clarabel_once(*data, None)
    assert abs(once.value + qp.offset(theta) - exact) / exact > 1e-6  # one Clarabel solve, at scale 1e-4
    # solve_qp solves an answer that small again at its own scale (qp.SMALL_ANSWER): exact
    res = solve_qp(*data, solver="clarabel")
    assert abs(res.value + qp.offset(theta) - exact) / exact < 1e-9


def test_infeasible_in_scaled_units_names_the_callers_state():
    problem = _scaled_paper(1e-4, rate=1e-5)
    x0, u_prev = np.array([0.0, 1.0, 1.0]) * 1e-4, 1e-4
    assert problem.unit_for(problem.theta(x0, u_prev)) != 1.0
    for method in ("enumerate", "bnb"):
        with pytest.raises(hm.InfeasibleError, match=r"u_prev = 0.0001 \(N = 3\)") as info:
            problem.solve(x0, u_prev, method=method)
        assert info.value.u_prev == 1e-4 and "rate limit |du| <= 1e-09" in str(info.value)


def test_prepare_builds_the_working_problem():
    problem = _scaled_paper(1e-4)
    prepare(problem, "bnb")
    assert problem.working is not problem
    assert "bnb" in problem.working.cache and "bnb" not in problem.cache
