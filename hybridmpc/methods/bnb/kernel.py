"""Methods layer ('bnb'): the tree logic in numba, and the compiled best-first search (``engine='compiled'``).

The pieces of the branch and bound that both engines share are written here once, as numba
functions over the packed tables of :class:`.tables.Tables` (``docs/bnb.md``):

* :func:`node_blocks` -- which row blocks a node has: the equalities (4)-(5) of its exact
  stages and (12), the rate limit (10)-(11), the regions (6) of its exact stages, the
  relaxations of the others;
* :func:`blocks_ok` -- whether a node's rows without variables hold at the state;
* :func:`child_bounds` -- the children's dual bounds from a node's optimum (no QP);
* :func:`match` -- the realizability test: whether a relaxed optimum is a true trajectory of
  (4)-(6), and the modes that best explain it.

:func:`search` is the whole best-first search at one state in one compiled call, its node QPs
(the lifted QPs of (13) over the node's rows) solved by the Goldfarb–Idnani method of
:mod:`.activeset` on the shared Hessian, factored once per problem, each warm-started from its
parent's active set. The Python engine (:mod:`.search`) calls the four functions above and
solves its node QPs with DAQP. Status codes are those of :mod:`hybridmpc.status`.
"""

from __future__ import annotations

import ctypes
import heapq
import time

import numpy as np
from numba import njit, typeof
from numba import types as nbt
from .._compile import watch_compilation

from ...status import INFEASIBLE, OPTIMAL, SOLVER_ERROR, USER_LIMIT
from . import activeset
from .activeset import _solve

__all__ = ["search", "node_blocks", "blocks_ok", "child_bounds", "match", "HAS_CLOCK", "CLOCK_ID", "GUESS_AFTER",
           "compile_search", "cache_dir", "COMPILE_SECONDS"]

_REALIZE_TOL = 1e-7
#: Under a time limit, guessed leaves (an early feasible answer) start at this node.
GUESS_AFTER = 8


def _has_clock() -> bool:
    """Whether the C library has ``clock_gettime`` (every POSIX system; not Windows)."""
    try:
        ctypes.CDLL(None).clock_gettime
    except (AttributeError, OSError, TypeError):  # pragma: no cover - e.g. Windows
        return False
    return True


#: Whether the kernel's clock for ``time_limit`` exists here (else the compiled engine is unavailable).
HAS_CLOCK = _has_clock()
#: The clock the kernel reads (``CLOCK_MONOTONIC``), an argument of :func:`search`.
CLOCK_ID = getattr(time, "CLOCK_MONOTONIC", 1)
# ``clock_gettime`` of the C library, called by name from compiled code (about 50 ns; numba's
# object mode costs about 0.5 ms a call). An external function, not a ctypes pointer passed in:
# it keeps the kernel cacheable and a ctypes argument costs 1.5 us of dispatch per call.
_clock_gettime = nbt.ExternalFunction("clock_gettime", nbt.intc(nbt.intc, nbt.voidptr))


# ----------------------------------------------------------------------------------------------
# the tree logic of both engines
# ----------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def node_blocks(prefix, k, N, common, term, relax, region, gap, out):
    """The row blocks of the node ``prefix[:k]`` (a leaf when ``k == N``), written to ``out``
    (at least ``N + k + 2`` entries): equalities first. Returns ``(n_blocks, n_equality_blocks)``.

    Equalities: ``gap[j, prefix[j]]`` for the exact stages ``j < k`` and ``term``; inequalities:
    ``common``, ``region[j, prefix[j]]`` for ``j < k`` and ``relax[j]`` for ``j >= k``.
    """
    cnt = 0
    for j in range(k):
        out[cnt] = gap[j, prefix[j]]
        cnt += 1
    out[cnt] = term
    cnt += 1
    neq = cnt
    out[cnt] = common
    cnt += 1
    for j in range(k):
        out[cnt] = region[j, prefix[j]]
        cnt += 1
    for j in range(k, N):
        out[cnt] = relax[j]
        cnt += 1
    return cnt, neq


