"""Methods layer, method 'svd': the compiled construction of step (1), batched over every sequence.

Two ``numba.njit`` loops over the stacked, state-independent data of :mod:`.tables`:

* :func:`state_terms` -- for every sequence at once, the state-dependent part that is a few
  products: ``rhs = W - J theta`` of (17), ``g = V'(F theta + a)`` (the linear term in the
  singular basis of (18)), the unconstrained optimum (19) ``u~_UC = -g / S``, ``b(theta)``, the
  rows without free inputs, and a lower bound on ``V_s`` (below);
* :func:`construct` -- step (1) for the sequences in a given order (ascending bound), with the
  incumbent of step (2) carried along: it stops at the first sequence whose bound exceeds the
  incumbent (every later one has a larger bound), so the result is the one of the full loop.

**Bound.** ``V_s^SVD`` is the value (16) of a point of (17), so it is at least the optimum of the
QP (16)-(17), and that is at least the optimum of (16) under any subset of the rows of (17). One
row ``a'w <= rho``: ``V_UC + max(0, a'u_UC - rho)^2 / (2 a'H^{-1}a)`` (``a'H^{-1}a`` is state
independent, precomputed). The bound is the largest of these over the rows, and of the dual
function ``V_UC + lambda'v - lambda'G lambda / 2`` of the two rows with the largest ones
(``v`` their violations at ``u_UC``, ``G`` their ``L H^{-1} L'``, ``lambda = G^{-1} v`` when it
is positive: the optimum of (16) under those two rows).

**Interior point (step (1a)).** ``rule`` ``TIGHTENED``: every row of (17) moved inwards by
``margin * ||L_i||`` (every point then is the centre of a ball of radius ``margin`` in (17)), and
the point of that tightened polytope nearest to ``u_UC`` (a boundary point of it unless ``u_UC``
is inside), by the dual active-set method of Goldfarb and Idnani for ``H = I`` (:mod:`.centres`).
If the tightened polytope is empty, the margin is halved until it is not, down to
``min_margin``: a sequence whose constraints tightened by ``min_margin`` are infeasible has no
interior point of Chebyshev radius ``>= min_margin`` and is not admissible (Definition 1).
``ANALYTIC``: the same point, or the previous sequence's analytic centre when it lies inside
(17) with room ``min_margin`` (then also a proof of admissibility), starts damped Newton steps to
the analytic centre of (17) (the iteration of :func:`.geometry.analytic_centre`; the centre is
unique, so the start does not change it).

numba caches each function with the source file it is in: after editing :mod:`.centres` (whose
functions this module's loops compile in), touch this file or clear ``__pycache__``, or the
cached loops keep the old code.

**Path (steps (1b)-(1c)).** As :func:`.geometry.svd_path`: the components of ``u_UC - ubar`` in
the singular vectors, largest singular value first, each with the largest step in ``[0, 1]``
keeping (17) (exact ratio test on ``L v_j``, precomputed as ``LV``).

Per-sequence status codes: :data:`SKIPPED` (not reached: bound above the incumbent),
:data:`EVALUATED`, :data:`NOT_ADMISSIBLE`, :data:`NOT_ADMITTED` (rows without free inputs
violated), :data:`FAILED` (numerical failure of the projection or of Newton's method: the caller
redoes the sequence with the reference implementation).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..._compile import compiling as _compiling, purge_stale_cache, watch_compilation
from ...status import INFEASIBLE, OPTIMAL
from .centres import EVALUATED, FAILED, NOT_ADMISSIBLE, _analytic, _project, _strict, _tightened, _workspace
from .geometry import ONE_TOL

__all__ = ["state_terms", "construct", "solve_group", "first_admissible", "watch_compilation", "cache_dir",
           "COMPILE_SECONDS", "COMPILING", "compiling", "TIGHTENED", "ANALYTIC", "SKIPPED", "EVALUATED",
           "NOT_ADMISSIBLE", "NOT_ADMITTED", "FAILED", "BOUND_SLACK"]

TIGHTENED, ANALYTIC = 0, 1
SKIPPED, NOT_ADMITTED = 0, 3
#: A sequence is skipped only when its bound exceeds the incumbent by this (relative) margin,
#: so that rounding in the bound never drops a sequence that would have won.
BOUND_SLACK = 1e-10
#: The ratio test's threshold for a row that does not move (as in :func:`.geometry.svd_path`).
_DIRECTION_TOL = 1e-12


@njit(cache=True)
def state_terms(theta, n_rows, J, W, VtF, Vta, S, LV, ginv, Y, y, c, n0, J0, W0, ne, E0, e0,
                rhs, g, ut, b, bound, admitted):
    """The state-dependent terms of every sequence (written into ``rhs, g, ut, b, bound, admitted``)."""
    ns, m, nt = J.shape
    k = S.shape[1]
    for s in range(ns):
        ok = True
        for i in range(n0[s]):
            v = 0.0
            for j in range(nt):
                v += J0[s, i, j] * theta[j]
            if v > W0[s, i] + 1e-9 * (1.0 + abs(W0[s, i])):
                ok = False
        for i in range(ne[s]):
            v = 0.0
            for j in range(nt):
                v += E0[s, i, j] * theta[j]
            if abs(v - e0[s, i]) > 1e-9 * (1.0 + abs(e0[s, i])):
                ok = False
        admitted[s] = ok
        bb = c[s]
        for i in range(nt):
            t = 2.0 * y[s, i]
            for j in range(nt):
                t += Y[s, i, j] * theta[j]
            bb += t * theta[i]
        b[s] = bb
        vuc = bb
        for j in range(k):
            v = Vta[s, j]
            for q in range(nt):
                v += VtF[s, j, q] * theta[q]
            g[s, j] = v
            ut[s, j] = -v / S[s, j]
            vuc -= 0.5 * v * v / S[s, j]
        best = vuc
        i1 = i2 = -1  # the two rows of largest single-row bound
        v1 = v2 = b1 = b2 = 0.0
        for i in range(n_rows[s]):
            v = W[s, i]
            for q in range(nt):
                v -= J[s, i, q] * theta[q]
            rhs[s, i] = v
            lu = 0.0
            for j in range(k):
                lu += LV[s, i, j] * ut[s, j]
            viol = lu - v
            if viol > 0.0:
                cand = vuc + 0.5 * viol * viol / ginv[s, i]
                if cand > b1:
                    i2, v2, b2 = i1, v1, b1
                    i1, v1, b1 = i, viol, cand
                elif cand > b2:
                    i2, v2, b2 = i, viol, cand
        if i1 >= 0:
            best = b1
        if i2 >= 0:  # the two rows together: the dual function at lambda = G^{-1} v, if lambda >= 0
            g11 = ginv[s, i1]
            g22 = ginv[s, i2]
            g12 = 0.0
            for j in range(k):
                g12 += LV[s, i1, j] * LV[s, i2, j] / S[s, j]
            det = g11 * g22 - g12 * g12
            if det > 1e-8 * g11 * g22:
                l1 = (g22 * v1 - g12 * v2) / det
                l2 = (g11 * v2 - g12 * v1) / det
                if l1 > 0.0 and l2 > 0.0:
                    cand = vuc + l1 * v1 + l2 * v2 - 0.5 * (l1 * l1 * g11 + 2.0 * l1 * l2 * g12 + l2 * l2 * g22)
                    if cand > best:
                        best = cand
        bound[s] = best


@njit(cache=True)
def _inside(L, m, rhs, norms, w, room):
    """Whether every slack ``rhs - L w`` exceeds ``room * ||L_i||``."""
    k = w.shape[0]
    for i in range(m):
        v = rhs[i]
        for j in range(k):
            v -= L[i, j] * w[j]
        if not v > room * norms[i]:
            return False
    return True


@njit(cache=True)
def _path(L, LV, V, m, rhs, norms, ut, w):
    """Steps (1b)-(1c) from ``w = ubar`` (in place): ``(r, alpha)`` as :func:`.geometry.svd_path`."""
    k = w.shape[0]
    cc = np.empty(k)
    for j in range(k):  # c = u~_UC - V' ubar
        v = ut[j]
        for q in range(k):
            v -= V[q, j] * w[q]
        cc[j] = v
    for j in range(k):
        cj = cc[j]
        alpha = 1.0
        thr = _DIRECTION_TOL * abs(cj)
        for i in range(m):
            gi = LV[i, j] * cj
            if gi > thr * norms[i]:
                sl = rhs[i]
                for q in range(k):
                    sl -= L[i, q] * w[q]
                if sl < 0.0:
                    sl = 0.0
                if sl / gi < alpha:
                    alpha = sl / gi
        if alpha < 1.0 - ONE_TOL:
            for q in range(k):
                w[q] += alpha * V[q, j] * cj
            return j, alpha
        for q in range(k):
            w[q] += V[q, j] * cj
    return k - 1, 1.0


@njit(cache=True)
def construct(order, idx, rule, margin, min_margin, n_rows, L, LV, V, S, norms, rhs, g, ut, b, bound,
              best_value, best_index, status, value, wout, rout, aout, mout):
    """Step (1) for the sequences ``order`` (local indices, ascending ``bound``), step (2) carried along.

    ``idx`` maps local to global sequence indices (ties of step (2) go to the lower global
    index, as in the lexicographic loop). Writes ``status``, ``value``, ``wout`` (the SVD
    vectors), ``rout``, ``aout`` (where the path stopped) and ``mout`` (the margin used) of every
    sequence it reaches. Returns the incumbent ``(best_value, best_global_index)`` and the number
    of entries of ``order`` processed (the rest are skipped by the bound).
    """
    ns, mm, k = L.shape
    d = np.empty(mm)
    tol = np.empty(mm)
    w_min = np.empty(k)
    uuc = np.empty(k)
    centre = np.empty(k)
    have_centre = False
    ws = _workspace(k)
    for ii in range(order.shape[0]):
        s = order[ii]
        if bound[s] - BOUND_SLACK * (1.0 + abs(bound[s])) > best_value:
            return best_value, best_index, ii
        m = n_rows[s]
        w = wout[s]
        if k == 0:
            code = EVALUATED
            for i in range(m):
                if rhs[s, i] < -1e-9 * (1.0 + abs(rhs[s, i])):
                    code = NOT_ADMISSIBLE
            status[s] = code
            if code != EVALUATED:
                continue
            v = b[s]
        else:
            for q in range(k):
                t = 0.0
                for j in range(k):
                    t += V[s, q, j] * ut[s, j]
                uuc[q] = t
            if rule == ANALYTIC and have_centre and _inside(L[s], m, rhs[s], norms[s], centre, min_margin):
                # the last analytic centre lies inside this polytope with room min_margin: a start for
                # Newton's method (the centre does not depend on it) and a proof of admissibility
                code = EVALUATED
                mg = np.nan
                for q in range(k):
                    w[q] = centre[q]
            else:
                code, mg = _tightened(L[s], m, rhs[s], norms[s], uuc, margin, min_margin, w, d, tol, w_min, ws)
            mout[s] = mg
            if code == EVALUATED and rule == ANALYTIC:
                if not _analytic(L[s], m, rhs[s], w):
                    code = FAILED
                else:
                    have_centre = True
                    for q in range(k):
                        centre[q] = w[q]
            status[s] = code
            if code != EVALUATED:
                continue
            r, alpha = _path(L[s], LV[s], V[s], m, rhs[s], norms[s], ut[s], w)
            rout[s] = r
            aout[s] = alpha
            v = b[s]
            for j in range(k):  # value (16) in the singular basis: 1/2 S u~^2 + g'u~ + b
                t = 0.0
                for q in range(k):
                    t += V[s, q, j] * w[q]
                v += (0.5 * S[s, j] * t + g[s, j]) * t
        value[s] = v
        gi = idx[s]
        if v < best_value or (v == best_value and gi < best_index):
            best_value = v
            best_index = gi
    return best_value, best_index, order.shape[0]


@njit(cache=True)
def first_admissible(order, n_rows, L, V, norms, rhs, ut, min_margin):
    """The first sequence of ``order`` whose (17) tightened by ``min_margin`` is feasible with a
    strictly interior point (Definition 1), or -1; a numerical failure counts as -2 (the caller
    decides by the reference implementation)."""
    ns, mm, k = L.shape
    d = np.empty(mm)
    tol = np.empty(mm)
    w = np.empty(k)
    uuc = np.empty(k)
    ws = _workspace(k)
    failed = False
    for ii in range(order.shape[0]):
        s = order[ii]
        m = n_rows[s]
        if k == 0:
            ok = True
            for i in range(m):
                if rhs[s, i] < -1e-9 * (1.0 + abs(rhs[s, i])):
                    ok = False
            if ok:
                return s
            continue
        for q in range(k):
            t = 0.0
            for j in range(k):
                t += V[s, q, j] * ut[s, j]
            uuc[q] = t
        st = _project(L[s], m, rhs[s], norms[s], uuc, min_margin, d, tol, w, ws)
        if st == OPTIMAL and _strict(L[s], m, rhs[s], w):
            return s
        if st != OPTIMAL and st != INFEASIBLE:
            failed = True
    return -2 if failed else -1


@njit(cache=True)
def solve_group(theta, rule, margin, min_margin, early_exit, best_value, best_index, idx, n_rows, L, LV, J, W,
                norms, ginv, V, S, VtF, Vta, Y, y, c, n0, J0, W0, ne, E0, e0):
    """:func:`state_terms`, the order and :func:`construct` in one call (no time limit).

    Returns ``(best_value, best_global_index, counts, status, value, wout, rout, aout, mout)`` with
    ``counts = (evaluated, not admissible or not admitted, skipped by the bound, failed)``.
    """
    ns, mm, k = L.shape
    rhs = np.zeros((ns, mm))
    g = np.zeros((ns, k))
    ut = np.zeros((ns, k))
    b = np.zeros(ns)
    bound = np.zeros(ns)
    admitted = np.zeros(ns, dtype=np.bool_)
    state_terms(theta, n_rows, J, W, VtF, Vta, S, LV, ginv, Y, y, c, n0, J0, W0, ne, E0, e0,
                rhs, g, ut, b, bound, admitted)
    n_adm = 0
    for s in range(ns):
        if admitted[s]:
            n_adm += 1
    order = np.empty(n_adm, dtype=np.int64)
    q = 0
    for s in range(ns):
        if admitted[s]:
            order[q] = s
            q += 1
    if early_exit:
        order = order[np.argsort(bound[order])]
    else:
        for s in range(ns):
            bound[s] = -np.inf
    status = np.zeros(ns, dtype=np.int64)
    value = np.full(ns, np.inf)
    wout = np.zeros((ns, k))
    rout = np.zeros(ns, dtype=np.int64)
    aout = np.ones(ns)
    mout = np.zeros(ns)
    best_value, best_index, n_done = construct(order, idx, rule, margin, min_margin, n_rows, L, LV, V, S, norms,
                                               rhs, g, ut, b, bound, best_value, best_index, status, value,
                                               wout, rout, aout, mout)
    n_ev = 0
    n_na = ns - n_adm
    n_fail = 0
    for q in range(n_done):
        st = status[order[q]]
        if st == EVALUATED:
            n_ev += 1
        elif st == FAILED:
            n_fail += 1
        else:
            n_na += 1
    return best_value, best_index, (n_ev, n_na, n_adm - n_done, n_fail), status, value, wout, rout, aout, mout


#: Seconds the compilation of :func:`solve_group` (the construction and the interior-point rules
#: it calls, :mod:`.centres`) from an empty cache takes on the 2-core development machines (fastest,
#: slowest: :data:`hybridmpc._compile.Seconds`), quoted by its notice (:func:`compiling`): the first
#: ``problem.solve(x0, u_prev, method='svd')`` on ``examples.seron2005(5, restricted=True)`` with a
#: fresh ``NUMBA_CACHE_DIR`` took 9.0 s and 10.5 s (wall, idle, 2026-12-24), and 19.5 s as a part of
#: ``hybridmpc prepare`` on a slower machine; 22.6 s at load 3.1 on commit 75ac41b
#: (``docs/bnb.md``, "Compilation").
COMPILE_SECONDS = (9, 20)
#: The part the notice names.
COMPILING = "the SVD construction"


def compiling():
    """A context manager under which the first compilation is announced, once per process
    (:func:`hybridmpc._compile.compiling`; a WARNING of the logger ``hybridmpc.methods.svd``)."""
    return _compiling(COMPILING, COMPILE_SECONDS, cache_dir, "hybridmpc.methods.svd")


def cache_dir() -> str:
    """Where numba caches the compiled construction (``NUMBA_CACHE_DIR`` when set)."""
    try:
        return str(solve_group._cache._cache_path)
    except AttributeError:  # pragma: no cover - another numba's internals
        import os

        return os.environ.get("NUMBA_CACHE_DIR") or "numba's cache"


# numba does not see a change in another file that this directory's compiled functions call
purge_stale_cache(solve_group, __file__)
