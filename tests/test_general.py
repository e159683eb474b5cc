"""Users' own problems: multi-input PWA systems, state bounds, optional rate limits, R = 0.

Random multi-input PWA systems (seeded) are solved by every exact method ('enumerate', 'miqp',
'bnb', for any number of inputs); the optima agree with enumeration and every returned sequence is
re-simulated through the true system.
"""

from __future__ import annotations

import numpy as np
import pytest

import hybridmpc as hm

REL, ABS = 1e-6, 1e-9


def random_system(rng: np.random.Generator, nx: int = 2, nu: int = 2, n_modes: int = 2) -> hm.PWASystem:
    """A continuous PWA system whose modes split (x, u) space by parallel hyperplanes ``g'(x, u) = b_k``.

    Mode ``i`` adds ``d_i (g'(x, u) - b_i)`` to mode ``i - 1``, so neighbouring modes agree on
    their boundary: the true system's choice of mode there cannot change the trajectory (for a
    discontinuous system an optimum on a boundary is not attained, and the library says so with a
    SolverError after re-simulation).
    """
    g = rng.normal(size=nx + nu)
    cuts = np.sort(rng.uniform(-0.5, 0.5, size=n_modes - 1))
    A = rng.normal(size=(nx, nx))
    A *= 0.9 / max(1.0, np.max(np.abs(np.linalg.eigvals(A))))
    B, c = rng.normal(size=(nx, nu)), 0.2 * rng.normal(size=nx)
    modes = []
    for i in range(n_modes):
        if i > 0:
            d = 0.3 * rng.normal(size=nx)
            A, B, c = A + np.outer(d, g[:nx]), B + np.outer(d, g[nx:]), c - d * cuts[i - 1]
        rows, e = [], []
        if i > 0:
            rows.append(-g)
            e.append(-cuts[i - 1])
        if i < n_modes - 1:
            rows.append(g)
            e.append(cuts[i])
        E = np.array(rows).reshape(-1, nx + nu)
        modes.append(hm.PWAMode(A, B if nu > 1 else B[:, 0], c, E[:, :nx], E[:, nx:] if nu > 1 else E[:, nx],
                                np.array(e), f"mode {i + 1}"))
    return hm.PWASystem(modes)


def assert_feasible(problem, x0, u_prev, sol):
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    assert ev.violation <= 1e-6
    assert ev.cost == pytest.approx(sol.cost, rel=1e-9, abs=1e-12)
    lo, hi = problem.x_lo, problem.x_hi
    assert np.all(sol.states[1:] >= lo - 1e-6) and np.all(sol.states[1:] <= hi + 1e-6)


def _solves(problem, x0, u_prev):
    out = {"enumerate": problem.solve(x0, u_prev, method="enumerate"),
           "enumerate/daqp": problem.solve(x0, u_prev, method="enumerate", solver="daqp")}
    # 'bigm-lp' is left out: SCIP stalls proving optimality on one state of seed 4 (the optimum found,
    # 15495 nodes in 10 s); tests/test_formulations.py covers it on the paper's problem
    for form in ("bigm", "hull"):
        out[f"miqp/{form}"] = problem.solve(x0, u_prev, method="miqp", formulation=form)
    out["bnb"] = problem.solve(x0, u_prev, method="bnb")
    return out


@pytest.mark.parametrize("seed, nu, n_modes", [(1, 2, 2), (2, 2, 3), (3, 3, 2), (4, 1, 3)])
def test_random_multi_input_systems_agree_with_enumeration(seed, nu, n_modes):
    rng = np.random.default_rng(seed)
    system = random_system(rng, nu=nu, n_modes=n_modes)
    problem = hm.HorizonProblem(system, 3, np.eye(2), 0.1 * np.eye(nu) if nu > 1 else 0.1,
                                rate_limit=rng.uniform(0.5, 1.5, nu) if nu > 1 else 1.0, input_bounds=(-1.0, 1.0),
                                state_bounds=(-4.0, 4.0), terminal=None)
    solved = 0
    while solved < 3:
        x0, u_prev = rng.uniform(-1.5, 1.5, 2), rng.uniform(-0.5, 0.5, nu)
        try:
            ref = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
        except hm.InfeasibleError:
            continue
        solved += 1
        for name, sol in _solves(problem, x0, u_prev).items():
            assert sol.cost == pytest.approx(ref.cost, rel=REL, abs=ABS), (name, x0, u_prev)
            assert sol.inputs.shape == ((3, nu) if nu > 1 else (3,))
            assert sol.status == "optimal"
            assert_feasible(problem, x0, u_prev, sol)


