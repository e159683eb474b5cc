"""Region boundaries of discontinuous PWA systems (see Boundaries in :mod:`hybridmpc.systems`).

The first listed mode owns a shared boundary; where the dynamics jump there, every exact method
must return inputs that the true system follows in the modes reported, labelled 'optimal' only
within 1e-6 of a proven lower bound. The oracle here is independent of the library's
formulations: one CVXPY/Clarabel QP per mode sequence over the stacked trajectory, on the closed
regions (a lower bound on the true infimum) and with the jump rows tightened by the margin (a
cost the true system attains).
"""

from __future__ import annotations

import functools
import itertools
import warnings

import cvxpy as cp
import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.boundaries import StrictSystem, strict
from hybridmpc.errors import InfeasibleError
from hybridmpc.methods._common import OPTIMAL_RTOL
from hybridmpc.systems import BOUNDARY_MARGIN, REGION_TOL, jump_rows

DT, MU = 0.2, 1.5
X0, U_PREV = [1.1521583780159674, 0.5110817523074513], 0.04952925393264174
#: inputs from the report: the true system follows them with zero violation at cost 7.256476
W = [-0.9276333234602673, -2.4276333234570266, -1.2394027745432996, 0.018083791716313247]


def friction_system(flip: bool = False) -> hm.PWASystem:
    A, B = np.array([[1, DT], [0, 0.95]]), np.array([0.5 * DT * DT, DT])
    c = np.array([-0.5 * MU * DT * DT, -MU * DT])
    modes = [hm.PWAMode(A, B, -c, [[0, 1]], [0], [0]), hm.PWAMode(A, B, c, [[0, -1]], [0], [0])]
    return hm.PWASystem(modes[::-1] if flip else modes)


def friction(horizon: int = 4, **kw) -> hm.HorizonProblem:
    args = dict(rate_limit=1.5, input_bounds=(-3, 3), state_bounds=([-4, -3], [4, 3]), P=np.diag([2, 0.5]),
                terminal=None)
    args.update(kw)
    return hm.HorizonProblem(friction_system(), horizon, np.diag([1, 0.2]), 0.05, **args)


def oracle(problem: hm.HorizonProblem, x0, u_prev, margin: float = 0.0, x_ref=None):
    """min over mode sequences of (13) on the closed regions (``margin = 0``) or with every jump row
    tightened by ``margin |a|``; inf when no sequence is feasible. Written from the problem's data
    alone (stacked states and inputs, one CVXPY problem per sequence, Clarabel)."""
    sys, N, nx, nu = problem.system, problem.horizon, problem.nx, problem.nu
    x0 = np.asarray(x0, dtype=float)
    xr = np.zeros((N + 1, nx)) if x_ref is None else np.broadcast_to(np.asarray(x_ref, float), (N + 1, nx))
    best = np.inf
    for seq in itertools.product(range(sys.n_modes), repeat=N):
        u = cp.Variable((N, nu))
        x = [x0]
        cons = []
        for j, i in enumerate(seq):
            m = sys.modes[i]
            norms = np.linalg.norm(np.hstack([m.Ex, m.Eum]), axis=1)
            e = m.e - margin * norms * sys.jumps[i]
            if m.e.size:
                cons.append(m.Ex @ x[j] + m.Eum @ u[j] <= e)
            x.append(m.A @ x[j] + m.Bm @ u[j] + m.c)
        prev = np.atleast_1d(0.0 if u_prev is None else u_prev)
        for j in range(N):
            du = u[j] - (prev if j == 0 else u[j - 1])
            fin = np.isfinite(problem.rate)
            if fin.any():
                cons.append(cp.abs(du[fin]) <= problem.rate[fin])
            lo, hi = np.isfinite(problem.u_lo), np.isfinite(problem.u_hi)
            if lo.any():
                cons.append(u[j][lo] >= problem.u_lo[lo])
            if hi.any():
                cons.append(u[j][hi] <= problem.u_hi[hi])
            lo, hi = np.isfinite(problem.x_lo), np.isfinite(problem.x_hi)
            if lo.any():
                cons.append(x[j + 1][lo] >= problem.x_lo[lo])
            if hi.any():
                cons.append(x[j + 1][hi] <= problem.x_hi[hi])
        if problem.terminal is not None:
            cons.append(problem.terminal @ x[N] == 0)
        cost = sum(cp.quad_form(x[j] - xr[j], problem.Q) + cp.quad_form(u[j], problem.Rm) for j in range(N))
        cost += cp.quad_form(x[N] - xr[N], problem.P)
        prob = cp.Problem(cp.Minimize(cost), cons)
        prob.solve(solver=cp.CLARABEL)
        if prob.status == cp.OPTIMAL:
            best = min(best, float(prob.value))
    return best


