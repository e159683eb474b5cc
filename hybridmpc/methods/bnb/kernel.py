"""Methods layer ('bnb'): the compiled best-first search (the method's one engine) and its compilation.

:func:`search` is the whole best-first search at one state in one compiled call: the tree
logic of :mod:`.tree`, its node QPs (the lifted QPs of (13) over the node's rows) solved by
the Goldfarb-Idnani method of :mod:`hybridmpc.backends.activeset` on the shared Hessian, factored once per
problem, each resumed from its parent's final state (:mod:`.nodes`). Status codes are those of
:mod:`hybridmpc.status`.

numba caches each function with the source file it is in, and a caller's cache holds the code
of the callees it compiled in; the cache of this directory is dropped when any source of it or
of :mod:`hybridmpc.backends` changed (:func:`hybridmpc._compile.purge_stale_cache`, on import).
"""

from __future__ import annotations

import ctypes
import functools
import heapq
import pathlib
import time

import numpy as np
from numba import njit, typeof, types as nbt

from ... import _compile
from ..._compile import announce, await_aside, compile_aside, purge_stale_cache, watch_compilation
from ...backends import activeset, gisteps
from ...status import INFEASIBLE, OPTIMAL, SOLVER_ERROR, USER_LIMIT
from . import nodes, rules
from .callees import CALLEE, callees, child_bounds_at, examples, match_at, node_qp_at, save_at
from .nodes import grow_slots, release, slot_arrays
from .progress import LIVE
from .readers import unpack_tables
from .rules import GUESS_AFTER, GUESS_SHARE  # (re-exported: the search's policy constants)
from .tables import StateData

__all__ = ["search", "HAS_CLOCK", "CLOCK_ID", "GUESS_AFTER", "GUESS_SHARE", "SLOT_BYTES", "compile_search", "cache_dir",
           "callee_addresses", "compile_callees", "COMPILE_SECONDS", "COMPILING"]

#: A node's QP is deferred once its dual value passes the next node's bound by this fraction of it
#: (``docs/bnb.md``, "Search"). Measured on the first 5 harness states at N = 10 (``BnBSolver``):
#: 0 deferred twice as often on ``humanoid_walls`` (62 against 31) and 9 times as often on
#: ``saturation`` (909 against 98) for the same Goldfarb-Idnani steps; 1 saved fewer steps
#: (365 against 352 on ``humanoid_walls``, 365 against 346 on the paper's problem at N = 20).
DEFER_MARGIN = 0.25
#: Memory the search may keep for the final states of node QPs (children resume from their
#: parent's; beyond it a child is solved cold from its parent's active set).
SLOT_BYTES = 1 << 25


def _has_clock() -> bool:
    """Whether the C library has ``clock_gettime`` (every POSIX system; not Windows)."""
    try:
        _ = ctypes.CDLL(None).clock_gettime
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
# the callees called through their addresses (:mod:`.callees`)
# ----------------------------------------------------------------------------------------------
@functools.cache
def callee_addresses() -> np.ndarray:
    """The addresses of the :class:`.nodes.Callees` (compiled, or loaded from numba's cache where
    a child process compiled them, :func:`compile_search`), the argument ``fns`` of :func:`search`
    (numba's own entry points, the ones its compiled callers call)."""
    await_aside(ASIDE_PART)
    _pin_callees(*examples())
    return np.array([_compile.entry_point(fn, fn_type) for fn, fn_type in callees()], dtype=np.int64)


# ----------------------------------------------------------------------------------------------
# the compiled search
# ----------------------------------------------------------------------------------------------
_cut = njit(cache=True, inline="always")(rules.cut)
_closes = njit(cache=True, inline="always")(rules.closes)


@njit(cache=True, inline="always")
def _seconds(clock_id, stamp):
    """``clock_gettime(clock_id)`` in seconds (``stamp``: an int64[2] timespec)."""
    _clock_gettime(clock_id, stamp.ctypes.data)
    return stamp[0] + 1e-9 * stamp[1]


@njit(cache=True, _nrt=False)
def _copy(src, dst, count):
    """``dst[:count] = src[:count]`` (a loop: numba's slice assignment compiles a shape check
    with a formatted error message at every use; a call, not inlined: an inlined function's
    array arguments are reference-counted copies)."""
    for i in range(count):
        dst[i] = src[i]


