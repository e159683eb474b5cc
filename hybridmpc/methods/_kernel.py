"""The compiled search of method 'bnb' (engine ``'compiled'``): the same tree, in numba.

:func:`search` runs the best-first branch and bound of :mod:`hybridmpc.methods.bnb` (same node
QPs, same child bounds, same realizability test, same pruning rule) as one numba-compiled call,
with the node QPs solved by the Goldfarb–Idnani method of :mod:`hybridmpc.methods._activeset`
(every QP of the tree shares the lifted Hessian, factored once per problem), each warm-started
from its parent's active set (measured with ``benchmarks/bnb_engines.py``: 10–20 % less search
time at N = 10, 15; no change at N = 5). On the paper example the Python search spends about
half its time in per-node bookkeeping and the rest in DAQP calls through its Python wrapper;
both go away here.

The tables are the lifted ones of :class:`hybridmpc.methods.bnb._Lifted`, packed by
:class:`Tables` into flat arrays: every row block (common rows, the relaxation of a stage, the
region and the dynamics equalities of a mode at a stage, the terminal equality) is a range of
rows of one global table ``C w <= / = Rt t`` plus a range of rows without variables
``Fx t >= 0 / = 0``. A node selects blocks by its prefix, as :meth:`_Lifted.rows` does.

The kernel returns the best sequence and its lifted minimizer; the caller re-simulates the
inputs through the true system and falls back to the Python search when the kernel reports a
numerical failure or no feasible sequence, or when (for the backlash) the re-simulated cost
differs from the kernel's QP value (:func:`hybridmpc.methods.bnb.solve_bnb`).
"""

from __future__ import annotations

import ctypes
import heapq
import time

import numpy as np
from numba import njit

from ._activeset import factor, solve_qp_warm

#: Kernel exit codes.
OPTIMAL, USER_LIMIT, NONE_FEASIBLE, FAILED = 0, 1, 2, 3
_REALIZE_TOL = 1e-7
#: Under a time limit, guessed leaves (an early feasible answer) start at this node.
GUESS_AFTER = 8


def _c_clock():
    """``clock_gettime`` of the C library and ``CLOCK_MONOTONIC``, or ``(None, 0)``.

    The kernel reads the clock for ``time_limit`` itself (about 50 ns; numba's object mode
    costs about 0.5 ms a call). The function is an argument of :func:`search`, not a global, so
    the compiled kernel stays cacheable.
    """
    try:
        fn = ctypes.CDLL(None).clock_gettime
        clock_id = time.CLOCK_MONOTONIC
    except (AttributeError, OSError, TypeError):  # pragma: no cover - e.g. Windows
        return None, 0
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p]
    fn.restype = ctypes.c_int
    return fn, clock_id


CLOCK, CLOCK_ID = _c_clock()


