"""Methods layer ('bnb'): the compiled readers of packed constants (:mod:`.packing`).

Views of an entry of ``(F, I, L)`` by its position (:func:`view1`, :func:`view2`,
:func:`view3`, :func:`scalar`; inlined where they are used), and the search's named tables cut
from their packed form (:func:`unpack_tables`). numba caches them with this file; the cache of
the directory is dropped when a source of it changed (:func:`hybridmpc._compile.purge_stale_cache`,
on import of :mod:`.kernel`).
"""

from __future__ import annotations

from numba import njit

from .tables import TP, SearchTables

__all__ = ["view1", "view2", "view3", "scalar", "unpack_tables"]


@njit(cache=True, inline="always")
def view1(buf, L, k):
    """The 1-D entry ``k`` of the packed constants (``buf``: ``F`` for floats, ``I`` otherwise)."""
    o = L[k, 1]
    return buf[o:o + L[k, 2]]


@njit(cache=True, inline="always")
def view2(buf, L, k):
    """The 2-D entry ``k`` (as :func:`view1`)."""
    o = L[k, 1]
    return buf[o:o + L[k, 2] * L[k, 3]].reshape((L[k, 2], L[k, 3]))


@njit(cache=True, inline="always")
def view3(buf, L, k):
    """The 3-D entry ``k`` (as :func:`view1`)."""
    o = L[k, 1]
    return buf[o:o + L[k, 2] * L[k, 3] * L[k, 4]].reshape((L[k, 2], L[k, 3], L[k, 4]))


@njit(cache=True, inline="always")
def scalar(buf, L, k):
    """The scalar entry ``k`` (as :func:`view1`)."""
    return buf[L[k, 1]]


@njit(cache=True, inline="always")
def unpack_tables(F, I, L):
    """The :class:`.tables.SearchTables` of the packed tables ``(F, I, L)`` (:meth:`.tables.Tables.packed`),
    as views."""
    return SearchTables(
        scalar(I, L, TP.N), scalar(I, L, TP.nm), view2(F, L, TP.H), view2(F, L, TP.J0), view2(F, L, TP.Kf),
        view2(F, L, TP.Yhat), (view1(I, L, TP.Cp), view1(I, L, TP.Ci), view1(F, L, TP.Cv)), view2(F, L, TP.Rt),
        view1(F, L, TP.tol), view2(F, L, TP.Fx), view1(F, L, TP.ftol), view2(I, L, TP.blocks), view1(F, L, TP.ginv),
        scalar(I, L, TP.common), scalar(I, L, TP.term), view1(I, L, TP.relax), view2(I, L, TP.region),
        view2(I, L, TP.dyn_eq), view3(F, L, TP.Xw), view3(F, L, TP.Xt), view2(I, L, TP.allowed) != 0,
        view3(F, L, TP.A), view3(F, L, TP.B), view2(F, L, TP.c), view1(I, L, TP.reg_ptr), view2(F, L, TP.Ex),
        view2(F, L, TP.Eu), view1(F, L, TP.e))