@njit(cache=True)
def _grown(a, used, rows):
    """``a`` (2-D) with ``rows`` rows, its first ``used`` copied, the others zero."""
    out = np.zeros((rows, a.shape[1]), dtype=a.dtype)
    for q in range(used):
        for i in range(a.shape[1]):
            out[q, i] = a[q, i]
    return out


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


@njit(cache=True, nogil=True)
def search(theta, seeds, limits, F, I, L, fns, live):
    """The best-first search at ``theta`` (see :func:`hybridmpc.methods.bnb.solve_bnb`).

    ``seeds`` (s, N) int64: incumbent sequences (0-based) solved first, and from row
    ``limits.excluded_from`` on leaves never solved nor returned; ``limits`` a
    :class:`.rules.SearchLimits`: ``max_nodes`` <= 0 means no node limit; ``time_limit`` seconds
    (<= 0: none), read from ``clock_gettime(clock_id)`` (:data:`CLOCK_ID`) at every node;
    ``guess_after``: from this many nodes on, while no incumbent is known, solve the leaf that
    best matches each relaxed optimum (an early feasible answer for a search that may be
    stopped) -- under a time limit alone only once :data:`GUESS_SHARE` of it has passed;
    ``(F, I, L)`` the problem's tables packed (:meth:`.tables.Tables.packed`; read as the
    :class:`.tables.SearchTables` of :func:`unpack_tables`). Every argument's type is the same for
    every problem, so one compilation serves them all; ``fns`` the addresses of its compiled
    callees (:func:`callee_addresses`); ``live`` (:func:`.progress.live_array`) the counters it
    writes at every node for a watching thread (it releases the GIL) and the stop request it reads
    (then it stops as a time limit stops it).

    Returns ``(code, best_sequence, best_w, best_value, stats)``: ``code`` OPTIMAL, USER_LIMIT,
    INFEASIBLE (no feasible sequence) or SOLVER_ERROR (:mod:`hybridmpc.status`); ``best_w`` the
    lifted minimizer of the best leaf (its first N nu entries are the inputs, stage by stage); ``stats`` =
    [nodes, n_qp, child_pruned, root_bound, first_ub, iterations, deferred, proven] (``iterations``: the
    Goldfarb-Idnani steps of all its QPs; ``deferred``: node QPs stopped at the next node's
    bound and pushed back; ``proven``: a lower bound on the value of every leaf, the least bound of
    the nodes left open when the search stopped, at most ``best_value`` -- with ``best_value``
    the proven gap of a search stopped by a limit).

    Every node QP runs over the rows of :func:`.tree.nested_blocks`, so a node's QP resumes from
    the final state of its parent's (:mod:`.nodes`: kept in a slot until its last child has
    resumed, within ``slot_bytes`` of memory, :data:`SLOT_BYTES` for the library's callers;
    past it, or with 0, a node is solved cold from its parent's active set).
    """
    max_nodes, time_limit, guess_after = limits.max_nodes, limits.time_limit, limits.guess_after
    prune_tol, clock_id, slot_bytes = limits.prune_tol, limits.clock_id, limits.slot_bytes
    T = unpack_tables(F, I, L)
    node_qp, match, child_bounds = node_qp_at(fns[CALLEE.node_qp]), match_at(fns[CALLEE.match]), child_bounds_at(
        fns[CALLEE.child_bounds])
    save = save_at(fns[CALLEE.save])
    N, nm, H, Kf, Yhat, Rt, Fx, Xt, allowed = T.N, T.nm, T.H, T.Kf, T.Yhat, T.Rt, T.Fx, T.Xt, T.allowed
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
    tol = T.tol * scale
    fixv = _matvec(Fx, t)
    xt = np.empty((N + 1, Xt.shape[1]))
    for j in range(N + 1):
        for i in range(xt.shape[1]):
            acc = 0.0
            for q in range(nt1):
                acc += Xt[j, i, q] * t[q]
            xt[j, i] = acc
    at = StateData(f, d, tol, fixv, scale, xt)
    stamp = np.zeros(2, dtype=np.int64)
    t_start = _seconds(clock_id, stamp) if time_limit > 0.0 else 0.0
    elapsed = 0.0
    M = Rt.shape[0]
    blk = np.empty(3 * N + 2, dtype=np.int64)  # (nested_blocks)
    rows = np.empty(M, dtype=np.int64)
    eqrow = np.zeros(M, dtype=np.bool_)
    ws = activeset.workspace(n, M)
    w = np.empty(n)
    wk = np.empty(n)
    active = np.empty(n + 1, dtype=np.int64)       # the active rows of the last QP
    work = (blk, rows, eqrow, w, active)
    node_active = np.empty(n + 1, dtype=np.int64)  # ... of the node being expanded
    modes = np.zeros(N, dtype=np.int64)
    x_buf, xn_buf = np.empty(xt.shape[1]), np.empty(xt.shape[1])  # match's work arrays
    seq = np.zeros(N, dtype=np.int64)
    best_seq = np.zeros(N, dtype=np.int64)
    best_w = np.zeros(n)
    best_value = np.inf
    cut = np.inf
    solved = {np.int64(-1)}
    nodes = 0
    n_qp = 0
    n_iter = 0
    child_pruned = 0
    deferred = 0
    root_bound = np.nan
    # the final states of expanded nodes' QPs, for their children to resume from (within slot_bytes)
    slot_cap = 16
    max_slots = slot_bytes // (8 * (2 * n * n + 4 * n + 6))
    slots = slot_arrays(slot_cap, n)
    sinfo = slots[5]  # per slot: iq, nea, rows, children that will resume from it
    free = np.empty(slot_cap, dtype=np.int64)
    n_free = 0
    n_slots = 0

    # leaves excluded by the caller (their re-solved QP infeasible) count as solved
    excluded_from = limits.excluded_from
    for s in range(min(excluded_from, seeds.shape[0]), seeds.shape[0]):
        solved.add(_code(seeds[s], N, nm))
    # the incumbents' leaves first (cold QPs: measured faster than resuming them from the root)
    for s in range(min(excluded_from, seeds.shape[0])):
        code = _code(seeds[s], N, nm)
        if code in solved:
            continue
        solved.add(code)
        st, value, _, _, _, _, it = node_qp(seeds[s], N, -1, T, at, work, active, 0, ws, slots, cut - offset, fns)
        n_qp += 1
        n_iter += it
        if st == SOLVER_ERROR:
            return SOLVER_ERROR, best_seq, best_w, best_value, np.array([nodes, n_qp, child_pruned, root_bound,
                                                                         np.inf, n_iter, 0.0, -np.inf])
        if st == OPTIMAL and value + offset < best_value:
            best_value = value + offset
            _copy(seeds[s], best_seq, N)
            _copy(w, best_w, n)
            cut = _cut(best_value, prune_tol)
    first_ub = best_value

    # the arena of nodes: row = [prefix (N), depth, the slot its QP resumes from, the number of
    # guesses], and its warm start when no slot is kept for it: its parent's active rows (two
    # tables grown before a node's children are pushed: a table reassigned in the loop over the
    # children costs numba a reference count per child and table)
    cap = 64
    tab = np.zeros((cap, N + 3), dtype=np.int64)
    tab[0, N + 1] = -1
    guesses = np.zeros((cap, n + 1), dtype=np.int64)
    used = 1
    heap = [(-np.inf, 0, 0)]
    order = 0
    code_out = OPTIMAL
    bounds_buf = np.empty(nm)
    lowest = np.inf  # the bound of the first node left open (the heap's least): a bound on every leaf left
    while len(heap) > 0:
        bound, _, node = heapq.heappop(heap)
        lowest = bound
        if bound >= cut:
            break
        if max_nodes > 0 and nodes >= max_nodes:
            code_out = USER_LIMIT
            break
        if time_limit > 0.0:
            elapsed = _seconds(clock_id, stamp) - t_start
            if elapsed > time_limit:
                code_out = USER_LIMIT
                break
        live[LIVE.nodes], live[LIVE.incumbent], live[LIVE.bound] = nodes, best_value, bound
        if live[LIVE.stop] != 0.0:
            code_out = USER_LIMIT
            break
        lowest = np.inf  # (the node is taken: its children, or its leaf, carry the bound on)
        prefix = tab[node]  # (the prefix is its first k entries)
        k, ps, n_guess = prefix[N], prefix[N + 1], prefix[N + 2]
        new = n_guess >= 0  # (a deferred node, n_guess -1, was counted when first popped)
        if new:
            nodes += 1
        else:
            n_guess = 0
        if k == N:
            code = _code(prefix, N, nm)
            if code in solved:
                n_free = release(sinfo, ps, free, n_free)
                continue
            solved.add(code)
        # an inner node's QP stops once its dual value passes the next node's bound (then it is
        # deferred: pushed back with that value, its state kept in a slot), a leaf's at the cut
        qcap = cut
        if new and k < N and len(heap) > 0 and (n_free > 0 or n_slots < max_slots):
            qcap = min(cut, heap[0][0] + DEFER_MARGIN * abs(heap[0][0]))
        st, value, n_act, cnt, iq, nea, it = node_qp(prefix, k, ps, T, at, work, guesses[node], n_guess, ws, slots,
                                                     qcap - offset, fns)
        n_qp += new
        n_iter += it
        n_free = release(sinfo, ps, free, n_free)
        if st == SOLVER_ERROR:
            code_out = SOLVER_ERROR
            break
        if k == N:
            if st == OPTIMAL and value + offset < best_value:
                best_value = value + offset
                _copy(prefix, best_seq, N)
                _copy(w, best_w, n)
                cut = _cut(best_value, prune_tol)
            continue
        if st == USER_LIMIT and qcap == cut:
            continue  # its bound reached the incumbent's
        if st != OPTIMAL and st != USER_LIMIT:
            continue
        value += offset
        if value >= cut:
            continue
        if st == OPTIMAL:
            _copy(active, node_active, n_act)
            if np.isnan(root_bound):
                root_bound = value
        # keep the node's final state for its children (and its matched leaf), or for itself
        ms = -1
        if n_free > 0:
            n_free -= 1
            ms = free[n_free]
        elif n_slots < max_slots:
            if n_slots == slot_cap:
                slots = grow_slots(slots, slot_cap, n)
                sinfo = slots[5]
                grown_f = np.empty(2 * slot_cap, dtype=np.int64)
                _copy(free, grown_f, n_free)
                free = grown_f
                slot_cap *= 2
            ms = n_slots
            n_slots += 1
        if ms >= 0:
            save(slots, ms, ws, w, iq, nea, cnt, value - offset)
        if st == USER_LIMIT:  # deferred (a slot was free: qcap < cut)
            if used + 1 > cap:
                cap *= 2
                tab = _grown(tab, used, cap)
                guesses = _grown(guesses, used, cap)
                prefix = tab[node]
            for q in range(N + 1):
                tab[used, q] = prefix[q]
            tab[used, N + 1] = ms
            tab[used, N + 2] = -1
            sinfo[ms, 3] = 1
            order += 1
            heapq.heappush(heap, (value, -order, used))
            used += 1
            deferred += 1
            continue
        guess = nodes >= guess_after and best_value == np.inf and (time_limit <= 0.0 or max_nodes > 0
                                                                   or elapsed >= GUESS_SHARE * time_limit)
        realizable = match(w, k, at, T, modes, x_buf, xn_buf)
        guess_mode = modes[k]
        if realizable or guess:
            for j in range(N):
                seq[j] = prefix[j] if j < k else modes[j]
            code = _code(seq, N, nm)
            if code not in solved:
                solved.add(code)
                # the leaf's QP overwrites w: keep the node's for its children's bounds
                _copy(w, wk, n)
                st, leaf_value, _, _, _, _, it = node_qp(seq, N, ms, T, at, work, node_active, n_act, ws, slots,
                                                         cut - offset, fns)
                n_qp += 1
                n_iter += it
                if st == SOLVER_ERROR:
                    code_out = SOLVER_ERROR
                    break
                if st == OPTIMAL:
                    leaf_value += offset
                    if leaf_value < best_value:
                        best_value = leaf_value
                        _copy(seq, best_seq, N)
                        _copy(w, best_w, n)
                        cut = _cut(best_value, prune_tol)
                    if realizable and _closes(leaf_value, value, prune_tol):
                        if ms >= 0:
                            free[n_free] = ms
                            n_free += 1
                        continue  # the relaxed optimum is a true trajectory: the node is closed
                _copy(wk, w, n)  # the node's optimum again, for its children's bounds
        child_bounds(k, value, w, at, T, bounds_buf)
        if used + nm > cap:  # room for the children
            cap *= 2
            tab = _grown(tab, used, cap)
            guesses = _grown(guesses, used, cap)
            prefix = tab[node]
        # ties on the bound pop last-in first (depth first), the guessed mode first
        for rank in range(2):
            for m in range(nm):
                if not allowed[k, m] or (m == guess_mode) != (rank == 1):
                    continue
                cb = bounds_buf[m]
                if cb >= cut:
                    child_pruned += 1
                    continue
                for q in range(k):  # (loops: a row view is a reference-counted array)
                    tab[used, q] = prefix[q]
                tab[used, k] = m
                tab[used, N] = k + 1
                tab[used, N + 1] = ms
                tab[used, N + 2] = n_act
                if ms >= 0:
                    sinfo[ms, 3] += 1
                for q in range(n_act):
                    guesses[used, q] = node_active[q]
                order += 1
                heapq.heappush(heap, (cb, -order, used))
                used += 1
        if ms >= 0 and sinfo[ms, 3] == 0:  # no child resumes from it
            free[n_free] = ms
            n_free += 1
    if code_out == OPTIMAL and best_value == np.inf:
        code_out = INFEASIBLE
    return code_out, best_seq, best_w, best_value, np.array([nodes, n_qp, child_pruned, root_bound, first_ub,
                                                             n_iter, deferred, min(lowest, best_value)])


