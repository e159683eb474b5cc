"""The dive on the convex hull's LP (:mod:`hybridmpc.diving`) and method 'bnb''s ``incumbent='dive'``.

A sequence a dive returns must be feasible: checked against the QP of every mode sequence at N = 3
on the flip's model (``tests/test_probing.py``'s states). Where probing proves a state infeasible,
the dive finds nothing; through 'bnb' it changes the work, not the optimum.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_probing import CASES, _flip, feasible_sequences

import hybridmpc as hm
from hybridmpc import examples as ex
from hybridmpc.diving import Dive, dive
from hybridmpc.probing import probe_modes


@pytest.mark.parametrize("x0, terminal", CASES)
def test_a_dive_returns_a_feasible_sequence(x0, terminal):
    p = _flip(3, terminal)
    found = dive(p, p.theta(np.array(x0), None))
    assert isinstance(found, Dive) and found.sequence is not None and found.lps >= 4
    assert found.sequence in feasible_sequences(p, x0)


def test_a_dive_through_probed_modes_stays_in_them():
    x0, terminal = CASES[0]
    p = _flip(3, terminal)
    theta = p.theta(np.array(x0), None)
    probed = probe_modes(p, theta, pairs=True)
    found = dive(p, theta, probed.allowed)
    assert found.sequence is not None
    assert all(probed.allowed[j, m] for j, m in enumerate(found.sequence))
    assert dive(p, theta, max_lps=1).sequence is None  # (the root alone: no sequence yet)


def test_a_dive_finds_nothing_where_probing_proves_infeasibility():
    p = _flip(8, "terminal")
    theta = p.theta(np.asarray(ex.FLIP_X0, dtype=float), None)
    assert probe_modes(p, theta).empty_stage is not None
    found = dive(p, theta, max_lps=400)
    assert found.sequence is None and found.lps <= 400


@pytest.mark.parametrize("x0, terminal", CASES)
def test_bnb_with_a_dive_returns_the_optimum(x0, terminal):
    p = _flip(3, terminal)
    x0 = np.array(x0)
    ref = p.solve(x0, method="enumerate")
    sol = p.solve(x0, method="bnb", incumbent="dive")
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12) and sol.status == "optimal"
    assert sol.extra["dive"].sequence is not None and sol.extra["incumbent_value"] < np.inf
    both = p.solve(x0, method="bnb", incumbent="dive", probe="pairs")
    assert both.cost == pytest.approx(ref.cost, rel=1e-9, abs=1e-12)


def test_incumbent_option_names_the_dive():
    p = _flip(3, "terminal")
    with pytest.raises(hm.ModelError, match="incumbent: expected a mode sequence .* or 'dive', got 'dove'"):
        p.solve(np.array(CASES[0][0]), method="bnb", incumbent="dove")


@pytest.mark.slow
def test_a_dive_finds_the_flip_at_n_20():
    """The flip from its state at N = 20: SCIP on the hull found no feasible point in 2400 s; a dive
    finds a sequence (1117 LPs, 54 s on one core, 2026-12-24) that 'bnb' solves, follows
    (:func:`~hybridmpc.methods.bnb.improve.follow_modes`) and re-simulates."""
    p = ex.ball_and_paddle_flip(20)
    sol = p.solve(ex.FLIP_X0, method="bnb", incumbent="dive", time_limit=150)
    assert sol.status == "user_limit" and sol.extra["dive"].sequence is not None
    ev = p.evaluate(ex.FLIP_X0, None, sol.inputs)
    assert ev.violation <= 1e-6 and ev.cost == pytest.approx(sol.cost, rel=1e-9)
    done = sol.extra["improve"]  # (on with a dive)
    assert done is not None and done.value <= done.start and sol.extra["qp_value"] <= done.value * (1 + 1e-9)
    assert sol.cost <= sol.extra["incumbent_value"] * (1 + 1e-9)
    # the dive's sequence improved by windows (option improve, on with a dive: 91.1767 -> 80.0861 on
    # 2026-12-24) and a stopped search's answer followed (improve.follow_modes): the QP of the modes
    # reported is no cheaper than the answer
    from hybridmpc.methods.bnb.method import problem_cache

    followed = problem_cache(p).resolve(p.theta(ex.FLIP_X0), tuple(int(m) - 1 for m in sol.modes), "lifted")
    assert followed is not None and followed[0] >= sol.extra["qp_value"] * (1 - 1e-7)
