"""Random discontinuous PWA systems at long horizons (N up to 10), against an oracle of their own.

The oracle of :mod:`test_boundaries` solves one CVXPY problem per mode sequence, too slow past
N = 3. This one is written from the problem's data alone too, but as one stacked QP per sequence
(states and inputs as variables, the dynamics as equalities; nothing of the library's condensed
QPs), solved by DAQP, and a depth-first search that drops a prefix as soon as its own QP (the
stages fixed so far, the rest left out: the cost is a sum of PSD terms, so a lower bound) is
infeasible or no better than the best leaf. It is cross-checked against the CVXPY oracle at N = 3.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from test_boundaries import check_followed, oracle, random_discontinuous

from hybridmpc import InfeasibleError
from hybridmpc.systems import BOUNDARY_MARGIN

#: Seconds for one 'miqp' solve (a generous bound, not a timing: the slowest case of the sweep,
#: 1024 sequences with 3 inputs at N = 10, took 10.5 s alone on the 2-core machine, 466 nodes).
MIQP_LIMIT = 60.0


def _stacked_qp(problem, x0, u_prev, seq, margin, xr=None, ur=None):
    """``min 1/2 v'Hv + f'v + const`` over ``v = [u_0 .. u_{k-1}, x_1 .. x_k]`` for the prefix ``seq``
    (k stages; the terminal cost and constraint only when k = N), followed by the slacks ``s_1 ..
    s_k`` of the soft state components (``lo - s <= x <= hi + s``, ``s >= 0``, cost
    ``w's + rho s's``): ``(H, f, const, A, lo, hi, sense)``.
    ``xr`` (N + 1, nx) and ``ur`` (N, nu): references (zero when None), the cost
    ``sum (x_j - xr_j)'Q(x_j - xr_j) + (u_j - ur_j)'R(u_j - ur_j) + (x_N - xr_N)'P(x_N - xr_N)``."""
    sys, N, nx, nu = problem.system, problem.horizon, problem.nx, problem.nu
    xr = np.zeros((N + 1, nx)) if xr is None else xr
    ur = np.zeros((N, nu)) if ur is None else ur
    k = len(seq)
    soft = np.flatnonzero(problem.soft)
    ns = soft.size
    nv = k * (nu + nx + ns)
    iu = lambda j: slice(j * nu, (j + 1) * nu)  # noqa: E731
    ix = lambda j: slice(k * nu + (j - 1) * nx, k * nu + j * nx)  # x_j, j >= 1  # noqa: E731
    isl = lambda j: slice(k * (nu + nx) + (j - 1) * ns, k * (nu + nx) + j * ns)  # s_j, j >= 1  # noqa: E731
    weights = [problem.Rm] * k + [problem.Q] * (k - 1) + [problem.P if k == N else problem.Q]
    weights += [problem.soft_rho * np.eye(ns)] * k
    H = 2.0 * scipy.linalg.block_diag(*weights)
    target = np.concatenate([ur[:k].ravel(), xr[1:k + 1].ravel(), np.zeros(k * ns)])
    f = -H @ target  # (v - target)' W (v - target) = 1/2 v'Hv - (H target)'v + target' W target
    const = float(0.5 * target @ H @ target + (x0 - xr[0]) @ problem.Q @ (x0 - xr[0]))
    f[k * (nu + nx):] += np.tile(problem.soft_w[soft], k)
    rows, lo, hi, sense = [], [], [], []

    def add(row, a, b, eq=False):
        rows.append(row), lo.append(a), hi.append(b), sense.append(5 if eq else 0)

    prev = np.atleast_1d(0.0 if u_prev is None else np.asarray(u_prev, dtype=float))
    for j, i in enumerate(seq):
        m = sys.modes[i]
        norms = np.linalg.norm(np.hstack([m.Ex, m.Eum]), axis=1)
        e = m.e - margin * norms * sys.jumps[i]
        for r in range(m.e.size):  # region (6) of x_j, u_j
            row = np.zeros(nv)
            row[iu(j)] = m.Eum[r]
            bound = e[r]
            if j == 0:
                bound -= m.Ex[r] @ x0
            else:
                row[ix(j)] = m.Ex[r]
            add(row, -1e30, bound)
        for q in range(nx):  # x_{j+1} = A x_j + B u_j + c
            row = np.zeros(nv)
            row[ix(j + 1)] = np.eye(nx)[q]
            row[iu(j)] = -m.Bm[q]
            rhs = m.c[q] + (m.A[q] @ x0 if j == 0 else 0.0)
            if j > 0:
                row[ix(j)] = -m.A[q]
            add(row, rhs, rhs, eq=True)
        for q in range(nu):
            row = np.zeros(nv)
            row[iu(j).start + q] = 1.0
            add(row, problem.u_lo[q], problem.u_hi[q])
            if np.isfinite(problem.rate[q]):
                row = row.copy()
                base = prev[q] if j == 0 else 0.0
                if j > 0:
                    row[iu(j - 1).start + q] = -1.0
                add(row, base - problem.rate[q], base + problem.rate[q])
        for q in range(nx):
            row = np.zeros(nv)
            row[ix(j + 1).start + q] = 1.0
            if not problem.soft[q]:
                add(row, problem.x_lo[q], problem.x_hi[q])
                continue
            t = isl(j + 1).start + int(np.searchsorted(soft, q))
            up, down = row.copy(), row.copy()
            up[t], down[t] = -1.0, 1.0
            add(up, -1e30, problem.x_hi[q])  # x - s <= hi
            add(down, problem.x_lo[q], 1e30)  # x + s >= lo
            row = np.zeros(nv)
            row[t] = 1.0
            add(row, 0.0, 1e30)
    if k == N and problem.terminal is not None:
        for t in problem.terminal:
            row = np.zeros(nv)
            row[ix(N)] = t
            add(row, 0.0, 0.0, eq=True)
    clip = lambda v: np.clip(np.asarray(v, dtype=float), -1e30, 1e30)  # noqa: E731
    return H, f, const, np.array(rows), clip(lo), clip(hi), np.array(sense, dtype=np.intc)