class Tables:
    """The lifted tables of one problem packed for :func:`search` (built once per problem)."""

    def __init__(self, lifted, system) -> None:
        N, n, nx = lifted.N, lifted.n, lifted.nx
        nm = system.n_modes
        self.N, self.n, self.nm = N, n, nm
        C, Rt, tol, Fx, ftol = [], [], [], [], []
        starts, ends, fstarts, fends, is_eq = [], [], [], [], []

        def block(split, eq: bool) -> int:
            A, R, fix = split
            starts.append(sum(len(c) for c in C))
            fstarts.append(sum(len(f) for f in Fx))
            C.append(A)
            Rt.append(R)
            tol.append(1e-9 * (1.0 + np.abs(A).sum(axis=1) + np.abs(R).sum(axis=1)))
            Fx.append(fix)
            ftol.append(1e-9 * (1.0 + np.abs(fix).sum(axis=1)))
            ends.append(starts[-1] + len(A))
            fends.append(fstarts[-1] + len(fix))
            is_eq.append(eq)
            return len(starts) - 1

        self.common = block(lifted.s_common, False)
        self.term = block(lifted.s_term, True)
        self.relax = np.array([block(b, False) for b in lifted.s_relax], dtype=np.int64)
        self.region = np.full((N, nm), -1, dtype=np.int64)
        self.gap = np.full((N, nm), -1, dtype=np.int64)
        for j in range(N):
            for i in lifted.allowed[j]:
                self.region[j, i] = block(lifted.s_region[j][i], False)
                self.gap[j, i] = block(lifted.s_gap[j][i], True)
        nt1 = lifted.nt + 1
        self.C = np.ascontiguousarray(np.vstack(C))
        self.Rt = np.ascontiguousarray(np.vstack(Rt))
        self.tol = np.concatenate(tol)
        self.Fx = np.ascontiguousarray(np.vstack(Fx).reshape(-1, nt1))
        self.ftol = np.concatenate(ftol)
        self.bounds = np.array([starts, ends, fstarts, fends, is_eq], dtype=np.int64).T.copy()
        Hinv = np.linalg.inv(lifted.H2)
        # a child's bound gains (c'w - d)^2 / (c' H^-1 c) from a violated row (bnb._Lifted.child_bounds);
        # with H2 = 2H, c' H^-1 c = 2 c' H2^-1 c
        g = 2.0 * np.einsum("ij,ij->i", self.C, self.C @ Hinv)
        big = np.maximum(np.abs(self.C).max(axis=1, initial=0.0), np.abs(self.Rt).max(axis=1, initial=0.0))
        self.ginv = np.where(g > 1e-12 * (1.0 + big) ** 2, 1.0 / np.maximum(g, 1e-300), 0.0)
        self.H2 = np.ascontiguousarray(lifted.H2)
        self.J0 = factor(self.H2)
        self.Kf = np.ascontiguousarray(lifted.Kf)
        self.Yhat = np.ascontiguousarray(lifted.Yhat)
        X = lifted.X                                              # (N + 1, nx, D)
        self.Xw = np.ascontiguousarray(X[:, :, :n])
        self.Xt = np.ascontiguousarray(X[:, :, n:])
        self.allowed = np.zeros((N, nm), dtype=np.bool_)
        for j in range(N):
            self.allowed[j, list(lifted.allowed[j])] = True
        modes = system.modes
        self.A = np.ascontiguousarray(np.stack([m.A for m in modes]))
        self.B = np.ascontiguousarray(np.stack([m.B for m in modes]))
        self.c = np.ascontiguousarray(np.stack([m.c for m in modes]))
        counts = [m.e.size for m in modes]
        self.reg_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.Ex = np.ascontiguousarray(np.vstack([m.Ex for m in modes]).reshape(-1, nx))
        self.Eu = np.concatenate([m.Eu for m in modes])
        self.e = np.concatenate([m.e for m in modes])

    def args(self) -> tuple:
        """The tables in the order of :func:`search`'s arguments after ``clock_id``."""
        return (self.N, self.nm, self.H2, self.J0, self.Kf, self.Yhat, self.C, self.Rt, self.tol, self.Fx,
                self.ftol, self.bounds, self.ginv, self.common, self.term, self.relax, self.region, self.gap,
                self.Xw, self.Xt, self.allowed, self.A, self.B, self.c, self.reg_ptr, self.Ex, self.Eu, self.e)


# ----------------------------------------------------------------------------------------------
# the compiled search
# ----------------------------------------------------------------------------------------------
@njit(cache=True)
def _add_block(b, bounds, rows, cnt):
    for r in range(bounds[b, 0], bounds[b, 1]):
        rows[cnt] = r
        cnt += 1
    return cnt


@njit(cache=True)
def _fix_ok(b, bounds, fixv, ftol, scale):
    """Whether the rows without variables of block ``b`` hold at this theta."""
    for r in range(bounds[b, 2], bounds[b, 3]):
        tol = ftol[r] * scale
        if fixv[r] < -tol or (bounds[b, 4] == 1 and fixv[r] > tol):
            return False
    return True


