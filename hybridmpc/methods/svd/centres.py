"""Methods layer, method 'svd': the compiled interior points of step (1a), one polytope at a time.

``numba.njit`` functions on one sequence's constraints ``{w : L w <= rhs}`` (the first ``m``
rows of a padded table), called by the loop of :mod:`.kernel`; their reference implementations
are :func:`.geometry.tightened_point` and :func:`.geometry.analytic_centre`.

* :func:`_nearest` -- the point of a polytope nearest to a given point (the dual active-set
  method of Goldfarb and Idnani for the identity Hessian);
* :func:`_tightened` -- rule 'tightened': the rows moved inwards by ``margin * ||L_i||``, the
  point of that polytope nearest to ``u_UC``, the margin halved while it is empty, down to
  ``min_margin`` (below it the sequence is not admissible);
* :func:`_analytic` -- damped Newton steps to the analytic centre from a strictly feasible point.

Status codes of a sequence: :data:`EVALUATED`, :data:`NOT_ADMISSIBLE`, :data:`FAILED` (numerical
failure: the caller redoes the sequence with the reference implementation).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...status import INFEASIBLE, OPTIMAL, SOLVER_ERROR

__all__ = ["EVALUATED", "NOT_ADMISSIBLE", "FAILED"]

EVALUATED, NOT_ADMISSIBLE, FAILED = 1, 2, 4
#: Feasibility tolerance of the projection, relative to ``1 + |rhs_i|``.
_FEAS_TOL = 1e-11
#: A row depends on the active ones when its part outside their span is at most this fraction
#: of its norm; multiplier changes below this fraction of the largest count as zero (as in
#: :mod:`hybridmpc.backends.activeset`).
_DEP_TOL = 1e-10
_R_TOL = 1e-12


@njit(cache=True)
def _nearest(L, m, d, tol, norms, u, w, ws):
    """The point of ``{w : L[:m] w <= d}`` nearest to ``u`` (written to ``w``): OPTIMAL, INFEASIBLE
    or SOLVER_ERROR.

    The dual active-set method of Goldfarb and Idnani for ``H = I`` (the algorithm of
    :mod:`hybridmpc.backends.activeset`, with the QR factors of the active rows recomputed by modified
    Gram-Schmidt, twice, at every step instead of updated): from ``w = u``, repeatedly take the
    most violated row (violation over ``||L_i||``) and step until it is active, dropping active
    rows whose multiplier reaches zero; a violated row that no step can reach proves
    infeasibility.
    """
    act, lam, Q, R, r, z, c = ws
    k = u.shape[0]
    for j in range(k):
        w[j] = u[j]
    q = 0
    it = 0
    max_iter = 5 * (m + k) + 20
    while True:
        p = -1
        best = 0.0
        for i in range(m):
            inact = True
            for j in range(q):
                if act[j] == i:
                    inact = False
            if not inact or norms[i] == 0.0:
                continue
            v = -d[i]
            for j in range(k):
                v += L[i, j] * w[j]
            if v > tol[i] and v / norms[i] > best:
                best = v / norms[i]
                p = i
        if p < 0:
            return OPTIMAL
        lam_p = 0.0
        while True:
            it += 1
            if it > max_iter:
                return SOLVER_ERROR
            # QR of the active rows (as columns): N' = Q R
            for a_ in range(q):
                for j in range(k):
                    z[j] = L[act[a_], j]
                for b_ in range(a_):
                    R[b_, a_] = 0.0
                for _ in range(2):
                    for b_ in range(a_):
                        t = 0.0
                        for j in range(k):
                            t += Q[j, b_] * z[j]
                        R[b_, a_] += t
                        for j in range(k):
                            z[j] -= t * Q[j, b_]
                t = 0.0
                for j in range(k):
                    t += z[j] * z[j]
                t = np.sqrt(t)
                if not t > 0.0:
                    return SOLVER_ERROR
                R[a_, a_] = t
                for j in range(k):
                    Q[j, a_] = z[j] / t
            # z = n_p - Q Q' n_p (twice), r = R^{-1} Q' n_p
            for j in range(k):
                z[j] = L[p, j]
            for a_ in range(q):
                c[a_] = 0.0
            for _ in range(2):
                for a_ in range(q):
                    t = 0.0
                    for j in range(k):
                        t += Q[j, a_] * z[j]
                    c[a_] += t
                    for j in range(k):
                        z[j] -= t * Q[j, a_]
            for a_ in range(q - 1, -1, -1):
                t = c[a_]
                for b_ in range(a_ + 1, q):
                    t -= R[a_, b_] * r[b_]
                r[a_] = t / R[a_, a_]
            zz = 0.0
            for j in range(k):
                zz += z[j] * z[j]
            dependent = q >= k or zz <= _DEP_TOL * _DEP_TOL * norms[p] * norms[p]
            rmax = 0.0
            for a_ in range(q):
                rmax = max(rmax, abs(r[a_]))
            t1 = np.inf
            blk = -1
            for a_ in range(q):
                if r[a_] > _R_TOL * rmax:
                    tj = lam[a_] / r[a_]
                    if tj < t1:
                        t1 = tj
                        blk = a_
            if t1 < 0.0:
                t1 = 0.0
            t2 = np.inf
            if not dependent:
                v = -d[p]
                for j in range(k):
                    v += L[p, j] * w[j]
                t2 = max(v / zz, 0.0)
            if t1 == np.inf and t2 == np.inf:
                return INFEASIBLE
            t = t1 if t1 < t2 else t2
            if t2 < np.inf:
                for j in range(k):
                    w[j] -= t * z[j]
            for a_ in range(q):
                lam[a_] -= t * r[a_]
                if lam[a_] < 0.0:
                    lam[a_] = 0.0
            lam_p += t
            if t2 <= t1:  # row p active: next violated row
                act[q] = p
                lam[q] = lam_p
                q += 1
                break
            for a_ in range(blk, q - 1):  # drop the blocking row, keep stepping towards p
                act[a_] = act[a_ + 1]
                lam[a_] = lam[a_ + 1]
            q -= 1


@njit(cache=True)
def _project(L, m, rhs, norms, uuc, margin, d, tol, w, ws):
    """The point of ``{w : L w <= rhs - margin ||L_i||}`` nearest to ``uuc`` (in ``w``): a status."""
    for i in range(m):
        d[i] = rhs[i] - margin * norms[i]
        tol[i] = _FEAS_TOL * (1.0 + abs(rhs[i]))
    return _nearest(L, m, d, tol, norms, uuc, w, ws)


@njit(cache=True)
def _workspace(k):
    """Work arrays of :func:`_nearest` (``act, lam, Q, R, r, z, c``)."""
    return (np.empty(k + 1, dtype=np.int64), np.zeros(k + 1), np.empty((k, k + 1)), np.empty((k + 1, k + 1)),
            np.empty(k + 1), np.empty(k), np.empty(k + 1))


@njit(cache=True)
def _strict(L, m, rhs, w):
    """Whether every slack ``rhs - L w`` is positive."""
    k = w.shape[0]
    for i in range(m):
        v = rhs[i]
        for j in range(k):
            v -= L[i, j] * w[j]
        if not v > 0.0:
            return False
    return True


@njit(cache=True)
def _tightened(L, m, rhs, norms, uuc, margin, min_margin, w, d, tol, w_min, ws):
    """Step (1a), rule TIGHTENED: ``(code, margin used)``; the point is written to ``w``."""
    st = _project(L, m, rhs, norms, uuc, margin, d, tol, w, ws)
    if st == OPTIMAL:
        return (EVALUATED if _strict(L, m, rhs, w) else NOT_ADMISSIBLE), margin
    if st != INFEASIBLE:
        return FAILED, margin
    if margin <= min_margin:
        return NOT_ADMISSIBLE, margin
    st = _project(L, m, rhs, norms, uuc, min_margin, d, tol, w_min, ws)
    if st == INFEASIBLE:
        return NOT_ADMISSIBLE, min_margin
    if st != OPTIMAL:
        return FAILED, min_margin
    mg = 0.5 * margin
    while mg > min_margin:
        st = _project(L, m, rhs, norms, uuc, mg, d, tol, w, ws)
        if st == OPTIMAL:
            return (EVALUATED if _strict(L, m, rhs, w) else NOT_ADMISSIBLE), mg
        if st != INFEASIBLE:
            return FAILED, mg
        mg *= 0.5
    for j in range(w.shape[0]):
        w[j] = w_min[j]
    return (EVALUATED if _strict(L, m, rhs, w) else NOT_ADMISSIBLE), min_margin


@njit(cache=True)
def _cholesky_solve(A, bvec, x):
    """Solve ``A x = bvec`` for symmetric positive definite ``A`` (in place on a copy); False if not PD."""
    n = A.shape[0]
    Lc = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for q in range(j):
            s -= Lc[j, q] * Lc[j, q]
        if not s > 0.0:
            return False
        Lc[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            t = A[i, j]
            for q in range(j):
                t -= Lc[i, q] * Lc[j, q]
            Lc[i, j] = t / Lc[j, j]
    for i in range(n):
        t = bvec[i]
        for q in range(i):
            t -= Lc[i, q] * x[q]
        x[i] = t / Lc[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for q in range(i + 1, n):
            t -= Lc[q, i] * x[q]
        x[i] = t / Lc[i, i]
    return True


@njit(cache=True)
def _analytic(L, m, rhs, w, tol=1e-13, max_iter=100):
    """Newton's method to the analytic centre from the strictly feasible ``w`` (in place), the
    iteration of :func:`.geometry.analytic_centre` (damped Newton steps, backtracking line search,
    one last full step once half the squared decrement is below ``tol``); False on a singular
    Hessian or no convergence. (The damped step ``1 / (1 + lambda)`` of self-concordant barriers,
    without logarithms, was measured: 9 iterations against 6, slower.)"""
    k = w.shape[0]
    sl = np.empty(m)
    sn = np.empty(m)
    Ld = np.empty(m)
    grad = np.empty(k)
    hess = np.empty((k, k))
    step = np.empty(k)
    phi = 0.0
    for i in range(m):
        v = rhs[i]
        for j in range(k):
            v -= L[i, j] * w[j]
        sl[i] = v
        phi -= np.log(v)
    for _ in range(max_iter):
        for j in range(k):
            grad[j] = 0.0
            for q in range(k):
                hess[j, q] = 0.0
        for i in range(m):
            inv = 1.0 / sl[i]
            inv2 = inv * inv
            for j in range(k):
                grad[j] += L[i, j] * inv
                lj = L[i, j] * inv2
                for q in range(j + 1):
                    hess[j, q] += lj * L[i, q]
        for j in range(k):
            for q in range(j + 1, k):
                hess[j, q] = hess[q, j]
        if not _cholesky_solve(hess, grad, step):
            return False
        dec2 = 0.0
        for j in range(k):
            step[j] = -step[j]
            dec2 -= grad[j] * step[j]
        tmin = np.inf
        for i in range(m):
            v = 0.0
            for j in range(k):
                v += L[i, j] * step[j]
            Ld[i] = v
            if v > 0.0 and sl[i] / v < tmin:
                tmin = sl[i] / v
        if dec2 / 2.0 <= tol:  # the full step squares the error (self-concordance)
            ok = True
            for i in range(m):
                if not sl[i] - Ld[i] > 0.0:
                    ok = False
            if ok:
                for j in range(k):
                    w[j] += step[j]
            return True
        t = min(1.0, 0.99 * tmin)
        while True:
            pos = True
            phin = 0.0
            for i in range(m):
                sn[i] = sl[i] - t * Ld[i]
                if not sn[i] > 0.0:
                    pos = False
                    break
                phin -= np.log(sn[i])
            if pos and phin <= phi - 0.25 * t * dec2:
                break
            t *= 0.5
            if t < 1e-14:
                return True
        for j in range(k):
            w[j] += t * step[j]
        for i in range(m):
            sl[i] = sn[i]
        phi = phin
    return False
