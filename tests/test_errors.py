"""One table-driven catalogue of bad inputs: each gets ModelError naming the argument."""

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.control import BnBController, RecedingHorizonController
from hybridmpc.examples import seron2005, seron2005_backlash, seron2005_plant


def _system():
    return hm.BacklashSystem(seron2005_plant(), seron2005_backlash())


def _hp(**kw):
    args = dict(system=_system(), horizon=3, Q=np.eye(3), R=0.01, rate_limit=1.0)
    args.update(kw)
    return lambda: hm.HorizonProblem(**args)


def _solve(*args, **kw):
    return lambda: seron2005(3).solve(*args, **kw)


CATALOGUE = [
    # LinearPlant
    ("A not square", lambda: hm.LinearPlant([[0.5, 0.1]], [1.0]), "A: expected a square"),
    ("B wrong length", lambda: hm.LinearPlant(np.eye(2) * 0.5, [1.0, 0, 0]), r"B: expected shape \(2,\)"),
    ("C wrong length", lambda: hm.LinearPlant(np.eye(2) * 0.5, [1.0, 0], [1.0]), r"C: expected shape \(2,\)"),
    ("A with NaN", lambda: hm.LinearPlant([[np.nan, 0], [0, 0.5]], [1.0, 0]), "A: every entry must be finite"),
    ("B with inf", lambda: hm.LinearPlant(np.eye(2) * 0.5, [np.inf, 0]), "B: every entry must be finite"),
    ("A, B not stabilisable", lambda: hm.LinearPlant([[1.0, 0.0], [0.0, 0.5]], [0.0, 1.0]),
     "A, B: expected a stabilisable pair"),
    ("integrator without P", lambda: hm.HorizonProblem(
        hm.BacklashSystem(hm.LinearPlant([[1.0, 0.1], [0.0, 0.9]], [0.005, 0.1]), hm.Backlash(1.0, 0.1, -0.1)),
        3, 1.0, 0.1, 0.5), r"the default terminal weight \(14\).*spectral radius 1; give P='lqr'"),
    ("P unknown string", lambda: hm.HorizonProblem(hm.examples.seron2005(3).system, 3, 1.0, 0.1, 0.5, P="dare"),
     "P: expected None, 'lqr' or a matrix, got 'dare'"),
    # Backlash
    ("slope 0", lambda: hm.Backlash(0.0, 0.3, -0.3), "slope: expected a number > 0"),
    ("slope negative", lambda: hm.Backlash(-1.0, 0.3, -0.3), "slope: expected a number > 0"),
    ("right 0", lambda: hm.Backlash(1.0, 0.0, -0.3), "right: expected a number > 0"),
    ("left positive", lambda: hm.Backlash(1.0, 0.3, 0.3), "left: expected a number < 0"),
    ("left NaN", lambda: hm.Backlash(1.0, 0.3, np.nan), "left: expected a finite number"),
    # HorizonProblem
    ("horizon 0", _hp(horizon=0), "horizon: expected a positive integer"),
    ("horizon float", _hp(horizon=2.5), "horizon: expected a positive integer"),
    ("Q wrong size", _hp(Q=np.eye(2)), r"Q: expected shape \(3, 3\)"),
    ("Q not symmetric", _hp(Q=[[1, 1, 0], [0, 1, 0], [0, 0, 1]]), "Q: expected a symmetric"),
    ("Q indefinite", _hp(Q=np.diag([1.0, -1.0, 1.0])), "Q: expected a positive semidefinite"),
    ("R negative", _hp(R=-1.0), "R: expected a number >= 0"),
    ("R indefinite", _hp(R=np.array([[-1.0]])), "R: expected a positive semidefinite"),
    ("rate_limit zero", _hp(rate_limit=0.0), "rate_limit: expected a number > 0"),
    ("unit negative", _hp(unit=-1.0), "unit: expected a number > 0"),
    ("unit unknown word", _hp(unit="none"), "unit: expected a real number, got 'none'"),
    ("input bounds empty", _hp(input_bounds=(1.0, -1.0)), "input_bounds: expected lo <= hi"),
    ("input bounds exclude [l, r]", _hp(input_bounds=(0.5, 2.0)), r"input_bounds: .* excludes \[l, r\]"),
    ("exclude every mode", _hp(exclude_modes={1, 2, 3}), "no mode is left"),
    ("exclude unknown mode", _hp(exclude_modes={4}), "exclude_modes: expected mode numbers in 1..3"),
    # solve
    ("x0 NaN", _solve([np.nan, 1, 1], 0.0), "x0: every entry must be finite"),
    ("x0 wrong length", _solve([0.0, 1.0], 0.0), r"x0: expected shape \(3,\)"),
    ("u_prev inf", _solve([0.0, 1, 1], np.inf), "u_prev: expected a finite number"),
    ("unknown method", _solve([0.0, 1, 1], 0.0, method="magic"), r"method: expected one of \["),
    ("unknown QP solver", _solve([0.0, 1, 1], 0.0, solver="osqp"), "solver: expected one of"),
    ("unknown MIQP solver", _solve([0.0, 1, 1], 0.0, method="miqp", solver="glpk"),
     r"solver: expected one of the MIQP solvers .* installed: \[.*SCIP"),
    ("unknown option", _solve([0.0, 1, 1], 0.0, fast=True), "fast: unknown option of method 'enumerate'"),
    # an option typo names the method's real options and the closest one
    ("option typo", _solve([0.0, 1, 1], 0.0, method="miqp", polsh=True),
     r"polsh: unknown option of method 'miqp'; did you mean 'polish'\? \(valid options: \['formulation', "
     r"'polish', 'root', 'solver', 'time_limit'\]\)"),
    ("bnb option typo", _solve([0.0, 1, 1], 0.0, method="bnb", max_node=3), r"did you mean 'max_nodes'\?"),
    ("method typo", _solve([0.0, 1, 1], 0.0, method="bbn"), r"method: expected one of .* \(did you mean 'bnb'\?\)"),
    # numbers given as text are rejected everywhere, never parsed
    ("x0 as text", _solve(["0", "1", "1"], 0.0), r"x0: expected a numeric vector, got text \['0', '1', '1'\]"),
    ("x0 as a text array", _solve(np.array(["0", "1", "1"]), 0.0), "x0: expected a numeric vector, got text"),
    ("u_prev as text", _solve([0.0, 1, 1], "0"), "u_prev: expected a real number, got '0'"),
    ("A as text", lambda: hm.LinearPlant([["0.5", 0], [0, 0.5]], [1.0, 0]), "A: expected a numeric matrix, got text"),
    ("B as text", lambda: hm.LinearPlant(np.eye(2) * 0.5, ["1", "0"]), "B: expected a numeric vector, got text"),
    ("slope as text", lambda: hm.Backlash("1", 0.3, -0.3), "slope: expected a real number, got '1'"),
    ("Q as text", _hp(Q=[["1", 0, 0], [0, 1, 0], [0, 0, 1]]), "Q: expected a numeric matrix, got text"),
    ("R as text", _hp(R="0.01"), "R: expected a real number, got '0.01'"),
    ("rate_limit as text", _hp(rate_limit="1"), "rate_limit: expected a positive number, .* got '1'"),
    ("input bounds as text", _hp(input_bounds=("-2", "2")), r"input_bounds \(lo\): expected a number"),
]


