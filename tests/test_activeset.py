"""The numba Goldfarb-Idnani QP solver (:mod:`hybridmpc.backends.activeset`) against DAQP and
Clarabel: random QPs, degenerate and dependent rows, and the node QPs of the branch and bound."""

from __future__ import annotations

import daqp
import numpy as np
import pytest
from numba import njit

from hybridmpc.backends.activeset import factor, solve_qp, solve_qp_warm
from hybridmpc.bench.suites import make_problem, sample_instances
from hybridmpc.methods.bnb.method import problem_cache
from hybridmpc.methods.bnb.progress import live_array
from hybridmpc.methods.bnb.tree import blocks_ok, node_blocks
from hybridmpc.qp import solve_qp as reference_qp
from hybridmpc.status import INFEASIBLE, OPTIMAL, SOLVER_ERROR, USER_LIMIT


def _tol(C, extra=None, scale=1.0):
    s = 1.0 + np.abs(C).sum(axis=1)
    if extra is not None:
        s = s + np.abs(extra).sum(axis=1)
    return 1e-9 * s * scale


def _ours(H, f, C, d, neq, tol=None, J0=None):
    """``(status, value, w, iterations)`` of :func:`solve_qp` on all rows of ``C`` (equalities first)."""
    C = np.ascontiguousarray(C, dtype=float).reshape(-1, H.shape[0])
    d = np.ascontiguousarray(d, dtype=float)
    tol = _tol(C) if tol is None else tol
    w = np.empty(H.shape[0])
    st, v, it = solve_qp(H, factor(H) if J0 is None else J0, f, C, d, tol,
                         np.arange(C.shape[0], dtype=np.int64), neq, w)
    return st, v, w, it


def _daqp(H, f, C, d, neq):
    """DAQP on the same QP: ``(optimal?, value)``."""
    m = C.shape[0]
    sense = np.zeros(m, dtype=np.intc)
    sense[:neq] = 5
    lower = np.where(sense == 5, d, -1e30)
    _, fval, flag, _ = daqp.solve(H, f, np.ascontiguousarray(C, dtype=float), np.array(d, dtype=float), lower,
                                  sense, primal_tol=1e-9)
    assert flag in (1, 2, -1), f"DAQP exit flag {flag}"
    return flag in (1, 2), fval


def _clarabel(H, f, C, d, neq):
    """Clarabel (equalities as two inequalities): ``(optimal?, value)``."""
    L = np.vstack([C, -C[:neq]])
    b = np.concatenate([d, -d[:neq]])
    res = reference_qp(H, f, L, b, solver="clarabel")  # 1/2 w'Hw + f'w
    assert res.status in ("optimal", "infeasible")
    return res.status == "optimal", res.value


def _assert_feasible(C, d, tol, neq, w):
    r = C @ w - d
    assert np.all(np.abs(r[:neq]) <= 1.001 * tol[:neq] + 1e-12)
    assert np.all(r[neq:] <= 1.001 * tol[neq:] + 1e-12)


def _random_spd(rng, n):
    A = rng.standard_normal((n, n))
    return A @ A.T + 0.1 * np.eye(n)


# ----------------------------------------------------------------------------------------------
# random QPs
# ----------------------------------------------------------------------------------------------
def _random_qp(rng):
    n = int(rng.integers(2, 31))
    H = _random_spd(rng, n)
    f = 3.0 * rng.standard_normal(n)
    m = int(rng.integers(0, 3 * n))
    C = rng.standard_normal((m, n))
    d = rng.standard_normal(m)
    if m > 1 and rng.random() < 0.3:  # a contradictory pair: usually an empty set
        C[1] = -C[0]
        d[1] = -d[0] - 0.5 * rng.random()
    neq = int(rng.integers(1, n // 2 + 1)) if rng.random() < 0.5 else 0
    E = rng.standard_normal((neq, n))
    e = rng.standard_normal(neq)
    return H, f, np.vstack([E, C]), np.concatenate([e, d]), neq


def test_random_qps_match_daqp():
    rng = np.random.default_rng(20240601)
    outcomes = {True: 0, False: 0}
    for _ in range(400):
        H, f, C, d, neq = _random_qp(rng)
        st, v, w, _ = _ours(H, f, C, d, neq)
        ok, ref = _daqp(H, f, C, d, neq)
        assert st in (OPTIMAL, INFEASIBLE)
        assert (st == OPTIMAL) == ok
        outcomes[ok] += 1
        if ok:
            assert v == pytest.approx(ref, rel=1e-8, abs=1e-8)
            assert v == pytest.approx(0.5 * w @ H @ w + f @ w, rel=1e-12, abs=1e-12)
            _assert_feasible(C, d, _tol(C), neq, w)
        else:
            assert v == np.inf
    assert min(outcomes.values()) >= 50  # both feasible and empty sets were exercised


def test_unconstrained_and_factor():
    rng = np.random.default_rng(1)
    H = _random_spd(rng, 7)
    J0 = factor(H)
    assert np.allclose(J0 @ J0.T, np.linalg.inv(H))
    assert np.array_equal(np.triu(J0), J0)  # inv(L).T is upper triangular
    f = rng.standard_normal(7)
    st, v, w, it = _ours(H, f, np.zeros((0, 7)), np.zeros(0), 0)
    assert (st, it) == (OPTIMAL, 0)
    assert np.allclose(w, -np.linalg.solve(H, f))
    assert v == pytest.approx(-0.5 * f @ np.linalg.solve(H, f))


def test_callable_from_njit_and_row_subset():
    """Only the listed rows of the global table count, in the listed order."""
    @njit
    def both(H, J0, f, C, d, tol, rows_a, rows_b, w):
        a = solve_qp(H, J0, f, C, d, tol, rows_a, 1, w)
        b = solve_qp(H, J0, f, C, d, tol, rows_b, 0, w)
        return a[0], a[1], b[0], b[1]

    H = np.eye(2)
    f = np.array([-2.0, -2.0])
    C = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [-1.0, 0.0]])
    d = np.array([0.5, 0.25, 1.0, 10.0])
    tol = _tol(C)
    w = np.empty(2)
    sa, va, sb, vb = both(H, factor(H), f, C, d, tol, np.array([1, 2], dtype=np.int64),
                          np.array([0, 3], dtype=np.int64), w)
    # rows_a: w2 = 0.25 (equality) and w1 + w2 <= 1 -> w = (0.75, 0.25)
    assert sa == OPTIMAL and va == pytest.approx(0.5 * (0.75 ** 2 + 0.25 ** 2) - 2.0)
    # rows_b: w1 <= 0.5 -> w = (0.5, 2)
    assert sb == OPTIMAL and vb == pytest.approx(0.5 * (0.25 + 4.0) - 2.0 * 2.5)
    assert np.allclose(w, [0.5, 2.0])