# ----------------------------------------------------------------------------------------------
# compilation
# ----------------------------------------------------------------------------------------------
#: The compiled search itself (tests replace the module attribute ``search`` with wrappers).
_SEARCH = search
#: Seconds the first compiled solve takes from an empty cache on the 2-core development machines,
#: idle (:func:`compile_search`: the search here, its callees in a child process, which then goes
#: on to the control step), fastest and slowest machine (:data:`hybridmpc._compile.Seconds`), quoted
#: by the first-compilation notice (:func:`hybridmpc._compile.announce`): the first
#: ``examples.seron2005(5).solve(SERON2005_X0, SERON2005_U_PREV, method='bnb')`` plus the first
#: ``BnBController`` call (the full path while the child compiles the step), 10 runs with a fresh
#: ``NUMBA_CACHE_DIR`` each: 9.7-13.1 s of wall time, median 11.4 s (2026-12-24, a machine whose
#: test suite ran in 1 min 41 s), and 15.3-23.3 s, median 19.0 s (a session earlier the same day,
#: another machine: 3 min 40 s for the suite); issue 26: 44-48 s before the node QP was called
#: through its address; ``docs/bnb.md``, "Two cores for the first use".
COMPILE_SECONDS = (10, 23)
#: The part the notice names.
COMPILING = "the branch and bound's search and, in the background, its control step"


