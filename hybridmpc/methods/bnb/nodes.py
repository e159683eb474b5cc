"""Methods layer ('bnb'): the node QPs of the compiled search, and the slots that keep a parent's final state.

A node's rows (:func:`.tree.nested_blocks`) are its parent's and those of its new exact
stage, so its QP resumes from its parent's optimum (:func:`hybridmpc.backends.activeset.resume`, a dual warm
start): the parent's final state -- ``JT``, ``R``, the multipliers, the active positions and
the minimiser -- is kept in a slot until the last of its children has resumed from it. Slots
live in arrays that grow by doubling up to the search's memory budget (``slot_bytes`` of
:func:`.kernel.search`); a node without one is solved cold from its parent's active set.
Measured on the paper's problem (20 states, the persistent solver): N = 10 0.279 -> 0.177 ms
median, N = 20 1.15 -> 0.79 ms, the restricted problem at N = 16 54 -> 29 ms against cold
node QPs warm-started from the parent's active set.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from ..._compile import FASTMATH
from ...backends import activeset
from ...status import INFEASIBLE
from .tree import blocks_ok, nested_blocks

__all__ = ["node_qp", "save", "slot_arrays", "grow_slots", "release", "Callees", "CALLEE"]

#: The compiled functions that the search and its node QPs call through their addresses, each
#: compiled once and linked into no caller (:func:`hybridmpc._compile.function_at`): the search's
#: ``fns`` array holds their addresses at these positions (:func:`.kernel.callee_addresses`).
Callees = namedtuple("Callees", ("solve_in", "resume", "node_qp", "match", "child_bounds", "save"))
CALLEE = Callees(*range(len(Callees._fields)))


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def node_qp(prefix, k, slot, T, at, work, guess, n_guess, ws, slots, cap, fns):
    """Solve the QP of the node ``prefix[:k]`` (a leaf when ``k == N``) over the rows of
    :func:`nested_blocks`: ``(status, value, n_active, n_rows, iq, nea, iterations)``.

    ``T`` the :class:`.tables.SearchTables`, ``at`` the :class:`.tables.StateData`; ``work`` =
    ``(blk, rows, eqrow, w, active)``: the node's blocks and rows (work arrays), whether each row
    is an equality, the minimiser (written) and the active rows of the optimum (written).

    ``slot >= 0``: resume from the final state of an ancestor's QP kept in ``slots`` (its rows
    are the first of this node's; :func:`hybridmpc.backends.activeset.resume`); else a cold solve from the
    unconstrained minimiser, ``guess[:n_guess]`` (global row ids, e.g. the parent's active set)
    taken as active first. The active inequalities of the optimum are written to ``active``;
    ``iq``, ``nea`` describe the final state left in ``ws`` (:func:`save`).

    The solve stops with USER_LIMIT once its dual value reaches ``cap`` (``inf``: never), ``value``
    then the lower bound it reached; the state left in ``ws`` is valid, and the QP goes on where it
    stopped when resumed from a slot it was saved in (no new rows).

    ``fns``: the addresses of :class:`Callees` (the QP solver's ``solve_in`` and ``resume``).
    """
    blk, rows, eqrow, w, active = work
    N, blocks = T.N, T.blocks
    nb = nested_blocks(prefix, k, N, T.common, T.term, T.relax, T.region, T.dyn_eq, blk)
    if not blocks_ok(blk, nb, blocks, at.fixv, T.ftol, at.scale):
        return INFEASIBLE, np.inf, 0, 0, 0, 0, 0
    cnt = 0
    for i in range(nb):
        b = blk[i]
        for r_ in range(blocks[b, 0], blocks[b, 1]):
            rows[cnt] = r_
            eqrow[cnt] = blocks[b, 4] == 1
            cnt += 1
    qp = activeset.QP(T.H, T.J0, at.f, T.Cs, at.d, at.tol)
    if slot < 0:
        solve_in = activeset.solve_in_at(fns[CALLEE.solve_in])
        st, value, it, n_act, iq, nea = solve_in(qp, rows, cnt, eqrow, w, guess, n_guess, active, ws, cap)
        return st, value, n_act, cnt, iq, nea, it
    JT, R, u, act = ws.JT, ws.R, ws.u, ws.act
    sJT, sR, sw, su, sact, sinfo, sval = slots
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
    resume = activeset.resume_at(fns[CALLEE.resume])
    st, value, it, n_act, iq, nea = resume(qp, rows, k_old, cnt, eqrow, w, active, ws, iq, nea, sval[slot], cap)
    return st, value, n_act, cnt, iq, nea, it


@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def save(slots, slot, ws, w, iq, nea, cnt, value):
    """Keep the final state of the last QP (``ws``, ``w``; its objective ``value``) in ``slots[slot]``."""
    JT, R, u, act = ws.JT, ws.R, ws.u, ws.act
    sJT, sR, sw, su, sact, sinfo, sval = slots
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
    sval[slot] = value


@njit(cache=True, fastmath=FASTMATH)
def slot_arrays(cap, n):
    """``cap`` slots for the final states of node QPs with ``n`` variables: ``(JT, R, w, u, act,
    info, value)``, ``info`` = [iq, nea, rows, children that will resume from it]."""
    return (np.empty((cap, n, n)), np.empty((cap, n, n)), np.empty((cap, n)), np.empty((cap, n + 1)),
            np.empty((cap, n + 1), dtype=np.int64), np.zeros((cap, 4), dtype=np.int64), np.empty(cap))


@njit(cache=True, fastmath=FASTMATH)
def grow_slots(slots, cap, n):
    """The slots with twice the capacity, the first ``cap`` copied (their used parts)."""
    new = slot_arrays(2 * cap, n)
    sJT, sR, sw, su, sact, sinfo, sval = slots
    nJT, nR, nw, nu_, nact, ninfo, nval = new
    for q in range(cap):
        iq = sinfo[q, 0]
        for i in range(n):
            nw[q, i] = sw[q, i]
            for j in range(n):
                nJT[q, i, j] = sJT[q, i, j]
        for i in range(iq):
            nu_[q, i] = su[q, i]
            nact[q, i] = sact[q, i]
            for j in range(iq):
                nR[q, i, j] = sR[q, i, j]
        for i in range(4):
            ninfo[q, i] = sinfo[q, i]
        nval[q] = sval[q]
    return new


@njit(cache=True, _nrt=False)
def release(sinfo, slot, free, n_free):
    """One child of ``slot`` has resumed from it; the slot is free once all have (``sinfo`` is
    ``slots[5]``). Returns ``n_free``."""
    if slot >= 0:
        sinfo[slot, 3] -= 1
        if sinfo[slot, 3] == 0:
            free[n_free] = slot
            n_free += 1
    return n_free