def test_nan_data_is_a_failure_not_a_crash():
    H = np.eye(3)
    st, v, _, _ = _ours(H, np.array([np.nan, 0.0, 0.0]), np.ones((1, 3)), np.ones(1), 0)
    assert st == SOLVER_ERROR and v == np.inf


# ----------------------------------------------------------------------------------------------
# dependent equalities
# ----------------------------------------------------------------------------------------------
def test_dependent_equalities_consistent_are_skipped():
    rng = np.random.default_rng(2)
    for _ in range(40):
        n = int(rng.integers(3, 15))
        H = _random_spd(rng, n)
        f = rng.standard_normal(n)
        me = int(rng.integers(1, n))
        E = rng.standard_normal((me, n))
        e = rng.standard_normal(me)
        mix = rng.standard_normal(me)
        # a combination, a multiple and an exact repeat of rows already added
        E2 = np.vstack([E, mix @ E, 3.0 * E[0], E[-1]])
        e2 = np.concatenate([e, [mix @ e], [3.0 * e[0]], [e[-1]]])
        Ci = rng.standard_normal((n, n))
        di = rng.standard_normal(n) + 3.0
        C = np.vstack([E2, Ci])
        d = np.concatenate([e2, di])
        neq = me + 3
        st, v, w, _ = _ours(H, f, C, d, neq)
        ok, ref = _daqp(H, f, np.vstack([E, Ci]), np.concatenate([e, di]), me)  # the independent QP
        assert (st == OPTIMAL) == ok
        if ok:
            assert v == pytest.approx(ref, rel=1e-8, abs=1e-8)
            _assert_feasible(C, d, _tol(C), neq, w)


def test_dependent_equalities_inconsistent_are_infeasible():
    rng = np.random.default_rng(3)
    for _ in range(40):
        n = int(rng.integers(3, 15))
        H = _random_spd(rng, n)
        f = rng.standard_normal(n)
        me = int(rng.integers(1, n))
        E = rng.standard_normal((me, n))
        e = rng.standard_normal(me)
        mix = rng.standard_normal(me)
        C = np.vstack([E, mix @ E, rng.standard_normal((n, n))])
        d = np.concatenate([e, [mix @ e + 1e-3 * (1 + abs(mix @ e))], rng.standard_normal(n) + 3.0])
        st, v, _, _ = _ours(H, f, C, d, me + 1)
        assert st == INFEASIBLE and v == np.inf
        assert not _clarabel(H, f, C, d, me + 1)[0]


def test_chain_of_equalities():
    """``x_{j+1} = x_j`` for all j and ``x_0 = a``, ``x_N = b``: dependent, feasible iff a = b."""
    n = 6
    H = np.diag(np.arange(1.0, n + 1))
    f = np.linspace(-1, 1, n)
    chain = np.zeros((n - 1, n))
    for j in range(n - 1):
        chain[j, j], chain[j, j + 1] = -1.0, 1.0
    first, last = np.eye(n)[:1], np.eye(n)[-1:]
    C = np.vstack([chain, first, last])
    st, v, w, _ = _ours(H, f, C, np.r_[np.zeros(n - 1), 0.3, 0.3], n + 1)
    assert st == OPTIMAL
    assert np.allclose(w, 0.3)
    assert v == pytest.approx(0.5 * 0.09 * H.trace() + 0.3 * f.sum())
    st, v, _, _ = _ours(H, f, C, np.r_[np.zeros(n - 1), 0.3, 0.3 + 1e-6], n + 1)
    assert st == INFEASIBLE and v == np.inf


