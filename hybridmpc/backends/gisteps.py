"""Backends layer: the steps of the Goldfarb-Idnani dual method on its factors, for :mod:`.activeset`.

Factors
-------
With ``H = L L'`` (lower Cholesky) and ``N`` the ``q`` active constraint normals (as columns),
the method keeps an orthogonal-times-triangular factorisation

.. math::

    J = L^{-\\top} Q, \\qquad J^\\top N = \\begin{bmatrix} R \\\\ 0 \\end{bmatrix},

``R`` (``q x q``) upper triangular. The first ``q`` columns ``J_1`` of ``J`` span the
``H^{-1}``-range of the active normals, the others ``J_2`` their ``H``-orthogonal complement.
For a new normal ``a`` with ``d = J' a``: the primal step direction is ``z = J_2 d_2`` and the
change of the active multipliers is ``r = R^{-1} d_1``.

* **Adding** ``a``: Givens rotations acting on columns ``n-1, n-2, ..., q`` of ``J`` zero
  ``d[q+1:]`` into ``d[q]``; ``d[:q+1]`` becomes column ``q`` of ``R``.
* **Dropping** the active column ``k``: deleting it leaves ``R`` upper Hessenberg from column
  ``k`` on; Givens rotations on rows ``(k, k+1), (k+1, k+2), ...`` of ``R``, applied as well to
  the matching columns of ``J``, restore the triangle.

``J`` is stored transposed (``JT = J'``, initially ``L^{-1}``) so that those rotations and the
product ``J_2 d_2`` run over contiguous rows. The constraint rows come compressed
(``Cs = (ptr, idx, val)``, :func:`.activeset.sparse_rows`): ``C_r w`` and ``J' a`` cost the
row's coefficients, not ``n``.

Every function works in place on the caller's arrays (:func:`.activeset.workspace`) and is
called from the solves of :mod:`.activeset` (in the library, inside the compiled search of
method 'bnb').
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._compile import FASTMATH
from ..status import INFEASIBLE, OPTIMAL, SOLVER_ERROR, USER_LIMIT

#: A new constraint is linearly dependent on the active ones when the part of ``J' a`` outside the
#: active range is at most this fraction of ``|J' a|`` (``|a|`` in the ``H^{-1}`` norm).
DEP_TOL = 1e-10
#: Multiplier changes ``r_k`` at most this fraction of ``max |r|`` count as zero (round-off).
R_TOL = 1e-12


@njit(cache=True, inline="always", fastmath=FASTMATH)
def row_dot(Cs, r, w):
    """``C_r w`` for row ``r`` of the sparse table ``Cs = (ptr, idx, val)`` (compressed rows)."""
    ptr, idx, val = Cs
    s = 0.0
    for q in range(ptr[r], ptr[r + 1]):
        s += val[q] * w[idx[q]]
    return s


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _project(JT, Cs, rp, sgn, iq, R, dv, z, r):
    """For the normal ``a = sgn C_rp`` (row ``rp`` of the sparse table ``Cs``): ``dv = J' a``,
    ``z = J_2 dv_2``, ``r = R^{-1} dv_1``.

    Returns ``(|dv_2|^2, |dv|^2)``; ``|dv_2|^2 = z' a`` is the curvature of the step along ``z``.
    The rows of the bnb tables have a few coefficients each (two on the backlash), so ``J' a``
    costs ``n`` times their number, not ``n^2``.
    """
    ptr, idx, val = Cs
    n = JT.shape[0]
    tot = 0.0
    free = 0.0
    lo, hi = ptr[rp], ptr[rp + 1]
    for j in range(n):
        s = 0.0
        for q in range(lo, hi):
            s += JT[j, idx[q]] * val[q]
        s *= sgn
        dv[j] = s
        tot += s * s
        if j >= iq:
            free += s * s
    for k in range(n):
        z[k] = 0.0
    for j in range(iq, n):
        s = dv[j]
        if s != 0.0:
            for k in range(n):
                z[k] += s * JT[j, k]
    for i in range(iq - 1, -1, -1):  # back substitution with R[:iq, :iq]
        s = dv[i]
        for j in range(i + 1, iq):
            s -= R[i, j] * r[j]
        r[i] = s / R[i, i]
    return free, tot


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _norm2(a, b):
    """``sqrt(a^2 + b^2)`` for a Givens rotation: the square root, and ``hypot`` (about 20 ns
    a call) only where the squares would overflow or underflow."""
    h = np.sqrt(a * a + b * b)
    if h < 1e-150 or h > 1e150:
        return np.hypot(a, b)
    return h


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _add_constraint(JT, R, dv, iq):
    """Append the normal with ``dv = J' a`` as active column ``iq``; returns the new count.

    Givens rotations (symmetric reflections) zero ``dv[iq+1:]`` into ``dv[iq]`` and are applied
    to the rows ``j-1, j`` of ``JT``; ``dv[:iq+1]`` becomes column ``iq`` of ``R``.
    """
    n = dv.shape[0]
    for j in range(n - 1, iq, -1):
        b = dv[j]
        if b == 0.0:
            continue
        a = dv[j - 1]
        h = _norm2(a, b)
        cc = a / h
        ss = b / h
        dv[j - 1] = h
        dv[j] = 0.0
        for k in range(n):
            t1 = JT[j - 1, k]
            t2 = JT[j, k]
            JT[j - 1, k] = cc * t1 + ss * t2
            JT[j, k] = ss * t1 - cc * t2
    for i in range(iq + 1):
        R[i, iq] = dv[i]
    return iq + 1


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _drop_constraint(JT, R, act, u, iq, qq):
    """Remove active position ``qq`` (of ``iq``; position ``iq`` holds the row being added and
    shifts down with the others); returns the new count ``iq - 1``.

    Deleting column ``qq`` of ``R`` leaves it upper Hessenberg; Givens rotations on the rows
    ``(j, j+1)``, ``j = qq .. iq-2``, of ``R`` and of ``JT`` make it triangular again.
    """
    n = JT.shape[0]
    for i in range(qq, iq):
        act[i] = act[i + 1]
        u[i] = u[i + 1]
    for i in range(qq, iq - 1):
        for j in range(i + 2):  # column i+1 of R has entries in rows 0..i+1
            R[j, i] = R[j, i + 1]
    act[iq] = -1
    u[iq] = 0.0
    for j in range(iq):
        R[j, iq - 1] = 0.0
    iq -= 1
    for j in range(qq, iq):
        b = R[j + 1, j]
        if b == 0.0:
            continue
        a = R[j, j]
        h = _norm2(a, b)
        cc = a / h
        ss = b / h
        R[j, j] = h
        R[j + 1, j] = 0.0
        for k in range(j + 1, iq):
            t1 = R[j, k]
            t2 = R[j + 1, k]
            R[j, k] = cc * t1 + ss * t2
            R[j + 1, k] = ss * t1 - cc * t2
        for k in range(n):
            t1 = JT[j, k]
            t2 = JT[j + 1, k]
            JT[j, k] = cc * t1 + ss * t2
            JT[j + 1, k] = ss * t1 - cc * t2
    return iq


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _full_step(JT, R, dv, z, r, u, w, act, t2, iq, pos):
    """Step ``t2`` along ``z`` (multipliers along ``-r``) and make position ``pos`` of the QP's
    rows active as column ``iq`` (an equality, or a guessed row taken as one); returns the new
    count."""
    for j in range(w.shape[0]):
        w[j] += t2 * z[j]
    for j in range(iq):
        u[j] -= t2 * r[j]
    u[iq] = t2
    act[iq] = pos
    return _add_constraint(JT, R, dv, iq)


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _objective(H, f, w):
    n = w.shape[0]
    v = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += H[i, j] * w[j]
        v += w[i] * (0.5 * s + f[i])
    return v


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _main_loop(qp, rows, k, eqrow, w, ws, iq, nea, it, max_iter, value, cap):
    """The Goldfarb-Idnani main loop over the positions ``rows[:k]`` of the QP ``qp``
    (:class:`.activeset.QP`; equalities where ``eqrow``), in the work arrays ``ws``
    (:class:`.activeset.Workspace`): add the most violated row until none is; ``(status, iq, it,
    value)``.

    The violation of an inactive equality is ``|C_r w - d_r|`` (made active with the sign of its
    residual); of an inequality ``C_r w - d_r``; scored per unit ``|C_r|`` above ``tol_r``.
    ``value`` is the objective at ``w`` on entry, carried over the steps (:func:`_add_row`'s
    gains). Every iterate minimises the objective over its active rows, so its value is a lower
    bound on the QP's (it only grows): once it reaches ``cap`` the loop stops with USER_LIMIT, the
    state left valid for another call (the caller may prune the QP, or resume it later).
    """
    Cs, d, tol, norm, active = qp.Cs, qp.d, qp.tol, ws.norm, ws.active
    while True:
        ip = -1
        best = 0.0
        sign = 1.0
        for i in range(k):
            if active[i] or norm[i] == 0.0:
                continue
            r_ = rows[i]
            v = row_dot(Cs, r_, w) - d[r_]
            sg = 1.0
            if eqrow[i] and v < 0.0:
                v = -v
                sg = -1.0
            if v > tol[r_]:
                score = v / norm[i]
                if score > best:
                    best = score
                    ip = i
                    sign = sg
        if ip < 0:
            return OPTIMAL, iq, it, value
        status, iq, it, gain = _add_row(qp, eqrow, w, ws, iq, nea, ip, rows[ip], sign, it, max_iter)
        if status != OPTIMAL:
            return status, iq, it, value
        value += gain
        if value >= cap:
            return USER_LIMIT, iq, it, value


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def _add_row(qp, eqrow, w, ws, iq, nea, ip, rp, sign, it, max_iter):
    """Step 2 of Goldfarb-Idnani: make position ``ip`` (row ``rp`` as ``sign (C_rp w - d_rp) <= 0``)
    active, moving along ``z`` (primal) and / or the multipliers, dropping the active
    inequalities whose multipliers reach zero on the way; ``(status, iq, it, gain)``, ``gain`` the
    objective's increase, ``t z'a (t / 2 + u_a)`` per step of length ``t`` (Goldfarb and Idnani
    1983, step 2(c); ``u_a`` the new row's multiplier before the step).

    Active equalities (``eqrow``) never block or drop (their multipliers are free). An
    equality that cannot be added (dependent on the active rows, none of which may drop) is
    skipped when it holds to ``tol_rp`` (it is implied) and infeasible otherwise.
    """
    Cs, d, tol = qp.Cs, qp.d, qp.tol
    JT, R, dv, z, r, u, act, active = ws.JT, ws.R, ws.dv, ws.z, ws.r, ws.u, ws.act, ws.active
    n = w.shape[0]
    inf = np.inf
    sp = sign * (d[rp] - row_dot(Cs, rp, w))  # a'w + sign d_rp with the normal a = -sign C_rp
    u[iq] = 0.0
    act[iq] = ip
    gain = 0.0
    while True:
        it += 1
        if it > max_iter:
            return SOLVER_ERROR, iq, it, gain
        free, tot = _project(JT, Cs, rp, -sign, iq, R, dv, z, r)
        dependent = iq >= n or free <= DEP_TOL * DEP_TOL * tot
        # dual step length: the first active inequality whose multiplier reaches zero
        rmax = 0.0
        for j in range(iq):
            if abs(r[j]) > rmax:
                rmax = abs(r[j])
        rcut = R_TOL * rmax
        t1 = inf
        l = -1
        for j in range(nea, iq):
            if r[j] > rcut and not eqrow[act[j]]:
                tj = u[j] / r[j]
                if tj < t1:
                    t1 = tj
                    l = j
        if t1 < 0.0:
            t1 = 0.0
        # primal step length: the full step to row ip
        t2 = inf
        if not dependent:
            t2 = -sp / free
            if t2 < 0.0:
                t2 = 0.0
        if t1 == inf and t2 == inf:
            if eqrow[ip] and abs(sp) <= tol[rp]:
                u[iq] = 0.0
                act[iq] = -1
                return OPTIMAL, iq, it, gain  # an implied equality
            return INFEASIBLE, iq, it, gain
        if t2 == inf:
            # step in the dual space only, then drop the blocking row
            for j in range(iq):
                u[j] -= t1 * r[j]
            u[iq] += t1
            _clip(u, act, eqrow, nea, iq)
            active[act[l]] = False
            iq = _drop_constraint(JT, R, act, u, iq, l)
            continue
        t = t1 if t1 < t2 else t2
        gain += t * free * (0.5 * t + u[iq])
        for j in range(n):
            w[j] += t * z[j]
        for j in range(iq):
            u[j] -= t * r[j]
        u[iq] += t
        _clip(u, act, eqrow, nea, iq)
        if t2 <= t1:
            # full step: row ip becomes active
            active[ip] = True
            iq = _add_constraint(JT, R, dv, iq)
            return OPTIMAL, iq, it, gain
        # partial step: drop the blocking row and go on towards row ip
        active[act[l]] = False
        iq = _drop_constraint(JT, R, act, u, iq, l)
        sp = sign * (d[rp] - row_dot(Cs, rp, w))


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _clip(u, act, eqrow, nea, iq):
    """Round-off: the active inequalities' multipliers stay non-negative."""
    for j in range(nea, iq):
        if u[j] < 0.0 and not eqrow[act[j]]:
            u[j] = 0.0