@njit(cache=True, inline="always")
def _fix_ok(b, blocks, fixv, ftol, scale):
    """Whether the rows without variables of block ``b`` hold at this theta (``fixv = Fx t``)."""
    for r in range(blocks[b, 2], blocks[b, 3]):
        tol = ftol[r] * scale
        if fixv[r] < -tol or (blocks[b, 4] == 1 and fixv[r] > tol):
            return False
    return True


@njit(cache=True, inline="always")
def blocks_ok(ids, n_blocks, blocks, fixv, ftol, scale):
    """Whether the rows without variables of the blocks ``ids[:n_blocks]`` hold at this theta."""
    for i in range(n_blocks):
        if not _fix_ok(ids[i], blocks, fixv, ftol, scale):
            return False
    return True


@njit(cache=True, inline="always")
def child_bounds(k, value, w, C, d, tol, fixv, ftol, scale, blocks, ginv, region, gap, allowed, out):
    """Lower bounds on the children of a node at depth ``k`` from the node's optimum ``w`` (value
    ``value``), written to ``out[m]`` for every mode ``m`` (inf where not allowed or infeasible).

    With the node's multipliers ``lambda*`` the Lagrangian equals ``value + 1/2 (w - w*)'H(w -
    w*)``. A child adds rows ``c'w <= d`` (its mode's region and dynamics at stage ``k``); the
    dual function at ``(lambda*, mu)`` for one row is ``value + mu (c'w* - d) - mu^2 c'H^-1 c /
    2``, largest at ``value + (c'w* - d)_+^2 / (2 c'H^-1 c)`` (``ginv``): a lower bound by weak
    duality. Each child takes its best row, the violation reduced by the row's round-off margin
    ``tol`` (already times the state's scale). A child whose rows without variables fail is
    infeasible. (Combining the rows with the exact small NNQP was measured: no gain on the
    backlash.)
    """
    n = w.shape[0]
    for m in range(out.shape[0]):
        out[m] = np.inf
        if not allowed[k, m]:
            continue
        gain = 0.0
        feasible = True
        for b, two_sided in ((region[k, m], False), (gap[k, m], True)):
            if not _fix_ok(b, blocks, fixv, ftol, scale):
                feasible = False
                break
            for r in range(blocks[b, 0], blocks[b, 1]):
                acc = -d[r]
                for q in range(n):
                    acc += C[r, q] * w[q]
                if two_sided:
                    acc = abs(acc)
                v = acc - tol[r]
                if v > 0.0:
                    g = v * v * ginv[r]
                    if g > gain:
                        gain = g
        if feasible:
            out[m] = value + gain


@njit(cache=True, inline="always")
def match(w, xt, Xw, k, N, allowed, A, B, c, reg_ptr, Ex, Eu, e, modes):
    """Whether the relaxed trajectory of ``w`` from stage ``k`` on is a true one; its modes.

    ``x_j = Xw[j] w + xt[j]``, ``u_j = w[j nu:(j + 1) nu]`` (``B`` is (nm, nx, nu), ``Eu`` (rows,
    nu); one input is the case nu = 1). Writes into ``modes[k:]`` the allowed mode of each stage
    whose region (6) holds ``(x_j, u_j)`` with the smallest dynamics error (the allowed mode with
    the smallest error if no region holds); the trajectory is realizable when each reproduces
    ``x_{j+1} = A_i x_j + B_i u_j + c_i`` up to 1e-7 relative.
    """
    nx = xt.shape[1]
    nm = A.shape[0]
    nu = B.shape[2]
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
        u0 = j * nu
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
                acc = c[m, i] - xn[i]
                for p in range(nu):
                    acc += B[m, i, p] * w[u0 + p]
                for q in range(nx):
                    acc += A[m, i, q] * x[q]
                if abs(acc) > err:
                    err = abs(acc)
            if err < err_any:
                best_any, err_any = m, err
            inside = True
            for r in range(reg_ptr[m], reg_ptr[m + 1]):
                acc = 0.0
                for p in range(nu):
                    acc += Eu[r, p] * w[u0 + p]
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
        for i in range(nx):
            x[i] = xn[i]
    return realizable


