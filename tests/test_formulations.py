"""MIQP formulations (bigm, bigm-lp, hull): same optimum as enumeration, root relaxation, node count."""

import numpy as np
import pytest
from helpers import random_states

import hybridmpc as hm
from hybridmpc.bounds import big_m, lp_big_m
from hybridmpc.examples import saturated_input, seron2005, two_mode_pwa
from hybridmpc.methods.miqp import default_formulation, installed_miqp_solvers, model, root_gap, root_relaxation
from hybridmpc.mld import FORMULATIONS, MLDModel

REL = 1e-6
#: States per N (SCIP takes about 1 s per solve at N = 5); the default formulation is cross-checked
#: on 12 states per N in test_exact.py, and the slow test below runs the others on 40 states at N = 4, 5.
STATES = {2: 5, 3: 5, 4: 3, 5: 2}
#: The formulations besides SCIP's default ('bigm', which test_exact.py covers).
OTHERS = [f for f in FORMULATIONS if f != default_formulation("SCIP")]


def _other_states(problem, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x0, u_prev = rng.uniform(-2, 2, problem.system.nx), rng.uniform(-0.5, 0.5)
        try:
            problem.solve(x0, u_prev, method="enumerate")
        except hm.InfeasibleError:
            continue
        out.append((x0, u_prev))
    return out


@pytest.mark.parametrize("formulation", OTHERS)
@pytest.mark.parametrize("N", [2, 3, 4, 5])
def test_formulation_equals_enumeration(formulation, N, paper_problems):
    problem = paper_problems[N]
    for x0, u_prev in random_states(problem, STATES[N], seed=40 + N):
        e = problem.solve(x0, u_prev, method="enumerate")
        m = problem.solve(x0, u_prev, method="miqp", formulation=formulation, root=True)
        assert m.cost == pytest.approx(e.cost, rel=REL, abs=1e-9), (formulation, x0, u_prev)
        assert m.status == "optimal" and m.extra["formulation"] == formulation
        # the relaxation is below the optimum (up to Clarabel's tolerance)
        assert m.extra["root_value"] <= m.cost * (1 + 1e-7) + 1e-9
        assert m.extra["root_gap"] == pytest.approx(root_gap(m.cost, m.extra["root_value"]))
        assert m.extra["nodes"] >= 1 and float(m.extra["nodes"]).is_integer()  # SCIP counts the root


@pytest.mark.parametrize("formulation", OTHERS)
@pytest.mark.parametrize("make", [lambda: two_mode_pwa(4), lambda: saturated_input(4)],
                         ids=["two_mode_pwa", "saturated_input"])
def test_formulation_on_other_pwa_systems(formulation, make):
    problem = make()
    for x0, u_prev in _other_states(problem, 3, seed=17):
        e = problem.solve(x0, u_prev, method="enumerate")
        m = problem.solve(x0, u_prev, method="miqp", formulation=formulation)
        assert m.cost == pytest.approx(e.cost, rel=REL, abs=1e-9), (formulation, x0, u_prev)


@pytest.mark.parametrize("formulation", ["bigm-lp", "hull"])
def test_formulation_on_the_restricted_problem(formulation):
    problem = seron2005(4, restricted=True)
    for x0, u_prev in random_states(problem, 3, seed=8):
        e = problem.solve(x0, u_prev, method="enumerate")
        m = problem.solve(x0, u_prev, method="miqp", formulation=formulation)
        assert m.cost == pytest.approx(e.cost, rel=REL, abs=1e-9)
        assert 2 not in set(m.modes)


def test_relaxations_are_ordered(paper_problems):
    """hull and LP constants are at least as tight as the box big-M (a theorem; up to Clarabel's tolerance)."""
    problem = paper_problems[5]
    for x0, u_prev in random_states(problem, 5, seed=3):
        theta = problem.theta(x0, u_prev)
        root = {f: root_relaxation(problem, theta, f) for f in FORMULATIONS}
        opt = problem.solve(x0, u_prev).cost
        tol = 1e-7 * max(1.0, abs(opt))
        assert root["hull"] >= root["bigm"] - tol
        assert root["bigm-lp"] >= root["bigm"] - tol
        assert max(root.values()) <= opt + tol


def test_lp_constants_are_valid_and_tighter(paper_problems):
    """Along the optimal trajectory every big-M row of an inactive mode holds with the LP constants."""
    problem = paper_problems[4]
    sys, N = problem.system, problem.horizon
    for x0, u_prev in random_states(problem, 5, seed=12):
        theta = problem.theta(x0, u_prev)
        box, lp = big_m(problem, theta), lp_big_m(problem, theta)
        sol = problem.solve(x0, u_prev)
        x, u = sol.states, sol.inputs
        for i, mode in enumerate(sys.modes):
            assert np.all(lp.region[i] <= box.region[i]) and np.all(lp.up[i] <= box.up[i])
            assert np.all(lp.down[i] <= box.down[i])
            for j in range(N):
                if sol.modes[j] == i + 1:
                    continue
                g = mode.Ex @ x[j] + mode.Eu * u[j] - mode.e
                assert np.all(g <= lp.region[i][j] + 1e-9)
                gap = x[j + 1] - (mode.A @ x[j] + mode.B * u[j] + mode.c)
                s = model(problem).switched
                assert np.all(gap[s] <= lp.up[i][j, s] + 1e-9) and np.all(-gap[s] <= lp.down[i][j, s] + 1e-9)
        # the LP sees the coupling the boxes miss: the dynamics constants shrink a lot
        s = model(problem).switched
        assert sum(a[:, s].sum() for a in lp.up + lp.down) < 0.5 * sum(a[:, s].sum() for a in box.up + box.down)


def test_models_are_dpp_and_cached_per_formulation(paper_problems):
    problem = paper_problems[3]
    models = {f: model(problem, f) for f in FORMULATIONS}
    assert len({id(m) for m in models.values()}) == len(FORMULATIONS)
    for f, m in models.items():
        assert m.formulation == f and model(problem, f) is m
        assert m.problem.is_dpp() and m.relaxation.is_dpp()
        assert not any(v.attributes["boolean"] for v in m.relaxation.variables())


def test_root_is_off_by_default(paper_problems):
    sol = paper_problems[2].solve([0.0, 1.0, 1.0], 0.0, method="miqp")
    assert "root_value" not in sol.extra and "root_gap" not in sol.extra
    assert sol.extra["formulation"] == default_formulation("SCIP") == default_formulation("GUROBI") == "bigm"


def test_bad_formulation_is_reported(paper_problems):
    problem = paper_problems[2]
    with pytest.raises(hm.ModelError, match="formulation") as info:
        problem.solve([0.0, 1.0, 1.0], 0.0, method="miqp", formulation="convex")
    for name in FORMULATIONS:
        assert repr(name) in str(info.value)
    assert "'convex'" in str(info.value)
    with pytest.raises(hm.ModelError, match="formulation"):
        MLDModel(problem, formulation="two-binary")
    with pytest.raises(hm.ModelError, match="formulation"):
        root_relaxation(problem, problem.theta([0.0, 1.0, 1.0], 0.0), "nope")
    with pytest.raises(hm.ModelError, match="root"):
        problem.solve([0.0, 1.0, 1.0], 0.0, method="miqp", root="yes")


def test_gurobi_formulations_when_installed(paper_problems):
    if "GUROBI" not in installed_miqp_solvers():
        pytest.skip("gurobipy not installed")
    problem = paper_problems[4]
    for x0, u_prev in random_states(problem, 3, seed=31):
        e = problem.solve(x0, u_prev, method="enumerate")
        for f in FORMULATIONS:
            g = problem.solve(x0, u_prev, method="miqp", solver="GUROBI", formulation=f)
            assert g.cost == pytest.approx(e.cost, rel=REL, abs=1e-9), f
            assert g.extra["nodes"] >= 0 and np.isfinite(g.extra["nodes"])  # Gurobi: 0 = solved at the root


@pytest.mark.slow
@pytest.mark.parametrize("formulation", OTHERS)
def test_formulation_equals_enumeration_many_states(formulation, paper_problems):
    for N in (4, 5):
        problem = paper_problems[N]
        for x0, u_prev in random_states(problem, 40, seed=400 + N):
            e = problem.solve(x0, u_prev, method="enumerate")
            m = problem.solve(x0, u_prev, method="miqp", formulation=formulation)
            assert m.cost == pytest.approx(e.cost, rel=REL, abs=1e-9), (formulation, N, x0, u_prev)


def test_formulations_in_working_units():
    """A problem solved in a unit (HorizonProblem.unit): same optimum; root_relaxation in the caller's units."""
    problem, plain = seron2005(3, unit=0.25), seron2005(3)
    x0, u_prev = np.array([0.1, 1.0, 1.0]), 0.05
    ref = plain.solve(x0, u_prev, method="enumerate").cost
    theta = problem.theta(x0, u_prev)
    for f in ("hull", "bigm-lp"):
        sol = problem.solve(x0, u_prev, method="miqp", formulation=f, root=True)
        assert sol.cost == pytest.approx(ref, rel=REL)
        root = root_relaxation(problem, theta, f)
        assert root == pytest.approx(root_relaxation(plain, theta, f), rel=1e-6)
        assert sol.extra["root_gap"] == pytest.approx(root_gap(sol.cost, root), rel=1e-5, abs=1e-8)


def test_default_scip_settings_on_the_restricted_problem():
    """Found by the benchmark: SCIP on 'hull' with its aggregation separator off reported this state
    (restricted problem, N = 7) 'optimal' at 6.83333, 7.4e-4 above the optimum 6.82827. The library's
    defaults (bigm, SCIP's separators on) and 'hull' with the separators on are exact here."""
    problem = seron2005(7, restricted=True)
    x0, u_prev = np.array([0.213272, 1.253081, 1.651022]), 0.350969
    exact = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
    for formulation in (None, "hull"):
        sol = problem.solve(x0, u_prev, method="miqp", formulation=formulation)
        assert sol.cost == pytest.approx(exact.cost, rel=REL), (formulation, sol.cost, exact.cost)


@pytest.mark.filterwarnings("ignore::hybridmpc.errors.ModelWarning")  # ball_and_paddle's overlapping modes
def test_a_stage_with_one_allowed_mode_is_that_mode_exactly():
    """The relaxation of a stage with one allowed mode has no auxiliary variable and the mode's own
    dynamics ``x+ = A x + B u + c`` (its affine term ``c`` in ``c``, not in ``Bv``)."""
    from hybridmpc.relaxation import stage_relaxation

    system = hm.examples.ball_and_paddle(2).system
    rng = np.random.default_rng(5)
    for i, mode in enumerate(system.modes):
        r = stage_relaxation(system, (i,))
        assert r.nv == 0 and r.kind == "exact" and r.Bv.shape == (system.nx, 0)
        x, u = rng.standard_normal(system.nx), rng.standard_normal(mode.Bm.shape[1])
        np.testing.assert_allclose(r.Ax @ x + r.Bu @ u + r.c, mode.A @ x + mode.Bm @ u + mode.c, rtol=1e-12)