@njit(cache=True)
def _node_qp(prefix, k, N, H2, J0, f, C, d, tol, bounds, fixv, ftol, scale, common, term, relax, region, gap,
             rows, w, guess, n_guess, active):
    """Solve the QP of the node ``prefix[:k]`` (a leaf when ``k == N``): ``(status, value, n_active)``.

    ``guess[:n_guess]``: rows (global ids) thought active, e.g. the parent's active set; the
    active inequalities of the optimum are written to ``active[:n_active]``.
    """
    # the blocks of the node (bnb._Lifted.rows): equalities first
    if not (_fix_ok(common, bounds, fixv, ftol, scale) and _fix_ok(term, bounds, fixv, ftol, scale)):
        return -1, np.inf, 0
    cnt = 0
    for j in range(k):
        b = gap[j, prefix[j]]
        if not _fix_ok(b, bounds, fixv, ftol, scale):
            return -1, np.inf, 0
        cnt = _add_block(b, bounds, rows, cnt)
    cnt = _add_block(term, bounds, rows, cnt)
    neq = cnt
    cnt = _add_block(common, bounds, rows, cnt)
    for j in range(k):
        b = region[j, prefix[j]]
        if not _fix_ok(b, bounds, fixv, ftol, scale):
            return -1, np.inf, 0
        cnt = _add_block(b, bounds, rows, cnt)
    for j in range(k, N):
        b = relax[j]
        if not _fix_ok(b, bounds, fixv, ftol, scale):
            return -1, np.inf, 0
        cnt = _add_block(b, bounds, rows, cnt)
    status, value, _, n_active = solve_qp_warm(H2, J0, f, C, d, tol, rows[:cnt], neq, w, guess, n_guess, active)
    return status, value, n_active


@njit(cache=True)
def _match(w, xt, Xw, k, N, allowed, A, B, c, reg_ptr, Ex, Eu, e, modes):
    """Whether the relaxed trajectory of ``w`` from stage ``k`` on is a true one; its modes.

    Writes into ``modes[k:]`` the allowed mode of each stage whose region holds ``(x_j, u_j)``
    with the smallest dynamics error (the allowed mode with the smallest error if no region
    holds), as :meth:`bnb._Tree.match`.
    """
    nx = xt.shape[1]
    nm = A.shape[0]
    n = w.shape[0]
    x = np.empty(nx)
    xn = np.empty(nx)
    for i in range(nx):
        acc = xt[k, i]
        for q in range(n):
            acc += Xw[k, i, q] * w[q]
        x[i] = acc
    realizable = True
    for j in range(k, N):
        u = w[j]
        big = 0.0
        for i in range(nx):
            acc = xt[j + 1, i]
            for q in range(n):
                acc += Xw[j + 1, i, q] * w[q]
            xn[i] = acc
            if abs(acc) > big:
                big = abs(acc)
        best_in, err_in, best_any, err_any = -1, np.inf, -1, np.inf
        for m in range(nm):
            if not allowed[j, m]:
                continue
            err = 0.0
            for i in range(nx):
                acc = c[m, i] + B[m, i] * u - xn[i]
                for q in range(nx):
                    acc += A[m, i, q] * x[q]
                if abs(acc) > err:
                    err = abs(acc)
            if err < err_any:
                best_any, err_any = m, err
            inside = True
            for r in range(reg_ptr[m], reg_ptr[m + 1]):
                acc = Eu[r] * u
                for q in range(nx):
                    acc += Ex[r, q] * x[q]
                if acc > e[r] + _REALIZE_TOL * (1.0 + abs(e[r])):
                    inside = False
                    break
            if inside and err < err_in:
                best_in, err_in = m, err
        if best_in >= 0:
            modes[j] = best_in
            if err_in > _REALIZE_TOL * (1.0 + big):
                realizable = False
        else:
            modes[j] = best_any
            realizable = False
        x[:] = xn
    return realizable


@njit(cache=True)
def _seconds(clock, clock_id, stamp):
    """``clock_gettime(clock_id)`` in seconds (``stamp``: an int64[2] timespec)."""
    clock(clock_id, stamp.ctypes.data)
    return stamp[0] + 1e-9 * stamp[1]


@njit(cache=True)
def _code(prefix, N, nm):
    """The leaf ``prefix[:N]`` as one integer (base ``nm``), for the set of solved leaves."""
    code = 0
    for j in range(N - 1, -1, -1):
        code = code * nm + prefix[j]
    return code