def _pin(fn, *example) -> None:
    """Compile (or load) ``fn`` for the types of the ``example`` arguments only (``typeof`` of
    each: a Python int is an int64, never a literal); later calls with other (e.g. literal)
    argument types are converted to it instead of compiling another specialization."""
    _pin_types(fn, tuple(typeof(a) for a in example))


def _pin_types(fn, types: tuple) -> None:
    """Compile (or load) ``fn`` for the argument ``types`` only (as :func:`_pin`)."""
    fn.disable_compile(False)  # (another problem's tables may have other types)
    fn.compile(types)
    fn.disable_compile()


def cache_dir() -> str:
    """Where numba caches the compiled search (``NUMBA_CACHE_DIR`` when set)."""
    try:
        return str(_SEARCH._cache._cache_path)
    except AttributeError:  # pragma: no cover - another numba's internals
        import os

        return os.environ.get("NUMBA_CACHE_DIR") or "numba's cache"


#: The child process that compiles the search's callees called through their addresses (the
#: node QP and the QP solver under it, the tree helpers: :func:`compile_callees`) while this one
#: compiles the search (:func:`hybridmpc._compile.compile_aside`), and its statement.
ASIDE_PART = "bnb search callees"
CALLEES_COMPILATION = "from hybridmpc.methods.bnb import kernel; kernel.compile_callees()"