# ----------------------------------------------------------------------------------------------
# the compiled search
# ----------------------------------------------------------------------------------------------
@njit(cache=True)
def _node_qp(prefix, k, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale, common, term, relax, region, gap,
             blk, rows, w, guess, n_guess, active):
    """Solve the QP of the node ``prefix[:k]`` (a leaf when ``k == N``): ``(status, value, n_active)``.

    ``guess[:n_guess]``: rows (global ids) thought active, e.g. the parent's active set; the
    active inequalities of the optimum are written to ``active[:n_active]``.
    """
    nb, nqb = node_blocks(prefix, k, N, common, term, relax, region, gap, blk)
    if not blocks_ok(blk, nb, blocks, fixv, ftol, scale):
        return INFEASIBLE, np.inf, 0
    cnt = 0
    neq = np.int64(0)  # (not the literal 0: numba would compile _solve for it too)
    for i in range(nb):
        b = blk[i]
        for r in range(blocks[b, 0], blocks[b, 1]):
            rows[cnt] = r
            cnt += 1
        if i == nqb - 1:
            neq = cnt
    # activeset.solve_qp_warm is this call; calling _solve directly saves compiling the wrapper
    status, value, _, n_active = _solve(H, J0, f, C, d, tol, rows[:cnt], neq, w, guess, n_guess, active)
    return status, value, n_active


@njit(cache=True, inline="always")
def _seconds(clock_id, stamp):
    """``clock_gettime(clock_id)`` in seconds (``stamp``: an int64[2] timespec)."""
    _clock_gettime(clock_id, stamp.ctypes.data)
    return stamp[0] + 1e-9 * stamp[1]


@njit(cache=True, inline="always")
def _copy(src, dst, count):
    """``dst[:count] = src[:count]`` (a loop: numba's slice assignment compiles a shape check
    with a formatted error message at every use)."""
    for i in range(count):
        dst[i] = src[i]


@njit(cache=True, inline="always")
def _code(prefix, N, nm):
    """The leaf ``prefix[:N]`` as one integer (base ``nm``), for the set of solved leaves."""
    code = 0
    for j in range(N - 1, -1, -1):
        code = code * nm + prefix[j]
    return code