def _prefix_value(problem, x0, u_prev, seq, margin, xr=None, ur=None):
    import daqp

    H, f, const, A, lo, hi, sense = _stacked_qp(problem, x0, u_prev, seq, margin, xr, ur)
    x, _, flag, _ = daqp.solve(H, f, A, hi, lo, sense, primal_tol=1e-10)
    if flag not in (1, 2):
        return np.inf
    # the value at x, not DAQP's own: with the l1 weights of soft bounds (1e4) that was 5e-7 off
    return float(0.5 * x @ H @ x + f @ x) + const


def oracle_search(problem, x0, u_prev, margin: float = 0.0, xr=None, ur=None) -> float:
    """The optimum of (13) over mode sequences on the closed regions (or with every jump row
    tightened by ``margin |a|``), by depth-first search with prefix bounds; inf if infeasible.
    ``xr``, ``ur``: per-stage references of a tracking problem (:func:`_stacked_qp`)."""
    x0 = np.asarray(x0, dtype=float)
    best = [np.inf]
    N, n_modes = problem.horizon, problem.system.n_modes

    def visit(seq):
        value = _prefix_value(problem, x0, u_prev, seq, margin, xr, ur)
        if value >= best[0] * (1 - 1e-9):
            return
        if len(seq) == N:
            best[0] = value
            return
        for i in range(n_modes):
            visit(seq + (i,))

    for i in range(n_modes):
        visit((i,))
    return best[0]


def _check(problem, x0, u_prev, methods, x_ref=None, u_ref=None):
    """Every method against the oracle; with constant references ``x_ref`` (nx,), ``u_ref`` (nu,)
    the problem is solved as a tracking problem."""
    refs = {}
    xr = ur = None
    if x_ref is not None:
        N = problem.horizon
        refs = dict(x_ref=x_ref, u_ref=u_ref if problem.nu > 1 else float(u_ref[0]))
        xr, ur = np.tile(x_ref, (N + 1, 1)), np.tile(u_ref, (N, 1))
    closed = oracle_search(problem, x0, u_prev, 0.0, xr, ur)
    strict = oracle_search(problem, x0, u_prev, BOUNDARY_MARGIN, xr, ur)
    costs = []
    for method in methods:
        try:
            sol = problem.solve(x0, u_prev, method=method, **refs,
                                **({"time_limit": MIQP_LIMIT} if method == "miqp" else {}))
        except InfeasibleError:
            assert strict == np.inf, (method, closed, strict)
            costs.append(np.inf)
            continue
        check_followed(problem, sol)
        assert sol.status in ("optimal", "feasible"), (method, sol.status)  # miqp proves it in time too
        assert closed * (1 - 1e-7) - 1e-9 <= sol.cost <= strict * (1 + 1e-6) + 1e-9, (method, closed, strict)
        if sol.status == "optimal":
            assert sol.cost <= closed * (1 + 2e-6) + 1e-9, (method, sol.cost, closed)
        costs.append(sol.cost)
    if strict < np.inf:
        assert all(np.isfinite(costs)), costs  # feasible: no method fails
    finite = [c for c in costs if np.isfinite(c)]
    if finite:
        assert max(finite) - min(finite) <= 1e-6 * max(1.0, abs(min(finite))), costs