@njit(cache=True)
def search(theta, seeds, max_nodes, time_limit, guess_after, prune_tol, clock, clock_id,
           N, nm, H2, J0, Kf, Yhat, C, Rt, tol, Fx, ftol, bounds, ginv, common, term, relax, region, gap,
           Xw, Xt, allowed, A, B, c, reg_ptr, Ex, Eu, e):
    """The best-first search at ``theta`` (see :func:`hybridmpc.methods.bnb.solve_bnb`).

    ``seeds`` (s, N) int64: incumbent sequences (0-based) solved first; ``max_nodes`` <= 0
    means no node limit; ``time_limit`` seconds (<= 0: none), read from ``clock(clock_id, .)``
    (:data:`CLOCK`) at every node; ``guess_after``: from this many nodes on, while no incumbent
    is known, solve the leaf that best matches each relaxed optimum (an early feasible answer
    for a search that may be stopped).

    Returns ``(code, best_sequence, best_w, best_value, stats)``: ``code`` one of OPTIMAL,
    USER_LIMIT, NONE_FEASIBLE, FAILED; ``best_w`` the lifted minimizer of the best leaf (its
    first N entries are the inputs); ``stats`` = [nodes, n_qp, child_pruned, root_bound, first_ub].
    """
    n = H2.shape[0]
    nt1 = theta.shape[0] + 1
    t = np.empty(nt1)
    t[:-1] = theta
    t[-1] = 1.0
    scale = 1.0
    for i in range(theta.shape[0]):
        if abs(theta[i]) > scale:
            scale = abs(theta[i])
    f = Kf @ t
    offset = t @ (Yhat @ t)
    d = Rt @ t
    tol = tol * scale
    fixv = Fx @ t
    xt = np.empty((N + 1, Xt.shape[1]))
    for j in range(N + 1):
        xt[j] = Xt[j] @ t
    stamp = np.zeros(2, dtype=np.int64)
    t_start = _seconds(clock, clock_id, stamp) if time_limit > 0.0 else 0.0
    rows = np.empty(C.shape[0], dtype=np.int64)
    w = np.empty(n)
    active = np.empty(n + 1, dtype=np.int64)       # the active rows of the last QP
    node_active = np.empty(n + 1, dtype=np.int64)  # ... of the node being expanded
    modes = np.zeros(N, dtype=np.int64)
    seq = np.zeros(N, dtype=np.int64)
    best_seq = np.zeros(N, dtype=np.int64)
    best_w = np.zeros(n)
    best_value = np.inf
    cut = np.inf
    solved = {np.int64(-1)}
    nodes = 0
    n_qp = 0
    child_pruned = 0
    root_bound = np.nan

    # the incumbents' leaves first (cold QPs)
    for s in range(seeds.shape[0]):
        code = _code(seeds[s], N, nm)
        if code in solved:
            continue
        solved.add(code)
        st, value, _ = _node_qp(seeds[s], N, N, H2, J0, f, C, d, tol, bounds, fixv, ftol, scale, common, term,
                                relax, region, gap, rows, w, active, 0, active)
        n_qp += 1
        if st == -2:
            return FAILED, best_seq, best_w, best_value, np.array([nodes, n_qp, child_pruned, root_bound, np.inf])
        if st == 1 and value + offset < best_value:
            best_value = value + offset
            best_seq[:] = seeds[s]
            best_w[:] = w
            cut = best_value - prune_tol * max(1.0, abs(best_value))
    first_ub = best_value

    # the arena of prefixes: node id -> (prefix row, depth)
    cap = 64
    arena = np.zeros((cap, N), dtype=np.int64)
    depth = np.zeros(cap, dtype=np.int64)
    # each node's warm start: its parent's active rows
    guesses = np.zeros((cap, n + 1), dtype=np.int64)
    n_guesses = np.zeros(cap, dtype=np.int64)
    used = 1
    heap = [(-np.inf, 0, 0)]
    order = 0
    code_out = OPTIMAL
    bounds_buf = np.empty(nm)
    while len(heap) > 0:
        bound, _, node = heapq.heappop(heap)
        if bound >= cut:
            break
        if max_nodes > 0 and nodes >= max_nodes:
            code_out = USER_LIMIT
            break
        if time_limit > 0.0 and _seconds(clock, clock_id, stamp) - t_start > time_limit:
            code_out = USER_LIMIT
            break
        nodes += 1
        k = depth[node]
        prefix = arena[node]
        if k == N:
            code = _code(prefix, N, nm)
            if code in solved:
                continue
            solved.add(code)
            st, value, _ = _node_qp(prefix, N, N, H2, J0, f, C, d, tol, bounds, fixv, ftol, scale, common, term,
                                    relax, region, gap, rows, w, guesses[node], n_guesses[node], active)
            n_qp += 1
            if st == -2:
                code_out = FAILED
                break
            if st == 1 and value + offset < best_value:
                best_value = value + offset
                best_seq[:] = prefix
                best_w[:] = w
                cut = best_value - prune_tol * max(1.0, abs(best_value))
            continue
        st, value, n_act = _node_qp(prefix, k, N, H2, J0, f, C, d, tol, bounds, fixv, ftol, scale, common, term,
                                    relax, region, gap, rows, w, guesses[node], n_guesses[node], active)
        n_qp += 1
        if st == -2:
            code_out = FAILED
            break
        if st != 1:
            continue
        value += offset
        node_active[:n_act] = active[:n_act]
        if np.isnan(root_bound):
            root_bound = value
        if value >= cut:
            continue
        guess = nodes >= guess_after and best_value == np.inf
        realizable = _match(w, xt, Xw, k, N, allowed, A, B, c, reg_ptr, Ex, Eu, e, modes)
        guess_mode = modes[k]
        if realizable or guess:
            seq[:k] = prefix[:k]
            seq[k:] = modes[k:]
            code = _code(seq, N, nm)
            if code not in solved:
                solved.add(code)
                # the leaf's QP overwrites w: take the children's data first
                wk = w.copy()
                st, leaf_value, _ = _node_qp(seq, N, N, H2, J0, f, C, d, tol, bounds, fixv, ftol, scale, common,
                                             term, relax, region, gap, rows, w, node_active, n_act, active)
                n_qp += 1
                if st == -2:
                    code_out = FAILED
                    break
                if st == 1:
                    leaf_value += offset
                    if leaf_value < best_value:
                        best_value = leaf_value
                        best_seq[:] = seq
                        best_w[:] = w
                        cut = best_value - prune_tol * max(1.0, abs(best_value))
                    if realizable and leaf_value <= value + prune_tol * max(1.0, abs(value)):
                        continue  # the relaxed optimum is a true trajectory: the node is closed
                w[:] = wk  # the node's optimum again, for its children's bounds
        # the children's dual bounds (bnb._Lifted.child_bounds): best violated row of each mode
        for m in range(nm):
            bounds_buf[m] = np.inf
            if not allowed[k, m]:
                continue
            gain = 0.0
            feasible = True
            for b, sign2 in ((region[k, m], False), (gap[k, m], True)):
                if not _fix_ok(b, bounds, fixv, ftol, scale):
                    feasible = False
                    break
                for r in range(bounds[b, 0], bounds[b, 1]):
                    acc = -d[r]
                    for q in range(n):
                        acc += C[r, q] * w[q]
                    if sign2:
                        acc = abs(acc)
                    v = acc - tol[r]
                    if v > 0.0:
                        g = v * v * ginv[r]
                        if g > gain:
                            gain = g
            if feasible:
                bounds_buf[m] = value + gain
        # ties on the bound pop last-in first (depth first), the guessed mode first
        for rank in range(2):
            for m in range(nm):
                if not allowed[k, m] or (m == guess_mode) != (rank == 1):
                    continue
                cb = bounds_buf[m]
                if cb >= cut:
                    child_pruned += 1
                    continue
                if used == cap:
                    cap *= 2
                    grown = np.zeros((cap, N), dtype=np.int64)
                    grown[:used] = arena[:used]
                    arena = grown
                    grown_d = np.zeros(cap, dtype=np.int64)
                    grown_d[:used] = depth[:used]
                    depth = grown_d
                    grown_g = np.zeros((cap, n + 1), dtype=np.int64)
                    grown_g[:used] = guesses[:used]
                    guesses = grown_g
                    grown_n = np.zeros(cap, dtype=np.int64)
                    grown_n[:used] = n_guesses[:used]
                    n_guesses = grown_n
                    prefix = arena[node]
                arena[used, :k] = prefix[:k]
                arena[used, k] = m
                depth[used] = k + 1
                guesses[used, :n_act] = node_active[:n_act]
                n_guesses[used] = n_act
                order += 1
                heapq.heappush(heap, (cb, -order, used))
                used += 1
    if code_out == OPTIMAL and best_value == np.inf:
        code_out = NONE_FEASIBLE
    return code_out, best_seq, best_w, best_value, np.array([nodes, n_qp, child_pruned, root_bound, first_ub])