# ----------------------------------------------------------------------------------------------
# duplicated, scaled, degenerate and zero rows
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_duplicate_and_scaled_rows(seed):
    rng = np.random.default_rng(10 + seed)
    for _ in range(25):
        n = int(rng.integers(2, 15))
        H = _random_spd(rng, n)
        f = 5.0 * rng.standard_normal(n)
        m = n
        C = rng.standard_normal((m, n))
        d = rng.standard_normal(m)
        s = rng.uniform(0.1, 10.0, m)
        Cd = np.vstack([C, C, s[:, None] * C])
        dd = np.concatenate([d, d, s * d])
        p = rng.permutation(3 * m)
        st, v, w, _ = _ours(H, f, Cd[p], dd[p], 0)
        ok, ref = _daqp(H, f, C, d, 0)  # the QP without the copies
        assert (st == OPTIMAL) == ok
        if ok:
            assert v == pytest.approx(ref, rel=1e-8, abs=1e-8)
            _assert_feasible(Cd[p], dd[p], _tol(Cd[p]), 0, w)


@pytest.mark.parametrize("with_eq", [False, True])
def test_degenerate_vertex_more_active_rows_than_variables(with_eq):
    rng = np.random.default_rng(20 + with_eq)
    for _ in range(50):
        n = int(rng.integers(2, 12))
        H = _random_spd(rng, n)
        x0 = rng.standard_normal(n)
        C = rng.standard_normal((2 * n + 3, n))
        d = C @ x0  # every row passes through x0
        f = -H @ (x0 + 3.0 * rng.standard_normal(n))
        if with_eq:
            C = np.vstack([C[:1], C, 2.0 * C[:3]])
            d = np.concatenate([d[:1], d, 2.0 * d[:3]])
        neq = int(with_eq)
        st, v, w, _ = _ours(H, f, C, d, neq)
        ok, ref = _daqp(H, f, C, d, neq)
        assert ok and st == OPTIMAL
        assert v == pytest.approx(ref, rel=1e-8, abs=1e-8)
        _assert_feasible(C, d, _tol(C), neq, w)


def test_vertex_cone_tight_at_one_point():
    """``w_i <= 0``, ``-w_i <= 0`` and ``sum w <= 0``: the feasible set is the origin."""
    n = 5
    C = np.vstack([np.eye(n), -np.eye(n), np.ones((1, n)), -np.ones((1, n))])
    f = np.arange(1.0, n + 1) * (-1) ** np.arange(n)
    st, v, w, _ = _ours(np.eye(n), f, C, np.zeros(C.shape[0]), 0)
    assert st == OPTIMAL and np.allclose(w, 0.0, atol=1e-12) and abs(v) < 1e-12


def test_zero_rows():
    H = np.eye(2)
    f = np.array([-1.0, 0.0])
    A = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    tol = np.full(3, 1e-9)
    # 0 <= 0, 0 <= tiny negative (within tol): feasible, the zero row is ignored
    for b in (0.0, -1e-12, 5.0):
        st, v, w, _ = _ours(H, f, A, np.array([0.5, b, 2.0]), 0, tol=tol)
        assert st == OPTIMAL and np.allclose(w, [0.5, 0.0]) and v == pytest.approx(0.125 - 0.5)
    st, v, _, _ = _ours(H, f, A, np.array([0.5, -1e-6, 2.0]), 0, tol=tol)
    assert st == INFEASIBLE and v == np.inf
    # as an equality: 0 = b is feasible iff |b| <= tol
    Ae = A[[1, 0, 2]]
    st, _, w, _ = _ours(H, f, Ae, np.array([1e-12, 0.5, 2.0]), 1, tol=tol)
    assert st == OPTIMAL and np.allclose(w, [0.5, 0.0])
    st, _, _, _ = _ours(H, f, Ae, np.array([1e-6, 0.5, 2.0]), 1, tol=tol)
    assert st == INFEASIBLE


def test_contradictory_and_parallel_rows():
    H = np.diag([1.0, 2.0, 3.0])
    f = np.array([1.0, -1.0, 0.5])
    c = np.array([1.0, 2.0, -1.0])
    base = np.vstack([np.eye(3), -np.eye(3)])
    db = np.full(6, 2.0)
    # c w <= 1 and -c w <= -1.5: empty; with -1 instead: the hyperplane c w = 1
    for rhs2, feasible in ((-1.5, False), (-1.0, True), (-0.5, True)):
        C = np.vstack([base, c, -c])
        d = np.concatenate([db, [1.0, rhs2]])
        st, v, w, _ = _ours(H, f, C, d, 0)
        ok, ref = _clarabel(H, f, C, d, 0)
        assert ok == feasible and (st == OPTIMAL) == feasible
        if feasible:
            assert v == pytest.approx(ref, rel=1e-7, abs=1e-7)
            _assert_feasible(C, d, _tol(C), 0, w)


# ----------------------------------------------------------------------------------------------
# the node QPs of the branch and bound
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def instances():
    return sample_instances(20)


def _block_ids(tables, prefix):
    """The row blocks of the node ``prefix`` (:func:`node_blocks`): ``(ids, number of equality blocks)``."""
    N, k = tables.N, len(prefix)
    p = np.zeros(N, dtype=np.int64)
    p[:k] = prefix
    out = np.empty(2 * N + 2, dtype=np.int64)
    nb, nqb = node_blocks(p, k, N, tables.common, tables.term, tables.relax, tables.region, tables.dyn_eq, out)
    return out[:nb], nqb


