"""The condensed QPs (16)-(17) against a direct simulation of the PWA system."""


import numpy as np
import pytest

from hybridmpc.condense import condenser
from hybridmpc.examples import saturated_input, seron2005, two_mode_pwa


def _simulate_modes(problem, theta, u, seq):
    """Simulate with the given modes (not the true switching) and evaluate (13) and (17)."""
    x = theta[1:].copy()
    cost = 0.0
    ok = True
    xs = [x]
    for j, s in enumerate(seq):
        mode = problem.system.modes[s]
        ok &= bool(np.all(mode.Ex @ x + mode.Eu * u[j] <= mode.e + 1e-9))
        cost += problem.stage_cost(x, u[j])
        x = mode.step(x, u[j])
        xs.append(x)
    cost += x @ problem.P @ x
    du = np.diff(np.r_[theta[0], u])
    ok &= bool(np.all(np.abs(du) <= problem.rate_limit + 1e-9))
    return cost, ok, np.array(xs)


@pytest.mark.parametrize("make", [lambda: seron2005(3), lambda: seron2005(4, restricted=True),
                                  lambda: two_mode_pwa(3), lambda: saturated_input(3)])
def test_condensed_qp_matches_direct_simulation(make):
    problem = make()
    rng = np.random.default_rng(1)
    seqs = list(condenser(problem).sequences())
    for seq in [seqs[i] for i in rng.choice(len(seqs), size=min(8, len(seqs)), replace=False)]:
        qp = condenser(problem).qp(seq)
        for _ in range(5):
            theta = np.r_[rng.uniform(-1, 1), rng.uniform(-1, 1, problem.system.nx)]
            w = rng.uniform(-1, 1, qp.n_free)
            u = qp.inputs(w, theta)
            cost, ok, xs = _simulate_modes(problem, theta, u, seq)
            assert qp.value(w, theta) == pytest.approx(cost, rel=1e-10, abs=1e-10)
            np.testing.assert_allclose(qp.states(w, theta), xs, atol=1e-10)
            feasible_qp = bool(np.all(qp.L @ w <= qp.rhs(theta) + 1e-9)) and qp.admits(theta)
            if problem.terminal is not None:
                ok &= bool(np.all(np.abs(problem.terminal @ xs[-1]) <= 1e-9))
            assert feasible_qp == ok


def test_paper_qp_has_n_minus_1_variables_and_fixes_last_input():
    problem = seron2005(5, restricted=True)
    theta = np.array([0.0, 0.0, 1.0, 1.0])
    for seq in condenser(problem).sequences():
        qp = condenser(problem).qp(seq)
        assert qp.n_free == 4
        u = qp.inputs(np.zeros(4), theta)
        assert u[-1] == pytest.approx(-0.3 if seq[-1] == 0 else 0.3)  # (15): l for R1, r for R3
    assert problem.n_sequences == 2 ** 5


def test_hessian_independent_of_state_and_cached():
    problem = seron2005(4)
    seq = (0, 2, 1, 2)
    qp = condenser(problem).qp(seq)
    assert condenser(problem).qp(seq) is qp
    S, V = qp.eig
    np.testing.assert_allclose(V @ np.diag(S) @ V.T, qp.H, atol=1e-12)
    assert np.all(np.diff(S) <= 0)
    assert S.min() >= problem.R - 1e-12


def test_sequence_counts():
    assert seron2005(4).n_sequences == 81
    assert seron2005(4).restricted(no_deadzone=False).n_sequences == 54
    assert seron2005(4, restricted=True).n_sequences == 16
    assert len(list(condenser(seron2005(3)).sequences())) == 27
