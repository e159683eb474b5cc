"""Soft state bounds: an exact l1 penalty (``soft_weight``) with a small quadratic term.

Every exact method ('enumerate', 'miqp', 'bnb') solves the softened problem to the same optimum as
enumeration, the reported slack is the re-simulated violation, the penalty is exact (a large
enough weight gives the hard answer, zero slack), a state the hard bounds cannot handle is
solved, and a closed loop under a disturbance that breaks the hard problem runs through.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_general import _solves, random_system

import hybridmpc as hm
from hybridmpc import examples
from hybridmpc.control import RecedingHorizonController
from hybridmpc.simulate import SimulationError, simulate

REL, ABS = 1e-6, 1e-9


def _soft_two_mode(weight=10.0, **kw):
    """Bemporad-Morari's two-mode plant with tight state bounds |x| <= 0.3."""
    return examples.bemporad_morari1999(4, state_bounds=(-0.3, 0.3), soft_weight=weight, **kw)


def _check(problem, x0, u_prev, sol):
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    assert ev.violation <= 1e-6
    assert sol.cost == pytest.approx(ev.cost, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(sol.slack, ev.slack, atol=1e-12)
    viol = np.maximum(0.0, np.maximum(sol.states[1:] - problem.x_hi, problem.x_lo - sol.states[1:]))
    np.testing.assert_allclose(sol.slack, np.where(problem.soft, viol, 0.0), atol=1e-12)
    assert np.all(viol[:, ~problem.soft] <= 1e-6)  # hard components stay within their bounds


def test_every_exact_method_agrees_on_a_violated_soft_bound():
    problem = _soft_two_mode()
    x0 = [2.5, 0.5]
    with pytest.raises(hm.InfeasibleError):
        problem.replace(soft_weight=None).solve(x0, method="enumerate")
    ref = problem.solve(x0, method="enumerate", solver="daqp")
    assert ref.slack.max() > 0.1  # the bound is violated, as little as the weight asks
    for name, sol in _solves(problem, x0, None).items():
        assert sol.cost == pytest.approx(ref.cost, rel=REL, abs=ABS), name
        assert sol.status == "optimal"
        _check(problem, x0, None, sol)


@pytest.mark.parametrize("seed, nu", [(11, 2), (12, 1), (13, 3)])
def test_random_systems_with_soft_bounds_agree_with_enumeration(seed, nu):
    rng = np.random.default_rng(seed)
    system = random_system(rng, nu=nu, n_modes=2)
    problem = hm.HorizonProblem(system, 3, np.eye(2), 0.1 * np.eye(nu) if nu > 1 else 0.1,
                                rate_limit=1.0, input_bounds=(-1.0, 1.0), state_bounds=(-0.4, 0.4),
                                soft_weight=[2.0, np.inf], terminal=None)
    solved = used = 0
    for _ in range(40):
        x0, u_prev = rng.uniform(-1.5, 1.5, 2), rng.uniform(-0.5, 0.5, nu)
        try:
            ref = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
        except hm.InfeasibleError:
            continue
        solved += 1
        used += ref.slack.max() > 1e-6
        for name, sol in _solves(problem, x0, u_prev).items():
            assert sol.cost == pytest.approx(ref.cost, rel=REL, abs=ABS), (name, x0, u_prev)
            _check(problem, x0, u_prev, sol)
        if solved >= 3 and used:  # was `solved == 3`: seed 11 needs slack first at its 8th state and
            break                 # then ran all 40 states (10 s); it now stops there (3 s)
    assert solved >= 3 and used >= 1  # some of the states needed slack


def test_the_penalty_is_exact_and_never_above_the_hard_optimum():
    system = random_system(np.random.default_rng(7), nu=2, n_modes=2)
    free = hm.HorizonProblem(system, 4, np.eye(2), 0.01 * np.eye(2), input_bounds=(-2, 2), terminal=None)
    x0 = np.array([1.2, -0.8])
    peak = np.abs(free.solve(x0, method="enumerate").states[1:, 0]).max()
    hard = free.replace(state_bounds=([-0.5 * peak, -np.inf], [0.5 * peak, np.inf]))
    h = hard.solve(x0, method="enumerate", solver="daqp")
    assert np.abs(h.states[1:, 0]).max() == pytest.approx(0.5 * peak, abs=1e-7)  # the bound is active
    big = hard.replace(soft_weight=[1e3, np.inf])
    for method in ("enumerate", "bnb", "miqp"):
        s = big.solve(x0, method=method)
        assert s.cost == pytest.approx(h.cost, rel=1e-7), method
        assert s.slack.max() <= 1e-7
    small = hard.replace(soft_weight=[1e-2, np.inf]).solve(x0, method="bnb")
    assert small.cost < h.cost - 1e-6 and small.slack.max() > 1e-3  # a cheap bound is violated


def test_only_the_weighted_components_are_soft():
    problem = _soft_two_mode([10.0, np.inf])
    assert problem.soft.tolist() == [True, False] and problem.n_slack == 4
    with pytest.raises(hm.InfeasibleError, match=r"the hard state bounds \[-inf, -0.3\] <= x <= \[inf, 0.3\]"):
        problem.solve([2.5, 0.5], method="bnb")
    sol = problem.solve([0.2, 0.25], method="bnb")
    assert np.all(sol.slack[:, 1] == 0.0)


def test_soft_answers_scale_with_the_data():
    """Data scaled by s (the l1 weight by 1/s, so that the penalty keeps its share) gives s^2 the cost:
    the working unit (HorizonProblem.unit_for) rescales slacks and weights consistently."""
    base = _soft_two_mode()
    x0 = np.array([2.5, 0.5])
    ref = base.solve(x0, method="enumerate", solver="daqp").cost
    for s in (1e-4, 1e4):
        p = examples.bemporad_morari1999(4, state_bounds=(-0.3 * s, 0.3 * s), soft_weight=10.0 * s,
                                         input_bounds=(-s, s))
        p = p.replace(system=p.system.scaled(1.0 / s))
        for method in ("enumerate", "bnb", "miqp"):
            assert p.solve(s * x0, method=method).cost == pytest.approx(s * s * ref, rel=1e-6), (s, method)


def test_a_disturbed_closed_loop_stays_feasible_with_soft_bounds():
    hard = examples.bemporad_morari1999(3, state_bounds=(-0.5, 0.5))
    kick = np.zeros((8, 2))
    kick[2] = [0.0, 1.5]  # pushes x2 far beyond its bound
    x0 = [0.4, 0.2]
    with pytest.raises(SimulationError, match="failed at step 3"):
        simulate(hard.system, RecedingHorizonController(hard, "bnb", fallback=False), x0, steps=8,
                    disturbance=kick)
    soft = hard.replace(soft_weight=20.0)
    frame = simulate(soft.system, RecedingHorizonController(soft, "bnb", fallback=False), x0, steps=8,
                        disturbance=kick)
    assert len(frame) == 8
    assert frame["slack"].iloc[3] > 0.1 and frame["slack"].iloc[:3].max() == 0.0


@pytest.mark.parametrize("kw, match", [
    (dict(soft_weight=1.0), "soft_weight: state component 1 has a finite weight but no finite state bound"),
    (dict(state_bounds=(-1, 1), soft_weight=-1.0), r"soft_weight: expected a number > 0"),
    (dict(state_bounds=(-1, 1), soft_weight=1.0, soft_quadratic=0.0), r"soft_quadratic: expected a number > 0"),
    (dict(state_bounds=(-1, 1), soft_weight=[1.0, 2.0]), r"soft_weight: expected .*3"),
])
def test_bad_soft_data(kw, match):
    with pytest.raises(hm.ModelError, match=match):
        examples.seron2005(3, **kw)


def test_svd_says_it_takes_no_soft_bounds():
    p = examples.seron2005(3, state_bounds=(-5.0, 5.0), soft_weight=1.0)
    with pytest.raises(hm.ModelError, match="svd: soft state bounds"):
        p.solve(examples.SERON2005_X0, examples.SERON2005_U_PREV, method="svd")
    assert "soft_weight=[1, 1, 1]" in repr(p)
    assert p.replace(horizon=4).soft_weight.tolist() == [1.0, 1.0, 1.0]


def test_default_soft_quadratic_of_a_tiny_q_is_positive():
    """The default ``soft_quadratic`` is 1e-2 lambda_max(Q); a Q of denormal size must not make it
    underflow to 0 (hypothesis found Q = diag(5e-324, 0, 0) refused with an error about an argument
    the user never gave)."""
    p = examples.seron2005(2, Q=np.diag([5e-324, 0.0, 0.0]))
    assert p.soft_rho > 0
    assert examples.seron2005(2, Q=np.zeros((3, 3))).soft_rho == 1e-2
    assert examples.seron2005(2, Q=np.eye(3)).soft_rho == pytest.approx(1e-2)
