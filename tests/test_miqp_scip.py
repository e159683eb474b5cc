"""Method 'miqp' with its default solver (SCIP) finishes, exactly (issue #25, "A MIQP path that finishes").

CVXPY handed SCIP the quadratic cost as second-order cones, which SCIP treats as nonconvex
quadratics: it branched for minutes on problems of 81 mode sequences. 'miqp' now builds SCIP's
model itself (:mod:`hybridmpc.methods._scip`): the cost as one convex quadratic constraint, the
model scaled to order one. Here: every problem of the set at N = 4 and a PWA cart between elastic
walls, each solved by SCIP with its default options to status 'optimal' and the cost of
'enumerate' (no timed assertion: a time limit of 10 s is given, and an answer that needed it
would not be 'optimal').
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc import examples as ex
from hybridmpc.bench.problems import sample_instances
from hybridmpc.methods.miqp import constants, model

#: The issue's bar: each solve within 10 s, the cost equal to enumeration's to 1e-7.
TIME_LIMIT = 10.0
REL, ABS = 1e-7, 1e-9

#: The cart between elastic walls, our numbers, in SI units: mass m (kg), wall stiffness k (N/m),
#: viscous damping b (N s/m), the actuator's time constant tau (s), the walls at p = -d and p = +d
#: (m), sample time dt (s), the bounds of the actuator's command and of the direct force (N).
CART = dict(m=5.0, k=500.0, b=5.0, tau=0.2, d=0.5, dt=0.1, u1_max=100.0, u2_max=50.0)


def cart(horizon: int = 4, R=None, **overrides) -> hm.HorizonProblem:
    """A cart between two elastic walls: 3 states, 2 inputs, 3 modes (81 sequences at N = 4).

    State ``x = [p, v, F]``: position (m), velocity (m/s) and the force of a first-order actuator
    (N, ``tau F' = u_1 - F``); inputs the actuator's command ``u_1`` and a direct force ``u_2``:
    ``m v' = F + u_2 - b v + f_wall(p)`` with ``f_wall = k (-d - p)`` touching the left wall
    (mode 1, ``p <= -d``), 0 in between (mode 2), ``k (d - p)`` touching the right wall (mode 3,
    ``p >= d``). Semi-implicit Euler at ``dt`` (``v`` first, then ``p`` with the new ``v``; stable in
    contact, where ``sqrt(k / m) dt = 1``), so the modes agree on the walls: the PWA system is
    continuous. ``|u_1| <= 100``, ``|u_2| <= 50``, ``|p| <= 1.5``, ``|v| <= 3``, ``|F| <= 100``, no
    rate limit; ``Q = P = diag(10, 1, 0)``, ``R = diag(1e-3, 1e-3)``, no terminal constraint. All
    numbers are ours (:data:`CART`). Its data's scale (the force bounds) makes the library solve
    it in a working unit of 128: through CVXPY, SCIP ran into a time limit of 10 s on one state
    of five and needed 4.7 s on another.
    """
    c = {**CART, **overrides}
    m, k, b, tau, d, dt = c["m"], c["k"], c["b"], c["tau"], c["d"], c["dt"]
    regions = [([[1.0, 0, 0]], [-d]), ([[1.0, 0, 0], [-1.0, 0, 0]], [d, d]), ([[-1.0, 0, 0]], [-d])]
    labels = ["1: left wall (p <= -d)", "2: free", "3: right wall (p >= d)"]
    modes = []
    for (Ex, e), kk, f0, label in zip(regions, (k, 0.0, k), (-k * d, 0.0, k * d), labels):
        v = np.array([-dt * kk / m, 1.0 - dt * b / m, dt / m])  # v+ = v . x + dt u_2 / m + dt f0 / m
        A = np.vstack([np.array([1.0, 0.0, 0.0]) + dt * v, v, [0.0, 0.0, 1.0 - dt / tau]])
        B = np.array([[0.0, dt * dt / m], [0.0, dt / m], [dt / tau, 0.0]])
        c0 = np.array([dt * dt * f0 / m, dt * f0 / m, 0.0])
        modes.append(hm.PWAMode(A, B, c0, Ex, np.zeros((len(e), 2)), e, label))
    Q = np.diag([10.0, 1.0, 0.0])
    u_max = np.array([c["u1_max"], c["u2_max"]])
    return hm.HorizonProblem(hm.PWASystem(modes, ("p", "v", "F")), horizon, Q=Q,
                             R=np.diag([1e-3, 1e-3]) if R is None else R, input_bounds=(-u_max, u_max),
                             state_bounds=([-1.5, -3, -100], [1.5, 3, 100]), P=Q, terminal=None)


def cart_states(problem: hm.HorizonProblem, n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` seeded states, uniform in ``|p| <= 1.2``, ``|v| <= 2.5``, ``|F| <= 1.5`` (both walls in
    reach), rounded to 6 decimals, kept where ``problem`` is feasible (seed 1: the five of
    :func:`cart`'s measurement)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x0 = np.round(rng.uniform([-1.2, -2.5, -1.5], [1.2, 2.5, 1.5]), 6)
        try:
            problem.solve(x0, method="enumerate", solver="daqp")
        except hm.InfeasibleError:
            continue
        out.append(x0)
    return out


def set_states(name: str, problem: hm.HorizonProblem, n: int, seed: int = 7) -> list[tuple]:
    """``n`` of the harness's states of ``name`` (:func:`sample_instances`) feasible at ``problem``'s horizon."""
    out = []
    for inst in sample_instances(4 * n, seed, problem=name):
        try:
            problem.solve(np.array(inst.x0), inst.u_prev, method="enumerate", solver="daqp")
        except hm.InfeasibleError:
            continue
        out.append((np.array(inst.x0), inst.u_prev))
        if len(out) == n:
            break
    return out


def assert_exact(sol, ref):
    """The status of 'enumerate' ('optimal'; on a discontinuous system 'feasible' where the answer
    had to leave a boundary by more than the bound allows, ``_common.solve_in_units``), its cost."""
    assert sol.status == ref.status and sol.status in ("optimal", "feasible"), (
        sol.status, ref.status, sol.extra.get("native_status"), sol.extra.get("nodes"))
    assert sol.cost == pytest.approx(ref.cost, rel=REL, abs=ABS), (sol.modes, ref.modes)


# ---------------------------------------------------------------------------------------------
# the bar: every problem of the set at N = 4, and the cart
# ---------------------------------------------------------------------------------------------
#: States per problem (enumeration of ball_and_paddle's 7^4 sequences takes seconds per state).
STATES = {"ball_and_paddle": 2}


@pytest.mark.parametrize("name", list(ex.PROBLEMS))
def test_every_problem_of_the_set_at_n4(name):
    problem = ex.problem(name, 4)
    for x0, u_prev in set_states(name, problem, STATES.get(name, 3)):
        ref = problem.solve(x0, u_prev, method="enumerate")
        sol = problem.solve(x0, u_prev, method="miqp", time_limit=TIME_LIMIT)
        assert_exact(sol, ref)


def test_the_cart_between_elastic_walls_at_n4():
    problem = cart(4)
    assert (problem.nx, problem.nu, problem.system.n_modes, problem.n_sequences) == (3, 2, 3, 81)
    assert problem.system.continuous
    for x0 in cart_states(problem, 8, seed=1):
        ref = problem.solve(x0, method="enumerate")
        sol = problem.solve(x0, method="miqp", time_limit=TIME_LIMIT)
        assert_exact(sol, ref)
        assert sol.extra["scale"] > 0 and sol.extra["nodes"] >= 1


def test_a_non_diagonal_input_weight():
    """R with off-diagonal entries: CVXPY's Hessian has a 2 x 2 block, which SCIP's model factors."""
    problem = cart(4, R=np.array([[2e-3, 1e-3], [1e-3, 2e-3]]))
    for x0 in cart_states(problem, 3, seed=3):
        assert_exact(problem.solve(x0, method="miqp", time_limit=TIME_LIMIT), problem.solve(x0, method="enumerate"))


# ---------------------------------------------------------------------------------------------
# the cause, and the model SCIP gets instead
# ---------------------------------------------------------------------------------------------
#: The state of the bug report: coulomb_friction at N = 3 (8 sequences), where SCIP through CVXPY
#: ran 2e5 nodes in 30 s without proving its (correct) incumbent.
COULOMB = (np.array([-0.3326, -1.0188]), 1.1932)


def _model_at(problem, theta):
    mld = model(problem, "bigm")
    bigm = constants(problem, theta, "bigm")
    mld.set_state(theta, bigm)
    return mld, bigm


def test_the_stalled_state_of_the_bug_report():
    problem = ex.problem("coulomb_friction", 3)
    x0, u_prev = COULOMB
    sol = problem.solve(x0, u_prev, method="miqp", time_limit=TIME_LIMIT)
    assert_exact(sol, problem.solve(x0, u_prev, method="enumerate"))
    assert sol.extra["nodes"] <= 100  # measured 3 (through CVXPY: more than 5e4 in 20 s)


def test_no_restart_that_leaves_a_convex_qp_to_branch_on():
    """The paper's problem at N = 2, a state of the harness's closed loop: SCIP restarted after
    fixing every binary and then branched on the convex QP left (1.9e4 nodes in 5 s, its dual
    bound 8e-6 below the optimum); without restarts it proves the optimum at the root."""
    problem = ex.seron2005(2)
    x0, u_prev = np.array([-0.2668548349312247, 0.7131451650687752, 1.0]), -0.5668548349312247
    sol = problem.solve(x0, u_prev, method="miqp", time_limit=TIME_LIMIT)
    assert_exact(sol, problem.solve(x0, u_prev, method="enumerate"))
    assert sol.extra["nodes"] <= 10  # measured 1


def test_cvxpy_would_hand_scip_cones_and_scip_gets_convex_squares():
    import cvxpy as cp

    from hybridmpc.methods import _scip

    problem = ex.problem("coulomb_friction", 3)
    theta = np.r_[COULOMB[1], COULOMB[0]]
    mld, bigm = _model_at(problem, theta)
    # CVXPY's SCIP interface is conic: the sum of squares become second-order cones
    assert mld.problem.get_problem_data(cp.SCIP)[0]["dims"].soc
    m, w, *_ = _scip._build(mld, bigm, 1.0, ())
    kinds = [c.getConshdlrName() for c in m.getConss()]
    # one square per cost term, each with its epigraph: Q's 2 states at the stages j = 0, 1, 2,
    # R's input at 3, P's 2 states (CVXPY's factors), and the sum of all 11
    assert kinds.count("nonlinear") == 11 + 1 and set(kinds) <= {"linear", "nonlinear"}


def test_scip_model_is_scaled_to_order_one():
    """The humanoid at its working unit (512, its data's scale): states of 1e-3 before scaling."""
    from hybridmpc.methods import _scip

    problem = ex.problem("humanoid_walls", 4)
    x0, u_prev = set_states("humanoid_walls", problem, 1)[0]
    theta = np.r_[np.zeros(problem.nu), x0]
    unit = problem.unit_for(theta)
    assert unit == 512.0
    work = problem.working_at(unit)
    mld, bigm = _model_at(work, theta / unit)
    m, w, s, D, cols = _scip._build(mld, bigm, 1.0, ())
    mag = mld.magnitudes(bigm)
    scaled = mag["x"][1:] / s[cols["x"][1:]]
    assert np.all((scaled[mag["x"][1:] > 0] >= 0.5) & (scaled[mag["x"][1:] > 0] <= 2.0))


def test_an_estimate_far_above_the_optimum_is_solved_again_at_the_answers_scale(monkeypatch):
    """RESCALE_OFF: with the cost divided by 100 times the optimum SCIP's objective is only as
    exact as 1e-7 x 100 relative; 'miqp' solves again at the answer's own scale."""
    from hybridmpc.methods import miqp

    problem = ex.problem("dead_zone", 4)
    x0, u_prev = set_states("dead_zone", problem, 1)[0]
    ref = problem.solve(x0, u_prev, method="enumerate")
    monkeypatch.setattr(miqp, "_cost_estimate", lambda *args: 100.0 * ref.cost)  # unit 1 here
    sol = problem.solve(x0, u_prev, method="miqp", time_limit=TIME_LIMIT)
    assert_exact(sol, ref)
    assert sol.extra["rescaled"] and sol.extra["scale"] == pytest.approx(100.0 * ref.cost)


# ---------------------------------------------------------------------------------------------
# said before the solve: too many sequences for SCIP without a time limit
# ---------------------------------------------------------------------------------------------
def test_a_warning_before_a_solve_over_many_sequences(monkeypatch):
    import warnings

    from hybridmpc.methods import _scip

    big = ex.problem("ball_and_paddle", 8)  # 7^8 = 5.8e6 sequences: 4 s to beyond 30 s measured
    assert big.n_sequences > _scip.SCIP_WARN_SEQUENCES
    with pytest.warns(hm.ModelWarning, match=r"5.76e\+06 mode sequences.*time_limit=.*'bnb'"):
        _scip.warn_if_slow(big, None)
    six = ex.problem("ball_and_paddle", 6)  # 7^6 = 1.2e5: seconds
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _scip.warn_if_slow(big, 10.0)  # a time limit: SCIP stops in time, nothing to say
        _scip.warn_if_slow(six, None)
    # at the front door, before SCIP runs (here a stub that fails at once)
    monkeypatch.setattr(_scip, "solve", lambda *args, **kwargs: _scip.Answer("failed", "stub"))
    x0 = np.array(sample_instances(1, 7, problem="ball_and_paddle")[0].x0)
    with pytest.warns(hm.ModelWarning, match="mode sequences"), pytest.raises(hm.SolverError, match="stub"):
        big.solve(x0, method="miqp")


# ---------------------------------------------------------------------------------------------
# what SCIP's failures become
# ---------------------------------------------------------------------------------------------
def test_a_scip_error_is_a_solver_error_naming_the_alternatives(monkeypatch):
    from hybridmpc.methods import _scip

    def broken(*args, **kwargs):
        raise Exception("SCIP: error in LP solver!")

    monkeypatch.setattr(_scip, "_build", broken)
    problem = cart(2)
    with pytest.raises(hm.SolverError, match=r"error in LP solver!.*'enumerate' and 'bnb'"):
        problem.solve(np.array([0.8, 1.0, 0.0]), method="miqp")


def test_an_infeasible_state_is_infeasible():
    problem = cart(4)
    with pytest.raises(hm.InfeasibleError):
        problem.solve(np.array([1.5, 3.0, 2.0]), method="miqp")  # at the bounds, heading out


@pytest.mark.parametrize("formulation", ["bigm", "hull", "bigm-lp"])
def test_a_thin_feasible_set_is_not_reported_infeasible(formulation):
    """The flip's ball landing at rest on the paddle at N = 2 with x_N = 0: a feasible set as thin
    as a point, which SCIP's presolve found empty with every formulation (helper's measurement,
    issue 27); the second solve with one round of presolve (``RETRY_PARAMS``) finds enumeration's
    optimum, and a problem that is infeasible stays so."""
    problem = hm.examples.ball_and_paddle_flip(2)
    x0 = np.array([0.0, 0.04, 0.0, 0.0, 0.0, 0.0, -0.3, 0.0, 0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", hm.ModelWarning)  # the source's overlapping ceiling modes
        ref = problem.solve(x0, method="enumerate")
        sol = problem.solve(x0, method="miqp", formulation=formulation, time_limit=TIME_LIMIT)
        assert_exact(sol, ref)
        with pytest.raises(hm.InfeasibleError):
            hm.examples.ball_and_paddle_flip(5).solve(hm.examples.FLIP_X0, method="miqp", formulation=formulation)
