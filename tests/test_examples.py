"""The problem set from the literature (hybridmpc.examples.PROBLEMS, docs/problems.md).

Every problem of the catalogue, at seeded random states where it is feasible, has the same optimum
from every exact method ('enumerate' with Clarabel and DAQP, 'miqp' with SCIP, 'bnb' for a single
input), and every returned sequence meets the constraints when re-simulated through the true
system. The published data of each model is checked against its source's equations.
"""

from __future__ import annotations

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc import examples as ex

REL, ABS = 1e-6, 1e-9
#: Seconds one 'miqp' solve may take (default run, slow tier) before it counts as not proven optimal:
#: a safety net, not a measurement. These solves take at most 1.85 s on the idle development
#: machine (``benchmarks/miqp_scip/after.csv``); the 3 s limit this had failed ball_and_paddle at
#: N = 3 and 4 in a full run at load 4-5 on its 2 cores, which a slower machine may see idle.
MIQP_TIME_LIMIT = {"default": 30.0, "slow": 60.0}
#: Problems on which SCIP may find the optimum but not prove it (gap 1e-9) within the limit: the
#: answer is still checked (feasible, never below the optimum) and the test is marked xfail
#: instead of failing; on the others a time-out is a failure. None since issue #25: humanoid_walls,
#: pendulum_wall, ball_and_paddle, coulomb_friction and two_mass_backlash were here (1e4-2e5 nodes
#: at N = 3 through CVXPY's SCIP interface, which passed the cost as nonconvex quadratics);
#: 'miqp' now gives SCIP a convex model of its own (hybridmpc.methods._scip, tests/test_miqp_scip.py).
SCIP_UNPROVEN: set[str] = set()


def _box(rng, half):
    half = np.asarray(half, dtype=float)
    return rng.uniform(-half, half)


#: Per problem: a draw of ``(x0, u_prev)`` around the region where its modes change.
SAMPLERS = {
    "seron2005": lambda rng: (_box(rng, [0.5, 2.0, 2.0]), rng.uniform(-0.5, 0.5)),
    "bemporad_morari1999": lambda rng: (_box(rng, [8.0, 8.0]), None),
    "saturation": lambda rng: (_box(rng, [2.0, 2.0]), rng.uniform(-1.0, 1.0)),
    "dead_zone": lambda rng: (_box(rng, [2.0, 2.0]), rng.uniform(-1.0, 1.0)),
    # around the source's x0 = [0, 0, -1, 0]: the cart runs towards the wall
    "pendulum_wall": lambda rng: (np.array([-0.2, 0.1, -0.5, 0.0]) + _box(rng, [0.25, 0.2, 1.0, 0.8]), None),
    "humanoid_walls": lambda rng: (_box(rng, [0.3, 1.0]), None),
    # the ball up to 0.1 above the paddle, both moving
    "ball_and_paddle": lambda rng: (_ball_state(rng), None),
    # the mass moving either way at up to half its speed bound: the friction flips at v = 0
    "coulomb_friction": lambda rng: (_box(rng, [2.0, 1.5]), rng.uniform(-1.5, 1.5)),
    # the servo's angle and speed, z_0 = v_{-1} reachable from u_{-1} (inside the play around it)
    "dc_motor_servo": lambda rng: _servo_state(rng),
    # a twist up to twice the half-gap either way (gap and contact), the masses moving
    "two_mass_backlash": lambda rng: (_box(rng, [0.1, 1.0, 1.0]), None),
}


def _servo_state(rng):
    z0 = rng.uniform(-1.5, 1.5)
    return np.array([z0, *_box(rng, [1.0, 1.0])]), z0 + rng.uniform(-0.1, 0.1)


def _ball_state(rng):
    x = _box(rng, [0.15, 0.05, 1.0, 0.1, 0.05, 0.5, 0.5, 2.0, 0.5, 0.5])
    x[1] = x[4] + rng.uniform(0.0, 0.1)  # the ball up to 0.1 above the paddle: air, slide, stick
    return x


