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
#: Memory the search may keep for the final states of node QPs (children resume from their
#: parent's; beyond it a child is solved cold from its parent's active set).
SLOT_BYTES = 1 << 25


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
def nested_blocks(prefix, k, N, common, term, relax, region, gap, out):
    """The row blocks of the node ``prefix[:k]`` in the compiled search's order, written to ``out``
    (at least ``N + 2 k + 2`` entries); returns their number.

    ``term``, ``common``, ``relax[j]`` for every stage, then ``gap[j, prefix[j]]`` and
    ``region[j, prefix[j]]`` for ``j < k``: the rows of a node are its parent's and those of its
    new exact stage, so its QP resumes from its parent's optimum (:func:`.activeset.resume`).
    The relaxation rows of exact stages are implied by their stage's rows (the relaxation holds
    every mode), so the optimum is that of the rows of :func:`node_blocks`.
    """
    out[0] = term
    out[1] = common
    cnt = 2
    for j in range(N):
        out[cnt] = relax[j]
        cnt += 1
    for j in range(k):
        out[cnt] = gap[j, prefix[j]]
        out[cnt + 1] = region[j, prefix[j]]
        cnt += 2
    return cnt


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
def _node_qp(prefix, k, slot, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale, common, term, relax, region, gap,
             blk, rows, eqrow, w, guess, n_guess, active, ws, slots):
    """Solve the QP of the node ``prefix[:k]`` (a leaf when ``k == N``) over the rows of
    :func:`nested_blocks`: ``(status, value, n_active, n_rows, iq, nea)``.

    ``slot >= 0``: resume from the final state of an ancestor's QP kept in ``slots`` (its rows
    are the first of this node's; :func:`.activeset.resume`); else a cold solve from the
    unconstrained minimiser, ``guess[:n_guess]`` (global row ids, e.g. the parent's active set)
    taken as active first. The active inequalities of the optimum are written to ``active``;
    ``iq``, ``nea`` describe the final state left in ``ws`` (:func:`_save`).
    """
    JT, R, dv, z, r, a, u, act, act_flag, norm = ws
    nb = nested_blocks(prefix, k, N, common, term, relax, region, gap, blk)
    if not blocks_ok(blk, nb, blocks, fixv, ftol, scale):
        return INFEASIBLE, np.inf, 0, 0, 0, 0
    cnt = 0
    for i in range(nb):
        b = blk[i]
        for r_ in range(blocks[b, 0], blocks[b, 1]):
            rows[cnt] = r_
            eqrow[cnt] = blocks[b, 4] == 1
            cnt += 1
    if slot < 0:
        st, value, _, n_act, iq, nea = activeset._solve_in(H, J0, f, C, d, tol, rows, cnt, eqrow, w, guess, n_guess,
                                                           active, JT, R, dv, z, r, a, u, act, act_flag, norm)
        return st, value, n_act, cnt, iq, nea
    sJT, sR, sw, su, sact, sinfo = slots
    iq, nea, k_old = sinfo[slot, 0], sinfo[slot, 1], sinfo[slot, 2]
    n = w.shape[0]
    for i in range(n):
        w[i] = sw[slot, i]
        for j in range(n):
            JT[i, j] = sJT[slot, i, j]
    for i in range(iq):
        u[i] = su[slot, i]
        act[i] = sact[slot, i]
        for j in range(iq):
            R[i, j] = sR[slot, i, j]
    for i in range(iq, n + 1):
        u[i] = 0.0
        act[i] = -1
    st, value, _, n_act, iq, nea = activeset.resume(H, f, C, d, tol, rows, k_old, cnt, eqrow, w, active, JT, R, dv,
                                                    z, r, a, u, act, act_flag, norm, iq, nea)
    return st, value, n_act, cnt, iq, nea


@njit(cache=True)
def _save(slots, slot, ws, w, iq, nea, cnt):
    """Keep the final state of the last QP (``ws``, ``w``) in ``slots[slot]``."""
    JT, R, dv, z, r, a, u, act, act_flag, norm = ws
    sJT, sR, sw, su, sact, sinfo = slots
    n = w.shape[0]
    for i in range(n):
        sw[slot, i] = w[i]
        for j in range(n):
            sJT[slot, i, j] = JT[i, j]
    for i in range(iq):
        su[slot, i] = u[i]
        sact[slot, i] = act[i]
        for j in range(iq):
            sR[slot, i, j] = R[i, j]
    sinfo[slot, 0] = iq
    sinfo[slot, 1] = nea
    sinfo[slot, 2] = cnt
    sinfo[slot, 3] = 0  # children that will resume from it