def check_followed(problem: hm.HorizonProblem, sol: hm.Solution) -> None:
    """The true system follows ``sol`` in the modes it reports, within the constraints."""
    sys = problem.system
    U = sol.inputs
    assert np.array_equal(sol.modes, sys.modes_followed(sol.states, U))
    assert np.allclose(sys.rollout_modes(sol.states[0], U, sol.modes), sol.states, atol=1e-9, rtol=0)
    assert sol.violation <= 1e-9


# --- jump rows --------------------------------------------------------------------------------
def test_jump_rows_find_the_boundaries_where_the_dynamics_jump():
    assert [j.tolist() for j in friction_system().jumps] == [[False], [True]]
    assert [j.tolist() for j in friction_system(flip=True).jumps] == [[False], [True]]  # the later mode's row
    assert hm.examples.seron2005().system.continuous  # the backlash (3) is continuous
    assert hm.examples.saturated_input().system.continuous
    assert not hm.examples.bemporad_morari1999().system.continuous  # the two rotations differ at x1 = 0
    # a scaled copy of the opposite row is the same boundary; a jump in A alone is a jump
    A = np.eye(2)
    m1 = hm.PWAMode(A, [0, 1], [0, 0], [[2, 0]], [0], [2])
    m2 = hm.PWAMode(1.1 * A, [0, 1], [0, 0], [[-0.5, 0]], [0], [-0.5])
    assert [j.tolist() for j in jump_rows([m1, m2])] == [[False], [True]]
    # dynamics that differ by a multiple of the boundary's equation agree on it: continuous
    m3 = hm.PWAMode(A + np.outer([0, 1], [1, 0]), [0, 1], [0, -1], [[-1, 0]], [0], [-1])
    assert not jump_rows([m1, m3])[1].any()


def test_strict_system_tightens_jump_rows_and_keeps_the_true_dynamics():
    sys = friction_system()
    tight = strict(sys, 1e-3)
    assert isinstance(tight, StrictSystem) and tight.true_system is sys and tight.continuous
    assert tight.modes[0].e.tolist() == [0.0] and tight.modes[1].e.tolist() == [-1e-3]
    # never thinner than what the true system's region tolerance can tell apart
    assert strict(sys, 1e-15).modes[1].e[0] == pytest.approx(-10 * REGION_TOL)
    x, u = np.array([0.3, 0.0]), 0.1
    assert np.array_equal(tight.step(x, u), sys.step(x, u))  # v = 0 belongs to mode 1
    assert sys.mode_of(x, u) == 1 and not tight.modes[1].contains(x, u)
    backlash = hm.examples.seron2005().system
    assert strict(backlash) is backlash and strict(tight, 1e-2).true_system is sys
    scaled = tight.scaled(4.0)  # the same tightened regions in units of 4
    assert isinstance(scaled, StrictSystem) and scaled.modes[1].e.tolist() == [-0.25e-3]