def feasible_states(problem, name: str, n: int, seed: int, max_tries: int = 60):
    """``n`` seeded ``(x0, u_prev, optimum)`` at which ``problem`` is feasible (screened by 'enumerate')."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(max_tries):
        x0, u_prev = SAMPLERS[name](rng)
        try:
            ref = problem.solve(x0, u_prev, method="enumerate")
        except hm.InfeasibleError:
            continue
        out.append((x0, u_prev, ref))
        if len(out) == n:
            return out
    pytest.fail(f"{name}: only {len(out)} of {n} feasible states in {max_tries} draws")


def assert_feasible(problem, x0, u_prev, sol):
    """Re-simulated through the true system: constraints, state bounds, and the reported cost."""
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    assert ev.violation <= 1e-6, (sol.method, sol.solver, ev.violation)
    assert np.all(ev.states[1:] >= problem.x_lo - 1e-6) and np.all(ev.states[1:] <= problem.x_hi + 1e-6)
    assert ev.cost == pytest.approx(sol.cost, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(sol.states, ev.states, rtol=0, atol=1e-9 * (1 + np.abs(ev.states).max()))


def assert_same_optimum(sol, ref):
    assert sol.status == "optimal", (sol.method, sol.solver, sol.status)
    assert sol.cost == pytest.approx(ref.cost, rel=REL, abs=ABS), (sol.method, sol.solver, sol.modes, ref.modes)


def check_problem(name: str, N: int, n: int, formulations=("bigm",), tier: str = "default"):
    problem = ex.problem(name, N)
    unproven = []
    for x0, u_prev, ref in feasible_states(problem, name, n, seed=1000 * N + n):
        assert_feasible(problem, x0, u_prev, ref)
        sols = [problem.solve(x0, u_prev, method="enumerate", solver="daqp")]
        if problem.nu == 1:
            sols.append(problem.solve(x0, u_prev, method="bnb"))
        for sol in sols:
            assert_same_optimum(sol, ref)
            assert_feasible(problem, x0, u_prev, sol)
        for form in formulations:
            sol = problem.solve(x0, u_prev, method="miqp", formulation=form, time_limit=MIQP_TIME_LIMIT[tier])
            assert_feasible(problem, x0, u_prev, sol)
            if sol.status == "user_limit" and name in SCIP_UNPROVEN:
                assert sol.cost >= ref.cost * (1 - REL) - ABS  # an incumbent: never below the optimum
                unproven.append((form, np.round(x0, 4).tolist(), sol.cost - ref.cost))
                continue
            assert_same_optimum(sol, ref)
    if unproven:
        pytest.xfail(f"SCIP found but did not prove the optimum within {MIQP_TIME_LIMIT[tier]} s "
                     f"(formulation, x0, cost - optimum): {unproven}")


# ---------------------------------------------------------------------------------------------
# every exact method agrees on every problem
# ---------------------------------------------------------------------------------------------
#: States per problem in the default run (about 20 s in all) and in the slow tier.
DEFAULT_STATES = {"humanoid_walls": 1, "pendulum_wall": 1, "ball_and_paddle": 1}
SLOW_STATES = {"ball_and_paddle": 1, "humanoid_walls": 2, "pendulum_wall": 2}


@pytest.mark.parametrize("N", [3, 4])
@pytest.mark.parametrize("name", list(ex.PROBLEMS))
def test_exact_methods_agree(name, N):
    check_problem(name, N, DEFAULT_STATES.get(name, 2))


@pytest.mark.slow
@pytest.mark.parametrize("N", [5, 6])
@pytest.mark.parametrize("name", list(ex.PROBLEMS))
def test_exact_methods_agree_long_horizons(name, N):
    if name == "ball_and_paddle" and N == 6:
        pytest.skip("7^6 = 117649 sequences: enumeration takes minutes per state")
    check_problem(name, N, SLOW_STATES.get(name, 3), formulations=("bigm", "bigm-lp", "hull"), tier="slow")


@pytest.mark.slow
@pytest.mark.parametrize("N", [3, 4])
@pytest.mark.parametrize("name", list(ex.PROBLEMS))
def test_every_formulation_agrees(name, N):
    check_problem(name, N, SLOW_STATES.get(name, 3), formulations=("bigm-lp", "hull"), tier="slow")


# ---------------------------------------------------------------------------------------------
# the catalogue
# ---------------------------------------------------------------------------------------------
def test_catalogue_names_and_lookup():
    assert set(ex.PROBLEMS) >= {"seron2005", "bemporad_morari1999", "saturation", "dead_zone", "pendulum_wall",
                                "humanoid_walls", "ball_and_paddle", "coulomb_friction", "dc_motor_servo",
                                "two_mass_backlash"}
    for name, factory in ex.PROBLEMS.items():
        p = ex.problem(name, 2)
        assert isinstance(p, hm.HorizonProblem) and p.horizon == 2
        assert factory(2).n_sequences == p.n_sequences
    assert sum(ex.problem(name).nu > 1 for name in ex.PROBLEMS) >= 2
    with pytest.raises(hm.ModelError, match="expected one of seron2005, .*, coulomb_friction, dc_motor_servo, "
                                            "two_mass_backlash, got 'nope'"):
        ex.problem("nope", 3)


def test_overrides_reach_the_problem_and_the_factory():
    p = ex.problem("dead_zone", 3, width=0.5, R=0.2)
    assert p.R == 0.2 and p.system.modes[1].e.tolist() == [0.5, 0.5]
    p = ex.problem("ball_and_paddle", 3, terminal=np.eye(10))
    assert p.terminal.shape == (10, 10)
    p = ex.problem("seron2005", 3, restricted=True)
    assert p.exclude_modes == {2} and p.n_sequences == 2 ** 3
    with pytest.raises(hm.ModelError, match="width"):
        ex.dead_zone(3, width=0.0)
    p = ex.problem("dc_motor_servo", 3, r=0.05, l=-0.05, R=0.01)  # the model's keywords and the problem's
    assert (p.system.backlash.right, p.system.backlash.left, p.R) == (0.05, -0.05, 0.01)
    p = ex.problem("two_mass_backlash", 3, alpha=0.02, input_bounds=(-3, 3))
    assert p.system.modes[0].e.tolist() == [0.02, 0.02] and p.input_bounds == (-3.0, 3.0)


def test_existing_factories_unchanged():
    p = ex.seron2005()
    assert (p.horizon, p.R, p.rate_limit, p.n_sequences) == (5, 0.01, 1.0, 243)
    q = ex.two_mode_pwa()
    assert (q.horizon, q.R, q.rate_limit, q.input_bounds, q.state_bounds) == (4, 0.1, 1.0, (-1.0, 1.0), None)
    s = ex.saturated_input()
    assert (s.horizon, s.R, s.rate_limit, s.terminal) == (4, 0.01, 1.0, None)


# ---------------------------------------------------------------------------------------------
# each model against its source's equations
# ---------------------------------------------------------------------------------------------
def test_bemporad_morari1999_data():
    p = ex.bemporad_morari1999(3)
    assert p.input_bounds == (-1.0, 1.0) and not p.has_rate_limit
    np.testing.assert_array_equal(p.x_lo, [-10, -10])
    np.testing.assert_array_equal(p.x_hi, [10, 10])
    a = np.pi / 3
    for x, sign in (([1.0, 2.0], 1), ([-1.0, 2.0], -1)):
        rot = 0.8 * np.array([[np.cos(sign * a), -np.sin(sign * a)], [np.sin(sign * a), np.cos(sign * a)]])
        np.testing.assert_allclose(p.system.step(np.array(x), 0.5), rot @ x + [0, 0.5])
    # the state bounds bind: from near the corner the unconstrained plant would leave the box
    sol = p.solve([9.9, 9.9], method="enumerate")
    assert np.all(np.abs(sol.states) <= 10 + 1e-7)


def test_dead_zone_is_the_memoryless_nonlinearity():
    p = ex.dead_zone(3, width=0.3)
    plant = ex.seron2005_plant()
    xi = np.array([0.4, -0.2])
    for u in (-1.0, -0.3, -0.1, 0.0, 0.2, 0.3, 0.8):
        v = 0.0 if abs(u) <= 0.3 else u - 0.3 * np.sign(u)
        np.testing.assert_allclose(p.system.step(xi, u), plant.A @ xi + plant.B * v, atol=1e-15)


def test_pendulum_wall_data():
    p = ex.pendulum_wall(3)
    prm = ex.PENDULUM_WALL
    assert (prm["kappa"], prm["nu"], prm["d"], prm["Ts"]) == (100.0, 10.0, 0.5, 0.1)
    F = p.system.modes[1].A
    # zero-order hold of the source's A, B: compare with a fine explicit integration
    Ac = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 10.0, 0, 0], [0, 20.0, 0, 0]])
    steps = 20000
    Phi = np.linalg.matrix_power(np.eye(4) + Ac * (0.1 / steps), steps)
    np.testing.assert_allclose(F, Phi, rtol=1e-3)
    # the contact force f = kappa delta + nu delta' (delta = -x1 + l x2 - d) when both are >= 0
    x = np.array([-0.45, 0.2, -1.0, 0.0])
    delta, ddelta = -x[0] + x[1] - 0.5, -x[2] + x[3]
    f = 100 * delta + 10 * ddelta
    assert delta > 0 and f > 0 and p.system.mode_of(x, 0.3) == 1
    free = p.system.modes[1].step(x, 0.3)
    g2 = (p.system.modes[0].step(x, 0.3) - free) / f
    np.testing.assert_allclose(g2[:2], [0, -0.005], atol=1e-3)  # about -Ts^2 / 2 on the angle
    assert p.system.mode_of(np.array([0.0, 0.0, -1.0, 0.0]), 0.0) == 2
    # P is the DARE solution for the cart force alone
    g1 = p.system.modes[1].B
    P = p.P
    K = (g1 @ P @ F) / (1 + g1 @ P @ g1)
    np.testing.assert_allclose(P, F.T @ P @ F - np.outer(F.T @ P @ g1, K) + np.eye(4), rtol=1e-8, atol=1e-8)


def test_humanoid_walls_data():
    p = ex.humanoid_walls(3)
    h = ex.HUMANOID
    assert p.nu == 3 and p.system.n_modes == 3
    A = np.array([[1.0, 0.02], [25 * 9.81 * 0.4 * 0.02 / 0.8, 1.0]])
    B = np.array([[0, 0, 0], [0.02 / 0.8, -0.55 * 0.02 / 0.8, 0.55 * 0.02 / 0.8]])
    right, left, free = p.system.modes
    np.testing.assert_allclose(right.A, A)
    np.testing.assert_allclose(right.B, B * [1, 1, 0])
    np.testing.assert_allclose(left.B, B * [1, 0, 1])
    np.testing.assert_allclose(free.B, B * [1, 0, 0])
    contact = (h["d_right"] - h["l_arm"]) / h["h_arm"]  # the lean at which the right hand touches
    assert p.system.mode_of(np.array([contact + 1e-3, 0.0]), [0, 20, 0]) == 1
    assert p.system.mode_of(np.array([-contact - 1e-3, 0.0]), [0, 0, 20]) == 2
    assert p.system.mode_of(np.array([0.0, 0.0]), [0, 0, 0]) == 3
    # the ground friction bound: upright, the ankle torque alone may not exceed mu m g I / (m h_com)
    lim = 0.6 * 25 * 9.81 * 0.8 / (25 * 0.4)
    assert free.contains(np.zeros(2), [0.99 * min(lim, 7), 0, 0])
    with pytest.raises(hm.ModelError):  # leaning past the friction limit without a wall: no mode
        p.system.mode_of(np.array([0.15, 0.0]), [0, 0, 0])
    np.testing.assert_array_equal(p.u_hi, [7, 500, 500])
    np.testing.assert_array_equal(np.diag(p.P), [2000, 200])


def test_ball_and_paddle_data():
    p = ex.ball_and_paddle(3)
    prm = ex.BALL_AND_PADDLE
    h, g = prm["h"], prm["g"]
    sys = p.system
    assert (sys.nx, sys.nu, sys.n_modes) == (10, 2, 7)
    # at rest on the paddle: sticking (mode 2), the normal force m g holds the ball, a fixed point
    assert sys.mode_of(np.zeros(10), [0.0, 0.0]) == 2
    np.testing.assert_allclose(sys.step(np.zeros(10), [0.0, 0.0]), 0, atol=1e-15)
    # in the air: free fall, the paddle integrates its acceleration (semi-implicit Euler)
    x = np.zeros(10)
    x[1] = 0.1
    nxt = sys.step(x, [2.0, 0.0])
    assert sys.mode_of(x, [2.0, 0.0]) == 1
    np.testing.assert_allclose(nxt[[1, 6]], [0.1 - h * h * g, -h * g])
    np.testing.assert_allclose(nxt[[3, 8]], [h * h * 2.0, h * 2.0])
    # pushed up into the ceiling: a normal force from the ceiling stops it at d - 2r
    x = np.zeros(10)
    x[1], x[6] = 0.19, 1.5
    assert sys.mode_of(x, [0.0, 0.0]) in (5, 6, 7)
    assert sys.step(x, [0.0, 0.0])[1] == pytest.approx(prm["d"] - 2 * prm["r"])
    # sliding: the paddle accelerates under a resting ball faster than friction can follow
    assert sys.mode_of(np.zeros(10), [30.0, 0.0]) == 4
    np.testing.assert_allclose(np.diag(p.Q), [1, 1, .01, 1, 1, 1, 1, .01, 1, 1])
    np.testing.assert_allclose(np.diag(p.Rm), [.01, .001])


def test_coulomb_friction_is_discontinuous_and_solved_exactly():
    """The friction force jumps at v = 0 (mode 1, listed first, owns it): a bug report's case, where
    the exact methods' planned modes must be the ones the true system follows."""
    problem = ex.problem("coulomb_friction")
    system = problem.system
    assert problem.horizon == 4 and (system.nx, system.nu, system.n_modes) == (2, 1, 2)
    assert system.continuous is False
    assert [j.tolist() for j in system.jumps] == [[False], [True]]  # exactly mode 2's row v >= 0
    # the data: x+ = A x + B (u + f), f = +mu for v <= 0 (also at v = 0), -mu for v > 0
    dt, mu = 0.2, 1.5
    A, B = np.array([[1, dt], [0, 0.95]]), np.array([0.5 * dt * dt, dt])
    for x, f in (([0.5, -0.3], mu), ([0.5, 0.0], mu), ([0.5, 0.3], -mu)):
        np.testing.assert_allclose(system.step(np.array(x), 0.7), A @ x + B * (0.7 + f), atol=1e-15)
    x0, u_prev = [1.1521583780159674, 0.5110817523074513], 0.04952925393264174
    W = [-0.9276333234602673, -2.4276333234570266, -1.2394027745432996, 0.018083791716313247]
    attained = problem.evaluate(x0, u_prev, W)
    assert attained.violation == 0 and attained.cost <= 7.256476
    sols = [problem.solve(x0, u_prev, method=m) for m in ("enumerate", "bnb", "miqp")]
    for sol in sols:
        assert sol.status == "optimal", (sol.method, sol.status)
        assert sol.cost == pytest.approx(sols[0].cost, rel=1e-6), (sol.method, sol.cost, sols[0].cost)
        assert sol.cost <= 7.256476, (sol.method, sol.cost)
        np.testing.assert_array_equal(sol.modes, system.modes_followed(sol.states, sol.inputs))
        assert_feasible(problem, x0, u_prev, sol)