@pytest.mark.parametrize("make, match", [c[1:] for c in CATALOGUE], ids=[c[0] for c in CATALOGUE])
def test_bad_input_raises_model_error(make, match):
    with pytest.raises(hm.ModelError, match=match):
        make()


def test_model_error_is_a_value_error():
    assert issubclass(hm.ModelError, ValueError)
    assert issubclass(hm.InfeasibleError, hm.HybridMPCError)
    assert issubclass(hm.SolverError, hm.HybridMPCError)


def test_uninstalled_miqp_solver_names_the_extra():
    from hybridmpc.methods.miqp import installed_miqp_solvers

    if "MOSEK" in installed_miqp_solvers():
        pytest.skip("MOSEK is installed")
    with pytest.raises(hm.ModelError, match=r"MOSEK is not installed .* `pip install mosek`"):
        seron2005(2).solve([0.0, 1, 1], 0.0, method="miqp", solver="mosek")


@pytest.mark.parametrize("make, match", [
    (lambda p: RecedingHorizonController(p, "bbn"),
     r"method: expected one of .*did you mean 'bnb'"),
    (lambda p: RecedingHorizonController(p, "miqp", polsh=True),
     r"polsh: unknown option of method 'miqp'; did you mean 'polish'"),
    (lambda p: BnBController(p, max_node=3), r"did you mean 'max_nodes'"),
], ids=["method typo", "option typo", "bnb option typo"])
def test_controllers_validate_their_method_at_construction(make, match):
    with pytest.raises(hm.ModelError, match=match):
        make(seron2005(2))


@pytest.mark.parametrize("module, name", [("hybridmpc.methods.enumerate", "solve_enumerate"),
                                          ("hybridmpc.methods.miqp", "solve_miqp"),
                                          ("hybridmpc.methods.bnb", "solve_bnb"),
                                          ("hybridmpc.methods.svd", "solve_svd")])
def test_method_functions_check_theta(module, name):
    import importlib

    solve = getattr(importlib.import_module(module), name)
    problem = hm.examples.seron2005(3)
    with pytest.raises(hm.ModelError, match=r"theta: expected 4 entries \(\[u_\(-1\); x_0\]: nu = 1, nx = 3\), "
                                            r"got shape \(3,\); build it with problem.theta\(x0, u_prev\)"):
        solve(problem, np.zeros(3))
    with pytest.raises(hm.ModelError, match="theta: every entry must be finite"):
        solve(problem, np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(hm.ModelError, match="theta: expected a numeric vector"):
        solve(problem, ["a", "b", "c", "d"])
    theta = problem.theta([0.0, 1.0, 1.0], 0.0)
    assert solve(problem, theta).status in ("optimal", "feasible")