def compile_search(tables=None, on_compile=None, also: tuple[str, str] | None = None) -> None:
    """Compile :func:`search` and the callees it calls (or load them from numba's on-disk cache)
    for the types of their arguments, the same for every problem; then call ``tables`` (a
    function, optional: e.g. the problem's tables, whose factorization compiles too) under the
    same notice.

    ``on_compile()`` is called once, before anything is actually compiled (default: the notice
    of :func:`hybridmpc._compile.announce`, once per process, quoting :data:`COMPILE_SECONDS`).

    The work goes to both cores: numba compiles in one thread per process, and the search calls
    its heavy callees through their addresses (:class:`.nodes.Callees`, :func:`callee_addresses`),
    so a child process compiles them (:data:`CALLEES_COMPILATION`) while this one compiles the
    search, then the part ``also`` if given (``(name, statement)``: 'bnb' passes its control
    step's compilation) (:func:`hybridmpc._compile.compile_aside`). A call through an address also
    keeps the callee's code out of the caller's: numba compiles a directly called function into
    its caller again, at every level of a call chain (:func:`hybridmpc._compile.function_at`).

    Calling a callee cold would compile its own callees several times: numba types a call as
    soon as the argument types are known, and an argument first seen as a literal (``0``, ``-1``)
    compiles a specialization of its own before the loop-carried ``int64`` one (measured: 29
    functions compiled, 35-40 s on 2 shared cores). So each callee is compiled first, for the
    one signature the search uses, with further compilation disabled (:func:`_pin`). The pinned
    callees are private to the search (the active-set helpers take only the solver's own work
    arrays), so no other caller is restricted.
    """
    def first_compilation():
        compile_aside(((ASIDE_PART, CALLEES_COMPILATION),) + ((also,) if also else ()))
        if on_compile is None:
            announce(COMPILING, COMPILE_SECONDS, cache_dir, "hybridmpc.methods.bnb")
        else:
            on_compile()

    with watch_compilation(first_compilation):
        _compile_search()
        if tables is not None:
            tables()