def _prefixes(tree, N, leaves):
    out, level = [()], [()]
    for j in range(N if leaves else N - 1):
        level = [p + (m,) for p in level for m in tree.allowed[j]]
        out += level
    return out


@pytest.mark.parametrize("variant,N,sample", [("exact", 3, None), ("exact", 5, None), ("restricted", 5, None),
                                              ("restricted", 8, None), ("exact", 8, 600)])
def test_node_qps_match_bnb(instances, variant, N, sample):
    """Every node QP (and lifted leaf) of the tree at 20 states: value and feasibility as in
    the library's own DAQP solve (:meth:`NodeQP.solve`)."""
    p = make_problem(variant, N)
    tree = problem_cache(p)
    T = tree.tables
    H = T.H
    J0 = factor(H)
    prefixes = _prefixes(tree, N, leaves=True)
    if sample is not None:
        rng = np.random.default_rng(N)
        prefixes = [prefixes[i] for i in rng.choice(len(prefixes), sample, replace=False)]
    counts = {"optimal": 0, "infeasible": 0}
    w = np.empty(T.n)
    for inst in instances:
        ctx = tree.terms(p.theta(np.asarray(inst.x0), inst.u_prev))
        for prefix in prefixes:
            qp = tree.leaf(prefix, "lifted")
            ref = qp.solve(ctx)
            # rows without variables, as the library checks them: the blocks' own, and those
            # left by the rewrite of dependent equalities (fix t = 0)
            feasible = not qp.has_fix or blocks_ok(qp.ids, qp.ids.size, T.blocks, ctx.fixv, T.ftol, ctx.scale)
            if feasible and qp.fix is not None:
                feasible = not np.any(np.abs(qp.fix @ ctx.t) > qp.fix_tol * ctx.scale)
            eq = qp.sense == 5
            rows = np.concatenate([np.flatnonzero(eq), np.flatnonzero(~eq)]).astype(np.int64)
            rhs = qp.Rt @ ctx.t
            tol = _tol(qp.A, qp.Rt, ctx.scale)
            st, v, _ = solve_qp(H, J0, ctx.f, qp.A, rhs, tol, rows, int(eq.sum()), w) if feasible \
                else (INFEASIBLE, np.inf, 0)
            assert st in (OPTIMAL, INFEASIBLE), (prefix, st)
            assert (st == OPTIMAL) == (ref is not None), prefix
            if ref is not None:
                counts["optimal"] += 1
                assert v + ctx.offset == pytest.approx(ref[0], rel=1e-9, abs=1e-9), prefix
                _assert_feasible(qp.A[rows], rhs[rows], tol[rows], int(eq.sum()), w)
            else:
                counts["infeasible"] += 1
    assert min(counts.values()) > 0


def _raw_rows(tables, prefix, t, scale):
    """The node's rows as :func:`node_blocks` gives them -- dependent equalities included, rows
    without variables as zero rows -- equalities first: ``(C, d, tol, neq)``."""
    ids, nqb = _block_ids(tables, prefix)

    def stack(blocks):
        ranges = tables.blocks[blocks]
        A = [tables.C[s:e] for s, e in ranges[:, :2]] + [np.zeros((fe - fs, tables.n)) for fs, fe in ranges[:, 2:4]]
        R = [tables.Rt[s:e] for s, e in ranges[:, :2]] + [tables.Fx[fs:fe] for fs, fe in ranges[:, 2:4]]
        return np.vstack(A), np.vstack(R)

    Ai, Ri = stack(ids[nqb:])
    Ae, Re = stack(ids[:nqb])
    C = np.ascontiguousarray(np.vstack([Ae, Ai]))
    Rt = np.vstack([Re, Ri])
    return C, Rt @ t, _tol(C, Rt, scale), Ae.shape[0]


@pytest.mark.parametrize("N", [3, 5, 8])
def test_raw_dependent_equalities_of_the_dead_zone_leaf(instances, N):
    """The all-dead-zone leaf chains ``v_j = z_j``, ..., ``z_N = 0``: its raw equalities are
    dependent -- consistent when ``z_0 = 0`` (instance 0), contradictory otherwise."""
    p = make_problem("exact", N)
    tree = problem_cache(p)
    T = tree.tables
    H = T.H
    J0 = factor(H)
    others = _prefixes(tree, N, leaves=True)[:: 3 ** (N - 2)]
    seen = set()
    w = np.empty(T.n)
    for inst in instances:
        ctx = tree.terms(p.theta(np.asarray(inst.x0), inst.u_prev))
        for prefix in [tuple([1] * N)] + others:
            C, d, tol, neq = _raw_rows(T, prefix, ctx.t, ctx.scale)
            if prefix == tuple([1] * N):
                Ae = C[:neq][np.abs(C[:neq]).sum(axis=1) > 0]
                assert np.linalg.matrix_rank(Ae) < Ae.shape[0]  # really dependent
            qp = tree.leaf(prefix, "lifted")
            ref = qp.solve(ctx)
            st, v, _ = solve_qp(H, J0, ctx.f, C, d, tol, np.arange(C.shape[0], dtype=np.int64), neq, w)
            assert (st == OPTIMAL) == (ref is not None), prefix
            if ref is not None:
                assert v + ctx.offset == pytest.approx(ref[0], rel=1e-9, abs=1e-9), prefix
                _assert_feasible(C, d, tol, neq, w)
            if prefix == tuple([1] * N):
                seen.add(st)
    assert seen == {OPTIMAL, INFEASIBLE}