@njit(cache=True)
def _slot_arrays(cap, n):
    """``cap`` slots for the final states of node QPs with ``n`` variables."""
    return (np.empty((cap, n, n)), np.empty((cap, n, n)), np.empty((cap, n)), np.empty((cap, n + 1)),
            np.empty((cap, n + 1), dtype=np.int64), np.zeros((cap, 4), dtype=np.int64))


@njit(cache=True)
def _grow_slots(slots, cap, n):
    """The slots with twice the capacity, the first ``cap`` copied."""
    new = _slot_arrays(2 * cap, n)
    sJT, sR, sw, su, sact, sinfo = slots
    nJT, nR, nw, nu_, nact, ninfo = new
    for q in range(cap):
        for i in range(n):
            nw[q, i] = sw[q, i]
            for j in range(n):
                nJT[q, i, j] = sJT[q, i, j]
                nR[q, i, j] = sR[q, i, j]
        for i in range(n + 1):
            nu_[q, i] = su[q, i]
            nact[q, i] = sact[q, i]
        for i in range(4):
            ninfo[q, i] = sinfo[q, i]
    return new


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
def _matvec(A, x):
    """``A @ x`` by a loop."""
    out = np.empty(A.shape[0])
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        out[i] = acc
    return out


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

    Every node QP runs over the rows of :func:`nested_blocks`, so a node's QP resumes from the
    final state of its parent's (kept in a slot until its last child has resumed, within
    :data:`SLOT_BYTES`; past it a node is solved cold from its parent's active set).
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
    # the data at this theta (loops: numba's matrix products call BLAS, about 0.2 us each)
    f = _matvec(Kf, t)
    yt = _matvec(Yhat, t)
    offset = 0.0
    for i in range(nt1):
        offset += t[i] * yt[i]
    d = _matvec(Rt, t)
    tol = tol * scale
    fixv = _matvec(Fx, t)
    xt = np.empty((N + 1, Xt.shape[1]))
    for j in range(N + 1):
        for i in range(xt.shape[1]):
            acc = 0.0
            for q in range(nt1):
                acc += Xt[j, i, q] * t[q]
            xt[j, i] = acc
    stamp = np.zeros(2, dtype=np.int64)
    t_start = _seconds(clock_id, stamp) if time_limit > 0.0 else 0.0
    M = C.shape[0]
    blk = np.empty(N + 2 * N + 2, dtype=np.int64)
    rows = np.empty(M, dtype=np.int64)
    eqrow = np.zeros(M, dtype=np.bool_)
    JT, R, dv, z, r, a, u, act, act_flag, _, norm = activeset.workspace(n, M)
    ws = (JT, R, dv, z, r, a, u, act, act_flag, norm)
    w = np.empty(n)
    wk = np.empty(n)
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
    # the final states of expanded nodes' QPs, for their children to resume from (within SLOT_BYTES)
    slot_cap = 16
    max_slots = max(1, SLOT_BYTES // (8 * (2 * n * n + 4 * n + 6)))
    slots = _slot_arrays(slot_cap, n)
    free = np.empty(slot_cap, dtype=np.int64)
    n_free = 0
    n_slots = 0

    # the incumbents' leaves first (cold QPs: measured as fast as resuming them from the root)
    for s in range(seeds.shape[0]):
        code = _code(seeds[s], N, nm)
        if code in solved:
            continue
        solved.add(code)
        st, value, _, _, _, _ = _node_qp(seeds[s], N, -1, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale, common,
                                         term, relax, region, gap, blk, rows, eqrow, w, active, 0, active, ws, slots)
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

    # the arena of prefixes: node id -> (prefix row, depth, the slot its QP resumes from)
    cap = 64
    arena = np.zeros((cap, N), dtype=np.int64)
    depth = np.zeros(cap, dtype=np.int64)
    pslot = np.full(cap, -1, dtype=np.int64)
    # each node's warm start when no slot is kept for it: its parent's active rows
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
        ps = pslot[node]
        if k == N:
            code = _code(prefix, N, nm)
            if code in solved:
                n_free = _release(slots, ps, free, n_free)
                continue
            solved.add(code)
        st, value, n_act, cnt, iq, nea = _node_qp(prefix, k, ps, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale,
                                                  common, term, relax, region, gap, blk, rows, eqrow, w,
                                                  guesses[node], n_guesses[node], active, ws, slots)
        n_qp += 1
        n_free = _release(slots, ps, free, n_free)
        if st == SOLVER_ERROR:
            code_out = SOLVER_ERROR
            break
        if k == N:
            if st == OPTIMAL and value + offset < best_value:
                best_value = value + offset
                _copy(prefix, best_seq, N)
                _copy(w, best_w, n)
                cut = best_value - prune_tol * max(1.0, abs(best_value))
            continue
        if st != OPTIMAL:
            continue
        value += offset
        _copy(active, node_active, n_act)
        if np.isnan(root_bound):
            root_bound = value
        if value >= cut:
            continue
        # keep the node's final state for its children (and its matched leaf)
        ms = -1
        if n_free > 0:
            n_free -= 1
            ms = free[n_free]
        elif n_slots < max_slots:
            if n_slots == slot_cap:
                slots = _grow_slots(slots, slot_cap, n)
                grown_f = np.empty(2 * slot_cap, dtype=np.int64)
                _copy(free, grown_f, n_free)
                free = grown_f
                slot_cap *= 2
            ms = n_slots
            n_slots += 1
        if ms >= 0:
            _save(slots, ms, ws, w, iq, nea, cnt)
        guess = nodes >= guess_after and best_value == np.inf
        realizable = match(w, xt, Xw, k, N, allowed, A, B, c, reg_ptr, Ex, Eu, e, modes)
        guess_mode = modes[k]
        if realizable or guess:
            for j in range(N):
                seq[j] = prefix[j] if j < k else modes[j]
            code = _code(seq, N, nm)
            if code not in solved:
                solved.add(code)
                # the leaf's QP overwrites w: keep the node's for its children's bounds
                _copy(w, wk, n)
                st, leaf_value, _, _, _, _ = _node_qp(seq, N, ms, N, H, J0, f, C, d, tol, blocks, fixv, ftol, scale,
                                                      common, term, relax, region, gap, blk, rows, eqrow, w,
                                                      node_active, n_act, active, ws, slots)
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
                        if ms >= 0:
                            free[n_free] = ms
                            n_free += 1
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
                    grown_p = np.full(cap, -1, dtype=np.int64)
                    _copy(pslot, grown_p, used)
                    pslot = grown_p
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
                pslot[used] = ms
                if ms >= 0:
                    slots[5][ms, 3] += 1
                _copy(node_active, guesses[used], n_act)
                n_guesses[used] = n_act
                order += 1
                heapq.heappush(heap, (cb, -order, used))
                used += 1
        if ms >= 0 and slots[5][ms, 3] == 0:  # no child resumes from it
            free[n_free] = ms
            n_free += 1
    if code_out == OPTIMAL and best_value == np.inf:
        code_out = INFEASIBLE
    return code_out, best_seq, best_w, best_value, np.array([nodes, n_qp, child_pruned, root_bound, first_ub])


@njit(cache=True, inline="always")
def _release(slots, slot, free, n_free):
    """One child of ``slot`` has resumed from it; the slot is free once all have. Returns ``n_free``."""
    if slot >= 0:
        slots[5][slot, 3] -= 1
        if slots[5][slot, 3] == 0:
            free[n_free] = slot
            n_free += 1
    return n_free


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
    B1, I2, F3 = nbt.boolean[::1], nbt.int64[:, ::1], nbt.float64[:, :, ::1]
    ws = nbt.Tuple((F2, F2, F1, F1, F1, F1, F1, I1, B1, F1))
    slots = nbt.Tuple((F3, F3, F2, F2, I2, I2))
    _pin(_node_qp, (I1, i, i, i, T["H"], T["J0"], F1, T["C"], F1, F1, T["blocks"], F1, T["ftol"], f, T["common"],
                    T["term"], T["relax"], T["region"], T["gap"], I1, I1, B1, F1, I1, i, I1, ws, slots))
    _SEARCH.compile(sig)
