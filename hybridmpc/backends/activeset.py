"""Backends layer: a numba-compiled dense dual active-set QP solver (Goldfarb-Idnani), the node QPs' solver of 'bnb'.

Solves

.. math::

    \\min_w \\tfrac12 w^\\top H w + f^\\top w \\quad \\text{s.t.} \\quad
    C_r w = d_r \\ (r \\in E), \\qquad C_r w \\le d_r \\ (r \\in I),

with ``H`` symmetric positive definite, by the dual method of D. Goldfarb and A. Idnani, "A
numerically stable dual method for solving strictly convex quadratic programs", *Mathematical
Programming* 27 (1983) 1-33 -- the algorithm of the ``quadprog`` package and of QuadProg++. It
starts at the unconstrained minimiser ``w = -H^{-1} f`` (which is dual feasible), adds the
equalities, then repeatedly adds the most violated inequality, dropping active inequalities whose
multiplier would turn negative, until the iterate is primal feasible (optimal) or a violated row
provably cannot be satisfied (infeasible).

The factorisation and its updates, and the steps of the method, are :mod:`.gisteps`.

Every function is a plain ``numba.njit`` function, so it can be called from other jitted code (a
branch and bound that solves thousands of tiny QPs sharing one Hessian: factor ``H`` once with
:func:`factor`, then call :func:`solve_qp` per QP). :func:`solve_qp_warm` starts from a guessed
active set (e.g. the parent node's) instead of the unconstrained minimiser and returns the final
active set; it reaches the same optimum.

For a caller that solves a chain of QPs, each with the rows of the one before and more (the
nodes of a branch and bound), :func:`solve_in` and :func:`resume` work on named bundles: a
:class:`QP` (the objective and a global row table, compressed by :func:`sparse_rows`), the
positions ``rows[:k]`` of the table that belong to this QP with ``eqrow`` marking its
equalities, and a :class:`Workspace` (:func:`workspace`) that holds the method's factors and
multipliers; :func:`resume` continues from the final state :func:`solve_in` (or itself) left
there. In method 'bnb' (:mod:`hybridmpc.methods.bnb.nodes`) every node QP is the lifted QP of
the cost (13) over the node's rows: the rate limit (10)-(11), the regions (6) and dynamics
(4)-(5) of its exact stages, the relaxations of the others and the terminal equality (12)
(``docs/bnb.md``).

Statuses are the codes of :mod:`hybridmpc.status`: ``OPTIMAL``, ``INFEASIBLE`` and
``SOLVER_ERROR`` (iteration limit or numerical failure).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, types as nbt

from .._compile import FASTMATH, function_at, function_type, purge_stale_cache
from ..status import INFEASIBLE, OPTIMAL, SOLVER_ERROR, USER_LIMIT
from .gisteps import DEP_TOL, R_TOL, _add_row, _drop_constraint, _full_step, _main_loop, _objective, _project, row_dot

__all__ = ["DEP_TOL", "QP", "Workspace", "factor", "solve_qp", "solve_qp_warm", "sparse_rows", "workspace",
           "solve_in", "resume", "SOLVE_IN_TYPE", "RESUME_TYPE", "solve_in_at", "resume_at"]

#: A QP over rows of a global table, as :func:`solve_in` and :func:`resume` take it: ``H`` the
#: (n, n) symmetric positive definite Hessian, ``J0`` its factor (:func:`factor`), ``f`` the (n,)
#: linear term, ``Cs`` the table's rows compressed (:func:`sparse_rows`), ``d`` and ``tol`` (M,)
#: their right-hand sides and absolute feasibility tolerances. Which rows belong to the QP is
#: passed beside it (``rows``, ``k``, ``eqrow``).
QP = namedtuple("QP", ["H", "J0", "f", "Cs", "d", "tol"])
#: The work arrays of the dual method for ``n`` variables and up to ``m`` rows (:func:`workspace`):
#: ``JT`` (n, n) the factor ``J'``, ``R`` (n, n) the triangle of the active normals, ``dv``, ``z``
#: (n,) and ``r`` (n + 1,) a step's ``J' a``, primal direction and multiplier change, ``u`` (n + 1,)
#: the multipliers of the active positions ``act`` (n + 1,), ``active`` (m,) whether each position
#: is active, ``norm`` (m,) the row norms per position. After a solve they hold its final state.
Workspace = namedtuple("Workspace", ["JT", "R", "dv", "z", "r", "u", "act", "active", "norm"])



@njit(cache=True, fastmath=FASTMATH)
def factor(H):
    """The initial factor ``J0 = L^{-T}`` of ``H = L L'`` (lower Cholesky).

    Parameters
    ----------
    H : (n, n) float64 array
        Symmetric positive definite.

    Returns
    -------
    J0 : (n, n) float64 array
        ``inv(L).T``, so that ``H^{-1} = J0 J0'``.
    """
    n = H.shape[0]
    L = np.linalg.cholesky(H)
    X = np.zeros((n, n))  # X = inv(L), lower triangular, by forward substitution on L X = I
    for j in range(n):
        X[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s += L[i, k] * X[k, j]
            X[i, j] = -s / L[i, i]
    return np.ascontiguousarray(X.T)


@njit(cache=True, fastmath=FASTMATH)
def solve_qp(H, J0, f, C, d, tol, rows, neq, w):
    """Solve ``min 0.5 w'Hw + f'w`` s.t. ``C[r] w = d[r]`` (``r`` in ``rows[:neq]``) and
    ``C[r] w <= d[r]`` (``r`` in ``rows[neq:]``) by the Goldfarb-Idnani dual method.

    Parameters
    ----------
    H : (n, n) float64 array
        Symmetric positive definite Hessian (shared by all calls).
    J0 : (n, n) float64 array
        ``inv(L).T`` with ``H = L L'``, from :func:`factor` (computed once per ``H``).
    f : (n,) float64 array
        Linear term.
    C : (M, n) float64 array
        Global row table; only the rows listed in ``rows`` belong to this QP.
    d : (M,) float64 array
        Right-hand sides of the table.
    tol : (M,) float64 array
        Absolute feasibility tolerance of each row.
    rows : (k,) int64 array
        Indices into ``C``/``d``/``tol``: the first ``neq`` are equalities, the rest ``<=`` rows.
    neq : int
        Number of equalities.
    w : (n,) float64 array
        Output, written in place: the minimiser (when the status is OPTIMAL).

    Returns
    -------
    status : int
        :data:`hybridmpc.status.OPTIMAL`, ``INFEASIBLE``, or ``SOLVER_ERROR`` (iteration limit
        or numerical failure).
    value : float
        ``0.5 w'Hw + f'w`` at the returned ``w`` (``inf`` unless optimal).
    iterations : int
        Number of constraint additions and drops.

    Notes
    -----
    An equality dependent on those already added is skipped when ``|C_r w - d_r| <= tol_r`` at
    that point and makes the QP infeasible otherwise. Rows with all-zero coefficients are
    checked directly (``d_r >= -tol_r``, ``|d_r| <= tol_r`` for equalities) and never enter the
    active set. The inequality added next is the one with the largest violation
    ``(C_r w - d_r) / |C_r|`` among those with ``C_r w - d_r > tol_r``.
    """
    st, v, it, _ = _solve(H, J0, f, C, d, tol, rows, neq, w, np.empty(0, dtype=np.int64), 0,
                          np.empty(0, dtype=np.int64))
    return st, v, it


@njit(cache=True, fastmath=FASTMATH)
def solve_qp_warm(H, J0, f, C, d, tol, rows, neq, w, guess, n_guess, active_out):
    """As :func:`solve_qp`, starting from a guessed active set.

    Parameters
    ----------
    H, J0, f, C, d, tol, rows, neq, w
        As for :func:`solve_qp`.
    guess : (G,) int64 array
        GLOBAL row ids (indices into ``C``/``d``/``tol``, like the entries of ``rows``) thought
        active at the optimum; only ``guess[:n_guess]`` are used. Ids that are not among the
        inequalities ``rows[neq:]`` of this QP, duplicates, zero rows and rows linearly
        dependent on those already taken are ignored.
    n_guess : int
        Number of entries of ``guess`` to use (0: the cold start of :func:`solve_qp`).
    active_out : (>= n,) int64 array
        Output: with status OPTIMAL, ``active_out[:n_active]`` are the GLOBAL row ids of the
        inequalities active at the optimum (a guess for the QPs of the children).

    Returns
    -------
    status, value, iterations
        As for :func:`solve_qp` (the same optimum, to round-off, whatever the guess).
    n_active : int
        Number of active inequalities written to ``active_out`` (0 unless optimal).

    Notes
    -----
    After the equalities, the guessed rows are added as if they were equalities (full steps of
    either sign). Then, while a guessed row has a negative multiplier (below ``-R_TOL`` times
    the largest), the most negative one is dropped and the iterate re-minimised over the
    remaining active set (``w -= J_2 J_2' g``, ``u = R^{-1} J_1' g`` with ``g = H w + f``). The
    result minimises the objective over its active set with non-negative inequality
    multipliers -- a valid start (S-pair) for the Goldfarb-Idnani main loop, which then runs
    as in the cold solve.
    """
    return _solve(H, J0, f, C, d, tol, rows, neq, w, guess, n_guess, active_out)


@njit(cache=True, fastmath=FASTMATH)
def sparse_rows(C):
    """The rows of the dense table ``C`` (M, n) compressed: ``(ptr, idx, val)``, the coefficients of
    row ``r`` being ``val[ptr[r]:ptr[r + 1]]`` in the columns ``idx[ptr[r]:ptr[r + 1]]`` (the
    solver's row format, :func:`.gisteps.row_dot`)."""
    M, n = C.shape
    ptr = np.zeros(M + 1, dtype=np.int64)
    for i in range(M):
        c = 0
        for j in range(n):
            if C[i, j] != 0.0:
                c += 1
        ptr[i + 1] = ptr[i] + c
    idx = np.empty(ptr[M], dtype=np.int64)
    val = np.empty(ptr[M])
    q = 0
    for i in range(M):
        for j in range(n):
            if C[i, j] != 0.0:
                idx[q] = j
                val[q] = C[i, j]
                q += 1
    return ptr, idx, val


@njit(cache=True, fastmath=FASTMATH)
def workspace(n, m):
    """The :class:`Workspace` of solves with ``n`` variables and up to ``m`` rows."""
    return Workspace(np.empty((n, n)), np.zeros((n, n)), np.empty(n), np.empty(n), np.empty(n + 1), np.zeros(n + 1),
                     np.full(n + 1, -1), np.zeros(m, dtype=np.bool_), np.empty(m))


@njit(cache=True, fastmath=FASTMATH)
def _solve(H, J0, f, C, d, tol, rows, neq, w, guess, n_guess, active_out):
    """The solver behind :func:`solve_qp` and :func:`solve_qp_warm` (see there);
    returns ``(status, value, iterations, n_active)``."""
    k = rows.shape[0]
    eqrow = np.zeros(k, dtype=np.bool_)
    for i in range(neq):
        eqrow[i] = True
    status, value, it, n_active, _, _ = solve_in(QP(H, J0, f, sparse_rows(C), d, tol), rows, k, eqrow, w, guess,
                                                 n_guess, active_out, workspace(H.shape[0], k), np.inf)
    return status, value, it, n_active


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _norms(Cs, rows, lo, hi, norm, d, tol, eqrow):
    """``norm[i] = |C[rows[i]]|`` for the positions ``lo <= i < hi``; False when a row without
    coefficients is violated (``d_r < -tol_r``, or ``|d_r| > tol_r`` for an equality)."""
    ptr, _, val = Cs
    for i in range(lo, hi):
        r_ = rows[i]
        s = 0.0
        for q in range(ptr[r_], ptr[r_ + 1]):
            s += val[q] * val[q]
        norm[i] = np.sqrt(s)
        if s == 0.0 and (d[r_] < -tol[r_] or (eqrow[i] and d[r_] > tol[r_])):
            return False
    return True


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def solve_in(qp, rows, k, eqrow, w, guess, n_guess, active_out, ws, cap):
    """The cold solve of the QP ``qp`` (:class:`QP`) over the positions ``rows[:k]`` of its table,
    equalities where ``eqrow[:k]``, in the caller's :class:`Workspace` ``ws``.

    ``w`` (n,) receives the minimiser, ``guess[:n_guess]`` are global row ids taken as active first
    (as for :func:`solve_qp_warm`), ``active_out`` receives the global ids of the active
    inequalities; the solve stops with USER_LIMIT once its dual value reaches ``cap`` (``inf``:
    never). Returns ``(status, value, iterations, n_active, iq, nea)`` -- ``iq`` active positions
    ``ws.act[:iq]`` (the first ``nea`` the equalities added first), which with ``ws.JT``,
    ``ws.R``, ``ws.u`` and ``w`` are the final state, a start for :func:`resume` on a QP with
    more rows.
    """
    H, J0, f, Cs, d, tol = qp.H, qp.J0, qp.f, qp.Cs, qp.d, qp.tol
    JT, R, dv, z, r, u, act, active, norm = ws.JT, ws.R, ws.dv, ws.z, ws.r, ws.u, ws.act, ws.active, ws.norm
    n = H.shape[0]
    inf = np.inf

    # row norms; rows without coefficients are decided here
    if not _norms(Cs, rows, 0, k, norm, d, tol, eqrow):
        return INFEASIBLE, inf, 0, 0, 0, 0

    for i in range(n):
        for j in range(n):
            JT[i, j] = J0[j, i]
            R[i, j] = 0.0
    for i in range(n + 1):
        u[i] = 0.0
        act[i] = -1
    for i in range(k):
        active[i] = False

    # unconstrained minimiser w = -J J' f
    for j in range(n):
        w[j] = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += JT[i, j] * f[j]
        if s != 0.0:
            for j in range(n):
                w[j] -= s * JT[i, j]

    iq = 0
    it = 0
    # ---- equalities: a = -C_r (the constraint a'w + d_r = 0), full steps of either sign
    for i in range(k):
        if not eqrow[i] or norm[i] == 0.0:
            continue
        r_ = rows[i]
        s = d[r_] - row_dot(Cs, r_, w)  # the normal a = -C_r
        free, tot = _project(JT, Cs, r_, -1.0, iq, R, dv, z, r)
        if iq >= n or free <= DEP_TOL * DEP_TOL * tot:
            # dependent on the equalities already added: a consistent one is redundant
            if abs(s) <= tol[r_]:
                continue
            return INFEASIBLE, inf, it, 0, iq, iq
        active[i] = True
        iq = _full_step(JT, R, dv, z, r, u, w, act, -s / free, iq, i)
        it += 1
    nea = iq  # active equalities occupy positions 0..nea-1 and are never dropped

    # ---- warm start: the guessed inequalities as equalities, then restore dual feasibility
    if n_guess > 0:
        for gi in range(n_guess):
            if iq >= n:
                break
            g = guess[gi]
            pos = -1
            for i in range(k):
                if rows[i] == g and not eqrow[i] and not active[i] and norm[i] != 0.0:
                    pos = i
                    break
            if pos < 0:
                continue
            s = d[g] - row_dot(Cs, g, w)
            free, tot = _project(JT, Cs, g, -1.0, iq, R, dv, z, r)
            if free <= DEP_TOL * DEP_TOL * tot:
                continue  # dependent on the active set: leave it to the main loop
            active[pos] = True
            iq = _full_step(JT, R, dv, z, r, u, w, act, -s / free, iq, pos)
            it += 1
        while iq > nea:
            umax = 0.0
            for j in range(iq):
                umax = max(umax, abs(u[j]))
            worst = -R_TOL * umax
            l = -1
            for j in range(nea, iq):
                if u[j] < worst:
                    worst = u[j]
                    l = j
            if l < 0:
                break
            # drop the most negative multiplier and re-minimise over the remaining active set
            active[act[l]] = False
            u[iq] = 0.0
            act[iq] = -1
            iq = _drop_constraint(JT, R, act, u, iq, l)
            it += 1
            for i in range(n):  # z = g = H w + f
                s = f[i]
                for j in range(n):
                    s += H[i, j] * w[j]
                z[i] = s
            for i in range(n):  # dv = J' g
                s = 0.0
                for j in range(n):
                    s += JT[i, j] * z[j]
                dv[i] = s
            for i in range(iq, n):  # w -= J_2 J_2' g
                s = dv[i]
                if s != 0.0:
                    for j in range(n):
                        w[j] -= s * JT[i, j]
            for i in range(iq - 1, -1, -1):  # u = R^{-1} J_1' g
                s = dv[i]
                for j in range(i + 1, iq):
                    s -= R[i, j] * u[j]
                u[i] = s / R[i, i]
        for j in range(nea, iq):
            u[j] = max(u[j], 0.0)

    value = _objective(H, f, w) if cap < inf else 0.0
    return _loop_and_finish(qp, rows, k, eqrow, w, active_out, ws, iq, nea, it, value, cap)


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def resume(qp, rows, k_old, k, eqrow, w, active_out, ws, iq, nea, value, cap):
    """Solve the QP of ``rows[:k]`` from the final state of the QP of ``rows[:k_old]`` (its
    ``ws.JT``, ``ws.R``, ``ws.u``, ``ws.act[:iq]``, ``w``, as :func:`solve_in` or this function
    leave them): a dual warm start. That state minimises the objective over its active set with non-negative
    inequality multipliers -- a valid start for the Goldfarb-Idnani method on any QP with more
    rows. The new equalities (``eqrow``) are made active first (steps of the main loop, which may
    drop active inequalities on the way; once active an equality is never dropped, its
    multiplier free), then the main loop runs over all rows, stopped at the value ``cap``
    (``value``: the objective at that state). Returns as :func:`solve_in`.

    In the branch and bound a child's rows are its parent's and those of its new exact stage
    (:func:`hybridmpc.methods.bnb.tree.nested_blocks`), so a child costs the few steps its stage needs instead of
    a solve from the unconstrained minimiser.
    """
    Cs, d, tol, act, active, norm = qp.Cs, qp.d, qp.tol, ws.act, ws.active, ws.norm
    inf = np.inf
    max_iter = _max_iter(w.shape[0], k)
    if not _norms(Cs, rows, k_old, k, norm, d, tol, eqrow):
        return INFEASIBLE, inf, 0, 0, iq, nea
    for i in range(k):
        active[i] = False
    for j in range(iq):
        active[act[j]] = True
    it = 0
    for i in range(k_old, k):
        if not eqrow[i] or norm[i] == 0.0:
            continue
        r_ = rows[i]
        v = row_dot(Cs, r_, w) - d[r_]
        status, iq, it, gain = _add_row(qp, eqrow, w, ws, iq, nea, i, r_, -1.0 if v < 0.0 else 1.0, it, max_iter)
        if status != OPTIMAL:
            return status, inf, it, 0, iq, nea
        value += gain
    return _loop_and_finish(qp, rows, k, eqrow, w, active_out, ws, iq, nea, it, value, cap)


@njit(cache=True, inline="always")
def _max_iter(n, k):
    """The iteration limit of a solve with ``n`` variables and ``k`` rows."""
    return 5 * (n + k) + 20


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _loop_and_finish(qp, rows, k, eqrow, w, active_out, ws, iq, nea, it, value, cap):
    """The main loop from the current state (objective ``value``), stopped at the value ``cap``
    (:func:`.gisteps._main_loop`; ``inf``: none), then :func:`_finish`. The carried value is
    checked by the objective itself before the stop is reported (a stop on round-off goes on); a
    stopped solve returns USER_LIMIT and the value it reached, a lower bound on the QP's."""
    max_iter = _max_iter(w.shape[0], k)
    while True:
        status, iq, it, value = _main_loop(qp, rows, k, eqrow, w, ws, iq, nea, it, max_iter, value, cap)
        if status != USER_LIMIT:
            break
        value = _objective(qp.H, qp.f, w)
        if value >= cap:
            return USER_LIMIT, value, it, 0, iq, nea
    return _finish(qp.H, qp.f, rows, w, ws.act, active_out, status, iq, nea, it)


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _finish(H, f, rows, w, act, active_out, status, iq, nea, it):
    """The result of a solve: ``(status, value, it, n_active, iq, nea)``; ``active_out`` the
    global ids of the active inequalities (after the leading equalities)."""
    if status != OPTIMAL:
        return status, np.inf, it, 0, iq, nea
    for j in range(w.shape[0]):
        if not np.isfinite(w[j]):
            return SOLVER_ERROR, np.inf, it, 0, iq, nea
    m_out = active_out.shape[0]
    for j in range(nea, iq):
        if j - nea < m_out:
            active_out[j - nea] = rows[act[j]]
    return OPTIMAL, _objective(H, f, w), it, iq - nea, iq, nea


# ----------------------------------------------------------------------------------------------
# solve_in and resume called through their addresses
# ----------------------------------------------------------------------------------------------
def _chain_examples():
    """Example arguments ``(qp, ws, rows, eqrow, w)`` of :func:`solve_in` and :func:`resume` (the
    types of every caller's; nothing is run on them)."""
    f1, i1 = np.zeros(1), np.zeros(1, dtype=np.int64)
    qp = QP(np.zeros((1, 1)), np.zeros((1, 1)), f1, (i1, i1, f1), f1, f1)
    return qp, workspace.py_func(1, 1), i1, np.zeros(1, dtype=np.bool_), f1


def _types():
    qp, ws, rows, eqrow, w = _chain_examples()
    out = nbt.Tuple((nbt.int64, nbt.float64, *(nbt.int64,) * 4))
    return (function_type(out, qp, rows, 0, eqrow, w, rows, 0, rows, ws, 1.0),
            function_type(out, qp, rows, 0, 0, eqrow, w, rows, ws, 0, 0, 1.0, 1.0))


#: The numba types of :func:`solve_in` and :func:`resume` as a caller that holds their addresses
#: (:func:`hybridmpc._compile.entry_point`) calls them: compiled code that calls them through
#: :func:`solve_in_at` / :func:`resume_at` compiles without them (the node QPs of method 'bnb').
SOLVE_IN_TYPE, RESUME_TYPE = _types()
#: In compiled code, ``solve_in_at(address)`` is :func:`solve_in` at ``address``
#: (:func:`hybridmpc._compile.function_at`); ``resume_at`` likewise.
solve_in_at, resume_at = function_at(SOLVE_IN_TYPE), function_at(RESUME_TYPE)


# numba does not see a change in gisteps.py in the cached functions of this file that call it
purge_stale_cache(factor, __file__)