def _compile_search() -> None:
    sig = search_signature()
    if sig not in _SEARCH.overloads:
        _pin_search_helpers(*examples())
        _SEARCH.compile(sig)
    callee_addresses()


def search_signature() -> tuple:
    """The numba types of :func:`search`'s arguments (every problem's)."""
    example = (np.zeros(1), np.zeros((0, 1), dtype=np.int64), rules.limits(None, None, CLOCK_ID, SLOT_BYTES),
               np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros((1, 5), dtype=np.int64),
               np.zeros(1, dtype=np.int64), np.zeros(1))
    return tuple(typeof(a) for a in example)


def compile_callees() -> None:
    """Compile the tables' factorization and row compression (:meth:`.tables.Tables.J0`, ``Cs``:
    this process needs them only after the search) and the :class:`.nodes.Callees`
    (:data:`CALLEES_COMPILATION`: run in a child process)."""
    matrix = (typeof(np.zeros((1, 1))),)
    activeset.factor.compile(matrix)
    activeset.sparse_rows.compile(matrix)
    _pin_callees(*examples())


def _pin_callees(T, ws, qp, at, slots) -> None:
    """Pin the :class:`.nodes.Callees`: the QP solver's functions bottom up, each for the arguments
    it is passed, given as arrays of the kinds the search allocates (a literal 0 or -1 for an int
    argument compiled a specialization of its own at each call site: 115 functions, 27-32 s,
    before these pins), then the node QP and the tree helpers for their types
    (:data:`.callees.NODE_QP_TYPE`, ...)."""
    I1, B1 = np.zeros(2, dtype=np.int64), np.zeros(1, dtype=np.bool_)
    w, rows = np.zeros(1), np.zeros(1, dtype=np.int64)
    _pin(gisteps._project, ws.JT, T.Cs, 0, 1.0, 0, ws.R, ws.dv, ws.z, ws.r)
    _pin(gisteps._add_constraint, ws.JT, ws.R, ws.dv, 0)
    _pin(gisteps._drop_constraint, ws.JT, ws.R, ws.act, ws.u, 0, 0)
    _pin(gisteps._full_step, ws.JT, ws.R, ws.dv, ws.z, ws.r, ws.u, w, ws.act, 1.0, 0, 0)
    _pin(gisteps._add_row, qp, B1, w, ws, 0, 0, 0, 0, 1.0, 0, 0)
    _pin(gisteps._main_loop, qp, rows, 0, B1, w, ws, 0, 0, 0, 0, 1.0, 1.0)
    _pin(activeset._norms, T.Cs, rows, 0, 0, ws.norm, qp.d, qp.tol, B1)
    _pin(activeset._finish, T.H, w, rows, w, ws.act, I1, 0, 0, 0, 0)
    _pin(activeset._loop_and_finish, qp, rows, 0, B1, w, I1, ws, 0, 0, 0, 1.0, 1.0)
    for fn, fn_type in callees():
        _pin_types(fn, fn_type.signature.args)


def _pin_search_helpers(T, ws, qp, at, slots) -> None:
    """Pin the search's directly called helpers (the slots of node QPs, the growing tables) for
    the types the search passes."""
    I1 = np.zeros(1, dtype=np.int64)
    _pin(nodes.slot_arrays, 0, 0)
    _pin(nodes.grow_slots, slots, 0, 0)
    _pin(nodes.release, slots[5], 0, I1, 0)
    _pin(_grown, np.zeros((1, 1), dtype=np.int64), 0, 0)


# numba does not see a change in another file that this directory's compiled functions call
purge_stale_cache(_SEARCH, __file__, also=(pathlib.Path(activeset.__file__).parent,))