def test_the_search_oracle_equals_the_cvxpy_oracle():
    rng = np.random.default_rng(77)
    for case in (dict(nu=1, n_modes=2, horizon=3), dict(nu=2, n_modes=3, horizon=2)):
        problem = random_discontinuous(rng, terminal=bool(rng.integers(0, 2)), soft=False, **case)
        for _ in range(2):
            x0, u = rng.uniform(-1, 1, 2), rng.uniform(-0.5, 0.5, problem.nu)
            u_prev = u if problem.nu > 1 else float(u[0])
            for margin in (0.0, BOUNDARY_MARGIN):
                a, b = oracle_search(problem, x0, u_prev, margin), oracle(problem, x0, u_prev, margin)
                assert a == pytest.approx(b, rel=1e-6, abs=1e-9) or a == b == np.inf
            r = rng.uniform(-0.5, 0.5, 2)  # a state reference (the CVXPY oracle has no input reference)
            N = problem.horizon
            a = oracle_search(problem, x0, u_prev, 0.0, np.tile(r, (N + 1, 1)), np.zeros((N, problem.nu)))
            b = oracle(problem, x0, u_prev, 0.0, x_ref=r)
            assert a == pytest.approx(b, rel=1e-6, abs=1e-9) or a == b == np.inf


def test_the_soft_oracle_is_the_hard_one_under_a_large_weight():
    """The slacks of the stacked QP: with a weight above every multiplier the l1 penalty is exact
    (the hard optimum); with a small one the bound is violated and the cost drops below it."""
    rng = np.random.default_rng(78)
    hard = random_discontinuous(rng, nu=1, n_modes=2, horizon=4, terminal=False, soft=False)
    x0, u_prev = np.array([0.8, -0.4]), 0.1
    free = oracle_search(hard.replace(state_bounds=None), x0, u_prev)
    peak = 0.99 * abs(_best_states(hard.replace(state_bounds=None), x0, u_prev)[:, 0]).max()  # 0.95: infeasible
    tight = hard.replace(state_bounds=([-peak, -np.inf], [peak, np.inf]))  # x1 only
    h = oracle_search(tight, x0, u_prev)
    assert free < h < np.inf  # the tightened bound binds
    assert oracle_search(tight.replace(soft_weight=[1e4, np.inf]), x0, u_prev) == pytest.approx(h, rel=1e-9)
    assert free <= oracle_search(tight.replace(soft_weight=[1e-2, np.inf]), x0, u_prev) < h - 1e-6


def _best_states(problem, x0, u_prev):
    return problem.solve(x0, u_prev, method="enumerate", solver="daqp").states[1:]


@pytest.mark.parametrize("nu, n_modes, horizon, terminal, tracking, soft",
                         [(1, 2, 6, False, False, False), (2, 2, 10, True, False, False),
                          # the tracking and soft cases (with miqp) at N = 4 by default: 0.7 s, at N = 5
                          # (243 sequences) 14 s, in the slow tier
                          (2, 3, 4, False, True, False), (1, 3, 4, True, False, True),
                          pytest.param(2, 3, 5, False, True, False, marks=pytest.mark.slow),
                          pytest.param(1, 3, 5, True, False, True, marks=pytest.mark.slow)])
def test_random_discontinuous_long_horizons(nu, n_modes, horizon, terminal, tracking, soft):
    rng = np.random.default_rng(300 + horizon)
    problem = random_discontinuous(rng, nu=nu, n_modes=n_modes, horizon=horizon, terminal=terminal, soft=soft)
    assert not problem.system.continuous
    for _ in range(2):
        x0, u = rng.uniform(-1, 1, 2), rng.uniform(-0.5, 0.5, nu)
        refs = dict(x_ref=rng.uniform(-0.5, 0.5, 2), u_ref=rng.uniform(-0.3, 0.3, nu)) if tracking else {}
        _check(problem, x0, u if nu > 1 else float(u[0]), ("enumerate", "bnb", "miqp") if tracking or soft else
               ("enumerate", "bnb"), **refs)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(30))
def test_random_discontinuous_long_sweep(seed):
    """1-3 inputs, 2-4 modes, N = 1..10 (at most about 1000 leaves for the oracle), with and without
    the terminal equality, with and without soft state bounds, half of them tracking constant
    references; enumerate, bnb and miqp (SCIP, each solve proven within :data:`MIQP_LIMIT`).
    30 seeds x 2 states: 69-80 s on 2 workers (enumerate and bnb alone: 27 s)."""
    rng = np.random.default_rng(9000 + seed)
    n_modes = int(rng.integers(2, 5))
    horizon = int(rng.integers(1, {2: 11, 3: 7, 4: 6}[n_modes]))
    nu = int(rng.integers(1, 4))
    problem = random_discontinuous(rng, nu=nu, n_modes=n_modes, horizon=horizon,
                                   terminal=bool(rng.integers(0, 2)), soft=bool(rng.integers(0, 2)))
    methods = ("enumerate", "bnb", "miqp")
    tracking = bool(rng.integers(0, 2))
    for _ in range(2):
        x0, u = rng.uniform(-1, 1, 2), rng.uniform(-0.5, 0.5, nu)
        refs = dict(x_ref=rng.uniform(-0.5, 0.5, 2), u_ref=rng.uniform(-0.3, 0.3, nu)) if tracking else {}
        _check(problem, x0, u if nu > 1 else float(u[0]), methods, **refs)
