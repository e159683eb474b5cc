"""The plants users bring: integrators and unstable plants, the terminal weight ``P`` (None, "lqr",
a matrix), strict shapes, and closed loops that track a set-point with its steady-state input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg

import hybridmpc as hm
from hybridmpc.control import BnBController, LinearMPCController, RecedingHorizonController
from hybridmpc.simulate import SimulationError, simulate
from hybridmpc.svd_control import SVDController
from hybridmpc.terminal import lqr_weight

SERVO = dict(A=[[1.0, 0.1], [0.0, 0.9]], B=[0.005, 0.1], C=[1.0, 0.0])


def _servo_problem(horizon=4, Q=None, R=0.1, **kw):
    Q = np.eye(3) if Q is None else Q
    plant = hm.LinearPlant(**SERVO)
    system = hm.BacklashSystem(plant, hm.Backlash(1.0, 0.1, -0.1))
    return hm.HorizonProblem(system, horizon, Q, R, rate_limit=0.5, P="lqr", **kw)


def test_integrator_plant_is_accepted_and_reports_its_stability():
    plant = hm.LinearPlant(**SERVO)
    assert plant.spectral_radius == pytest.approx(1.0) and not plant.stable
    assert hm.examples.seron2005_plant().stable
    with pytest.raises(hm.ModelError, match=r"terminal weight \(14\) needs a Schur stable plant"):
        plant.terminal_weight(np.eye(2))


def test_lqr_weight_of_a_backlash_is_the_plants_riccati_solution():
    p = _servo_problem()
    plant = p.system.plant
    m = p.system.backlash.slope
    expected = scipy.linalg.solve_discrete_are(plant.A, plant.B[:, None], np.eye(2), np.array([[0.1 / m ** 2]]))
    np.testing.assert_allclose(p.P[1:, 1:], expected, rtol=1e-12)
    assert np.all(p.P[0] == 0) and np.all(p.P[:, 0] == 0)
    # a slope m != 1 scales the input weight: R u^2 = R v^2 / m^2 in contact
    s = hm.BacklashSystem(plant, hm.Backlash(2.0, 0.1, -0.1))
    P2 = hm.HorizonProblem(s, 3, np.eye(3), 0.1, rate_limit=0.5, P="lqr").P
    np.testing.assert_allclose(P2[1:, 1:], scipy.linalg.solve_discrete_are(
        plant.A, plant.B[:, None], np.eye(2), np.array([[0.1 / 4.0]])), rtol=1e-12)


def test_lqr_weight_of_a_linear_system_and_of_the_mode_holding_the_origin():
    plant = hm.LinearPlant([[1.2, 0.5], [0.0, 0.8]], [0.0, 1.0])  # unstable, stabilisable
    Q, R = np.diag([1.0, 2.0]), np.array([[0.3]])
    expected = scipy.linalg.solve_discrete_are(plant.A, plant.B[:, None], Q, R)
    np.testing.assert_allclose(lqr_weight(hm.systems.LinearSystem(plant), Q, R), expected, rtol=1e-12)
    # a PWA system: mode 2 holds the origin (mode 1 is x1 >= 1, away from it)
    A1 = np.array([[0.5, 0.0], [0.0, 0.5]])
    modes = [hm.PWAMode(A1, [0.0, 1.0], [0.1, 0.0], [[-1.0, 0.0]], [0.0], [-1.0]),
             hm.PWAMode(plant.A, plant.B, [0.0, 0.0], [[1.0, 0.0]], [0.0], [1.0])]
    p = hm.HorizonProblem(hm.PWASystem(modes), 3, Q, R, input_bounds=(-2, 2), P="lqr", terminal=None)
    np.testing.assert_allclose(p.P, expected, rtol=1e-12)
    # no mode holds the origin with c = 0
    shifted = [hm.PWAMode(plant.A, plant.B, [0.1, 0.0], np.zeros((0, 2)), np.zeros(0), np.zeros(0))]
    with pytest.raises(hm.ModelError, match="no mode holds the origin"):
        hm.HorizonProblem(hm.PWASystem(shifted), 3, Q, R, P="lqr", terminal=None)


def test_lqr_errors_say_what_to_give():
    plant = hm.LinearPlant(**SERVO)
    system = hm.BacklashSystem(plant, hm.Backlash(1.0, 0.1, -0.1))
    with pytest.raises(hm.ModelError, match="needs R > 0.*give the terminal weight P"):
        hm.HorizonProblem(system, 3, np.eye(3), 0.0, rate_limit=0.5, P="lqr")
    # the mode that holds the origin cannot move its unstable state (a load decoupled in a gap)
    stuck = hm.PWAMode(np.diag([1.1, 0.5]), [0.0, 1.0], [0.0, 0.0], np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    with pytest.raises(hm.ModelError, match="mode 1 .*no stabilising solution"):
        hm.HorizonProblem(hm.PWASystem([stuck]), 3, np.eye(2), 0.1, P="lqr", terminal=None)


def test_a_pwa_system_without_a_terminal_weight_warns_unless_told():
    problem = hm.examples.two_mode_pwa(3)
    system = problem.system
    with pytest.warns(hm.ModelWarning, match="no default terminal weight, so P = 0"):
        hm.HorizonProblem(system, 3, np.eye(2), 0.1, terminal=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hm.HorizonProblem(system, 3, np.eye(2), 0.1, P=0, terminal=None)  # explicit: no warning
        hm.HorizonProblem(system, 3, np.eye(2), 0.1, terminal=np.eye(2))  # x_N = 0: P plays no part
        problem.replace(R=1.0)  # copies keep their P


def test_servo_behind_a_backlash_every_exact_method_agrees_and_the_loop_converges():
    """A position servo (an integrator) behind a gearbox backlash, P = "lqr".

    Every position at rest with the backlash inside its play is an equilibrium, and leaving it
    costs at least about ``R r^2`` (u must cross the play) whatever the distance, so the loop
    settles in a small dead band around the origin that shrinks with R (measured, Q =
    diag(0, 10, 1), 150 steps from xi = (1, 0): |xi1| = 8.4e-4 at R = 1e-2, 2.9e-4 at 1e-3)."""
    p = _servo_problem(4)
    rng = np.random.default_rng(3)
    for _ in range(4):
        x0 = np.concatenate([[0.0], rng.uniform(-1, 1, 2)])
        costs = {m: p.solve(x0, 0.0, method=m).cost for m in hm.EXACT_METHODS}
        for m, c in costs.items():
            assert c == pytest.approx(costs["enumerate"], rel=1e-7), (m, costs)
    loop = _servo_problem(4, Q=np.diag([0.0, 10.0, 1.0]), R=1e-3)
    frame = simulate(loop.system, BnBController(loop), [0.0, 1.0, 0.0], 0.0, 150)
    last = frame[["z", "xi1", "xi2"]].iloc[-1].to_numpy()
    assert np.abs(last).max() < 1e-3, last
    assert frame.stage_cost.iloc[-1] < 1e-5 * frame.stage_cost.iloc[0]


def test_svd_controller_refuses_an_integrator_with_the_reason():
    with pytest.raises(hm.ModelError, match=r"terminal weight \(14\)"):
        SVDController(_servo_problem(4))


@pytest.mark.parametrize("bad", [[[0.0, 1.0, 1.0]], np.zeros((3, 1)), [0.0, 1.0]])
def test_state_of_the_wrong_shape_is_an_error_naming_the_shape(bad):
    p = hm.examples.seron2005(3)
    with pytest.raises(hm.ModelError, match=r"x0: expected shape \(3,\)"):
        p.solve(bad, 0.0)
    with pytest.raises(hm.ModelError, match=r"x0: expected shape \(3,\)"):
        simulate(p.system, RecedingHorizonController(p), bad, 0.0, 2)


def test_plant_vectors_take_the_state_space_column_and_row():
    a = hm.LinearPlant([[0.5, 0.1], [0.0, 0.4]], [[1.0], [0.5]], [[1.0, 0.0]])
    b = hm.LinearPlant([[0.5, 0.1], [0.0, 0.4]], [1.0, 0.5], [1.0, 0.0])
    np.testing.assert_array_equal(a.B, b.B)
    np.testing.assert_array_equal(a.C, b.C)
    with pytest.raises(hm.ModelError, match=r"C: expected shape \(2,\) or \(1, 2\), got \(2, 1\)"):
        hm.LinearPlant([[0.5, 0.1], [0.0, 0.4]], [1.0, 0.5], [[1.0], [0.0]])


# ---------------------------------------------------------------------------------------------
# set-points with a non-zero steady-state input
# ---------------------------------------------------------------------------------------------
def test_steady_state_of_the_plant_and_of_the_backlash():
    plant = hm.examples.seron2005_plant()
    xi, v = plant.steady_state(1.0)
    np.testing.assert_allclose(plant.A @ xi + plant.B * v, xi, atol=1e-14)
    assert plant.C @ xi == pytest.approx(1.0)
    system = hm.examples.seron2005().system
    x, u = system.steady_state(1.0)
    np.testing.assert_allclose(system.step(x, u), x, atol=1e-14)  # u holds the backlash at z = v
    assert system.output(x) == pytest.approx(1.0)
    with pytest.raises(hm.ModelError, match="singular"):
        hm.LinearPlant([[0.5, 0.0], [0.0, 0.5]], [1.0, 0.0], [0.0, 1.0]).steady_state(1.0)


@pytest.mark.parametrize("make", [lambda p: BnBController(p), lambda p: RecedingHorizonController(p, "enumerate")],
                         ids=["bnb", "enumerate"])
def test_closed_loop_tracks_a_set_point_with_zero_offset_given_its_input(make):
    """The Section 4 plant behind an input saturation, steered to y = 1 (steady-state input
    v = 1/60): without u_ref the cost pulls u to 0 and the loop settles with an offset.

    N = 4 and 45 steps (was N = 5, 60 steps: 20 s of enumeration): measured, both horizons settle
    alike -- with u_ref |y - 1| < 1e-10 from step 25 on and < 1e-12 from step 30, so the last 10
    steps are a settled tail; without it the offset is 1.8e-4 from step 15 on (2.0e-4 at N = 5)."""
    p = hm.examples.saturated_input(4, R=1.0)
    xi, v = hm.examples.seron2005_plant().steady_state(1.0)
    y = {}
    for label, uref in (("without", None), ("with", v)):
        f = simulate(p.system, make(p), [0.0, 0.0], 0.0, 45, reference=xi, input_reference=uref)
        y[label] = (f.xi1 + 0.2 * f.xi2).to_numpy()
        if uref is not None:
            assert {"ur1", "r1", "r2"} <= set(f.columns) and np.all(f.ur1 == v)
    assert abs(y["without"][-1] - 1.0) > 1e-4  # measured: 1.8e-4
    assert abs(y["with"][-1] - 1.0) < 1e-9
    assert np.abs(y["with"][-10:] - 1.0).max() < 1e-9


def test_input_reference_is_previewed_per_step():
    """A (steps, nu) input reference reaches the controller as the next N values."""
    p = hm.examples.saturated_input(3, R=1.0)
    seen = []

    class Recorder(RecedingHorizonController):
        def __call__(self, x, u_prev, x_ref=None, u_ref=None):
            seen.append(np.asarray(u_ref, dtype=float).copy())
            return super().__call__(x, u_prev, x_ref=x_ref, u_ref=u_ref)

    uref = np.arange(5, dtype=float)[:, None] * 0.01
    simulate(p.system, Recorder(p), [0.0, 0.0], 0.0, 5, input_reference=uref)
    np.testing.assert_array_equal(seen[0].ravel(), [0.0, 0.01, 0.02])
    np.testing.assert_array_equal(seen[4].ravel(), [0.04, 0.04, 0.04])  # the last one repeated
    with pytest.raises(hm.ModelError, match=r"input_reference: expected a finite array of shape \(1,\) or \(5, 1\)"):
        simulate(p.system, Recorder(p), [0.0, 0.0], 0.0, 5, input_reference=np.zeros((4, 1)))


def test_every_controller_takes_or_refuses_a_reference():
    p = hm.examples.seron2005(5, terminal=None)
    x, u = p.system.steady_state(0.5)
    lin = simulate(p.system, LinearMPCController.like(p), [0.0, 0.0, 0.0], 0.0, 40, reference=x,
                   input_reference=u, backlash_in_loop=False)
    assert lin.y.iloc[-1] == pytest.approx(0.5, abs=1e-6)  # the plant alone (Fig 3's setting)
    svd = SVDController(hm.examples.seron2005(5))
    with pytest.raises(SimulationError, match="does not track a reference"):
        simulate(p.system, svd, [0.0, 1.0, 1.0], 0.0, 3, reference=x)


def test_a_scalar_input_given_as_a_matrix_is_an_error():
    p = hm.examples.seron2005(3)
    with pytest.raises(hm.ModelError, match=r"u_prev: expected a scalar, got an array of shape \(1, 1\)"):
        p.solve([0.0, 1.0, 1.0], np.array([[0.0]]))
    assert p.solve([0.0, 1.0, 1.0], np.array([0.0])).cost == pytest.approx(p.solve([0.0, 1.0, 1.0], 0.0).cost)
