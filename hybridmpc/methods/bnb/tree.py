"""Methods layer ('bnb'): the tree logic, in numba.

The pieces of the branch and bound that the compiled search (:mod:`.kernel`) and the DAQP QPs of
single prefixes (:mod:`.leaves`) share are written here once, as numba functions over the packed
tables of :class:`.tables.Tables` (``docs/bnb.md``):

* :func:`node_blocks` -- which row blocks a node has: the equalities (4)-(5) of its exact
  stages and (12), the rate limit (10)-(11), the regions (6) of its exact stages, the
  relaxations of the others (the DAQP QPs of :mod:`.leaves`);
* :func:`nested_blocks` -- the same rows in the compiled search's order, a node's rows
  extending its parent's (with the implied relaxations of its exact stages kept);
* :func:`blocks_ok` -- whether a node's rows without variables hold at the state;
* :func:`child_bounds` -- the children's dual bounds from a node's optimum (no QP);
* :func:`match` -- the realizability test: whether a relaxed optimum is a true trajectory of
  (4)-(6), and the modes that best explain it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["node_blocks", "nested_blocks", "blocks_ok", "child_bounds", "match"]

_REALIZE_TOL = 1e-7


@njit(cache=True, inline="always")
def node_blocks(prefix, k, N, common, term, relax, region, dyn_eq, out):
    """The row blocks of the node ``prefix[:k]`` (a leaf when ``k == N``), written to ``out``
    (at least ``N + k + 2`` entries): equalities first. Returns ``(n_blocks, n_equality_blocks)``.

    Equalities: ``dyn_eq[j, prefix[j]]`` for the exact stages ``j < k`` and ``term``; inequalities:
    ``common``, ``region[j, prefix[j]]`` for ``j < k`` and ``relax[j]`` for ``j >= k``.
    """
    cnt = 0
    for j in range(k):
        out[cnt] = dyn_eq[j, prefix[j]]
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
def nested_blocks(prefix, k, N, common, term, relax, region, dyn_eq, out):
    """The row blocks of the node ``prefix[:k]`` in the compiled search's order, written to ``out``
    (at least ``N + 2 k + 2`` entries); returns their number.

    ``term``, ``common``, ``relax[j]`` for every stage, then ``dyn_eq[j, prefix[j]]`` and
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
        out[cnt] = dyn_eq[j, prefix[j]]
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
    for i in range(n_blocks):  # noqa: SIM110 (a loop: numba compiles no generator for it)
        if not _fix_ok(ids[i], blocks, fixv, ftol, scale):
            return False
    return True


@njit(cache=True, _nrt=False)
def child_bounds(k, value, w, at, T, out):
    """Lower bounds on the children of a node at depth ``k`` from the node's optimum ``w`` (value
    ``value``), written to ``out[m]`` for every mode ``m`` (inf where not allowed or infeasible);
    ``at`` the :class:`.tables.StateData`, ``T`` the :class:`.tables.SearchTables` (``T.Cs`` the
    table's rows compressed, :attr:`.tables.Tables.Cs`).

    With the node's multipliers ``lambda*`` the Lagrangian equals ``value + 1/2 (w - w*)'H(w -
    w*)``. A child adds rows ``c'w <= d`` (its mode's region and dynamics at stage ``k``); the
    dual function at ``(lambda*, mu)`` for one row is ``value + mu (c'w* - d) - mu^2 c'H^-1 c /
    2``, largest at ``value + (c'w* - d)_+^2 / (2 c'H^-1 c)`` (``ginv``): a lower bound by weak
    duality. Each child takes its best row, the violation reduced by the row's round-off margin
    ``tol`` (already times the state's scale). A child whose rows without variables fail is
    infeasible. (Combining the rows with the exact small NNQP was measured: no gain on the
    backlash.)
    """
    ptr, idx, val = T.Cs
    ftol, blocks, ginv, region, dyn_eq, allowed = T.ftol, T.blocks, T.ginv, T.region, T.dyn_eq, T.allowed
    d, tol, fixv, scale = at.d, at.tol, at.fixv, at.scale
    for m in range(out.shape[0]):
        out[m] = np.inf
        if not allowed[k, m]:
            continue
        gain = 0.0
        feasible = True
        for b, two_sided in ((region[k, m], False), (dyn_eq[k, m], True)):
            if not _fix_ok(b, blocks, fixv, ftol, scale):
                feasible = False
                break
            for r in range(blocks[b, 0], blocks[b, 1]):
                acc = -d[r]
                for q in range(ptr[r], ptr[r + 1]):
                    acc += val[q] * w[idx[q]]
                if two_sided:
                    acc = abs(acc)
                v = acc - tol[r]
                if v > 0.0:
                    g = v * v * ginv[r]
                    if g > gain:
                        gain = g
        if feasible:
            out[m] = value + gain


@njit(cache=True, _nrt=False)
def match(w, k, at, T, modes, x, xn):
    """Whether the relaxed trajectory of ``w`` from stage ``k`` on is a true one; its modes.

    ``x_j = Xw[j] w + xt[j]`` (``T.Xw``, ``at.xt``: :class:`.tables.SearchTables`,
    :class:`.tables.StateData`), ``u_j = w[j nu:(j + 1) nu]`` (``T.B`` is (nm, nx, nu), ``T.Eu``
    (rows, nu); one input is the case nu = 1). Writes into ``modes[k:]`` the allowed mode of each stage
    whose region (6) holds ``(x_j, u_j)`` with the smallest dynamics error (the allowed mode with
    the smallest error if no region holds); the trajectory is realizable when each reproduces
    ``x_{j+1} = A_i x_j + B_i u_j + c_i`` up to 1e-7 relative. ``x``, ``xn`` (nx,) are work arrays.
    """
    xt, Xw, N, allowed, A, B, c = at.xt, T.Xw, T.N, T.allowed, T.A, T.B, T.c
    reg_ptr, Ex, Eu, e = T.reg_ptr, T.Ex, T.Eu, T.e
    nx = xt.shape[1]
    nm = A.shape[0]
    nu = B.shape[2]
    n = w.shape[0]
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
