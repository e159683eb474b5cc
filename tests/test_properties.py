"""Property-based tests (hypothesis) of the exactness guarantees, on generated data.

* the PWA form (4)-(6) equals the backlash function (3) everywhere, region boundaries included;
* for random stable plants, backlash parameters, weights and states every exact method agrees
  with enumeration (cost and infeasibility), and every returned sequence is feasible through the
  true backlash;
* the condensed QPs (16)-(17) agree with a direct simulation of the PWA system (each mode's
  affine map) for random inputs and random mode sequences;
* SVD sequences are feasible and never beat the exact optimum (of the problem and of its
  restricted version).

The default run uses bounded example counts (a few seconds per property); the ``slow`` marker
holds the long profile (``pytest -m slow tests/test_properties.py``).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, note, settings, strategies as st
from hypothesis.control import currently_in_test_context

import hybridmpc as hm
from hybridmpc.condense import condenser

REL = 1e-6
#: default run: bounded, derandomized (the same examples on every run, so CI is reproducible)
FAST = dict(deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
#: the long profile (``-m slow``): many more examples, fresh random ones on every run
LONG = dict(deadline=None, derandomize=False, suppress_health_check=[HealthCheck.too_slow])

# ----------------------------------------------------------------------------------------------
# strategies
# ----------------------------------------------------------------------------------------------
finite = dict(allow_nan=False, allow_infinity=False)


def floats(lo, hi):
    return st.floats(lo, hi, **finite)


def log_floats(lo, hi):
    """Log-uniform-ish floats in [lo, hi] (hypothesis shrinks the exponent)."""
    return st.floats(np.log10(lo), np.log10(hi), **finite).map(lambda e: float(10.0 ** e))


slopes = log_floats(0.1, 10.0)
rights = log_floats(1e-3, 2.0)
lefts = log_floats(1e-3, 2.0).map(lambda x: -x)


@st.composite
def backlashes(draw):
    return hm.Backlash(draw(slopes), draw(rights), draw(lefts))


@st.composite
def stable_plants(draw, n=2):
    """A random Schur-stable n-state plant: entries in [-2, 2] rescaled to spectral radius < 0.95."""
    M = np.array(draw(st.lists(floats(-2.0, 2.0), min_size=n * n, max_size=n * n))).reshape(n, n)
    rho_target = draw(floats(0.0, 0.95))
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    A = M * (rho_target / rho) if rho > 1e-3 else M * 1e-3  # rho(M * 1e-3) <= 4e-3
    B = np.array(draw(st.lists(floats(-2.0, 2.0), min_size=n, max_size=n)))
    if np.linalg.norm(B) < 1e-2:  # keep the input effective (shrinking drives B to 0)
        B[0] = 1.0
    return hm.LinearPlant(A, B)


@st.composite
def psd_matrices(draw, n):
    """Q = G G' + d I with G in [-1, 1]^(n x k), k <= n (possibly singular), d in {0, [0, 1]}."""
    k = draw(st.integers(1, n))
    G = np.array(draw(st.lists(floats(-1.0, 1.0), min_size=n * k, max_size=n * k))).reshape(n, k)
    d = draw(st.one_of(st.just(0.0), floats(0.0, 1.0)))
    Q = G @ G.T + d * np.eye(n)
    return 0.5 * (Q + Q.T)


@st.composite
def backlash_problems(draw, horizons=(1, 2, 3), bounds=True):
    """A random HorizonProblem on a backlash system, with its generating data noted."""
    plant = draw(stable_plants())
    bl = draw(backlashes())
    system = hm.BacklashSystem(plant, bl)
    N = draw(st.sampled_from(horizons))
    Q = draw(psd_matrices(system.nx))
    R = draw(log_floats(1e-3, 1.0))
    rate = draw(log_floats(0.05, 2.0))
    input_bounds = None
    if bounds and draw(st.booleans()):
        lo = draw(floats(-3.0, 1.5 * bl.left))
        hi = draw(floats(1.5 * bl.right, 3.0))
        input_bounds = (lo, hi)
    note(f"A={plant.A.tolist()}, B={plant.B.tolist()}, backlash=({bl.slope!r}, {bl.right!r}, {bl.left!r}), "
         f"N={N}, Q={Q.tolist()}, R={R!r}, rate_limit={rate!r}, input_bounds={input_bounds}")
    return hm.HorizonProblem(system, N, Q, R, rate, input_bounds)


