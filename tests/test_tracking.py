"""Reference tracking: ``solve(..., x_ref=..., u_ref=...)`` and ``simulate(..., reference=...)``."""

from __future__ import annotations

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.control import BnBController, RecedingHorizonController
from hybridmpc.simulate import simulate

REL, ABS = 1e-6, 1e-9


def _brute_cost(problem, x0, u_prev, inputs, x_ref, u_ref):
    """The tracking cost of ``inputs`` from a direct simulation of the true system."""
    tw = problem.with_tracking()
    xr, ur = tw.references(tw.theta(x0, u_prev, x_ref, u_ref))
    x = problem.system.rollout(np.asarray(x0, dtype=float), inputs)
    U = np.asarray(inputs, dtype=float).reshape(problem.horizon, problem.nu)
    cost = sum((x[j] - xr[j]) @ problem.Q @ (x[j] - xr[j]) + (U[j] - ur[j]) @ problem.Rm @ (U[j] - ur[j])
               for j in range(problem.horizon))
    return cost + (x[-1] - xr[-1]) @ problem.P @ (x[-1] - xr[-1])


@pytest.mark.parametrize("name, x0, u_prev, x_ref, u_ref", [
    ("paper", [0.0, 1.0, 1.0], 0.0, [0.0, 0.5, 0.5], None),
    ("paper", [0.2, -1.0, 0.5], 0.3, np.linspace([0, 0, 0], [0, 1, 1], 5), 0.2),
    ("two-mode", [1.0, -0.5], 0.0, [0.3, 0.1], 0.05),
    ("two-mode", [1.0, -0.5], 0.0, np.tile([0.2, -0.3], (5, 1)), np.full(4, 0.1)),
])
def test_every_exact_method_tracks_the_same_optimum(name, x0, u_prev, x_ref, u_ref):
    problem = hm.examples.seron2005(4) if name == "paper" else hm.examples.two_mode_pwa(4)
    sols = {m: problem.solve(x0, u_prev, method=m, x_ref=x_ref, u_ref=u_ref) for m in hm.EXACT_METHODS}
    ref = sols["enumerate"].cost
    for m, sol in sols.items():
        assert sol.cost == pytest.approx(ref, rel=REL, abs=ABS), m
        assert sol.cost == pytest.approx(_brute_cost(problem, x0, u_prev, sol.inputs, x_ref, u_ref), rel=1e-9)
    assert "tracking" in problem.cache and not problem.tracking  # the twin is built once and kept


def test_zero_reference_is_the_regulator():
    problem = hm.examples.two_mode_pwa(3)
    for m in hm.EXACT_METHODS:
        a = problem.solve([1.0, 0.5], 0.0, method=m)
        b = problem.solve([1.0, 0.5], 0.0, method=m, x_ref=[0.0, 0.0])
        assert a.cost == pytest.approx(b.cost, rel=1e-9, abs=1e-12)


def test_closed_loop_tracks_a_piecewise_constant_reference():
    """The Section 4 plant behind the backlash steered between the equilibria xi = +-(1, 1) (z = v =
    +-0.02) without the terminal constraint (12), which would pin z_N = 0; with the preview the
    loop starts moving before the switch."""
    problem = hm.examples.seron2005(5, terminal=None)
    steps = 60
    ref = np.zeros((steps, 3))
    ref[:30], ref[30:] = [0.02, 1.0, 1.0], [-0.02, -1.0, -1.0]
    bnb = simulate(problem.system, BnBController(problem), [0.0, 0.0, 0.0], 0.0, steps, reference=ref)
    rhc = simulate(problem.system, RecedingHorizonController(problem, "enumerate", solver="daqp"), [0.0] * 3, 0.0,
                   steps, reference=ref)
    np.testing.assert_allclose(bnb.u, rhc.u, atol=1e-7)
    assert {"r1", "r2", "r3"} <= set(bnb.columns)
    # measured: |xi - r| <= 4e-4 at k = 20 and 3e-3 at k = 59
    for k, r in ((20, 1.0), (59, -1.0)):
        assert np.abs(bnb[["xi1", "xi2"]].iloc[k] - r).max() < 1e-2, k
    assert bnb.xi1[29] < 0.5  # the preview: the switch at k = 30 is anticipated


def test_multi_input_tracking_agrees():
    rng = np.random.default_rng(5)
    modes = [hm.PWAMode(np.array([[0.8, 0.1 * s], [0.0, 0.9]]), np.array([[1.0, 0.2 * s], [0.0, 1.0]]),
                        [0.05 * s, 0.0], [[-s, 0.0]], [[0.0, 0.0]], [0.0]) for s in (1.0, -1.0)]
    problem = hm.HorizonProblem(hm.PWASystem(modes), 3, np.eye(2), 0.1, rate_limit=[0.5, 1.0], input_bounds=(-1, 1),
                                terminal=None)
    x0, u_prev = rng.uniform(-1, 1, 2), np.zeros(2)
    a = problem.solve(x0, u_prev, method="enumerate", x_ref=[0.5, -0.2], u_ref=[0.1, 0.0])
    b = problem.solve(x0, u_prev, method="miqp", x_ref=[0.5, -0.2], u_ref=[0.1, 0.0])
    assert a.cost == pytest.approx(b.cost, rel=REL, abs=ABS)
    for leaves in ("lifted", "condensed"):
        c = problem.solve(x0, u_prev, method="bnb", leaves=leaves, x_ref=[0.5, -0.2], u_ref=[0.1, 0.0])
        assert c.inputs.shape == (3, 2)
        assert c.cost == pytest.approx(a.cost, rel=REL, abs=ABS)


@pytest.mark.parametrize("kwargs, match", [
    (dict(x_ref=[0.0, 1.0]), r"x_ref: expected shape \(3,\) or \(5, 3\)"),
    (dict(x_ref=np.zeros((4, 3))), r"x_ref: expected shape \(3,\) or \(5, 3\), got \(4, 3\)"),
    (dict(u_ref=[0.0, 1.0]), r"u_ref: expected shape \(1,\) or \(4, 1\)"),
    (dict(x_ref=[0.0, np.nan, 0.0]), "x_ref: every entry must be finite"),
])
def test_bad_references(kwargs, match):
    with pytest.raises(hm.ModelError, match=match):
        hm.examples.seron2005(4).solve([0.0, 1.0, 1.0], 0.0, **kwargs)