# ----------------------------------------------------------------------------------------------
# warm starts (solve_qp_warm)
# ----------------------------------------------------------------------------------------------
def _warm(H, J0, f, C, d, tol, rows, neq, guess):
    """``(status, value, w, iterations, active rows)`` of :func:`solve_qp_warm`."""
    n = H.shape[0]
    w = np.full(n, np.nan)
    out = np.full(n, -7, dtype=np.int64)
    guess = np.ascontiguousarray(guess, dtype=np.int64)
    st, v, it, na = solve_qp_warm(H, J0, f, C, d, tol, rows, neq, w, guess, guess.shape[0], out)
    if st != OPTIMAL:
        assert na == 0
    return st, v, w, it, out[:na].copy()


def _check_warm(H, J0, f, C, d, tol, rows, neq, guess, cold):
    """The warm solve from ``guess`` agrees with the cold one ``cold = (status, value)``;
    returns ``(iterations, active rows)``."""
    st, v, w, it, act = _warm(H, J0, f, C, d, tol, rows, neq, guess)
    assert st == cold[0]
    if st == OPTIMAL:
        assert v == pytest.approx(cold[1], rel=1e-9, abs=1e-9)
        assert v == pytest.approx(0.5 * w @ H @ w + f @ w, rel=1e-12, abs=1e-12)
        _assert_feasible(C[rows], d[rows], tol[rows], neq, w)
        assert len(set(act.tolist())) == act.size
        assert set(act.tolist()) <= set(rows[neq:].tolist())
        assert np.all(np.abs(C[act] @ w - d[act]) <= 1e-7 * (1.0 + np.abs(C[act]).sum(axis=1) + np.abs(d[act])))
    else:
        assert v == np.inf
    return it, act


def _guesses(rng, rows, neq, opt, M):
    """The exact active set, a random subset of the rows, garbage (foreign / out-of-QP ids,
    duplicates, equalities) and a shuffled, duplicated exact set."""
    k = rows.shape[0]
    sub = rng.choice(rows, int(rng.integers(0, k + 1)), replace=False) if k else rows[:0]
    garbage = np.concatenate([rng.integers(-3, M + 5, 2 * k + 3), rows[:neq], sub[:3], sub[:3]])
    dup = rng.permutation(np.concatenate([opt, opt, rng.choice(rows, min(k, 2))]))
    return {"exact": opt, "random": sub, "garbage": garbage, "dup": dup}


def test_warm_with_no_guess_is_the_cold_solve():
    rng = np.random.default_rng(7)
    for _ in range(100):
        H, f, C, d, neq = _random_qp(rng)
        tol = _tol(C)
        J0 = factor(H)
        rows = np.arange(C.shape[0], dtype=np.int64)
        st, v, w, it = _ours(H, f, C, d, neq, J0=J0)
        st2, v2, w2, it2, _ = _warm(H, J0, f, C, d, tol, rows, neq, rows[:0])
        assert (st2, it2) == (st, it) and (v2 == v) and (st != OPTIMAL or np.array_equal(w, w2))


def test_warm_random_qps():
    """Random QPs, embedded in a larger global table (rows listed in a shuffled order)."""
    rng = np.random.default_rng(20240602)
    stats = {"exact": [], "infeasible": 0}
    for _ in range(300):
        H, f, C0, d0, neq = _random_qp(rng)
        n, k = H.shape[0], C0.shape[0]
        extra = int(rng.integers(0, 10))  # foreign rows of the table (a violated one among them)
        C = np.vstack([rng.standard_normal((extra, n)), C0])
        d = np.concatenate([rng.standard_normal(extra) - 5.0, d0])
        rows = np.concatenate([extra + np.arange(neq), extra + neq + rng.permutation(k - neq)]).astype(np.int64)
        tol = _tol(C)
        J0 = factor(H)
        w = np.empty(n)
        cold = solve_qp(H, J0, f, C, d, tol, rows, neq, w)[:2]
        it0, opt = _check_warm(H, J0, f, C, d, tol, rows, neq, rows[:0], cold)
        if cold[0] != OPTIMAL:
            stats["infeasible"] += 1
            opt = rows[neq:][: n]
        for name, g in _guesses(rng, rows, neq, opt, C.shape[0]).items():
            it, _ = _check_warm(H, J0, f, C, d, tol, rows, neq, g, cold)
            if name == "exact" and cold[0] == OPTIMAL:
                stats["exact"].append((it0, it))
    assert stats["infeasible"] >= 30
    cold_it, warm_it = np.array(stats["exact"]).T
    print(f"iterations cold / warm from the exact active set: {cold_it.sum()} / {warm_it.sum()}")


