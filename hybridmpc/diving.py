"""Formulations layer: a dive -- a feasible mode sequence found on the convex hull's LP.

A primal heuristic for the hard instances where the search of method 'bnb' finds no feasible
leaf for a long time (the ball-and-paddle flip: its node bounds see the terminal set only near
the leaves). The dive is a depth-first search over the stages in order on the feasibility LP of
the convex-hull relaxation (:mod:`hybridmpc.probing`'s HiGHS model): a node fixes the modes of
its prefix (``delta[j, s_j] = 1``), and its children are the modes of the next stage in
decreasing order of their weight in the node's LP point (the rounding of the relaxation's mode
weights, with backtracking). With every stage fixed the hull's LP is the mode sequence's own
constraints (7)-(14), so a leaf whose LP is feasible is a feasible sequence, to HiGHS's
tolerance; 'bnb' takes it as an incumbent (its leaf QP, re-simulated) and says nothing about
it otherwise. A node whose LP takes more than :data:`ITERATION_LIMIT` simplex iterations is
left (a heuristic makes no claim: a dead end is not a proof).

Measured on the flip from FLIP_X0 at N = 20 (one core, 2026-12-24, ``python benchmarks/flip.py bnb
--dive --horizons 20 --time-limit 300``): a feasible sequence after 1117 LPs in 54 s, where SCIP on
the hull formulation found none in 2400 s (``benchmarks/flip``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .probing import allowed_table, hull_lp

if TYPE_CHECKING:  # pragma: no cover
    from .problem import HorizonProblem

__all__ = ["Dive", "dive", "ITERATION_LIMIT", "MAX_LPS"]

#: Simplex iterations allowed to one LP of a dive below its root (a scratch run on the flip at N =
#: 20: the same sequence after the same 1008 LPs in 84 s with 3000, 408 s without a limit, where
#: some feasible LPs took 6000 iterations and 3 s).
ITERATION_LIMIT = 3000
#: LPs a dive solves at most by default.
MAX_LPS = 5000
_NO_LIMIT = 2**31 - 1  # (HiGHS's default simplex_iteration_limit)


@dataclass(frozen=True)
class Dive:
    """What a dive found.

    Attributes
    ----------
    sequence : tuple of int, or None
        A mode sequence (0-based) whose LP is feasible, or None.
    lps : int
        LPs solved.
    seconds : float
        Wall time.
    complete : bool
        True when the dive searched every branch (no ``max_lps``, ``time_limit`` or iteration
        limit cut it short): with ``sequence`` None the hull's LP then admits no sequence.
    """

    sequence: tuple[int, ...] | None
    lps: int
    seconds: float
    complete: bool


def dive(problem: HorizonProblem, theta: np.ndarray, allowed: np.ndarray | None = None, max_lps: int = MAX_LPS,
         time_limit: float | None = None) -> Dive:
    """A feasible mode sequence by a depth-first dive on the convex hull's LP (module docstring).

    Parameters
    ----------
    problem : HorizonProblem
    theta : array_like
        ``[u_{-1}; x_0]`` (:meth:`HorizonProblem.theta`), in the caller's units.
    allowed : (N, n_modes) bool array, optional
        The modes to dive through (e.g. :class:`hybridmpc.probing.Probed`'s ``allowed``); the
        problem's allowed modes by default.
    max_lps : int
        LPs at most.
    time_limit : float, optional
        Seconds: no LP starts after them.

    Returns
    -------
    Dive
    """
    t0 = time.perf_counter()
    N = problem.horizon
    allowed = allowed_table(problem) if allowed is None else np.asarray(allowed, dtype=bool)
    deadline = np.inf if time_limit is None else t0 + float(time_limit)
    lp = hull_lp(problem, theta)  # (a cold model: its LP points, so its path, are reproducible)
    if lp is None:  # no reachable box: no sequence
        return Dive(None, 0, time.perf_counter() - t0, True)
    root = lp.solve(allowed, [])
    lps = 1
    if root is None or root.size == 0:
        return Dive(None, lps, time.perf_counter() - t0, root is None)

    def order(point: np.ndarray, k: int) -> list[int]:
        """The allowed modes of stage ``k``, heaviest in ``point`` first."""
        return [int(m) for m in np.argsort(-point[k], kind="stable") if allowed[k, m]] if k < N else []

    complete = True
    lp.highs.setOptionValue("simplex_iteration_limit", ITERATION_LIMIT)
    try:
        stack: list[tuple[list[tuple[int, int]], list[int]]] = [([], order(root, 0))]
        while stack:
            prefix, children = stack[-1]
            k = len(prefix)
            if k == N:
                return Dive(tuple(m for _, m in prefix), lps, time.perf_counter() - t0, complete)
            if not children:
                stack.pop()
                continue
            if lps >= max_lps or time.perf_counter() > deadline:
                return Dive(None, lps, time.perf_counter() - t0, False)
            child = prefix + [(k, children.pop(0))]
            point = lp.solve(allowed, child)
            lps += 1
            if point is None:
                continue
            if point.size == 0:  # undecided within the iteration limit: left
                complete = False
                continue
            stack.append((child, order(point, k + 1)))
        return Dive(None, lps, time.perf_counter() - t0, complete)
    finally:
        lp.highs.setOptionValue("simplex_iteration_limit", _NO_LIMIT)
