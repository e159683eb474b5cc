"""Methods layer ('bnb'): the search's callees that it calls through their compiled addresses, and their types.

numba compiles a jitted callee into each caller's code: the callee's optimised module is linked
into the caller's and optimised and emitted again with it, at every level of a call chain
(:func:`hybridmpc._compile.function_at`). The search's heavy callees -- the node QP
(:func:`.nodes.node_qp`) with the QP solver under it, the realizability test
(:func:`.tree.match`), the children's bounds (:func:`.tree.child_bounds`), the slots' bookkeeping
(:func:`.nodes.save`) -- are therefore called through their addresses, in the search's ``fns``
array (:data:`.nodes.CALLEE` positions), with the numba types here: each is compiled once, linked
into no caller, and a child process compiles them while the first session's process compiles the
search (:func:`.kernel.compile_search`).
"""

from __future__ import annotations

import numpy as np
from numba import types as nbt

from ..._compile import function_at, function_type
from ...backends import activeset
from . import nodes
from .nodes import CALLEE, Callees
from .tables import StateData, example_tables
from .tree import child_bounds, match

__all__ = ["examples", "NODE_QP_TYPE", "MATCH_TYPE", "CHILD_BOUNDS_TYPE", "SAVE_TYPE", "node_qp_at", "match_at",
           "child_bounds_at", "save_at", "callees", "CALLEE", "Callees"]


def examples():
    """Example arguments of the search's callees: ``(T, ws, qp, at, slots)`` with one variable and
    one row (their types are those of every problem; nothing is run on them)."""
    T = example_tables()
    ws = activeset.workspace.py_func(1, 1)
    qp = activeset.QP(T.H, T.J0, np.zeros(1), T.Cs, np.zeros(1), np.zeros(1))
    at = StateData(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), 1.0, np.zeros((1, 1)))
    return T, ws, qp, at, nodes.slot_arrays.py_func(1, 1)


def _types():
    T, ws, _, at, slots = examples()
    I1, B1, w = np.zeros(2, dtype=np.int64), np.zeros(1, dtype=np.bool_), np.zeros(1)
    return (function_type(nbt.Tuple((nbt.int64, nbt.float64, *(nbt.int64,) * 5)), I1, 0, 0, T, at,
                          (I1, I1, B1, w, I1), I1, 0, ws, slots, 1.0, I1),
            function_type(nbt.boolean, w, 0, at, T, I1, w, w), function_type(nbt.none, 0, 1.0, w, at, T, w),
            function_type(nbt.none, slots, 0, ws, w, 0, 0, 0, 1.0))


#: The numba types of :func:`.nodes.node_qp` (``(prefix, k, slot, T, at, work, guess, n_guess, ws,
#: slots, cap, fns)`` -> ``(status, value, n_active, n_rows, iq, nea, iterations)``), of
#: :func:`.tree.match`, :func:`.tree.child_bounds` and :func:`.nodes.save`, as the search calls them.
NODE_QP_TYPE, MATCH_TYPE, CHILD_BOUNDS_TYPE, SAVE_TYPE = _types()
#: In compiled code, ``node_qp_at(address)`` is the node QP at ``address``; the others likewise.
node_qp_at, match_at, child_bounds_at, save_at = map(function_at, (NODE_QP_TYPE, MATCH_TYPE, CHILD_BOUNDS_TYPE,
                                                                   SAVE_TYPE))


def callees() -> tuple:
    """``(function, numba type)`` of each :class:`.nodes.Callees`, in its order."""
    return ((activeset.solve_in, activeset.SOLVE_IN_TYPE), (activeset.resume, activeset.RESUME_TYPE),
            (nodes.node_qp, NODE_QP_TYPE), (match, MATCH_TYPE), (child_bounds, CHILD_BOUNDS_TYPE),
            (nodes.save, SAVE_TYPE))