@njit(cache=True)
def search(theta, seeds, max_nodes, time_limit, guess_after, prune_tol, clock_id,
           N, nm, H, J0, Kf, Yhat, C, Rt, tol, Fx, ftol, blocks, ginv, common, term, relax, region, gap,
           Xw, Xt, allowed, A, B, c, reg_ptr, Ex, Eu, e):
    """The best-first search at ``theta`` (see :func:`hybridmpc.methods.bnb.solve_bnb`).

    ``seeds`` (s, N) int64: incumbent sequences (0-based) solved first; ``max_nodes`` <= 0
    means no node limit; ``time_limit`` seconds (<= 0: none), read from ``clock_gettime(clock_id)``
    (:data:`CLOCK_ID`) at every node; ``guess_after``: from this many nodes on, while no incumbent
    is known, solve the leaf that best matches each relaxed optimum (an early feasible answer
    for a search that may be stopped).

    Returns ``(code, best_sequence, best_w, best_value, stats)``: ``code`` OPTIMAL, USER_LIMIT,
    INFEASIBLE (no feasible sequence) or SOLVER_ERROR (:mod:`hybridmpc.status`); ``best_w`` the
    lifted minimizer of the best leaf (its first N nu entries are the inputs, stage by stage); ``stats`` =
    [nodes, n_qp, child_pruned, root_bound, first_ub].
    """
    n = H.shape[0]
    nt1 = theta.shape[0] + 1
    t = np.empty(nt1)
    for i in range(nt1 - 1):
        t[i] = theta[i]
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
        xj = Xt[j] @ t
        for i in range(xt.shape[1]):
            xt[j, i] = xj[i]
    stamp = np.zeros(2, dtype=np.int64)
    t_start = _seconds(clock_id, stamp) if time_limit > 0.0 else 0.0
    blk = np.empty(2 * N + 2, dtype=np.int64)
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
        st, value, _ = _node_qp(seeds[s], N, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale, common, term,
                                relax, region, gap, blk, rows, w, active, 0, active)
        n_qp += 1
        if st == SOLVER_ERROR:
            return SOLVER_ERROR, best_seq, best_w, best_value, np.array([nodes, n_qp, child_pruned, root_bound,
                                                                         np.inf])
        if st == OPTIMAL and value + offset < best_value:
            best_value = value + offset
            _copy(seeds[s], best_seq, N)
            _copy(w, best_w, n)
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
        if time_limit > 0.0 and _seconds(clock_id, stamp) - t_start > time_limit:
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
            st, value, _ = _node_qp(prefix, N, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale, common, term,
                                    relax, region, gap, blk, rows, w, guesses[node], n_guesses[node], active)
            n_qp += 1
            if st == SOLVER_ERROR:
                code_out = SOLVER_ERROR
                break
            if st == OPTIMAL and value + offset < best_value:
                best_value = value + offset
                _copy(prefix, best_seq, N)
                _copy(w, best_w, n)
                cut = best_value - prune_tol * max(1.0, abs(best_value))
            continue
        st, value, n_act = _node_qp(prefix, k, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale, common, term,
                                    relax, region, gap, blk, rows, w, guesses[node], n_guesses[node], active)
        n_qp += 1
        if st == SOLVER_ERROR:
            code_out = SOLVER_ERROR
            break
        if st != OPTIMAL:
            continue
        value += offset
        _copy(active, node_active, n_act)
        if np.isnan(root_bound):
            root_bound = value
        if value >= cut:
            continue
        guess = nodes >= guess_after and best_value == np.inf
        realizable = match(w, xt, Xw, k, N, allowed, A, B, c, reg_ptr, Ex, Eu, e, modes)
        guess_mode = modes[k]
        if realizable or guess:
            for j in range(N):
                seq[j] = prefix[j] if j < k else modes[j]
            code = _code(seq, N, nm)
            if code not in solved:
                solved.add(code)
                # the leaf's QP overwrites w: take the children's data first
                wk = w.copy()
                st, leaf_value, _ = _node_qp(seq, N, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale, common,
                                             term, relax, region, gap, blk, rows, w, node_active, n_act, active)
                n_qp += 1
                if st == SOLVER_ERROR:
                    code_out = SOLVER_ERROR
                    break
                if st == OPTIMAL:
                    leaf_value += offset
                    if leaf_value < best_value:
                        best_value = leaf_value
                        _copy(seq, best_seq, N)
                        _copy(w, best_w, n)
                        cut = best_value - prune_tol * max(1.0, abs(best_value))
                    if realizable and leaf_value <= value + prune_tol * max(1.0, abs(value)):
                        continue  # the relaxed optimum is a true trajectory: the node is closed
                _copy(wk, w, n)  # the node's optimum again, for its children's bounds
        child_bounds(k, value, w, C, d, tol, fixv, ftol, scale, blocks, ginv, region, gap, allowed, bounds_buf)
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
                    for q in range(used):
                        _copy(arena[q], grown[q], N)
                    arena = grown
                    grown_d = np.zeros(cap, dtype=np.int64)
                    _copy(depth, grown_d, used)
                    depth = grown_d
                    grown_g = np.zeros((cap, n + 1), dtype=np.int64)
                    for q in range(used):
                        _copy(guesses[q], grown_g[q], n + 1)
                    guesses = grown_g
                    grown_n = np.zeros(cap, dtype=np.int64)
                    _copy(n_guesses, grown_n, used)
                    n_guesses = grown_n
                    prefix = arena[node]
                _copy(prefix, arena[used], k)
                arena[used, k] = m
                depth[used] = k + 1
                _copy(node_active, guesses[used], n_act)
                n_guesses[used] = n_act
                order += 1
                heapq.heappush(heap, (cb, -order, used))
                used += 1
    if code_out == OPTIMAL and best_value == np.inf:
        code_out = INFEASIBLE
    return code_out, best_seq, best_w, best_value, np.array([nodes, n_qp, child_pruned, root_bound, first_ub])