def _two_input():
    return random_system(np.random.default_rng(7), nu=2, n_modes=2)


def test_state_bounds_bind_and_are_met():
    system = _two_input()
    free = hm.HorizonProblem(system, 4, np.eye(2), 0.01 * np.eye(2), input_bounds=(-2, 2), terminal=None)
    x0 = np.array([1.2, -0.8])
    sol = free.solve(x0, method="enumerate")
    peak = np.abs(sol.states[1:, 0]).max()
    bounded = free.replace(state_bounds=([-0.5 * peak, -np.inf], [0.5 * peak, np.inf]))
    for method in ("enumerate", "miqp"):
        b = bounded.solve(x0, method=method)
        assert b.cost >= sol.cost - 1e-9
        assert np.abs(b.states[1:, 0]).max() <= 0.5 * peak + 1e-6
        assert_feasible(bounded, x0, None, b)


def test_no_rate_limit_needs_no_previous_input():
    problem = hm.HorizonProblem(_two_input(), 3, np.eye(2), np.eye(2), input_bounds=(-1, 1), terminal=None)
    assert problem.feasibility_tol([1.0, 0.5], None) == problem.feasibility_tol([1.0, 0.5], [0.0, 0.0])
    assert problem.rate_limit is not None and not problem.has_rate_limit
    a = problem.solve([1.0, 0.5], method="enumerate")
    b = problem.solve([1.0, 0.5], [5.0, -5.0], method="miqp")  # u_prev does not matter without a rate limit
    assert a.cost == pytest.approx(b.cost, rel=REL)
    limited = problem.replace(rate_limit=[0.5, np.inf])
    with pytest.raises(hm.ModelError, match=r"u_prev: the previous input u_\(-1\) is needed by the rate limit"):
        limited.solve([1.0, 0.5], method="enumerate")
    assert limited.solve([1.0, 0.5], [0.0, 0.0]).cost >= a.cost - 1e-9


def test_zero_input_weight():
    problem = hm.HorizonProblem(_two_input(), 3, np.eye(2), 0.0, rate_limit=1.0, input_bounds=(-1, 1),
                                terminal=None)
    assert np.all(problem.Rm == 0)
    x0, u_prev = [1.0, -1.0], [0.0, 0.0]
    costs = [problem.solve(x0, u_prev, method=m).cost for m in ("enumerate", "miqp")]
    assert costs[0] == pytest.approx(costs[1], rel=REL, abs=ABS)


def test_scalar_input_problem_reads_back_as_before():
    p = hm.examples.seron2005(3)
    assert p.nu == 1 and p.R == 0.01 and p.rate_limit == 1.0 and p.input_bounds == (-np.inf, np.inf)
    assert p.state_bounds is None and p.system.modes[0].B.shape == (3,)
    sol = p.solve([0.0, 1.0, 1.0], 0.0, method="enumerate")
    assert sol.inputs.shape == (3,) and isinstance(sol.first_input, float)


def test_infeasible_multi_input_names_its_constraints():
    problem = hm.HorizonProblem(_two_input(), 2, np.eye(2), np.eye(2), rate_limit=0.1, input_bounds=(-1, 1),
                                state_bounds=(-0.01, 0.01), terminal=None)
    x0, u_prev = [2.0, 2.0], [0.0, 0.0]
    for method in ("enumerate", "miqp"):
        with pytest.raises(hm.InfeasibleError, match=r"the state bounds .* <= x <= ") as info:
            problem.solve(x0, u_prev, method=method)
        assert "(12)" not in str(info.value)  # not the paper's terminal constraint for a system without it