@st.composite
def states(draw, nx=3, z=1.0, xi=2.0, u=1.0):
    x0 = np.array([draw(floats(-z, z))] + [draw(floats(-xi, xi)) for _ in range(nx - 1)])
    u_prev = draw(floats(-u, u))
    note(f"x0={x0.tolist()}, u_prev={u_prev!r}")
    return x0, u_prev


def _event(text):
    if currently_in_test_context():  # the regression tests call the helpers outside @given
        event(text)


def outcome(problem, x0, u_prev, method, **kw):
    """The Solution, or the InfeasibleError (any other exception propagates and fails the test)."""
    try:
        sol = problem.solve(x0, u_prev, method=method, **kw)
    except hm.InfeasibleError as exc:
        assert str(exc), "InfeasibleError without a message"
        _event(f"{method}: infeasible")
        return exc
    _event(f"{method}: solved")
    return sol


def assert_feasible(problem, x0, u_prev, sol):
    """Re-simulate through the true backlash: rate limit, bounds, terminal set (12)."""
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    tol = problem.feasibility_tol(x0, u_prev)
    assert ev.violation <= tol, f"{sol.method}: violation {ev.violation:.3g} > {tol:.3g}, inputs {sol.inputs}"
    assert ev.cost == pytest.approx(sol.cost, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(ev.states, sol.states, rtol=1e-12, atol=1e-12)
    assert len(sol.inputs) == problem.horizon
    for j, m in enumerate(sol.modes):
        assert m - 1 in problem.allowed_modes(j)


def assert_same_cost(a, b, what=""):
    assert a.cost == pytest.approx(b.cost, rel=REL, abs=1e-9), f"{what}: {a.method} {a.cost!r} vs {b.method} {b.cost!r}"


# ----------------------------------------------------------------------------------------------
# 1. PWA form (4)-(6) == backlash function (3)
# ----------------------------------------------------------------------------------------------
@st.composite
def backlash_points(draw):
    """(backlash, z, u): u random, or exactly on a boundary u = z/m + r or u = z/m + l."""
    bl = draw(backlashes())
    z = draw(st.one_of(floats(-5.0, 5.0), st.just(0.0), st.sampled_from([bl.slope * bl.right,
                                                                         bl.slope * bl.left])))
    where = draw(st.sampled_from(["random", "right", "left", "between"]))
    m, r, l = bl.slope, bl.right, bl.left
    if where == "right":
        u = z / m + r
    elif where == "left":
        u = z / m + l
    elif where == "between":
        u = z / m + l + draw(floats(0.0, 1.0)) * (r - l)
    else:
        u = draw(floats(-5.0, 5.0))
    return bl, z, u


def _check_pwa_equals_backlash(bl, z, u):
    m = bl.slope
    v = bl(z, u)
    scale = 1.0 + abs(z) + m * (abs(u) + bl.right - bl.left)
    containing = []
    for i, d in enumerate(bl.pwa()):
        lhs = d["L"] * u + d["J"] * z
        if np.all(lhs <= d["W"] + 1e-12 * scale):
            containing.append(i + 1)
            v_pwa = float(d["A"] * z + d["B"] * u + d["G"])  # (4)-(5) with C_i = A_i, D_i = B_i, E_i = G_i
            assert v_pwa == pytest.approx(v, rel=1e-12, abs=1e-12 * scale), (i + 1, v_pwa, v)
    assert containing, "the regions (6) do not cover the point"
    # region() names one of the containing regions (ties resolved in favour of 1 and 3)
    assert bl.region(z, u) in containing or min(
        abs(m * (u - bl.left) - z), abs(m * (u - bl.right) - z)) <= 1e-12 * scale
    # the backlash system's modes give the same successor as its true step
    plant = hm.LinearPlant([[0.5, 0.1], [0.0, 0.3]], [1.0, 0.5])
    sys = hm.BacklashSystem(plant, bl)
    x = np.array([z, 0.7, -0.2])
    true = sys.step(x, u)
    assert true[0] == v
    for i in containing:
        np.testing.assert_allclose(sys.modes[i - 1].step(x, u), true, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(sys.rollout(x, [u])[1], true, rtol=0, atol=0)


@settings(max_examples=300, **FAST)
@given(backlash_points())
def test_pwa_form_equals_backlash_function(point):
    _check_pwa_equals_backlash(*point)


@pytest.mark.slow
@settings(max_examples=5000, **LONG)
@given(backlash_points())
def test_pwa_form_equals_backlash_function_long(point):
    _check_pwa_equals_backlash(*point)


def test_pwa_boundaries_exact_on_a_grid():
    """Deterministic sweep across both boundaries: both adjacent modes give the same output there."""
    bl = hm.Backlash(2.0, 0.3, -0.5)
    for z in np.linspace(-3, 3, 61):
        for u in (z / 2.0 + 0.3, z / 2.0 - 0.5):
            _check_pwa_equals_backlash(bl, z, u)
            assert bl(z, u) == pytest.approx(z, abs=1e-12)  # the output is continuous: v = z there


# ----------------------------------------------------------------------------------------------
# 2. exact methods agree with enumeration; every returned sequence is feasible
# ----------------------------------------------------------------------------------------------
#: Each method accepts the rows of its own formulation within round-off margins of about 1e-9 of
#: the data (the search's lifted rows, the condensed QP's fixed rows, the MIQP's); an answer that
#: the true system meets only to within this much (absolute, times the state's scale) is on the
#: edge of the feasible set, where a method may take it or leave it. Two methods disagree only
#: there: an answer re-simulated without a violation above round-off is never missed.
KNIFE_EDGE = 1e-8


def _on_the_edge(problem, x0, u_prev, sol):
    """Whether ``sol`` meets the constraints only within :data:`KNIFE_EDGE` (not to round-off)."""
    scale = max(1.0, float(np.max(np.abs(x0))), abs(float(u_prev)))
    violation = problem.evaluate(x0, u_prev, sol.inputs).violation
    edge = 1e-11 * scale < violation <= KNIFE_EDGE * scale
    if edge:
        _event("an answer on the edge of the feasible set")
    return edge


def _check_exact(problem, x0, u_prev, methods):
    ref = outcome(problem, x0, u_prev, "enumerate")
    if isinstance(ref, hm.Solution):
        assert ref.status == "optimal"
        assert_feasible(problem, x0, u_prev, ref)
    for method in methods:
        sol = outcome(problem, x0, u_prev, method)
        if isinstance(ref, hm.InfeasibleError):
            assert isinstance(sol, hm.InfeasibleError) or _on_the_edge(problem, x0, u_prev, sol), \
                f"{method} solved a problem enumeration calls infeasible"
            continue
        if isinstance(sol, hm.InfeasibleError) and _on_the_edge(problem, x0, u_prev, ref):
            continue
        assert isinstance(sol, hm.Solution), f"{method} says infeasible, enumeration found cost {ref.cost!r}: {sol}"
        assert sol.status == "optimal"
        assert_feasible(problem, x0, u_prev, sol)
        cheaper = min((sol, ref), key=lambda a: a.cost)
        if cheaper.cost < max(sol.cost, ref.cost) - REL * max(1.0, abs(cheaper.cost)) \
                and _on_the_edge(problem, x0, u_prev, cheaper):
            continue
        assert_same_cost(sol, ref, method)


FAST_EXACT = tuple(m for m in hm.EXACT_METHODS if m not in ("enumerate", "miqp"))


# Reproducers of the library bugs these properties found. The first three are fixed (commit
# ba79ab9) and kept as regression examples, the fourth (MIQP feasibility tolerance) in this stop.
def _zero_plant_problem(r, l, N, Q, R=1.0, rate=1.0):
    plant = hm.LinearPlant(np.zeros((2, 2)), [1.0, 0.0])
    return hm.HorizonProblem(hm.BacklashSystem(plant, hm.Backlash(1.0, r, l)), N, Q, R, rate)


#: (fixed) bnb: the all-dead-zone leaf [2 2 ... 2] has dependent equalities (v_j = z_j chained from
#: z_0, and z_N = 0); DAQP's setup dropped one silently when they agreed to ~1e-6 at the first solve,
#: so the leaf ignored the terminal constraint: modes 22222 with cost 1.8e-5 < the optimum 9.18e-4
#: here, and SolverError on every later solve of the same problem with |z0| > 1e-6.
BUG_BNB_DEPENDENT = (hm.examples.seron2005(5), (np.array([-1e-7, 1e-3, 1e-3]), 0.0))
#: (fixed) bnb: with a singular lifted Hessian (Q = 0) the 1e-10 regularization gave DAQP a QP of
#: condition number 1e10 that it reported infeasible (flag -1, trusted): InfeasibleError on a feasible
#: restricted problem whose optimum is 0.0366667 (modes 3111).
BUG_BNB_SINGULAR = (_zero_plant_problem(0.1, -0.1, 4, np.zeros((3, 3))).restricted(), (np.zeros(3), 0.0))
#: (fixed) miqp: SCIP's inputs violated the constraints by 6e-8 (feastol 1e-7) and came back 1.3e-6
#: relative below the optimum 0.01 (not polished on the mode sequence's QP).
BUG_MIQP_ACCURACY = (_zero_plant_problem(1.0, -0.1, 2, np.diag([0.0, 1.0, 0.0])), (np.array([0.0625, 0.0, 0.0]), 0.0))

#: (fixed) miqp: a problem infeasible by 3e-8 (u_0 = l = -(1 + 3e-8) needed, |du| <= 1) was 'solved' by
#: SCIP within its feastol 1e-7: u = [-1] (z_1 = 3e-8) passed finish's 1e-6 check, status 'optimal', while
#: enumerate, bnb and svd raise InfeasibleError; at N = 2 the same data gave a cost of 2.0 below the exact
#: optimum 2.668 through a sequence infeasible by 2.3e-9. Now such a sequence is excluded by a no-good
#: cut and the MIQP solved again.
BUG_MIQP_FEASTOL = (_zero_plant_problem(1.0 + 3e-8, -(1.0 + 3e-8), 1, np.eye(3)), (np.array([1.0, 0.0, 0.0]), 0.0))


#: (fixed) bnb: infeasible by 2.3e-9 (u_0 = l = -(1 + 2.3e-9) needed, |du| <= 1, Q = 0): the search's
#: rows accept the leaf (1) within their round-off margins (about 4e-9 here), its condensed QP, as
#: enumerate solves it, does not; the winner's failed re-solve was a SolverError. Now the winner is
#: excluded and the search run again.
BUG_BNB_MARGIN = (_zero_plant_problem(1.0, -1.000000002302585, 1, np.zeros((3, 3))), (np.array([1.0, 0.0, 0.0]), 0.0))
#: (fixed) enumerate: the rescaled Clarabel solve of an answer that is zero up to round-off (u_0 =
#: -7e-12, rows scaled by 2^-37) came back 'Solved' violating the rate limit by 0.5 (SolverError
#: from finish), or 'DualInfeasible' (SolverError); now the first answer stands unless the second
#: is as feasible. Both on the restricted problem.
BUG_ENUM_RESCALE = (_zero_plant_problem(1.0, -1.0, 2, np.diag([0.0, 1.0, 0.0])), (np.array([1.0, 0.0, 0.0]), 1.0))
BUG_ENUM_DUAL = (_zero_plant_problem(0.1, -1.0, 2, np.diag([0.0, 1.0, 0.0])), (np.array([-1.0, 0.0, 0.0]), -1.0))
#: (fixed) bnb: independent equalities that fix the lifted w over a regularised Hessian (eigenvalues
#: 2e-11 and 2) failed DAQP's setup (flag -6), raised as SolverError; Clarabel decides now.
BUG_BNB_SETUP = (hm.HorizonProblem(hm.BacklashSystem(hm.LinearPlant([[0.0, 0.0], [0.00025, 0.0]], [1.0, 0.0]),
                                                     hm.Backlash(1.0, 1.0, -1.0)), 1, np.diag([0.0, 0.0, 0.015625]),
                                   1.0, 1.0), (np.zeros(3), 0.0))
#: Not a bug: z_0 = 1.2e-9 in the dead zone leaves z_1 = 1.2e-9 against x_N = 0 (12). bnb's lifted
#: rows accept it (cost 0), the condensed QP's fixed row does not (enumerate: u = -1, cost 1).
EDGE_CASE = (_zero_plant_problem(1.0, -1.0, 1, np.diag([0.0, 1.0, 0.0])),
             (np.array([1.1720780595031976e-09, 0.0, 0.0]), 0.0))


@settings(max_examples=150, **FAST)
@given(backlash_problems(), states())
def test_exact_methods_agree_with_enumeration(problem, state):
    _check_exact(problem, *state, FAST_EXACT)


@settings(max_examples=60, **FAST)
@given(backlash_problems(horizons=(2, 3, 4)), states())
def test_exact_methods_agree_on_the_restricted_problem(problem, state):
    _check_exact(problem.restricted(), *state, FAST_EXACT)


@settings(max_examples=8, **FAST)
@given(backlash_problems(horizons=(1, 2, 3)), states())
def test_miqp_agrees_with_enumeration(problem, state):
    _check_exact(problem, *state, ("miqp",))


def _check_history(problem, first, second, methods=("enumerate",) + FAST_EXACT):
    """A solve does not depend on what was solved before on the same problem (caches, workspaces)."""
    for method in methods:
        outcome(problem, *first, method)
        warm = outcome(problem, *second, method)
        cold = outcome(problem.replace(), *second, method)
        assert type(warm) is type(cold), f"{method}: after a solve at {first}: {warm!r}; fresh: {cold!r}"
        if isinstance(cold, hm.Solution):
            assert_same_cost(warm, cold, f"{method} (after a solve at {first})")


#: found by the history property: after a solve at the origin, bnb's all-dead-zone leaf has lost
#: the terminal row; the next solve returns u = 0 with z_1 = -1 (SolverError from the final check)
BUG_BNB_HISTORY = (_zero_plant_problem(1.0, -1.0, 1, np.diag([0.0, 0.25, 0.0])), (np.zeros(3), 0.0),
                   (np.array([-1.0, 0.0, 0.0]), 0.0))


@pytest.mark.parametrize("method", ["enumerate", "bnb"])
@settings(max_examples=50, **FAST)
@given(backlash_problems(horizons=(1, 2, 3, 4)), states(), states())
@example(*BUG_BNB_HISTORY)
def test_results_do_not_depend_on_the_solve_history(method, problem, first, second):
    _check_history(problem, first, second, (method,))


def test_history_after_a_solve_at_the_origin():
    """The closed loop's rest state, then a small z0: bnb's leaf lost the terminal row at the origin."""
    _check_history(hm.examples.seron2005(5), (np.zeros(3), 0.0), (np.array([-1e-4, 1e-3, 1e-3]), 0.0),
                   methods=("bnb",))


def test_bnb_all_deadzone_leaf_keeps_the_terminal_constraint():
    problem, (x0, u_prev) = BUG_BNB_DEPENDENT
    _check_exact(problem.replace(), x0, u_prev, ("bnb",))


def test_bnb_singular_lifted_hessian():
    problem, (x0, u_prev) = BUG_BNB_SINGULAR
    _check_exact(problem.replace(), x0, u_prev, ("bnb",))


def test_miqp_relative_accuracy():
    problem, (x0, u_prev) = BUG_MIQP_ACCURACY
    _check_exact(problem, x0, u_prev, ("miqp",))


def test_miqp_infeasibility_agrees_at_the_feasibility_boundary():
    problem, (x0, u_prev) = BUG_MIQP_FEASTOL
    _check_exact(problem, x0, u_prev, ("miqp",))


def test_miqp_excludes_sequences_feasible_only_within_its_tolerance():
    problem = _zero_plant_problem(1.0 + 3e-8, -(1.0 + 3e-8), 2, np.eye(3))
    x0, u_prev = BUG_MIQP_FEASTOL[1]
    exact = problem.solve(x0, u_prev, method="enumerate")
    sol = problem.solve(x0, u_prev, method="miqp")
    assert sol.cost == pytest.approx(exact.cost, rel=1e-6)
    assert sol.extra["excluded_sequences"], "the first sequence SCIP picks is infeasible by 2.3e-9"


def test_bnb_excludes_a_winner_feasible_only_within_its_margins():
    problem, (x0, u_prev) = BUG_BNB_MARGIN
    _check_exact(problem, x0, u_prev, ("bnb",))
    with pytest.raises(hm.InfeasibleError, match=r"sequences \[\[1\]\] meet the constraints only within the search"):
        problem.solve(x0, u_prev, method="bnb")
    # one step earlier the rate limit allows u_0 = l: the same search, a feasible winner, nothing excluded
    sol = problem.solve(x0, -0.5, method="bnb")
    assert sol.modes.tolist() == [1] and sol.extra["excluded_sequences"] == []
    assert_same_cost(sol, problem.solve(x0, -0.5, method="enumerate"), "bnb")


@pytest.mark.parametrize("case", [BUG_ENUM_RESCALE, BUG_ENUM_DUAL], ids=["rescaled-infeasible", "rescaled-dual"])
def test_enumerate_keeps_its_first_clarabel_answer_when_the_rescaled_one_fails(case):
    problem, (x0, u_prev) = case
    _check_exact(problem.restricted(), x0, u_prev, ("bnb", "miqp"))


def test_bnb_leaf_with_a_failed_daqp_setup_goes_to_clarabel():
    problem, (x0, u_prev) = BUG_BNB_SETUP
    _check_exact(problem.restricted(), x0, u_prev, ("bnb",))
    assert problem.restricted().solve(x0, u_prev, method="bnb").cost == pytest.approx(1.0, rel=1e-9)


def test_methods_differ_only_on_the_edge_of_the_feasible_set():
    problem, (x0, u_prev) = EDGE_CASE
    exact, bnb = (problem.solve(x0, u_prev, method=m) for m in ("enumerate", "bnb"))
    assert exact.cost == pytest.approx(1.0) and bnb.cost < 1e-12  # they differ ...
    assert _on_the_edge(problem, x0, u_prev, bnb)  # ... where the cheaper answer is on the edge
    assert not _on_the_edge(problem, x0, u_prev, exact)
    _check_exact(problem, x0, u_prev, ("bnb",))



# the long profile starts from the reproducers
@pytest.mark.slow
@settings(max_examples=1000, **LONG)
@given(backlash_problems(horizons=(1, 2, 3, 4)), states())
@example(*BUG_BNB_DEPENDENT)
@example(*BUG_BNB_MARGIN)
@example(*EDGE_CASE)
def test_exact_methods_agree_with_enumeration_long(problem, state):
    _check_exact(problem, *state, FAST_EXACT)


@pytest.mark.slow
@settings(max_examples=400, **LONG)
@given(backlash_problems(horizons=(2, 3, 4, 5)), states())
@example(*BUG_BNB_SINGULAR)
@example(*BUG_ENUM_RESCALE)
@example(*BUG_ENUM_DUAL)
def test_exact_methods_agree_on_the_restricted_problem_long(problem, state):
    _check_exact(problem.restricted(), *state, FAST_EXACT)


@pytest.mark.slow
@settings(max_examples=100, **LONG)
@given(backlash_problems(horizons=(1, 2, 3)), states())
@example(*BUG_MIQP_FEASTOL)
@example(*BUG_MIQP_ACCURACY)
def test_miqp_agrees_with_enumeration_long(problem, state):
    _check_exact(problem, *state, ("miqp",))


@pytest.mark.slow
@settings(max_examples=400, **LONG)
@given(backlash_problems(horizons=(1, 2, 3, 4)), states(), states())
@example(*BUG_BNB_HISTORY)
def test_results_do_not_depend_on_the_solve_history_long(problem, first, second):
    _check_history(problem, first, second)


# ----------------------------------------------------------------------------------------------
# 3. condensed QPs (16)-(17) == direct simulation of the PWA system
# ----------------------------------------------------------------------------------------------
def _simulate(problem, theta, u, seq):
    """Each stage's mode affine map: states, cost (13), largest inequality residual, terminal residual."""
    x = theta[1:].copy()
    xs, cost, res = [x], 0.0, []
    du = np.diff(np.r_[theta[0], u])
    res += list(np.abs(du) - problem.rate_limit)
    lo, hi = problem.input_bounds
    if np.isfinite(hi):
        res += list(u - hi)
    if np.isfinite(lo):
        res += list(lo - u)
    for j, s in enumerate(seq):
        mode = problem.system.modes[s]
        res += list(mode.Ex @ x + mode.Eu * u[j] - mode.e)
        cost += problem.stage_cost(x, u[j])
        x = mode.step(x, u[j])
        xs.append(x)
    cost += float(x @ problem.P @ x)
    term = float(np.max(np.abs(problem.terminal @ x))) if problem.terminal is not None else 0.0
    return np.array(xs), cost, max(res), term


@st.composite
def condensed_cases(draw):
    problem = draw(backlash_problems(horizons=(1, 2, 3, 4)))
    if draw(st.booleans()) and problem.horizon > 1:
        problem = problem.restricted(no_deadzone=draw(st.sampled_from([None, False, True])))
    seq = tuple(draw(st.sampled_from(problem.allowed_modes(j))) for j in range(problem.horizon))
    qp = condenser(problem).qp(seq)
    w = np.array([draw(floats(-2.0, 2.0)) for _ in range(qp.n_free)])
    x0, u_prev = draw(states(problem.system.nx))
    note(f"seq={seq}, w={w.tolist()}")
    return problem, seq, qp, w, np.r_[u_prev, x0]


def _check_condensed(problem, seq, qp, w, theta):
    u = qp.inputs(w, theta)
    xs, cost, res, term = _simulate(problem, theta, u, seq)
    scale = 1.0 + np.abs(theta).max() + np.abs(w).max(initial=0.0)
    np.testing.assert_allclose(qp.states(w, theta), xs, rtol=1e-9, atol=1e-9 * scale)
    assert qp.value(w, theta) == pytest.approx(cost, rel=1e-9, abs=1e-9 * scale ** 2)
    # the inequalities (17) (with the rows free of w) are the simulated rows, in value
    qp_res = np.concatenate([qp.L @ w - qp.rhs(theta), qp.J0 @ theta - qp.W0])
    assert qp_res.max(initial=-np.inf) == pytest.approx(res, rel=1e-9, abs=1e-9 * scale)
    # the terminal equality is eliminated: what is left is E0 theta = e0 on theta alone
    e_res = float(np.max(np.abs(qp.E0 @ theta - qp.e0), initial=0.0))
    assert term == pytest.approx(e_res, rel=1e-7, abs=1e-9 * scale)
    # H is the Hessian of the value: symmetric, PSD, >= R I for the unconstrained directions
    assert np.allclose(qp.H, qp.H.T)
    if qp.n_free:
        # the 1/2 w'Hw form: H >= 2 R I, since each free input carries at least R u^2 of (13)
        assert np.linalg.eigvalsh(qp.H).min() >= 2.0 * problem.R * (1 - 1e-9) - 1e-12 * np.abs(qp.H).max()
        g = qp.H @ w + qp.linear_term(theta)  # gradient of (16) vs finite differences of the simulation
        for k in range(qp.n_free):
            e = np.zeros(qp.n_free)
            e[k] = 1e-4
            up = _simulate(problem, theta, qp.inputs(w + e, theta), seq)[1]
            dn = _simulate(problem, theta, qp.inputs(w - e, theta), seq)[1]
            assert (up - dn) / 2e-4 == pytest.approx(g[k], rel=1e-5, abs=1e-6 * scale ** 2)


@settings(max_examples=300, **FAST)
@given(condensed_cases())
def test_condensed_qp_equals_direct_simulation(case):
    _check_condensed(*case)


@pytest.mark.slow
@settings(max_examples=3000, **LONG)
@given(condensed_cases())
def test_condensed_qp_equals_direct_simulation_long(case):
    _check_condensed(*case)


def test_condensed_qp_of_other_pwa_systems():
    """The same property on the non-backlash examples (no terminal constraint)."""
    rng = np.random.default_rng(3)
    for problem in (hm.examples.two_mode_pwa(3), hm.examples.saturated_input(3)):
        seqs = list(condenser(problem).sequences())
        for i in rng.choice(len(seqs), size=6, replace=False):
            qp = condenser(problem).qp(seqs[i])
            for _ in range(4):
                theta = np.r_[rng.uniform(-1, 1), rng.uniform(-2, 2, problem.system.nx)]
                _check_condensed(problem, seqs[i], qp, rng.uniform(-2, 2, qp.n_free), theta)


# ----------------------------------------------------------------------------------------------
# 4. SVD: feasible, never below the exact optima
# ----------------------------------------------------------------------------------------------
def _check_svd(problem, x0, u_prev):
    svd = outcome(problem, x0, u_prev, "svd")
    if isinstance(svd, hm.InfeasibleError):
        return  # not admissible (Definition 1): the method promises nothing there
    assert svd.status == "feasible"
    assert_feasible(problem, x0, u_prev, svd)
    restricted = problem.restricted()
    for exact_problem in (problem, restricted):
        exact = outcome(exact_problem, x0, u_prev, "bnb")
        assert isinstance(exact, hm.Solution), f"svd found a feasible sequence, bnb says: {exact}"
        tol = REL * max(1.0, abs(exact.cost))
        assert svd.cost >= exact.cost - tol, (svd.cost, exact.cost)
    # the sequence lies in the restricted set (last mode never the dead zone)
    assert svd.modes[-1] != hm.BacklashSystem.DEADZONE
    # and its cost is the re-simulated V_N of its own inputs
    assert restricted.evaluate(x0, u_prev, svd.inputs).cost == pytest.approx(svd.cost, rel=1e-12)


@settings(max_examples=120, **FAST)
@given(backlash_problems(horizons=(1, 2, 3, 4)), states())
def test_svd_feasible_and_never_beats_the_exact_optimum(problem, state):
    _check_svd(problem, *state)


@pytest.mark.slow
@settings(max_examples=800, **LONG)
@given(backlash_problems(horizons=(1, 2, 3, 4, 5)), states())
@example(_zero_plant_problem(0.1, -0.1, 4, np.zeros((3, 3))), (np.zeros(3), 0.0))
@example(*BUG_BNB_SETUP)
def test_svd_feasible_and_never_beats_the_exact_optimum_long(problem, state):
    _check_svd(problem, *state)

