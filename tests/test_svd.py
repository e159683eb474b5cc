"""The SVD construction (Section 3, steps (1)-(2)) and the SVD Algorithm (steps (1)-(3), Theorem 2).

Every interior rule ('analytic', 'chebyshev', 'tightened'); the compiled construction against the
reference implementation (one sequence at a time, LPs and DAQP); the early exit and the time
limit that must not change the result.
"""

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.condense import condenser
from hybridmpc.examples import SERON2005_U_PREV, SERON2005_X0, seron2005, two_mode_pwa
from hybridmpc.methods.svd import (
    INTERIOR_RULES,
    admissible_map,
    analytic_centre,
    chebyshev_centre,
    is_admissible,
    sequence_data,
    svd_path,
    svd_problem,
    tightened_point,
)
from hybridmpc.methods.svd.method import _construct, _interior
from hybridmpc.qp import solve_qp
from hybridmpc.simulate import simulate
from hybridmpc.svd_control import SVDController

REL = 1e-9  # "never below the exact optimum", relative
EQ = 1e-7   # "equal to the sequence's exact QP value", relative


@pytest.fixture(scope="module")
def problems():
    """Exact (3^N) and restricted (2^N) Section 4 problems, shared so caches are built once."""
    return {N: (seron2005(N), seron2005(N, restricted=True)) for N in (2, 3, 4, 5)}


def admissible_states(exact, n, seed):
    """``n`` seeded random states, each with the exact optimum (DAQP), that are in Z_N.

    Samples ``z0 in [-0.5, 0.5]``, ``xi0 in [-2, 2]^2``, ``u_prev in [-0.5, 0.5]`` and keeps the
    states where the exact problem is feasible; returns them with the number of feasible states
    that were not admissible.
    """
    rng = np.random.default_rng(seed)
    out, not_admissible = [], 0
    for _ in range(50 * n):
        x0 = np.r_[rng.uniform(-0.5, 0.5), rng.uniform(-2.0, 2.0, 2)]
        u_prev = rng.uniform(-0.5, 0.5)
        try:
            opt = exact.solve(x0, u_prev, solver="daqp")
        except hm.InfeasibleError:
            continue
        if not is_admissible(exact, x0, u_prev):
            not_admissible += 1
            continue
        out.append((x0, u_prev, opt))
        if len(out) == n:
            return out, not_admissible
    raise AssertionError(f"only {len(out)} admissible states found")


def assert_feasible(problem, x0, u_prev, sol):
    """Re-simulated through the true backlash: rate limit (10), z_N = 0 (12), cost (13)."""
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    assert np.max(np.abs(np.diff(np.r_[u_prev, sol.inputs]))) <= problem.rate_limit + 1e-9
    assert abs(ev.states[-1, 0]) <= 1e-9
    assert ev.cost == pytest.approx(sol.cost, rel=1e-12)
    assert sol.inputs[-1] in (problem.system.backlash.left, problem.system.backlash.right)  # (15)


# ---------------------------------------------------------------------------------------------
# (a) invariants on random states
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("rule", INTERIOR_RULES)
@pytest.mark.parametrize("N", [3, 4, 5])
def test_svd_feasible_and_never_below_the_exact_optima(N, rule, problems):
    exact, restricted = problems[N]
    states, _ = admissible_states(exact, 40 if rule != "chebyshev" else 12, seed=100 + N)
    for x0, u_prev, opt in states:
        sol = exact.solve(x0, u_prev, method="svd", interior=rule)
        assert sol.status == "feasible" and sol.method == "svd" and sol.extra["interior"] == rule
        assert_feasible(exact, x0, u_prev, sol)
        best_restricted = restricted.solve(x0, u_prev, solver="daqp").cost
        assert sol.cost >= best_restricted * (1 - REL), (x0, u_prev)
        assert sol.cost >= opt.cost * (1 - REL), (x0, u_prev)
        assert best_restricted >= opt.cost * (1 - REL)
        assert sol.n_sequences == 2 ** N and sol.n_qp + sol.n_pruned == 2 ** N
        assert sol.n_pruned == sol.extra["n_not_admissible"] + sol.extra["n_bounded"]
        assert sol.extra["n_fallback"] == 0 and len(sol.extra["values"]) == sol.n_qp
        assert sol.extra["qp_value"] == pytest.approx(sol.cost, rel=1e-9)
        assert sol.extra["qp_value"] == min(sol.extra["values"].values())
        if sol.extra["unconstrained"]:
            qp = condenser(restricted).qp(tuple(sol.modes - 1))
            res = solve_qp(qp.H, qp.linear_term(restricted.theta(x0, u_prev)), qp.L,
                           qp.rhs(restricted.theta(x0, u_prev)), solver="daqp")
            assert sol.cost == pytest.approx(res.value + qp.offset(restricted.theta(x0, u_prev)), rel=EQ)
    # the exact problem's restricted version is derived once and cached
    assert exact.cache["svd_restricted"].exclude_modes == {2}