class _Nodes:
    """Node QPs of one problem on the global table (the packed tables of both engines), at one theta."""

    def __init__(self, p, N):
        self.tree = problem_cache(p)
        self.T = T = self.tree.tables
        self.p = p
        self.H = np.ascontiguousarray(T.H)
        self.J0 = factor(self.H)
        self.C, self.Rt, self.F = T.C, T.Rt, T.Fx
        self.tol0 = _tol(self.C, self.Rt)

    def at(self, inst):
        self.ctx = self.tree.terms(self.p.theta(np.asarray(inst.x0), inst.u_prev))
        self.d = self.Rt @ self.ctx.t
        self.tol = self.tol0 * self.ctx.scale
        fv = self.F @ self.ctx.t
        self.fix_bad = fv < -1e-9 * (1.0 + np.abs(self.F).sum(axis=1)) * self.ctx.scale
        self.fix_big = np.abs(fv) > 1e-9 * (1.0 + np.abs(self.F).sum(axis=1)) * self.ctx.scale

    def rows(self, prefix):
        """``(rows, neq)``, or ``None`` when a row without variables fails."""
        ids, nqb = _block_ids(self.T, prefix)
        out, neq = [], 0
        for i, (s, e, fs, fe, is_eq) in enumerate(self.T.blocks[ids]):
            if self.fix_bad[fs:fe].any() or (is_eq and self.fix_big[fs:fe].any()):
                return None
            out.append(np.arange(s, e))
            if i < nqb:
                neq += e - s
        return np.concatenate(out).astype(np.int64), int(neq)


@pytest.mark.parametrize("variant,N,n_parents", [("exact", 5, 40), ("restricted", 5, 40), ("exact", 8, 25)])
def test_warm_node_qps_from_the_parent(instances, variant, N, n_parents):
    """Child node QPs warm-started from the parent's active set (and the other guesses) give
    the cold status and value; the cold value is the library's (DAQP) one."""
    P = _Nodes(make_problem(variant, N), N)
    tree = P.tree
    prefixes = _prefixes(tree, N, leaves=False)
    rng = np.random.default_rng(N)
    prefixes = [prefixes[i] for i in sorted(rng.choice(len(prefixes), min(n_parents, len(prefixes)), replace=False))]
    counts = {"optimal": 0, "infeasible": 0}
    iters = []
    w = np.empty(P.T.n)
    for inst in instances[:8]:
        P.at(inst)
        for prefix in prefixes:
            pr = P.rows(prefix)
            if pr is None:
                continue
            rows, neq = pr
            cold = solve_qp(P.H, P.J0, P.ctx.f, P.C, P.d, P.tol, rows, neq, w)[:2]
            if cold[0] != OPTIMAL:
                continue
            _, parent_act = _check_warm(P.H, P.J0, P.ctx.f, P.C, P.d, P.tol, rows, neq, rows[:0], cold)
            for m in tree.allowed[len(prefix)]:
                child = prefix + (m,)
                cr = P.rows(child)
                if cr is None:
                    continue
                crows, cneq = cr
                st, v, it = solve_qp(P.H, P.J0, P.ctx.f, P.C, P.d, P.tol, crows, cneq, w)
                ref = tree.leaf(child, "lifted").solve(P.ctx)
                assert (st == OPTIMAL) == (ref is not None), child
                if ref is not None:
                    assert v + P.ctx.offset == pytest.approx(ref[0], rel=1e-9, abs=1e-9), child
                counts["optimal" if st == OPTIMAL else "infeasible"] += 1
                wit, opt = _check_warm(P.H, P.J0, P.ctx.f, P.C, P.d, P.tol, crows, cneq, parent_act, (st, v))
                iters.append((it, wit))
                if st != OPTIMAL:
                    opt = parent_act
                for g in _guesses(rng, crows, cneq, opt, P.C.shape[0]).values():
                    _check_warm(P.H, P.J0, P.ctx.f, P.C, P.d, P.tol, crows, cneq, g, (st, v))
    assert min(counts.values()) > 0
    cold_it, warm_it = np.array(iters).T
    print(f"iterations cold / warm from the parent: {cold_it.sum()} / {warm_it.sum()}")


def test_warm_infeasible_stays_infeasible():
    """Contradictory pairs: infeasible whatever rows are guessed (both of the pair included)."""
    rng = np.random.default_rng(11)
    for _ in range(60):
        n = int(rng.integers(2, 12))
        H = _random_spd(rng, n)
        f = rng.standard_normal(n)
        C = rng.standard_normal((2 * n, n))
        d = rng.standard_normal(2 * n) + 1.0
        c = rng.standard_normal(n)
        C = np.vstack([C, c, -c])
        d = np.concatenate([d, [0.3, -0.3 - 1e-4 - rng.random()]])
        rows = np.arange(C.shape[0], dtype=np.int64)
        tol = _tol(C)
        J0 = factor(H)
        assert _ours(H, f, C, d, 0, J0=J0)[0] == INFEASIBLE
        for g in (rows[-2:], rows, rng.permutation(rows)[:n], rows[::-1]):
            assert _warm(H, J0, f, C, d, tol, rows, 0, g)[0] == INFEASIBLE