# ----------------------------------------------------------------------------------------------
# compilation
# ----------------------------------------------------------------------------------------------
#: The compiled search itself (tests replace the module attribute ``search`` with wrappers).
_SEARCH = search
#: Seconds the compilation of :func:`search` from an empty cache takes on the development machine
#: (2 shared cores; see :func:`compile_search`), quoted by the first-compilation notice.
COMPILE_SECONDS = 15


def _pin(fn, sig) -> None:
    """Compile (or load) ``fn`` for ``sig`` only: later calls with other (e.g. literal) argument
    types are converted to it instead of compiling another specialization."""
    fn.disable_compile(False)  # (another problem's tables may have other types)
    fn.compile(sig)
    fn.disable_compile()


def cache_dir() -> str:
    """Where numba caches the compiled search (``NUMBA_CACHE_DIR`` when set)."""
    try:
        return str(_SEARCH._cache._cache_path)
    except AttributeError:  # pragma: no cover - another numba's internals
        import os

        return os.environ.get("NUMBA_CACHE_DIR") or "numba's cache"


def compile_search(args, on_compile=None) -> None:
    """Compile :func:`search` for the types of ``args`` (its arguments, or a function returning
    them, called once the compilation is watched: the tables' factorization is compiled too), or
    load it from numba's on-disk cache; ``on_compile()`` is called once, before anything is
    actually compiled.

    Calling :func:`search` cold would compile its callees several times: numba types a call as
    soon as the argument types are known, and an argument first seen as a literal (``0``, ``-1``)
    compiles a specialization of its own before the loop-carried ``int64`` one (measured: 29
    functions compiled, 35-40 s on 2 shared cores). Here the callees are compiled first, each
    for the one signature the search uses, with further compilation disabled, and the tree
    helpers are inlined into the search (``inline="always"``): 10 functions. The pinned
    callees are private to the search (the active-set helpers take only the solver's own work
    arrays), so no other caller is restricted.
    """
    with watch_compilation(on_compile or (lambda: None)):
        _compile_search(args() if callable(args) else args)


def _compile_search(args) -> None:
    sig = tuple(typeof(a) for a in args)
    if sig in _SEARCH.overloads:
        return
    T = dict(zip(("N", "nm", "H", "J0", "Kf", "Yhat", "C", "Rt", "tol", "Fx", "ftol", "blocks", "ginv", "common",
                  "term", "relax", "region", "gap"), sig[7:]))
    i, f = nbt.int64, nbt.float64
    I1, F1, F2 = nbt.int64[::1], nbt.float64[::1], nbt.float64[:, ::1]
    _pin(activeset._project, (F2, F1, i, F2, F1, F1, F1))
    _pin(activeset._add_constraint, (F2, F2, F1, i))
    _pin(activeset._drop_constraint, (F2, F2, I1, F1, i, i))
    _pin(_node_qp, (I1, i, i, T["H"], T["J0"], F1, T["C"], F1, F1, T["blocks"], F1, T["ftol"], f, T["common"],
                    T["term"], T["relax"], T["region"], T["gap"], I1, I1, F1, I1, i, I1))
    _SEARCH.compile(sig)
