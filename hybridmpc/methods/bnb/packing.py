"""Methods layer ('bnb'): named constants packed into three arrays, the form compiled code reads.

numba unboxes each argument of a compiled function from Python: a named tuple of 30 arrays
costs about 8 us a call, three arrays 0.6 us. So the search's tables (:data:`.tables.TABLE_LAYOUT`)
and the control step's constants (:data:`.compiled_step.STEP_LAYOUT`) travel as ``(F, I, L)``
(:func:`pack`): the floats, the integers and booleans, and a row per entry locating it. The
compiled readers (:mod:`.readers`) cut views by an entry's position, which
:func:`positions` names. Plain Python (no numba).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

__all__ = ["pack", "positions", "example", "flat", "FLOAT", "INT", "BOOL"]

#: The kinds of an entry (column 0 of ``L``).
FLOAT, INT, BOOL = 0, 1, 2


def positions(name: str, layout: tuple) -> tuple:
    """The position of each entry of ``layout`` (``(name, ndim, kind)`` triples), by name: a named
    tuple of ints (``P.H`` is the row of ``L`` that locates ``H``), which numba reads as constants."""
    return namedtuple(name, [entry[0] for entry in layout])(*range(len(layout)))


def example(layout: tuple) -> dict:
    """A value of each entry of ``layout`` with its kind and number of dimensions (zeros; a
    scalar as a Python int, float or bool): the types compiled code is compiled for, without data."""
    dtypes = {"f": float, "i": np.int64, "b": np.bool_}
    out = {}
    for name, ndim, kind in layout:
        a = np.zeros((1,) * ndim, dtype=dtypes[kind])
        out[name] = a if ndim else a.item()
    return out


def flat(args: tuple) -> tuple:
    """``args`` with each tuple among them (e.g. the compressed rows ``Cs``) spliced in."""
    return tuple(x for a in args for x in (a if isinstance(a, tuple) else (a,)))


def pack(values: dict, layout: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The constants ``values`` (name -> scalar or array) of ``layout`` as ``(F, I, L)``.

    ``layout`` lists ``(name, ndim, kind)``, ``kind`` 'f' (float), 'i' (integer) or 'b' (boolean).
    ``F`` holds the floats, ``I`` the integers and booleans (int64), and row ``k`` of ``L`` is
    ``[FLOAT, INT or BOOL, offset, shape (up to 3, padded with 1)]`` for entry ``k`` of ``layout``.
    The views cut from them are C-contiguous, the types the compiled code is compiled for.

    Raises
    ------
    ValueError
        When an entry's number of dimensions or kind is not the layout's.
    """
    floats, ints, rows = [], [], []
    n_f = n_i = 0
    for name, ndim, want in layout:
        a = np.asarray(values[name])
        if a.ndim != ndim:
            raise ValueError(f"pack: {name} has {a.ndim} dimensions, the layout says {ndim}")
        have = "i" if a.dtype.kind == "u" else a.dtype.kind
        if have != want:
            raise ValueError(f"pack: {name} has dtype {a.dtype}, the layout says kind {want!r}")
        kind = {"f": FLOAT, "i": INT, "b": BOOL}[want]
        if kind == FLOAT:
            floats.append(a.astype(float).ravel())
            offset, n_f = n_f, n_f + a.size
        else:
            ints.append(a.astype(np.int64).ravel())
            offset, n_i = n_i, n_i + a.size
        rows.append([kind, offset, *a.shape, *(1,) * (3 - ndim)])
    return (np.concatenate(floats) if floats else np.zeros(0), np.concatenate(ints) if ints else
            np.zeros(0, dtype=np.int64), np.array(rows, dtype=np.int64).reshape(-1, 5))