def test_a_point_a_hair_outside_every_region_is_a_violation_not_an_error():
    # the modes cover x1 <= 1 only; an answer 1e-8 past it is judged by the feasibility tolerance
    sys = hm.PWASystem([hm.PWAMode(np.eye(1), [1.0], [0.0], [[1.0]], [0.0], [1.0])])
    problem = hm.HorizonProblem(sys, 2, 1.0, 1.0, terminal=None, unit=None)
    assert problem.evaluate([1.0 + 1e-12], None, [0.0, 0.0]).violation == 0.0  # within REGION_TOL
    ev = problem.evaluate([1.0 + 1e-8], None, [0.0, 0.0])
    assert ev.violation == pytest.approx(1e-8, rel=1e-6)
    ev = problem.evaluate([1.5], None, [0.0, 0.0])
    assert ev.violation == pytest.approx(0.5)
    with pytest.raises(hm.ModelError, match="lies in no region"):
        sys.step(np.array([1.5]), 0.0)


def test_overlapping_regions_with_different_dynamics_are_reported_with_a_point():
    A = np.eye(1)
    low = hm.PWAMode(A, [1.0], [0.0], [[1.0]], [0.0], [1.0])     # x <= 1
    high = hm.PWAMode(A, [1.0], [0.5], [[-1.0]], [0.0], [0.0])   # x >= 0: overlaps on [0, 1]
    with pytest.warns(hm.errors.ModelWarning, match=r"regions of modes 1 and 2 overlap around \(x, u\) = \(\[0\.5\]"):
        hm.HorizonProblem(hm.PWASystem([low, high]), 2, 1.0, 1.0, input_bounds=(-1, 1), P=0, terminal=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error", hm.errors.ModelWarning)
        # the same overlap outside the state bounds, or with the same dynamics, is none
        hm.HorizonProblem(hm.PWASystem([low, high]), 2, 1.0, 1.0, input_bounds=(-1, 1), state_bounds=(1.5, 3.0),
                          P=0, terminal=None)
        same = hm.PWAMode(A, [1.0], [0.0], [[-1.0]], [0.0], [0.0])
        hm.HorizonProblem(hm.PWASystem([low, same]), 2, 1.0, 1.0, P=0, terminal=None)
        for name in ("humanoid_walls", "pendulum_wall", "bemporad_morari1999", "saturation", "seron2005"):
            hm.examples.problem(name)  # regions that meet only on boundaries within their bounds


# --- the reported case ------------------------------------------------------------------------
@pytest.mark.parametrize("method, options", [
    ("enumerate", {"solver": "daqp"}), ("enumerate", {"solver": "clarabel"}), ("bnb", {}),
    ("bnb", {"leaves": "condensed"}), ("miqp", {}),
])
def test_friction_case_is_attained_in_its_modes(method, options):
    problem = friction()
    attained = problem.evaluate(X0, U_PREV, W)
    assert attained.violation == 0.0 and attained.cost == pytest.approx(7.256476, abs=1e-6)
    sol = problem.solve(X0, U_PREV, method=method, **options)
    check_followed(problem, sol)
    assert sol.status == "optimal"
    assert sol.cost <= attained.cost  # (the closed-region answer was 8.715: 20 % above)
    assert sol.extra["bound"] <= sol.cost <= sol.extra["bound"] * (1 + OPTIMAL_RTOL)
    assert sol.extra["boundary_margin"] == BOUNDARY_MARGIN
    closed = oracle(problem, X0, U_PREV)
    assert sol.extra["bound"] == pytest.approx(closed, rel=1e-6)


def test_friction_case_through_the_controllers_and_the_persistent_solver():
    from hybridmpc.control import BnBController, RecedingHorizonController
    from hybridmpc.methods.bnb import BnBSolver
    from hybridmpc.simulate import simulate

    problem = friction()
    ref = problem.solve(X0, U_PREV, method="enumerate", solver="daqp")
    solver = BnBSolver(problem)
    sol = solver(X0, U_PREV)
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9) and sol.status == "optimal"
    check_followed(problem, sol)
    frame = simulate(problem.system, BnBController(problem), X0, U_PREV, steps=8)
    other = simulate(problem.system, RecedingHorizonController(problem, "enumerate", "daqp"), X0, U_PREV,
                                 steps=8)
    assert np.allclose(frame["u"], other["u"], atol=1e-6)