# ----------------------------------------------------------------------------------------------
# node QPs resumed from the parent's final state (the compiled search's nested rows)
# ----------------------------------------------------------------------------------------------
def _node_qp_args(tree, ctx):
    """The arguments of :func:`.nodes.node_qp` after ``(prefix, k, slot)`` and before ``cap``, with
    fresh work arrays: ``(T, at, work, guess, n_guess, ws, slots)``."""
    from hybridmpc.backends import activeset
    from hybridmpc.methods.bnb import nodes
    from hybridmpc.methods.bnb.tables import StateData

    T = tree.tables.search_tables()
    N, n, M = T.N, T.H.shape[0], T.Rt.shape[0]
    at = StateData(ctx.f, ctx.d, ctx.tol, ctx.fixv, float(ctx.scale), ctx.xt)
    work = (np.empty(3 * N + 2, dtype=np.int64), np.empty(M, dtype=np.int64), np.zeros(M, dtype=np.bool_),
            np.empty(n), np.empty(n + 1, dtype=np.int64))
    return (T, at, work, np.zeros(n + 1, dtype=np.int64), 0, activeset.workspace(n, M), nodes.slot_arrays(N + 1, n))


@pytest.mark.parametrize("variant,N,sample", [("exact", 5, None), ("restricted", 6, None), ("exact", 8, 300)])
def test_resumed_node_qps_match_bnb(instances, variant, N, sample):
    """Every node QP (and lifted leaf), resumed from its parent's final state
    (:func:`.activeset.resume`, rows of :func:`.tree.nested_blocks`): the value and feasibility of
    the library's own DAQP solve (:meth:`NodeQP.solve`) and of a cold solve of the same rows."""
    from hybridmpc.methods.bnb import kernel, nodes

    fns = kernel.callee_addresses()  # (the node QP calls the solver through their addresses)
    p = make_problem(variant, N)
    tree = problem_cache(p)
    prefixes = _prefixes(tree, N, leaves=True)[1:]
    if sample is not None:
        rng = np.random.default_rng(N)
        prefixes = [prefixes[i] for i in rng.choice(len(prefixes), sample, replace=False)]
    counts = {"optimal": 0, "infeasible": 0, "resumed": 0}
    for inst in instances[:8]:
        ctx = tree.terms(p.theta(np.asarray(inst.x0), inst.u_prev))
        args = _node_qp_args(tree, ctx)
        w, slots = args[2][3], args[-1]
        for prefix in prefixes:
            full = np.zeros(N, dtype=np.int64)
            full[:len(prefix)] = prefix
            # the chain of ancestors, each resumed from its parent's slot (slot j = depth j)
            slot = -1
            for k in range(len(prefix)):
                st, v_k, _, cnt, iq, nea, _ = nodes.node_qp(full, k, slot, *args, np.inf, fns)
                if st != OPTIMAL:
                    break
                nodes.save(slots, k, args[-2], w, iq, nea, cnt, v_k)
                slot = k
            else:
                st, v, _, _, _, _, _ = nodes.node_qp(full, len(prefix), slot, *args, np.inf, fns)
                cold, v_cold, _, _, _, _, _ = nodes.node_qp(full, len(prefix), -1, *args, np.inf, fns)
                assert st in (OPTIMAL, INFEASIBLE) and st == cold, prefix
                counts["resumed"] += 1
            qp = tree.leaf(prefix, "lifted")
            ref = qp.solve(ctx)
            assert (st == OPTIMAL) == (ref is not None), prefix  # an infeasible ancestor: infeasible
            if ref is not None:
                counts["optimal"] += 1
                assert v + ctx.offset == pytest.approx(ref[0], rel=1e-9, abs=1e-9), prefix
                assert v == pytest.approx(v_cold, rel=1e-9, abs=1e-9), prefix  # (both within the rows' tol)
            else:
                counts["infeasible"] += 1
    assert min(counts.values()) > 0


def test_a_search_without_slots_finds_the_same_optimum(instances):
    """``slot_bytes = 0``: every node cold from its parent's active set, the same answer."""
    from hybridmpc.methods.bnb import kernel
    from hybridmpc.methods.bnb.rules import limits

    for variant, N in (("exact", 6), ("restricted", 6)):
        p = make_problem(variant, N)
        tree = problem_cache(p)
        for inst in instances[:6]:
            theta = p.theta(np.asarray(inst.x0), inst.u_prev)
            none = np.zeros((0, N), dtype=np.int64)
            out = [kernel.search(theta, none, limits(None, None, kernel.CLOCK_ID, slot_bytes), *tree.packed_tables,
                                 kernel.callee_addresses(), live_array()) for slot_bytes in (kernel.SLOT_BYTES, 0)]
            (code_a, seq_a, _, value_a, _), (code_b, seq_b, _, value_b, _) = out
            assert code_a == code_b == OPTIMAL
            assert value_a == pytest.approx(value_b, rel=1e-10) and np.array_equal(seq_a, seq_b)


