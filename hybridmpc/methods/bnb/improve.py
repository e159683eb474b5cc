"""Methods layer ('bnb'): improving a feasible answer -- the modes the true system follows, and
windows of stages searched exactly.

Two primal heuristics for problems whose search may stop before it proves anything (contact,
long horizons: the ball-and-paddle flip, ``docs/bnb.md``):

* :func:`follow_modes` -- after a search stopped by a limit: the leaf QP of the modes the true
  system follows under the answer, where they differ from the planned ones on a boundary with
  the same dynamics (cheaper or equal);
* :func:`local_search` -- before the search (option ``improve`` of :func:`.method.solve_bnb`): a local
  search around a feasible sequence in which every window of ``width`` consecutive stages is
  searched exactly by the compiled search, the other stages fixed, and an improvement taken at
  once, in sweeps until one improves nothing.

Both return leaf QPs (16)-(17) of allowed sequences, so their answers are as exact as any leaf's
and are re-simulated by the caller as any answer is.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._common import followed_modes
from . import rules

__all__ = ["follow_modes", "local_search", "Improved", "WIDTH"]

#: The window of :func:`local_search` when the option is True: 2 stages (the flip at N = 20 from the
#: dive's sequence: 91.18 -> 80.09 in 1.1 s through the front door; from its followed modes, in a
#: scratch run, 90.17 -> 80.09 in 4.2 s with 2, the same 80.09 in 4.9 s with 3 and 21 s with 4).
WIDTH = 2


@dataclass(frozen=True)
class Improved:
    """What :func:`local_search` did: the start and final leaf values, the final sequence (0-based),
    sweeps over the windows, windows searched, the compiled search's nodes, seconds, and whether
    the last sweep ran to its end without an improvement (False: stopped by the time limit)."""

    start: float
    value: float
    sequence: tuple[int, ...]
    sweeps: int
    windows: int
    nodes: int
    seconds: float
    complete: bool


def local_search(tree, theta: np.ndarray, sequence: tuple[int, ...], value: float | None, search: Callable,
            allowed: np.ndarray | None = None, width: int = WIDTH, time_limit: float | None = None,
            leaf_kind: str = "lifted") -> Improved:
    """A local search around the feasible ``sequence`` (0-based; its leaf QP's value ``value``, or
    None: found by the search on that one sequence, whose infeasibility ends the local search).

    For each window of ``width`` consecutive stages ``j .. j + width - 1`` in turn, the search
    ``search(seeds, allowed, time_limit)`` (:func:`.method._search_compiled` on ``tree``) runs on
    the sequences that keep every other stage's mode and take any mode ``allowed`` there (the
    problem's allowed modes, or ``allowed`` ((N, n_modes) bool, e.g. probing's)), seeded with the
    current sequence; a cheaper answer (by more than :data:`.rules.PRUNE_TOL` relative) is
    followed (:func:`follow_modes`) and taken at once. Sweeps repeat until one improves nothing or
    ``time_limit`` (seconds) has passed. Each window's tree has ``n_modes**width`` leaves.
    """
    t0 = time.perf_counter()
    N = tree.N
    problem_allowed = tree.tables.allowed
    window_modes = problem_allowed if allowed is None else problem_allowed & np.asarray(allowed, dtype=bool)
    width = max(1, min(int(width), N))
    sweeps, windows, nodes, complete = 0, 0, 0, False

    def only(seq) -> np.ndarray:
        """The allowed table of ``seq`` alone."""
        table = np.zeros_like(problem_allowed)
        table[np.arange(N), list(seq)] = True
        return table

    if value is None:  # the sequence's own leaf: the search on it alone
        out = search([tuple(sequence)], only(sequence), time_limit)
        nodes += out.nodes
        if out.sequence is None:
            return Improved(np.inf, np.inf, tuple(sequence), 0, 0, nodes, time.perf_counter() - t0, False)
        value = out.value
    start = value
    while True:
        sweeps += 1
        better = False
        for j in range(N - width + 1):
            left = None if time_limit is None else time_limit - (time.perf_counter() - t0)
            if left is not None and left <= 0.0:
                return Improved(start, value, tuple(sequence), sweeps, windows, nodes, time.perf_counter() - t0,
                                False)
            fixed = only(sequence)
            fixed[j:j + width] = window_modes[j:j + width]
            out = search([tuple(sequence)], fixed, left)
            windows += 1
            nodes += out.nodes
            if out.sequence is not None and out.value < value - rules.PRUNE_TOL * abs(value):
                sequence, _, value, _, _ = follow_modes(tree, theta, out.sequence, out.inputs, out.value, leaf_kind)
                better = True
        if not better:
            complete = True
            break
    return Improved(start, value, tuple(sequence), sweeps, windows, nodes, time.perf_counter() - t0, complete)


def follow_modes(tree, theta: np.ndarray, sequence: tuple[int, ...], inputs: np.ndarray, value: float,
                 leaf_kind: str, max_steps: int | None = None) -> tuple:
    """Improve an answer that is not proven optimal by the modes the true system follows.

    At a region boundary where two modes' dynamics agree (a contact about to slide, the ball
    leaving the paddle) the planned mode and the mode the true system takes give the same
    states, so the inputs are feasible for the followed sequence too, and its leaf QP (16)-(17)
    costs at most ``value``, often less: the planned mode's region no longer binds. The leaf QP
    of the followed modes is solved, and again from its answer, while the true system follows
    the planned states in other modes and the cost drops by more than :data:`.rules.PRUNE_TOL`
    relative (at most ``max_steps`` QPs, default N). A candidate whose true states leave its plan
    (a boundary where the dynamics jump) is not taken.

    Parameters
    ----------
    sequence : tuple of int
        The answer's modes (0-based).
    inputs : array
        Its inputs, stacked stage by stage (the working problem's units).
    value : float
        Its leaf QP's value.

    Returns
    -------
    tuple
        ``(sequence, inputs, value, steps, backend)``: the cheapest answer found, the number of
        leaf QPs solved, and the backend of the last one taken (None when ``sequence`` stands).
    """
    problem = tree.problem
    x0, u_prev = problem.split_theta(theta)
    tol = problem.feasibility_tol(x0, u_prev)
    allowed = tree.tables.allowed
    followed, same = followed_modes(problem, theta, problem.input_array(inputs), np.add(sequence, 1), tol)
    steps, backend = 0, None
    while same and steps < (tree.N if max_steps is None else max_steps):
        candidate = tuple(int(m) - 1 for m in followed)
        if candidate == tuple(sequence) or not all(allowed[j, m] for j, m in enumerate(candidate)):
            break
        res = tree.resolve(theta, candidate, leaf_kind)
        steps += 1
        if res is None or not res[0] < value - rules.PRUNE_TOL * abs(value):
            break
        followed, same = followed_modes(problem, theta, problem.input_array(res[1]), followed, tol)
        if not same:
            break
        value, inputs, backend = res
        sequence = candidate
    return sequence, inputs, value, steps, backend