def test_a_larger_margin_moves_the_answer_off_the_boundary_and_reports_the_gap():
    problem = friction(boundary_margin=1e-2)
    sol = problem.solve(X0, U_PREV, method="enumerate", solver="daqp")
    check_followed(problem, sol)
    assert sol.status == "feasible"  # 1e-2 off the boundary costs more than 1e-6 of the bound
    assert sol.extra["gap"] == pytest.approx((sol.cost - sol.extra["bound"]) / sol.cost)
    assert 1e-6 < sol.extra["gap"] < 1e-1
    assert sol.states[1, 1] >= 1e-2 - 1e-12  # v_1 kept off v = 0 (mode 2 is followed)
    with pytest.raises(hm.ModelError, match="boundary_margin"):
        friction(boundary_margin=0.0)


def test_terminal_equality_on_a_boundary_is_no_solver_error():
    # v_N = 0 with the last stage sliding to rest: the closed optimum plans v on the boundary
    problem = friction(3, terminal=[[0.0, 1.0]], rate_limit=None)
    x0 = [0.5, 0.3]
    closed, strict = oracle(problem, x0, None), oracle(problem, x0, None, BOUNDARY_MARGIN)
    for method in ("enumerate", "bnb", "miqp"):
        sol = problem.solve(x0, None, method=method)
        check_followed(problem, sol)
        assert closed - 1e-7 <= sol.cost <= strict + 1e-6 * abs(strict)
        if sol.status == "optimal":
            assert sol.cost <= closed * (1 + OPTIMAL_RTOL) + 1e-9


def test_feasible_only_on_a_boundary_the_mode_does_not_own_is_infeasible():
    # x0 = 0 belongs to mode 1 (x+ = x + u + 1); only mode 2 (x+ = x + u) meets x_1 = 0 with u = 0
    left = hm.PWAMode(np.eye(1), [1.0], [1.0], [[1.0]], [0.0], [0.0])
    right = hm.PWAMode(np.eye(1), [1.0], [0.0], [[-1.0]], [0.0], [0.0])
    problem = hm.HorizonProblem(hm.PWASystem([left, right]), 1, 1.0, 1.0, input_bounds=(0.0, 0.0),
                                terminal=[[1.0]])
    assert problem.system.step(np.zeros(1), 0.0).tolist() == [1.0]  # the true system misses x_1 = 0
    for method in ("enumerate", "bnb", "miqp"):
        with pytest.raises(InfeasibleError, match="only on boundaries that their modes do not own"):
            problem.solve([0.0], None, method=method)