def test_unbounded_inputs_are_a_clear_error_for_the_mld_model():
    problem = hm.HorizonProblem(_two_input(), 2, np.eye(2), np.eye(2), terminal=None)
    with pytest.raises(hm.ModelError, match=r"neither a rate limit nor bounds.*or use 'enumerate'"):
        problem.solve([1.0, 0.0], method="miqp")
    assert problem.solve([1.0, 0.0], method="enumerate").status == "optimal"


@pytest.mark.parametrize("bad, match", [
    (dict(B=np.zeros((2, 2)), Eu=np.zeros(3)), r"Eu: expected shape \(1, 2\)"),
    (dict(rate_limit=[1.0]), r"rate_limit: expected shape \(2,\)"),
    (dict(rate_limit=[1.0, -1.0]), "rate_limit: expected entries > 0"),
    (dict(input_bounds=([0, 0], [1])), r"input_bounds \(hi\): expected shape \(2,\)"),
    (dict(state_bounds=(1.0, -1.0)), "state_bounds: expected lo <= hi"),
    (dict(R=np.eye(3)), r"R: expected shape \(2, 2\)"),
])
def test_bad_general_data(bad, match):
    with pytest.raises(hm.ModelError, match=match):
        if "B" in bad:
            hm.PWAMode(np.eye(2), bad["B"], np.zeros(2), [[1.0, 0.0]], bad["Eu"], [0.0])
        else:
            hm.HorizonProblem(_two_input(), 2, np.eye(2), bad.get("R", np.eye(2)), rate_limit=bad.get("rate_limit"),
                              input_bounds=bad.get("input_bounds"), state_bounds=bad.get("state_bounds"),
                              terminal=None)


def test_modes_must_agree_on_the_number_of_inputs():
    one = hm.PWAMode(np.eye(2), [1.0, 0.0], np.zeros(2), [[1.0, 0.0]], [0.0], [0.0])
    two = hm.PWAMode(np.eye(2), np.eye(2), np.zeros(2), [[-1.0, 0.0]], [[0.0, 0.0]], [0.0])
    with pytest.raises(hm.ModelError, match=r"modes\[1\]: expected 1 inputs like modes\[0\], got 2"):
        hm.PWASystem([one, two])


def test_user_guide_own_problems_section_runs_as_written():
    """The user guide's 'Your own problems' code blocks (docs/guide/stating.md: a two-input system,
    soft state bounds, set-point tracking with and without u_ref, a previewed loop, a servo behind a
    backlash with P = 'lqr')."""
    import pathlib
    import re

    text = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "guide" / "stating.md").read_text()
    section = text.split("\n## Your own problems", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 5
    for code in blocks:
        exec(compile(code, "docs/guide/stating.md", "exec"), {})


def test_an_answer_into_a_gap_between_regions_is_a_solver_error():
    """A method's inputs that lead the true system into no mode's region (regions with a gap) are the
    method's failure (SolverError), not bad data: the excess over the nearest region counts as a
    constraint violation (PWASystem.locate), and the true system's own step refuses the point."""
    from hybridmpc.methods._common import finish

    A, B = np.eye(2), np.array([1.0, 0.0])
    left = hm.PWAMode(A, B, [0.0, 0.0], [[1.0, 0.0]], [0.0], [0.0], "x1 <= 0")
    right = hm.PWAMode(A, B, [0.0, 0.0], [[-1.0, 0.0]], [0.0], [-1.0], "x1 >= 1")
    problem = hm.HorizonProblem(hm.PWASystem([left, right]), 2, np.eye(2), 1.0, terminal=None)
    theta = problem.theta([-0.5, 0.0])
    with pytest.raises(hm.SolverError, match=r"enumerate \(daqp\) returned inputs that violate the constraints by 0.5"):
        finish(problem, theta, np.array([1.0, 0.0]), (0, 0), method="enumerate", solver="daqp", status="optimal",
               solve_time=0.0)
    assert problem.evaluate([-0.5, 0.0], None, [1.0, 0.0]).violation == pytest.approx(0.5)
    with pytest.raises(hm.ModelError, match="lies in no region"):
        problem.system.step(np.array([0.5, 0.0]), 0.0)