def test_resume_adds_rows_and_equalities_to_a_solved_qp():
    """Random QPs: solve the first rows, then resume with more -- inequalities, equalities, an
    equality that repeats an earlier row (dependent) -- and compare with a cold solve and Clarabel."""
    from hybridmpc.backends import activeset

    rng = np.random.default_rng(11)
    seen = {"optimal": 0, "infeasible": 0}
    for _ in range(300):
        n = int(rng.integers(2, 12))
        H = _random_spd(rng, n)
        J0 = factor(H)
        f = 3.0 * rng.standard_normal(n)
        m_old, m_new = int(rng.integers(0, 2 * n)), int(rng.integers(1, n + 1))
        C = rng.standard_normal((m_old + m_new + 1, n))
        d = rng.standard_normal(m_old + m_new + 1)
        eq = rng.random(m_old + m_new + 1) < 0.25
        if m_old:  # the last row repeats an earlier one as an equality (consistent with it)
            j = int(rng.integers(0, m_old))
            C[-1], d[-1], eq[-1] = C[j], d[j], True
        k = C.shape[0]
        tol = _tol(C)
        rows = np.arange(k, dtype=np.int64)
        ws = activeset.workspace(n, k)
        w = np.empty(n)
        out = np.empty(n + 1, dtype=np.int64)
        none = np.empty(0, dtype=np.int64)
        qp = activeset.QP(H, J0, f, activeset.sparse_rows(C), d, tol)
        st0, v0, _, _, iq, nea = activeset.solve_in(qp, rows, m_old, eq, w, none, 0, out, ws, np.inf)
        if st0 != OPTIMAL:
            continue
        st, v, _, _, _, _ = activeset.resume(qp, rows, m_old, k, eq, w, out, ws, iq, nea, v0, np.inf)
        order = np.concatenate([np.flatnonzero(eq), np.flatnonzero(~eq)])
        st_cold, v_cold, w_cold, _ = _ours(H, f, C[order], d[order], int(eq.sum()))
        ok, ref = _clarabel(H, f, C[order], d[order], int(eq.sum()))
        assert st in (OPTIMAL, INFEASIBLE) and (st == OPTIMAL) == ok == (st_cold == OPTIMAL)
        if ok:
            seen["optimal"] += 1
            assert v == pytest.approx(ref, rel=1e-7, abs=1e-7) and v == pytest.approx(v_cold, rel=1e-8, abs=1e-8)
            _assert_feasible(C[order], d[order], tol[order], int(eq.sum()), w)
        else:
            seen["infeasible"] += 1
    assert min(seen.values()) > 10


def test_a_qp_stopped_at_its_cap_is_bounded_and_resumes_to_its_optimum():
    """A solve with a value ``cap`` stops with USER_LIMIT once its dual value reaches it: the value
    returned lies between the cap and the optimum (a lower bound, as the search uses it), and the
    state left behind resumes (no new rows) to the optimum or the infeasibility of an uncapped
    solve (random QPs, Clarabel's verdict beside)."""
    from hybridmpc.backends import activeset

    rng = np.random.default_rng(12)
    seen = {"stopped": 0, "stopped, infeasible": 0, "not stopped": 0}
    for _ in range(300):
        n = int(rng.integers(2, 12))
        H = _random_spd(rng, n)
        J0 = factor(H)
        f = 3.0 * rng.standard_normal(n)
        m = int(rng.integers(1, 3 * n))
        C = rng.standard_normal((m, n))
        d = rng.standard_normal(m)
        eq = np.zeros(m, dtype=np.bool_)
        eq[:int(rng.integers(0, min(n, m)))] = True
        tol = _tol(C)
        rows = np.arange(m, dtype=np.int64)
        qp = activeset.QP(H, J0, f, activeset.sparse_rows(C), d, tol)
        none = np.empty(0, dtype=np.int64)

        def solve(cap):
            ws = activeset.workspace(n, m)
            w, out = np.empty(n), np.empty(n + 1, dtype=np.int64)
            return activeset.solve_in(qp, rows, m, eq, w, none, 0, out, ws, cap), ws, w, out

        (st_ref, v_ref, *_), _, _, _ = solve(np.inf)
        ok, ref = _clarabel(H, f, C, d, int(eq.sum()))
        assert (st_ref == OPTIMAL) == ok
        unconstrained = -0.5 * f @ np.linalg.solve(H, f)
        top = v_ref if ok else unconstrained + 10.0 * (1.0 + abs(unconstrained))
        cap = unconstrained + rng.uniform(0.05, 0.95) * (top - unconstrained)
        (st, v, _, _, iq, nea), ws, w, out = solve(cap)
        if st != USER_LIMIT:
            assert st == st_ref and (st != OPTIMAL or v == pytest.approx(v_ref, rel=1e-9, abs=1e-9))
            seen["not stopped"] += 1
            continue
        assert v >= cap and (not ok or v <= v_ref + 1e-9 * (1.0 + abs(v_ref)))
        assert v == pytest.approx(0.5 * w @ H @ w + f @ w, rel=1e-12, abs=1e-12)
        st2, v2, _, _, _, _ = activeset.resume(qp, rows, m, m, eq, w, out, ws, iq, nea, v, np.inf)
        assert st2 == st_ref
        if ok:
            assert v2 == pytest.approx(v_ref, rel=1e-8, abs=1e-8)
            _assert_feasible(C, d, tol, int(eq.sum()), w)
            seen["stopped"] += 1
        else:
            seen["stopped, infeasible"] += 1
    assert min(seen.values()) > 10, seen
