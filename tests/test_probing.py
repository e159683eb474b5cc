"""Probing on the convex hull (:mod:`hybridmpc.probing`) and method 'bnb''s option ``probe``.

An excluded (stage, mode) must be impossible: checked against the QP of every mode sequence at
N = 3 on the flip's model (343 sequences, each solved by DAQP). With probing, 'bnb' returns the
same optimum as without and as 'enumerate', and proves the flip from its state infeasible where
the search alone takes minutes (N = 10: 105 s, ``benchmarks/flip/miqp.csv``).
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc import examples as ex
from hybridmpc.bench.problems import sample_instances
from hybridmpc.condense import condenser
from hybridmpc.methods.bnb import BnBSolver
from hybridmpc.probing import Probed, probe_modes
from hybridmpc.qp import solve_qp

#: x_N = 0 reachable in 3 steps (tests/test_flip.py's STATES), and ceiling slides without x_N = 0.
REACHABLE = [[0.0, 0.04, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0],
             [0.0, -0.02, 0.0, 0.0, -0.02, 0.0, 0.0, 0.0, 0.0, 0.0]]
CEILING = [[0.0, 0.19, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]]
CASES = [(x, "terminal") for x in REACHABLE] + [(x, None) for x in CEILING]


def _flip(N, terminal):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ex.ball_and_paddle_flip(N) if terminal else ex.ball_and_paddle_flip(N, terminal=None)


def feasible_sequences(problem, x0) -> list[tuple[int, ...]]:
    """Every allowed mode sequence (0-based) whose QP (16)-(17) is feasible at ``x0`` (DAQP)."""
    theta = problem.theta(np.asarray(x0, dtype=float), None)
    unit = problem.unit_for(theta)
    cond, th = condenser(problem.working_at(unit)), theta / unit
    out = []
    for seq in itertools.product(*[problem.allowed_modes(j) for j in range(problem.horizon)]):
        qp = cond.qp(seq)
        if qp.admits(th) and solve_qp(qp.H, qp.linear_term(th), qp.L, qp.rhs(th), solver="daqp").status == "optimal":
            out.append(seq)
    return out


@pytest.mark.parametrize("x0, terminal", CASES)
def test_no_feasible_sequence_takes_an_excluded_mode(x0, terminal):
    p = _flip(3, terminal)
    probed = probe_modes(p, p.theta(np.array(x0), None))
    feasible = feasible_sequences(p, x0)
    assert feasible and probed.empty_stage is None
    for seq in feasible:
        assert all(probed.allowed[j, m] for j, m in enumerate(seq)), seq
    assert probed.excluded > 0  # (it does exclude modes here)
    assert probed.excluded == 3 * p.system.n_modes - probed.allowed.sum()
    assert probed.probes >= 3 * p.system.n_modes and probed.rounds >= 1


@pytest.mark.parametrize("x0, terminal", CASES)
def test_no_feasible_sequence_takes_a_conflicting_pair(x0, terminal):
    p = _flip(3, terminal)
    theta = p.theta(np.array(x0), None)
    single, paired = probe_modes(p, theta), probe_modes(p, theta, pairs=True)
    conflicts = {tuple(row) for row in paired.conflicts.tolist()}
    assert all(j < k for j, _, k, _ in conflicts)
    assert bool(conflicts) == (terminal is not None)  # (x_N = 0 makes pairs conflict here)
    assert not np.any(paired.allowed & ~single.allowed) and paired.probes > single.probes
    for seq in feasible_sequences(p, x0):
        assert all(paired.allowed[j, m] for j, m in enumerate(seq)), seq
        assert not any((j, seq[j], k, seq[k]) in conflicts for j, k in itertools.combinations(range(3), 2)), seq
    x0 = np.array(x0)
    sol = p.solve(x0, method="bnb", probe="pairs")
    assert sol.cost == pytest.approx(p.solve(x0, method="enumerate").cost, rel=1e-9, abs=1e-12)
    assert len(sol.extra["probe"].conflicts) == len(conflicts)


@pytest.mark.slow
def test_pairs_prove_the_flip_infeasible_where_single_probes_do_not():
    """The flip from its state at N = 13: single probes leave every stage a mode (3.6 s), pairs empty
    stage 2 (1576 conflicts, 34 s on one core, 2026-12-24)."""
    p = _flip(13, "terminal")
    theta = p.theta(np.asarray(ex.FLIP_X0, dtype=float), None)
    assert probe_modes(p, theta).empty_stage is None
    with pytest.raises(hm.InfeasibleError, match="probing the convex hull of the MLD model .* excluded every mode"):
        p.solve(ex.FLIP_X0, method="bnb", probe="pairs")


@pytest.mark.parametrize("x0, terminal", CASES)
def test_bnb_with_probing_returns_the_optimum(x0, terminal):
    p = _flip(3, terminal)
    x0 = np.array(x0)
    ref = p.solve(x0, method="enumerate")
    plain = p.solve(x0, method="bnb")
    probed = p.solve(x0, method="bnb", probe=True)
    assert probed.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12)
    assert plain.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12)
    found = probed.extra["probe"]
    assert isinstance(found, Probed) and plain.extra.get("probe") is None
    assert all(found.allowed[j, m - 1] for j, m in enumerate(probed.modes))  # (ties may pick other modes)
    ev = p.evaluate(x0, None, probed.inputs)
    assert ev.violation <= 1e-6 and ev.cost == pytest.approx(probed.cost, rel=1e-9)
    solver = BnBSolver(p, probe=True)  # the persistent solver takes it too (on the full path)
    assert solver(x0).cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12) and solver.last_path == "full"


def test_probing_keeps_the_optimum_on_the_problem_set():
    """ball_and_paddle (no terminal set) at N = 4 from the harness's states, and the paper's problem."""
    cases = [(ex.problem("ball_and_paddle", 4), inst) for inst in sample_instances(3, problem="ball_and_paddle")]
    cases += [(ex.seron2005(4), inst) for inst in sample_instances(3, problem="seron2005")]
    for p, inst in cases:
        x0, u_prev = np.asarray(inst.x0, dtype=float), inst.u_prev
        ref = p.solve(x0, u_prev, method="bnb")
        sol = p.solve(x0, u_prev, method="bnb", probe=True)
        assert sol.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12)


def test_probing_proves_the_flip_infeasible_where_miqp_hull_does():
    p = _flip(8, "terminal")
    with pytest.raises(hm.InfeasibleError, match="probing the convex hull of the MLD model .* excluded every mode "
                                                 "of stage"):
        p.solve(ex.FLIP_X0, method="bnb", probe=True)
    probed = probe_modes(p, p.theta(np.asarray(ex.FLIP_X0, dtype=float), None))
    assert probed.empty_stage is not None and not probed.allowed[probed.empty_stage].any()
    with pytest.raises(hm.InfeasibleError):
        p.solve(ex.FLIP_X0, method="miqp", formulation="hull", time_limit=60)


def test_probing_stops_at_its_time_limit():
    p = _flip(8, "terminal")
    theta = p.theta(np.asarray(ex.FLIP_X0, dtype=float), None)
    stopped = probe_modes(p, theta, pairs=True, time_limit=1e-6)
    assert not stopped.complete and stopped.probes == 0 and stopped.excluded == 0
    assert stopped.empty_stage is None and len(stopped.conflicts) == 0
    full = probe_modes(p, theta)
    assert full.complete and full.empty_stage is not None
    # bnb's time limit covers its probing: no proof in 10 ms, and a search stopped at once
    with pytest.raises(hm.SolverError, match="no feasible mode sequence found within time_limit = 0.01 s"):
        p.solve(ex.FLIP_X0, method="bnb", probe="pairs", time_limit=0.01)
    with pytest.raises(hm.ModelError, match="time_limit: expected a positive number of seconds, got 0"):
        probe_modes(p, theta, time_limit=0)


def test_probe_option_is_checked():
    p = ex.seron2005(3)
    with pytest.raises(hm.ModelError, match="probe: expected True, False or 'pairs', got 'yes'"):
        p.solve(ex.SERON2005_X0, ex.SERON2005_U_PREV, method="bnb", probe="yes")
