"""The two backlash plants of the problem set (issue #25): the DC-motor servo behind the paper's
backlash (3), stated in three lines on an integrating plant with ``P="lqr"``, and the two-mass
drive train whose shaft has a backlash gap (the dead-zone contact model, discontinuous at the gap's
edges). Each: the data against its equations, every exact method's answer, the closed loop."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import hybridmpc as hm
from hybridmpc import examples as ex
from hybridmpc.control import BnBController, RecedingHorizonController
from hybridmpc.simulate import simulate

#: Seconds a 'miqp' solve may take here; SCIP finds the two-mass optimum at once but does not
#: always prove it (``tests/test_examples.py``, SCIP_UNPROVEN): then its answer is checked, not its status.
MIQP_TIME_LIMIT = 3.0


def _servo_in_three_lines():
    a = np.exp(-0.1)  # the motor's time constant 1 s, sampled at 0.1 s (zero-order hold)
    plant = hm.LinearPlant(A=[[1, 1 - a], [0, a]], B=[0.1 - (1 - a), 1 - a], C=[1, 0])
    system = hm.BacklashSystem(plant, hm.Backlash(1.0, 0.1, -0.1))
    return hm.HorizonProblem(system, 4, Q=np.diag([0, 1, 0.1]), R=1e-3, rate_limit=1, input_bounds=(-2, 2), P="lqr")


#: States ``(x0 = [z0, theta, omega], u_{-1})`` of the servo, ``z0`` reachable from ``u_{-1}``.
SERVO_STATES = [([0.0, 1.0, 0.0], 0.0), ([0.5, -0.5, 0.3], 0.45), ([-1.0, 1.0, -1.0], -1.05),
                ([1.5, 0.2, 1.5], 1.58), ([0.0, 0.05, 0.0], 0.0)]


def _assert_resimulated(problem, x0, u_prev, sol):
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    assert ev.violation <= 1e-6, (sol.method, ev.violation)
    assert ev.cost == pytest.approx(sol.cost, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(sol.states, ev.states, rtol=0, atol=1e-9 * (1 + np.abs(ev.states).max()))
    if not problem.system.continuous:  # where the dynamics jump, the planned modes are the ones followed
        np.testing.assert_array_equal(sol.modes, problem.system.modes_followed(sol.states, sol.inputs))


# ---------------------------------------------------------------------------------------------
# the DC-motor servo behind a backlash
# ---------------------------------------------------------------------------------------------
def test_servo_in_three_lines_is_the_catalogue_problem():
    problem, factory = _servo_in_three_lines(), ex.dc_motor_servo()
    plant = factory.system.plant
    np.testing.assert_allclose(plant.A, [[1, 0.0951626], [0, 0.9048374]], atol=1e-7)
    np.testing.assert_allclose(plant.B, [0.0048374, 0.0951626], atol=1e-7)
    assert plant.spectral_radius == pytest.approx(1.0) and not plant.stable  # an integrator
    np.testing.assert_allclose(problem.system.plant.A, plant.A, atol=1e-15)
    np.testing.assert_allclose(problem.system.plant.B, plant.B, atol=1e-15)
    assert (problem.horizon, problem.R, problem.rate_limit, problem.input_bounds) == (4, 1e-3, 1.0, (-2.0, 2.0))
    np.testing.assert_allclose(problem.P, factory.P, atol=1e-12)
    np.testing.assert_array_equal(problem.terminal, [[1, 0, 0]])  # (12) by default
    # the plant is the zero-order hold of theta' = omega, T omega' = -omega + K v
    Ac, Bc = np.array([[0.0, 1.0], [0.0, -1.0]]), np.array([[0.0], [1.0]])
    M = scipy.linalg.expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * 0.1)
    np.testing.assert_allclose(plant.A, M[:2, :2], atol=1e-14)
    np.testing.assert_allclose(plant.B, M[:2, 2], atol=1e-14)


@pytest.mark.parametrize("slope", [1.0, 2.0])
def test_servo_lqr_weight_is_the_riccati_solution_of_the_plant(slope):
    problem = ex.dc_motor_servo(m=slope)
    plant = problem.system.plant
    Pbar = scipy.linalg.solve_discrete_are(plant.A, plant.B[:, None], np.diag([1.0, 0.1]), np.eye(1) * 1e-3 / slope**2)
    np.testing.assert_allclose(problem.P[1:, 1:], Pbar, rtol=1e-10)
    assert np.all(problem.P[0] == 0) and np.all(problem.P[:, 0] == 0)
    with pytest.raises(hm.ModelError, match="lqr"):  # (14) does not exist for an integrator
        ex.dc_motor_servo(P=None)


@pytest.mark.parametrize("x0, u_prev", SERVO_STATES)
def test_servo_every_exact_method_has_the_same_optimum(x0, u_prev):
    problem = _servo_in_three_lines()
    sols = [problem.solve(x0, u_prev, method="enumerate"), problem.solve(x0, u_prev, method="enumerate", solver="daqp"),
            problem.solve(x0, u_prev, method="bnb"), problem.solve(x0, u_prev, method="miqp")]
    for sol in sols:
        assert sol.status == "optimal", (sol.method, sol.status)
        assert sol.cost == pytest.approx(sols[0].cost, rel=1e-7), (sol.method, sol.cost, sols[0].cost)
        assert sol.first_input == pytest.approx(sols[0].first_input, abs=1e-6), (sol.method, sol.inputs)
        _assert_resimulated(problem, x0, u_prev, sol)
        assert sol.states[-1, 0] == pytest.approx(0.0, abs=1e-9)  # z_N = 0 (12)


def test_servo_closed_loop_comes_to_rest_near_the_origin():
    problem = ex.dc_motor_servo()
    df = simulate(problem.system, BnBController(problem), [0.0, 1.0, 0.0], 0.0, steps=60)
    cost = df["stage_cost"].to_numpy()
    assert np.all(np.diff(cost[:22]) < 0)  # the approach: the stage cost falls at every step
    assert cost[-25:].max() <= 1e-6 * cost[0]
    final = df[["z", "xi1", "xi2"]].to_numpy()[-1]
    assert abs(final[0]) <= 1e-12 and abs(final[1]) <= 2.5e-3 and abs(final[2]) <= 1e-3
    assert np.all(df["u"].to_numpy()[-20:] == 0)  # at rest: u in the play, nothing left to correct
    # the same closed loop from the enumeration controller (the optimum is unique here)
    again = simulate(problem.system, RecedingHorizonController(problem, "enumerate", "daqp"), [0.0, 1.0, 0.0], 0.0,
                     steps=25)
    np.testing.assert_allclose(again[["z", "xi1", "xi2"]].to_numpy(), df[["z", "xi1", "xi2"]].to_numpy()[:25],
                               atol=1e-7)


@pytest.mark.parametrize("theta, moves", [(2e-3, False), (-2e-3, False), (5e-3, True), (-0.05, True)])
def test_servo_dead_band(theta, moves):
    """At rest an angle error below 2.5e-3 rad is left alone: a correction crosses the play, which
    costs more than the error (the band of the docstring)."""
    problem = ex.dc_motor_servo()
    sol = problem.solve([0.0, theta, 0.0], 0.0, method="bnb")
    assert bool(np.any(np.abs(sol.inputs) > 0.1)) == moves, sol.inputs
    if not moves:
        np.testing.assert_array_equal(sol.inputs, 0.0)
        np.testing.assert_array_equal(sol.modes, [2, 2, 2, 2])


# ---------------------------------------------------------------------------------------------
# the two-mass drive train with a backlash gap in its shaft
# ---------------------------------------------------------------------------------------------
def _two_mass_ode(x, u, p):
    delta, wm, wl = x
    dd = wm - wl
    if delta >= p["alpha"]:
        tau = p["k"] * (delta - p["alpha"]) + p["c"] * dd
    elif delta <= -p["alpha"]:
        tau = p["k"] * (delta + p["alpha"]) + p["c"] * dd
    else:
        tau = 0.0
    return tau, np.array([dd, (u - p["b_m"] * wm - tau) / p["J_m"], (tau - p["b_l"] * wl) / p["J_l"]])


def _held_mode(x, u, p, tau_rule, steps=2000):
    """RK4 of the mode taken at x_k, held over dt (the zero-order hold of the model)."""
    h = p["dt"] / steps

    def f(y):
        dd = y[1] - y[2]
        tau = tau_rule(y, dd)
        return np.array([dd, (u - p["b_m"] * y[1] - tau) / p["J_m"], (tau - p["b_l"] * y[2]) / p["J_l"]])

    y = np.array(x, dtype=float)
    for _ in range(steps):
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def test_two_mass_data_and_boundaries():
    problem = ex.two_mass_backlash()
    system, p = problem.system, ex.TWO_MASS
    assert (system.nx, system.nu, system.n_modes, problem.horizon) == (3, 1, 3, 4)
    assert system.continuous is False
    assert [j.tolist() for j in system.jumps] == [[False, False], [True], [True]]  # the gap owns +-alpha
    a, k = p["alpha"], p["k"]
    rules = {1: lambda y, dd: 0.0, 2: lambda y, dd: k * (y[0] - a) + p["c"] * dd,
             3: lambda y, dd: k * (y[0] + a) + p["c"] * dd}
    for x, u, mode in (([0.0, 0.5, -0.2], 1.0, 1), ([0.08, 0.3, -0.4], -2.0, 2), ([-0.1, -0.5, 0.5], 3.0, 3),
                       ([a, 0.5, 0.0], 0.0, 1), ([-a, -0.5, 0.0], 0.0, 1)):
        assert system.mode_of(np.array(x), u) == mode
        np.testing.assert_allclose(system.step(np.array(x), u), _held_mode(x, u, p, rules[mode]), atol=1e-10)
    # the jump at the edge: closing at delta' = 0.5, the damping torque c delta' acts just past it
    edge, past = np.array([a, 0.5, 0.0]), np.array([a + 1e-6, 0.5, 0.0])
    jump = system.step(past, 0.0) - system.step(edge, 0.0)
    assert _two_mass_ode(past, 0.0, p)[0] == pytest.approx(p["c"] * 0.5, rel=1e-3)
    assert jump[2] > 1e-3 and jump[1] < -1e-3  # the load is pushed, the motor held back
    # the dead-zone model's torque can pull (Nordin, Galic & Gutman 1997): just past the edge, opening fast
    assert _two_mass_ode(np.array([a + 1e-3, -1.0, 0.0]), 0.0, p)[0] < 0
    assert ex.two_mass_backlash(c=0.0).system.continuous is False  # the sampled maps still differ on the edge


def test_two_mass_terminal_weights():
    problem = ex.two_mass_backlash()
    gap = problem.system.modes[0]
    P = scipy.linalg.solve_discrete_are(gap.A, gap.Bm, np.eye(3), np.eye(1) * 0.01)
    np.testing.assert_allclose(problem.P, P, rtol=1e-9)  # P="lqr": the gap mode, which holds the origin
    engaged = ex._two_mass_modes(**dict(ex.TWO_MASS, alpha=0.0))[1]
    Pe = scipy.linalg.solve_discrete_are(engaged.A, engaged.Bm, np.eye(3), np.eye(1) * 0.01)
    np.testing.assert_allclose(ex.two_mass_backlash(P="engaged").P, Pe, rtol=1e-9)
    with pytest.raises(hm.ModelError, match="no stabilising solution"):  # without load friction the gap's
        ex.two_mass_backlash(b_l=0.0)  # load speed is an uncontrollable integrator
    assert ex.two_mass_backlash(b_l=0.0, P="engaged").P.shape == (3, 3)


TWO_MASS_STATES = [[0.1, 1.0, 0.0], [-0.08, -0.5, 0.8], [0.0, 0.0, 1.0], [0.03, -0.6, -0.6]]


@pytest.mark.parametrize("N", [3, 4])
@pytest.mark.parametrize("x0", TWO_MASS_STATES)
def test_two_mass_every_exact_method_has_the_same_optimum(x0, N):
    problem = ex.two_mass_backlash(N)
    ref = problem.solve(x0, method="enumerate", solver="daqp")
    _assert_resimulated(problem, x0, None, ref)
    for sol in (problem.solve(x0, method="enumerate"), problem.solve(x0, method="bnb"),
                problem.solve(x0, method="miqp", time_limit=MIQP_TIME_LIMIT)):
        _assert_resimulated(problem, x0, None, sol)
        if sol.method == "miqp" and sol.status == "user_limit":  # an incumbent: never below the optimum
            assert sol.cost >= ref.cost * (1 - 1e-7)
            continue
        assert sol.status == "optimal", (sol.method, sol.status)
        assert sol.cost == pytest.approx(ref.cost, rel=1e-7), (sol.method, sol.cost, ref.cost)


def test_two_mass_closed_loop_converges():
    problem = ex.two_mass_backlash()
    df = simulate(problem.system, BnBController(problem), [0.1, 1.0, 0.0], 0.0, steps=150)
    cost = df["stage_cost"].to_numpy()
    assert np.all(np.diff(cost[-40:]) < 0)  # at the end the stage cost falls at every step
    assert cost[-1] <= 2e-4 * cost[0]
    final = df[["delta", "omega_m", "omega_l"]].to_numpy()[-1]
    assert abs(final[0]) <= ex.TWO_MASS["alpha"] and np.abs(final[1:]).max() <= 0.02  # at rest in the gap
    assert set(df["modes"].iloc[-40:]) == {"1111"}


@pytest.mark.parametrize("factory, kw, words", [
    (ex.dc_motor_servo, dict(T_m=-1.0), "T_m: expected a number > 0"),
    (ex.dc_motor_servo, dict(l=0.1), "left: expected a number < 0"),
    (ex.two_mass_backlash, dict(alpha=0.0), "alpha: expected a number > 0"),
    (ex.two_mass_backlash, dict(c=-1.0), "c: expected a number >= 0"),
])
def test_bad_model_data_is_an_error_naming_it(factory, kw, words):
    with pytest.raises(hm.ModelError, match=words):
        factory(**kw)