# ---------------------------------------------------------------------------------------------
# what the problem set found in the core (regression cases)
# ---------------------------------------------------------------------------------------------
def test_clarabel_enumeration_is_exact_with_inputs_at_their_bounds():
    """Clarabel left the unused hand forces (0 <= f <= 500) 1.8e-3 inside their bound and returned a
    cost 2.1e-6 relative above the optimum; 'enumerate' now polishes its winner with DAQP."""
    p = ex.humanoid_walls(3)
    clarabel = p.solve([0.0, -0.15], method="enumerate")
    daqp = p.solve([0.0, -0.15], method="enumerate", solver="daqp")
    assert daqp.cost == pytest.approx(9.6578984, rel=1e-7)
    assert clarabel.cost == pytest.approx(daqp.cost, rel=REL, abs=ABS)


def test_an_infeasible_contact_state_is_infeasible_for_bnb_too():
    """The pendulum against a wall at N = 8 from a state outside its feasible set: DAQP's setup of
    the (regularised) root QP already reports it infeasible; that is an InfeasibleError from
    'bnb' (also with condensed leaves), as from enumeration (it was a SolverError)."""
    problem = ex.problem("pendulum_wall", 8)
    x0 = [-0.13151915633927286, 0.007914685505548122, -1.4180529521276106, -0.7735557831543535]
    for kw in ({"method": "enumerate"}, {"method": "bnb"}, {"method": "bnb", "leaves": "condensed"}):
        with pytest.raises(hm.InfeasibleError, match="no input sequence meets"):
            problem.solve(x0, **kw)