# --- random discontinuous systems -------------------------------------------------------------
def random_discontinuous(rng: np.random.Generator, *, nu: int, n_modes: int, horizon: int, terminal: bool,
                         soft: bool, scale: float = 1.0) -> hm.HorizonProblem:
    """Modes split by parallel hyperplanes ``h'x + g'u = t_k``; each side's affine term pushes
    towards the boundaries (friction-like, so optima often sit on them), and A, B jump too."""
    nx = 2
    h = rng.normal(size=nx)
    h /= np.linalg.norm(h)
    g = rng.normal(size=nu) * rng.integers(0, 2)  # input-dependent regions half of the time
    cuts = np.sort(rng.uniform(-0.5, 0.5, n_modes - 1)) * scale
    base_A = np.array([[1.0, 0.2], [0.0, 0.9]]) + 0.05 * rng.normal(size=(2, 2))
    base_B = np.vstack([np.zeros(nu), np.ones(nu)]) * 0.2 + 0.05 * rng.normal(size=(nx, nu))
    modes = []
    for k in range(n_modes):
        Ex, Eu, e = [], [], []
        if k > 0:  # above the cut below
            Ex.append(-h), Eu.append(-g), e.append(-cuts[k - 1])
        if k < n_modes - 1:  # below the cut above
            Ex.append(h), Eu.append(g), e.append(cuts[k])
        push = (0.3 if k < n_modes - 1 else -0.3) * h * scale
        A = base_A + 0.05 * rng.normal(size=(2, 2)) * rng.integers(0, 2)
        B = base_B + 0.05 * rng.normal(size=(nx, nu)) * rng.integers(0, 2)
        modes.append(hm.PWAMode(A, B if nu > 1 else B[:, 0], push + 0.05 * rng.normal(size=nx) * scale,
                                np.array(Ex), np.array(Eu) if nu > 1 else np.array(Eu)[:, 0], np.array(e)))
    system = hm.PWASystem(modes)
    kw = dict(rate_limit=1.0 * scale, input_bounds=(-1.0 * scale, 1.0 * scale),
              state_bounds=(-3.0 * scale, 3.0 * scale), P=2 * np.eye(nx), terminal=None)
    if terminal:
        kw["terminal"] = [[0.0, 1.0]]
    if soft:
        kw["soft_weight"] = 50.0 / scale
    return hm.HorizonProblem(system, horizon, np.eye(nx), 0.1 * np.eye(nu), **kw)


CASES = [dict(nu=nu, n_modes=m, horizon=n, terminal=t, soft=s)
         for nu, m, n, t, s in [(1, 2, 3, False, False), (1, 3, 2, False, False), (2, 2, 3, False, False),
                                (1, 2, 3, True, False), (3, 2, 2, False, False), (1, 2, 2, False, True),
                                (2, 3, 2, True, False), (1, 2, 1, False, False)]]


def _check_random(problem, x0, u_prev, methods, x_ref=None):
    closed = oracle(problem, x0, u_prev, x_ref=x_ref) if not problem.soft.any() else None
    strict_value = functools.cache(lambda: oracle(problem, x0, u_prev, BOUNDARY_MARGIN, x_ref))  # once per state
    costs = []
    for method in methods:
        try:
            sol = problem.solve(x0, u_prev, method=method, x_ref=x_ref)
        except InfeasibleError:
            assert closed is None or closed == np.inf or strict_value() == np.inf
            costs.append(np.inf)
            continue
        check_followed(problem, sol)
        costs.append(sol.cost)
        if closed is not None:
            strict = strict_value()
            assert closed * (1 - 1e-7) - 1e-9 <= sol.cost <= strict * (1 + 1e-6) + 1e-9, (method, closed, strict)
            if sol.status == "optimal":
                assert sol.cost <= closed * (1 + 2e-6) + 1e-9, (method, sol.cost, closed)
    finite = [c for c in costs if np.isfinite(c)]
    assert len(finite) in (0, len(costs)), costs  # all methods agree on feasibility
    if finite:
        assert max(finite) - min(finite) <= 1e-6 * max(1.0, abs(min(finite))), costs


@pytest.mark.parametrize("seed", range(len(CASES)))
def test_random_discontinuous_systems_agree_with_the_oracle(seed):
    rng = np.random.default_rng(1000 + seed)
    problem = random_discontinuous(rng, **CASES[seed])
    assert not problem.system.continuous
    for _ in range(3):
        x0 = rng.uniform(-1.0, 1.0, 2)
        u_prev = rng.uniform(-0.5, 0.5, problem.nu)
        _check_random(problem, x0, u_prev if problem.nu > 1 else float(u_prev[0]), ("enumerate", "bnb"))


@pytest.mark.parametrize("scale", [1e-4, 1e4])
def test_random_discontinuous_system_scaled(scale):
    rng = np.random.default_rng(7)
    problem = random_discontinuous(rng, nu=1, n_modes=2, horizon=3, terminal=False, soft=False, scale=scale)
    for _ in range(3):
        x0 = rng.uniform(-1.0, 1.0, 2) * scale
        _check_random(problem, x0, float(rng.uniform(-0.5, 0.5)) * scale, ("enumerate", "bnb"))


