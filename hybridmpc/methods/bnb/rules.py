"""Methods layer ('bnb'): the rules that the search, the control step and the front door share, written once.

Plain Python (no numba): :mod:`.kernel` and :mod:`.compiled_step` compile the same functions
(``njit(inline='always')`` of them), :mod:`.method` calls them as they are, so each rule has one
text:

* the pruning cut (:func:`cut`) and the closing rule of a node (:func:`closes`), with
  :data:`PRUNE_TOL`;
* the agreement of a re-simulated cost with the search's QP value (:func:`cost_differs`,
  :data:`COST_TOL`), and the proven gap of an answer (:func:`proven_gap`);
* the ``time_limit`` option (:func:`time_limit_value`) and when guessed leaves start
  (:func:`guess_after`, :data:`GUESS_AFTER`, :data:`GUESS_SHARE`);
* how many winners the front door may exclude when their re-solved leaf QP is infeasible
  (:data:`MAX_REJECTED`).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from ...errors import ModelError

__all__ = ["SearchLimits", "limits", "PRUNE_TOL", "COST_TOL", "GUESS_AFTER", "GUESS_SHARE", "NO_GUESS", "MAX_REJECTED",
           "cut", "closes", "cost_differs", "proven_gap", "time_limit_value", "guess_after"]

#: Relative pruning tolerance: a node is pruned when its bound reaches UB - PRUNE_TOL |UB| (UB the
#: incumbent's cost (13), never negative). Relative only: with the floor max(1, |UB|) it had, at
#: a cost of 3.9e-11 (notebooks/03's two-mode loop near the origin) every node was within the
#: tolerance of the first leaf, which was returned 'optimal' 2.3e-4 above the optimum.
PRUNE_TOL = 1e-9
#: Relative agreement required between the re-simulated cost and the search's QP value (the
#: backlash, and the compiled step on a discontinuous system).
COST_TOL = 1e-7
#: Under a time limit, guessed leaves (an early feasible answer) start at this node ...
GUESS_AFTER = 8
#: ... once this share of the time limit has passed (a search that ends well within its limit does
#: not pay for them: on ``humanoid_walls`` at N = 10 under the harness's 10 s limit they had
#: taken the Goldfarb-Idnani steps of one solve from 75 to 203, most guessed leaves infeasible).
GUESS_SHARE = 0.1
#: ``guess_after`` of a search that no limit may stop: never.
NO_GUESS = 1 << 62
#: How many winners whose re-solved leaf QP is infeasible the front door excludes before it gives
#: up (``SolverError``): the search accepts a leaf within its rows' round-off margins, the
#: answer's leaf QP (the condensed QP of :mod:`hybridmpc.condense`, as ``enumerate`` solves it)
#: decides; they differ only on problems infeasible by about 1e-9 of their data.
MAX_REJECTED = 8


#: What may stop the compiled search and how it prunes, by field: ``max_nodes`` (<= 0: no limit),
#: ``time_limit`` (seconds, <= 0: none), ``guess_after`` (:func:`guess_after`), ``prune_tol``
#: (:data:`PRUNE_TOL`), ``clock_id`` (the clock of ``clock_gettime``), ``slot_bytes`` (the memory
#: for node QPs' final states, 0: every node QP cold), ``excluded_from`` (the rows of the search's
#: ``seeds`` from this one on are leaves it must not return, not incumbents: see
#: :data:`MAX_REJECTED`; :data:`NO_GUESS` for none).
SearchLimits = namedtuple("SearchLimits", ("max_nodes", "time_limit", "guess_after", "prune_tol", "clock_id",
                                           "slot_bytes", "excluded_from"))


def limits(max_nodes, time_limit, clock_id, slot_bytes, stoppable: bool = False,
           excluded_from: int = NO_GUESS) -> SearchLimits:
    """The :class:`SearchLimits` of the options ``max_nodes`` and ``time_limit`` (None: none);
    ``stoppable``: a ``progress`` function may stop the search (:mod:`.progress`);
    ``excluded_from``: the first row of the seeds that lists excluded leaves (default: none)."""
    return SearchLimits(int(max_nodes or 0), time_limit_value(time_limit),
                        guess_after(max_nodes, time_limit, stoppable), PRUNE_TOL, int(clock_id), int(slot_bytes),
                        int(excluded_from))


def cut(best_value, prune_tol):
    """The pruning cut of an incumbent ``best_value``: nodes whose bound reaches it are not expanded."""
    return best_value - prune_tol * abs(best_value)


def closes(leaf_value, value, prune_tol):
    """Whether a leaf of value ``leaf_value`` closes a node of bound ``value`` (its relaxed optimum
    is that leaf's true trajectory, up to the pruning tolerance)."""
    return leaf_value <= value + prune_tol * abs(value)


def cost_differs(cost, value):
    """Whether a re-simulated ``cost`` is off the search's QP ``value`` by more than :data:`COST_TOL`
    relative (then the answer is not trusted)."""
    return abs(cost - value) > COST_TOL * max(1.0, abs(value))


def time_limit_value(time_limit) -> float:
    """The ``time_limit`` option in seconds, 0.0 for none (the search's "no limit").

    Raises
    ------
    ModelError
        For a value that is not a positive number.
    """
    if time_limit is None:
        return 0.0
    if isinstance(time_limit, (bool, np.bool_)) or not isinstance(time_limit, (int, float, np.integer, np.floating)) \
            or not time_limit > 0:
        raise ModelError(f"time_limit: expected a positive number of seconds, got {time_limit!r}")
    return float(time_limit)


def guess_after(max_nodes, time_limit, stoppable: bool = False) -> int:
    """From which node on the search tries guessed leaves: from the root under ``max_nodes``, from
    node :data:`GUESS_AFTER` under a time limit alone or a ``progress`` function that may stop it
    (``stoppable``), never when nothing may stop the search (a short search does not pay for
    them). ``max_nodes`` None or 0, ``time_limit`` None or 0: none."""
    if max_nodes:
        return 0
    return GUESS_AFTER if time_limit or stoppable else NO_GUESS


def proven_gap(value: float, bound: float) -> float:
    """The relative gap ``(value - bound) / value`` between a search's answer (its QP value) and the
    lower bound it proved on every mode sequence (``stats[7]`` of :func:`.kernel.search`): 0 when
    the bound reaches the value (as for a search that ran to its end, within :data:`PRUNE_TOL`),
    ``inf`` when nothing is proved (a search stopped before its root's bound, or no answer). Costs
    (13) are never negative, so the gap does not depend on the working unit."""
    if not value < np.inf or not bound > -np.inf:
        return np.inf
    if bound >= value:
        return 0.0
    return (value - bound) / value if value > 0.0 else np.inf