@pytest.mark.parametrize("rule", ["analytic", "tightened"])
@pytest.mark.parametrize("N", [3, 5])
def test_compiled_construction_equals_the_reference(N, rule, problems):
    """Every sequence: the compiled loop (early_exit=False: all of them) gives the value of the
    reference implementation (analytic: Chebyshev LP, Newton, path; tightened: one DAQP
    projection per margin), and the same sequences are admissible."""
    exact, _ = problems[N]
    work = svd_problem(exact)
    data = sequence_data(work)
    labels = ["".join(str(s + 1) for s in d.qp.sequence) for d in data]
    for x0, u_prev, _ in admissible_states(exact, 8, seed=60 + N)[0]:
        theta = work.theta(x0, u_prev)
        sol = exact.solve(x0, u_prev, method="svd", interior=rule, early_exit=False)
        assert sol.extra["n_bounded"] == 0 and sol.n_qp + sol.extra["n_not_admissible"] == 2 ** N
        for i, item in enumerate(data):
            ref = _construct(item, theta, 1e-8, "clarabel", rule, 0.1, i)
            got = sol.extra["values"].get(labels[i])
            assert (ref is None) == (got is None), (labels[i], ref, got)
            if ref is not None:
                assert got == pytest.approx(ref.value, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("rule", INTERIOR_RULES)
def test_early_exit_and_time_limit_do_not_change_the_result(rule, problems):
    exact, _ = problems[5]
    n_bounded = 0
    for x0, u_prev, _ in admissible_states(exact, 6 if rule != "chebyshev" else 3, seed=77)[0]:
        a = exact.solve(x0, u_prev, method="svd", interior=rule)
        b = exact.solve(x0, u_prev, method="svd", interior=rule, early_exit=False)
        c = exact.solve(x0, u_prev, method="svd", interior=rule, time_limit=60.0)  # the chunked loop
        for other in (b, c):
            np.testing.assert_allclose(other.inputs, a.inputs, rtol=0, atol=1e-12)
            assert (other.modes == a.modes).all() and other.status == "feasible"
        assert c.n_qp == a.n_qp and b.n_qp >= a.n_qp
        n_bounded += a.extra["n_bounded"]
    assert n_bounded > 0  # the bound does skip sequences


@pytest.mark.parametrize("rule", ["analytic", "tightened"])
def test_every_sequence_feasible_and_exact_when_no_constraint_stops_the_path(rule, problems):
    """Per sequence (reference implementation): u_s^SVD meets (17), V_s >= the sequence's QP
    optimum, = when every alpha = 1.

    The unconstrained optimum is rarely feasible here (about 1 sequence in 200), hence the
    many states.
    """
    n_unconstrained = n_stopped = 0
    for N in (3, 4, 5):
        _, restricted = problems[N]
        states, _ = admissible_states(problems[N][0], 30 if rule == "analytic" else 15, seed=7 + N)
        n_unconstrained, n_stopped = _check_sequences(restricted, states, n_unconstrained, n_stopped, rule)
    assert n_unconstrained > 0 and n_stopped > 0


def _check_sequences(restricted, states, n_unconstrained, n_stopped, rule):
    for x0, u_prev, _ in states:
        theta = restricted.theta(x0, u_prev)
        for item in sequence_data(restricted):
            cand = _construct(item, theta, 1e-8, "clarabel", rule)
            if cand is None:
                continue
            qp = item.qp
            rhs = qp.rhs(theta)
            assert np.all(qp.L @ cand.w <= rhs + 1e-9 * (1 + np.abs(rhs)))
            res = solve_qp(qp.H, qp.linear_term(theta), qp.L, rhs, solver="daqp")
            exact_value = res.value + qp.offset(theta)
            assert cand.value >= exact_value - REL * abs(exact_value)
            if cand.r == qp.n_free - 1 and cand.alpha == 1.0:
                n_unconstrained += 1
                assert cand.value == pytest.approx(exact_value, rel=EQ)
            else:
                n_stopped += 1
                assert 0.0 <= cand.alpha < 1.0 and 0 <= cand.r < qp.n_free
    return n_unconstrained, n_stopped


def test_horizon_two_equals_the_restricted_optimum(problems):
    """N = 2: one free input, the path from ubar is clipping u_UC to its interval: exact."""
    exact, restricted = problems[2]
    states, _ = admissible_states(exact, 15, seed=3)
    for x0, u_prev, _ in states:
        sol = exact.solve(x0, u_prev, method="svd")
        assert sol.cost == pytest.approx(restricted.solve(x0, u_prev, solver="daqp").cost, rel=EQ)


def test_interior_rules_and_lp_backends(problems):
    exact, _ = problems[4]
    x0, u_prev = np.array([0.1, -1.0, 0.5]), 0.2
    a = exact.solve(x0, u_prev, method="svd")
    b = exact.solve(x0, u_prev, method="svd", solver="highs")
    assert a.extra["interior"] == "analytic" and a.solver == "hybridmpc-activeset" and a.extra["lp_solver"] is None
    # the analytic centre does not depend on the LP backend (it is not used) nor on its start
    np.testing.assert_allclose(a.inputs, b.inputs, atol=1e-12)
    far = exact.solve(x0, u_prev, method="svd", margin=1e-6)
    np.testing.assert_allclose(a.inputs, far.inputs, atol=1e-9)
    c = exact.solve(x0, u_prev, method="svd", interior="chebyshev")
    d = exact.solve(x0, u_prev, method="svd", interior="chebyshev", solver="highs")
    assert c.extra["interior"] == "chebyshev" and c.solver == c.extra["lp_solver"] == "clarabel"
    assert d.solver == "highs" and c.extra["radius"] > 0 and c.extra["margin"] is None is a.extra["margin"]
    t = exact.solve(x0, u_prev, method="svd", interior="tightened")
    assert t.extra["interior"] == "tightened" and 0 < t.extra["margin"] <= 0.1 and t.extra["radius"] is None
    for sol in (c, d, t):
        assert_feasible(exact, x0, u_prev, sol)


def test_tightened_point_by_hand():
    """Box 0 <= w1 <= 2, 0 <= w2 <= 4, target (5, 5). Margin 0.5: the box [0.5, 1.5] x [0.5, 3.5],
    nearest point (1.5, 3.5). Margin 1.5: w1 has no room (width 2 < 3), halved to 0.75:
    (1.25, 3.25). Margin 3 with min_margin 1.5: nothing (the Chebyshev radius is 1)."""
    L = np.vstack([np.eye(2), -np.eye(2)])
    rhs = np.array([2.0, 4.0, 0.0, 0.0])
    n = np.ones(4)
    w, m = tightened_point(L, rhs, n, np.array([5.0, 5.0]), 0.5, 1e-8)
    np.testing.assert_allclose(w, [1.5, 3.5], atol=1e-9)
    assert m == 0.5
    w, m = tightened_point(L, rhs, n, np.array([5.0, 5.0]), 1.5, 1e-8)
    np.testing.assert_allclose(w, [1.25, 3.25], atol=1e-9)
    assert m == 0.75
    assert tightened_point(L, rhs, n, np.array([5.0, 5.0]), 3.0, 1.5) is None
    w, _ = tightened_point(L, rhs, n, np.array([1.0, 1.0]), 0.5, 1e-8)  # target inside: itself
    np.testing.assert_allclose(w, [1.0, 1.0], atol=1e-12)


def test_compiled_projection_against_daqp():
    """The compiled nearest-point solver (dual active set, H = I) against DAQP on random
    polytopes, with duplicated, parallel and infeasible rows."""
    from hybridmpc.methods.svd import centres as K

    rng = np.random.default_rng(0)
    n_inf = 0
    for trial in range(300):
        k = int(rng.integers(1, 8))
        m = int(rng.integers(1, 16))
        L = rng.normal(size=(m, k))
        if m > 2:
            L[1] = L[0]
            L[2] = -2.5 * L[0]
        d = rng.uniform(-1.0, 2.0, m)
        u = rng.normal(scale=3.0, size=k)
        norms = np.linalg.norm(L, axis=1)
        w = np.empty(k)
        st = K._nearest(np.ascontiguousarray(L), m, d, 1e-11 * (1 + np.abs(d)), norms, u, w, K._workspace(k))
        ref = solve_qp(np.eye(k), -u, L, d, solver="daqp")
        assert hm.status.NAMES[st] == ref.status, (trial, st, ref.status)
        if ref.status == "optimal":
            np.testing.assert_allclose(w, ref.w, atol=1e-7 * (1 + np.abs(ref.w).max()))
        else:
            n_inf += 1
    assert 10 < n_inf < 290


def test_is_admissible_agrees_with_the_chebyshev_radius(problems):
    exact, _ = problems[4]
    work = svd_problem(exact)
    rng = np.random.default_rng(4)
    answers = set()
    for _ in range(40):
        x0, u_prev = np.r_[rng.uniform(-4, 4), rng.uniform(-2, 2, 2)], rng.uniform(-6, 6)
        theta = work.theta(x0, u_prev)
        by_lp = any(_interior(item, theta, 1e-8, "clarabel", "chebyshev") is not None for item in sequence_data(work))
        assert is_admissible(exact, x0, u_prev) == by_lp
        answers.add(by_lp)
    assert answers == {True, False}


def test_no_deadzone_false_keeps_the_deadzone_before_the_last_stage(problems):
    exact, restricted = problems[3]
    x0, u_prev = SERON2005_X0, SERON2005_U_PREV
    sol = exact.solve(x0, u_prev, method="svd", no_deadzone=False)
    assert sol.n_sequences == 2 * 3 ** 2
    assert sol.cost >= exact.solve(x0, u_prev, solver="daqp").cost * (1 - REL)
    assert exact.cache["svd_restricted", False].exclude_last_modes == {2}
    with pytest.raises(hm.ModelError, match="already restricted"):
        restricted.solve(x0, u_prev, method="svd", no_deadzone=False)


def test_other_pwa_system_uses_every_sequence():
    problem = two_mode_pwa(3)
    rng = np.random.default_rng(5)
    for _ in range(5):
        x0, u_prev = rng.uniform(-2, 2, 2), rng.uniform(-0.5, 0.5)
        sol = problem.solve(x0, u_prev, method="svd")
        opt = problem.solve(x0, u_prev, solver="daqp")
        assert sol.n_sequences == 8 and len(sol.inputs) == 3
        assert sol.cost >= opt.cost * (1 - REL)
        assert problem.evaluate(x0, u_prev, sol.inputs).violation <= 1e-9


def test_bad_options_and_infeasible_states(problems):
    exact, _ = problems[3]
    with pytest.raises(hm.ModelError, match="interior"):
        exact.solve(SERON2005_X0, 0.0, method="svd", interior="centroid")
    with pytest.raises(hm.ModelError, match="solver"):
        exact.solve(SERON2005_X0, 0.0, method="svd", solver="daqp")
    with pytest.raises(hm.ModelError, match="prune"):
        exact.solve(SERON2005_X0, 0.0, method="svd", prune=True)
    with pytest.raises(hm.ModelError, match="margin"):
        exact.solve(SERON2005_X0, 0.0, method="svd", interior="tightened", margin=0.0)
    with pytest.raises(hm.ModelError, match="early_exit"):
        exact.solve(SERON2005_X0, 0.0, method="svd", early_exit="yes")
    for rule in INTERIOR_RULES:
        with pytest.raises(hm.InfeasibleError, match="Z_N"):
            exact.solve(SERON2005_X0, 10.0, method="svd", interior=rule)  # u cannot reach [l, r] in 3 steps
    assert not is_admissible(exact, SERON2005_X0, 10.0)
    with pytest.raises(hm.ModelError, match="no_deadzone"):
        svd_problem(two_mode_pwa(2), no_deadzone=True)


# ---------------------------------------------------------------------------------------------
# (c) hand-checkable cases
# ---------------------------------------------------------------------------------------------
def test_path_by_hand_second_component_stopped():
    """Objective 1/2 w'Hw + f'w, H = diag(4, 1), f = (-4, -2): u_UC = (1, 2); box w <= (2, 1); from ubar = 0.

    Components c = V'(u_UC - 0) = (1, 2). r = 0: step (1, 0), slack 2 -> alpha = 1.
    r = 1: step (0, 2) from (1, 0), slack of w2 <= 1 is 1 -> alpha = 1/2; u = (1, 1).
    V = 1/2 u'Hu + f'u = (4 + 1)/2 - 4 - 2 = -3.5.
    """
    S, V = np.array([4.0, 1.0]), np.eye(2)
    f = np.array([-4.0, -2.0])
    L = np.vstack([np.eye(2), -np.eye(2)])
    rhs = np.array([2.0, 1.0, 1.0, 1.0])
    w, r, alpha, alphas = svd_path(S, V, f, L, rhs, np.zeros(2))
    np.testing.assert_allclose(w, [1.0, 1.0])
    assert (r, alpha, alphas) == (1, 0.5, (1.0, 0.5))
    H = V @ np.diag(S) @ V.T
    assert 0.5 * w @ H @ w + f @ w == pytest.approx(-3.5)


def test_path_by_hand_first_component_stopped_in_rotated_coordinates():
    """V a 45-degree rotation, S = (2, 1); u_UC = V (3, 1) from ubar = 0; constraint w1 <= 1.

    r = 0: step 3 v1 = 3 (1, 1)/sqrt2, L d = 3/sqrt2 > 0, slack 1 -> alpha = sqrt2/3 < 1:
    stop at u = (sqrt2/3) 3 v1 = (1, 1).
    """
    V = np.array([[1.0, -1.0], [1.0, 1.0]]) / np.sqrt(2)
    S = np.array([2.0, 1.0])
    u_uc = V @ np.array([3.0, 1.0])
    f = -(V @ np.diag(S) @ V.T) @ u_uc
    L, rhs = np.array([[1.0, 0.0]]), np.array([1.0])
    w, r, alpha, alphas = svd_path(S, V, f, L, rhs, np.zeros(2))
    assert r == 0 and alpha == pytest.approx(np.sqrt(2) / 3)
    np.testing.assert_allclose(w, [1.0, 1.0])


def test_path_all_components_reproduce_the_unconstrained_optimum():
    S, V = np.array([3.0, 2.0, 1.0]), np.linalg.qr(np.arange(9.0).reshape(3, 3) + np.eye(3))[0]
    f = np.array([0.3, -0.2, 0.1])
    u_uc = -np.linalg.solve(V @ np.diag(S) @ V.T, f)
    L = np.vstack([np.eye(3), -np.eye(3)])
    rhs = np.full(6, 10.0)
    ubar = np.array([0.5, -0.5, 0.2])
    w, r, alpha, alphas = svd_path(S, V, f, L, rhs, ubar)
    np.testing.assert_allclose(w, u_uc, atol=1e-14)
    assert (r, alpha, alphas) == (2, 1.0, (1.0, 1.0, 1.0))


def test_path_alpha_zero_when_leaving_through_an_active_face():
    """After the full first step the point (1, 0) is on w1 + w2 <= 1; the second step (0, 2) leaves."""
    S, V = np.array([4.0, 1.0]), np.eye(2)
    f = -np.array([4.0, 2.0])  # u_UC = (1, 2)
    L, rhs = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.array([1.0, 1.0, 1.0])
    w, r, alpha, alphas = svd_path(S, V, f, L, rhs, np.zeros(2))
    np.testing.assert_allclose(w, [1.0, 0.0])
    assert (r, alpha) == (1, 0.0)


@pytest.mark.parametrize("solver", ["clarabel", "highs"])
def test_centres_of_a_box(solver):
    """Box 0 <= w1 <= 2, 0 <= w2 <= 4: largest ball radius 1 (not unique: w1 = 1, 1 <= w2 <= 3);
    analytic centre (1, 2), the product of the two intervals' midpoints."""
    L = np.vstack([np.eye(2), -np.eye(2)])
    rhs = np.array([2.0, 4.0, 0.0, 0.0])
    centre, radius = chebyshev_centre(L, rhs, solver=solver)
    assert radius == pytest.approx(1.0, abs=1e-8)
    assert centre[0] == pytest.approx(1.0, abs=1e-7) and 1 - 1e-7 <= centre[1] <= 3 + 1e-7
    ac, _ = analytic_centre(L, rhs, centre)
    np.testing.assert_allclose(ac, [1.0, 2.0], atol=1e-9)
    _, radius = chebyshev_centre(L, np.array([-1.0, 4.0, 0.0, 0.0]), solver=solver)  # empty box
    assert radius < 0


# ---------------------------------------------------------------------------------------------
# (b) the SVD Algorithm and Theorem 2
# ---------------------------------------------------------------------------------------------
def assert_lyapunov_decrease(frame):
    lyap, stage = frame["lyapunov"].to_numpy(), frame["stage_cost"].to_numpy()
    decrease = lyap[:-1] - lyap[1:] - stage[:-1]
    assert np.all(decrease >= -1e-9 * lyap[0]), decrease.min()


@pytest.mark.parametrize("rule", INTERIOR_RULES)
def test_theorem_2_on_the_paper_example(rule, problems):
    _, restricted = problems[5]
    ctrl = SVDController(restricted, interior=rule)
    frame = simulate(restricted.system, ctrl, SERON2005_X0, SERON2005_U_PREV, 40)
    assert {"lyapunov", "fallback", "admissible", "svd_value"} <= set(frame.columns)
    assert not frame["fallback"].iloc[0]
    assert frame["lyapunov"].iloc[0] == pytest.approx(frame["svd_value"].iloc[0])
    assert_lyapunov_decrease(frame)
    assert np.all(np.abs(frame["y"].to_numpy()[20:]) <= 1e-2)
    assert np.all(np.abs(np.diff(np.r_[SERON2005_U_PREV, frame["u"]])) <= 1 + 1e-9)
    # step (3) reproduces V*(zeta_k) - stage cost exactly (up to rounding)
    fb = frame["fallback"].to_numpy()
    lyap, stage = frame["lyapunov"].to_numpy(), frame["stage_cost"].to_numpy()
    k = np.flatnonzero(fb[1:]) + 1
    np.testing.assert_allclose(lyap[k], lyap[k - 1] - stage[k - 1], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("rule", ["analytic", "tightened"])
@pytest.mark.parametrize("N", [3, 4])
def test_theorem_2_on_random_admissible_states(N, rule, problems):
    exact, _ = problems[N]
    ctrl = SVDController(exact, interior=rule)  # the unrestricted problem: the construction restricts itself
    states, _ = admissible_states(exact, 3, seed=40 + N)
    for x0, u_prev, _ in states:
        frame = simulate(exact.system, ctrl, x0, u_prev, 40)
        assert_lyapunov_decrease(frame)
        assert frame["lyapunov"].iloc[-1] <= 1e-3 * frame["lyapunov"].iloc[0]
        assert np.all(np.abs(frame["y"].to_numpy()[30:]) <= 2e-2)


def test_controller_errors(problems):
    exact, restricted = problems[3]
    with pytest.raises(hm.ModelError, match="rate_limit"):
        SVDController(seron2005(3, rate_limit=0.2))
    with pytest.raises(hm.ModelError, match="terminal"):
        SVDController(restricted.replace(terminal=None))
    with pytest.raises(hm.ModelError, match="BacklashSystem"):
        SVDController(two_mode_pwa(3))
    with pytest.raises(hm.ModelError, match="interior"):
        SVDController(restricted, interior="vertex")
    ctrl = SVDController(restricted)
    with pytest.raises(hm.InfeasibleError, match="not in the admissible set"):
        ctrl(SERON2005_X0, 10.0)
    step = ctrl(SERON2005_X0, 0.0)
    assert step.info["lyapunov"] == pytest.approx(step.solution.cost) and not step.info["fallback"]
    with pytest.raises(hm.ModelError, match="reset"):
        ctrl(SERON2005_X0, step.u + 0.1)
    ctrl.reset()
    assert ctrl.plan is None


def test_admissible_map(problems):
    exact, _ = problems[3]
    a, b = np.linspace(-4, 4, 5), np.array([-0.4, 0.0, 0.4])
    out = admissible_map(exact, a, b, base_x0=[0.0, 1.0, 1.0])  # default axes (u_prev, z)
    assert out.shape == (5, 3) and out.dtype == bool
    assert out[2].all() and not out[0].any() and not out[-1].any()  # |u_prev| = 4 > 3 + 0.3
    assert out[1, 0] == is_admissible(exact, [-0.4, 1.0, 1.0], -2.0)
    same = admissible_map(exact, [-3.0, 3.0], [1.0], axes=(1, "xi2"))  # Z_N does not depend on xi
    assert same.shape == (2, 1) and same.all() and is_admissible(exact, [0.0, 3.0, 1.0], 0.0)
    with pytest.raises(hm.ModelError, match="axes"):
        admissible_map(exact, a, b, axes=("z", "z"))
    with pytest.raises(hm.ModelError, match="axes"):
        admissible_map(exact, a, b, axes=("z", "w"))