def test_random_discontinuous_tracking():
    rng = np.random.default_rng(11)
    problem = random_discontinuous(rng, nu=1, n_modes=2, horizon=3, terminal=False, soft=False)
    for _ in range(3):
        x0 = rng.uniform(-1.0, 1.0, 2)
        _check_random(problem, x0, 0.0, ("enumerate", "bnb"), x_ref=rng.uniform(-0.5, 0.5, 2))


def test_random_discontinuous_miqp_agrees():
    rng = np.random.default_rng(21)
    problem = random_discontinuous(rng, nu=2, n_modes=2, horizon=2, terminal=False, soft=False)
    x0 = rng.uniform(-1.0, 1.0, 2)
    _check_random(problem, x0, np.zeros(2), ("enumerate", "miqp", "bnb"))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(40))
def test_random_discontinuous_sweep(seed):
    rng = np.random.default_rng(5000 + seed)
    case = dict(nu=int(rng.integers(1, 4)), n_modes=int(rng.integers(2, 5)), horizon=int(rng.integers(1, 4)),
                terminal=bool(rng.integers(0, 2)), soft=bool(rng.integers(0, 2)))
    if case["n_modes"] ** case["horizon"] > 64:
        case["horizon"] = 2
    problem = random_discontinuous(rng, **case)
    for _ in range(4):
        x0 = rng.uniform(-1.0, 1.0, 2)
        u = rng.uniform(-0.5, 0.5, problem.nu)
        _check_random(problem, x0, u if problem.nu > 1 else float(u[0]), ("enumerate", "bnb", "miqp"))


def test_a_gap_between_state_regions_is_reported_with_a_point():
    """Regions x1 <= 0 and x1 >= 1 leave the hole 0 < x1 < 1 inside the bounds |x1| <= 3: a state
    there has no dynamics. Touching regions, input-dependent regions (they may bound the inputs on
    purpose) and unbounded boxes are not reported."""
    from hybridmpc.boundaries import gap

    A = np.eye(2)
    left = hm.PWAMode(A, [1.0, 0.0], [0.0, 0.0], [[1.0, 0.0]], [0.0], [0.0])      # x1 <= 0
    right = hm.PWAMode(A, [1.0, 0.0], [0.0, 0.0], [[-1.0, 0.0]], [0.0], [-1.0])   # x1 >= 1
    touching = hm.PWAMode(A, [1.0, 0.0], [0.0, 0.0], [[-1.0, 0.0]], [0.0], [0.0])  # x1 >= 0
    lo, hi, ulo, uhi = np.array([-3.0, -1.0]), np.array([3.0, 1.0]), np.array([-1.0]), np.array([1.0])
    z = gap(hm.PWASystem([left, right]), lo, hi, ulo, uhi)
    assert z is not None and 0.0 < z[0] < 1.0
    assert gap(hm.PWASystem([left, touching]), lo, hi, ulo, uhi) is None
    assert gap(hm.PWASystem([left, right]), np.array([-np.inf, -1.0]), hi, ulo, uhi) is None
    by_input = hm.PWAMode(A, [1.0, 0.0], [0.0, 0.0], [[-1.0, 0.0]], [1.0], [-1.0])  # x1 - u >= 1
    assert gap(hm.PWASystem([left, by_input]), lo, hi, ulo, uhi) is None
    with pytest.warns(hm.ModelWarning, match=r"\(x, u\) = \(\[0\.\d+, .*in no mode's region"):
        hm.HorizonProblem(hm.PWASystem([left, right]), 2, 1.0, 1.0, input_bounds=(-1, 1),
                          state_bounds=(lo, hi), P=0, terminal=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error", hm.ModelWarning)
        for name in ("humanoid_walls", "pendulum_wall", "bemporad_morari1999", "coulomb_friction"):
            hm.examples.problem(name)