@pytest.mark.parametrize("name", sorted(ex.PROBLEMS))
def test_the_switched_rows_complete_a_well_conditioned_basis(name):
    """``agreeing_directions`` completes K with unit rows so that [K; E_s] is well conditioned
    (the first choice by rank alone gave cond 4935 on the pendulum, relaxed dynamics growing tenfold
    per stage and a compiled search that failed over to the Python engine at N = 8)."""
    from hybridmpc.stages import agreeing_directions

    problem = ex.problem(name, 3)
    K, switched = agreeing_directions(problem.system.modes)
    T = np.vstack([K, np.eye(problem.nx)[switched]])
    assert np.linalg.cond(T) < 10.0
    if name == "seron2005":
        assert switched.tolist() == [0]  # the backlash output z, as the MLD model's docs say


def test_bnb_on_the_pendulum_at_n8_runs_compiled():
    problem = ex.problem("pendulum_wall", 8)
    sol = problem.solve([-0.2, 0.1, -0.5, 0.0], method="bnb")
    assert sol.extra["engine"] == "compiled" and sol.extra["regularization"] == 0.0
    ref = problem.solve([-0.2, 0.1, -0.5, 0.0], method="enumerate", solver="daqp")
    assert sol.cost == pytest.approx(ref.cost, rel=REL)
