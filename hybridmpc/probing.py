"""Formulations layer: probing -- the modes that the convex hull proves impossible at a state.

A mode ``i`` at stage ``j`` is impossible from ``theta = [u_{-1}; x_0]`` when the continuous
relaxation of the MLD model (:mod:`hybridmpc.mld`) with ``delta[j, i] = 1`` has no feasible
point: no trajectory that meets the constraints (7)-(14) takes mode ``i`` at stage ``j``. Probing
fixes each allowed (stage, mode) in turn, excludes the ones whose relaxation is infeasible, and
repeats with the exclusions in place until a round excludes nothing -- the probing of
mixed-integer presolve (Savelsbergh, "Preprocessing and probing techniques for mixed integer
programming problems", ORSA J. Computing 6(4), 1994), on the convex-hull formulation, whose
relaxation at a fixed mode is the tightest convex one (Marcucci & Tedrake, HSCC 2019). A stage
left with no mode proves the state infeasible.

With ``pairs=True`` it then fixes two (stage, mode) pairs at once: a pair whose relaxation is
infeasible is a *conflict* (no trajectory takes both), and the cut ``delta[j, a] + delta[k, b] <=
1`` joins the LP at once, so later probes see it (the conflict graph of Atamtuerk, Nemhauser &
Savelsbergh, "Conflict graphs in solving integer programming problems", EJOR 121(1), 2000);
single probes then run again with the cuts, and the two alternate until a round of pairs finds
no new conflict or the single probes after it exclude nothing.
A probe whose LP point has both binaries at 1 already witnesses its pair, which is not probed. On
the ball-and-paddle flip from its state at N = 15, single probes leave every middle stage all 7
modes, and one round of pairs (1151 conflicts) lets them empty a stage.

Method 'bnb' takes it as its option ``probe`` (:func:`hybridmpc.methods.bnb.solve_bnb`): its node
bounds relax the later stages far more loosely on general PWA systems (``docs/bnb.md``,
"Relaxation"), so on the ball-and-paddle flip it proves infeasibility only deep in the tree,
where one LP per (stage, mode) proves it at the root. Every probe is one LP of a single HiGHS
model per state (CVXPY's conic data of the relaxation, loaded once; a probe only changes the
bounds of the binaries' columns and is warm-started from the last basis; a simplex: an
infeasible verdict is an exact certificate up to its tolerances, not an interior point's
inaccurate one); a probe that HiGHS does not decide excludes nothing.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .problem import HorizonProblem

__all__ = ["Probed", "probe_modes", "hull_lp", "HullLP", "allowed_table", "PROBE_SOLVER"]

_LOG = logging.getLogger("hybridmpc.probing")

#: The LP solver of the probes (``highspy``, a dependency). Measured on the flip from FLIP_X0
#: (one core, 2026-12-24, scratch scripts calling ``probe_modes``): through CVXPY, a solve per
#: probe, N = 8, 10, 12 were proven infeasible in 0.50, 1.7 and 3.9 s; with one persistent model
#: per state in 0.22, 0.60 and 1.4 s (through bnb's front door, ``benchmarks/flip``: 0.37, 0.59
#: and 1.6 s).
PROBE_SOLVER = "HiGHS"
_CACHE_KEY = "probe:hull"


@dataclass(frozen=True)
class Probed:
    """What probing found at one state.

    Attributes
    ----------
    allowed : (N, n_modes) bool array
        The modes (0-based columns) that no probe excluded at each stage (a subset of the
        problem's allowed modes).
    empty_stage : int or None
        A stage with no mode left (the state is infeasible), else None.
    probes : int
        LPs solved (single and pair probes).
    rounds : int
        Rounds of single probes (the last excluded nothing, or left a stage empty).
    seconds : float
        Wall time.
    excluded : int
        (stage, mode) pairs excluded.
    conflicts : (c, 4) int array
        The pairs found in conflict, rows ``(j, a, k, b)`` with ``j < k`` (0-based modes): no
        trajectory takes mode ``a`` at stage ``j`` and mode ``b`` at stage ``k`` (``pairs=True``;
        none otherwise).
    complete : bool
        False when ``time_limit`` stopped the probing: what it found holds, more may be excluded.
    """

    allowed: np.ndarray
    empty_stage: int | None
    probes: int
    rounds: int
    seconds: float
    excluded: int
    conflicts: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), dtype=np.int64))
    complete: bool = True


class HullLP:
    """The feasibility LP of the hull relaxation at one state as one HiGHS model.

    CVXPY's conic data of the relaxation (``A x + s = b``, ``s`` in the zero cone for the first
    ``dims.zero`` rows, in the nonnegative orthant for the rest) becomes rows ``A x = b`` and
    ``A x <= b`` of a ``highspy.Highs`` model with free columns; a probe fixes the columns of
    ``delta`` (CVXPY's column-major layout) by bounds, a conflict adds a row."""

    def __init__(self, working: HorizonProblem) -> None:
        import cvxpy as cp

        from .mld import model

        self.mld = model(working, "hull")
        relaxed = self.mld.relaxation
        self.delta = next(v for v in relaxed.variables() if v.name() == "delta")
        self.problem = cp.Problem(cp.Minimize(0), relaxed.constraints)
        self.highs = None
        self.cols = np.empty(0, dtype=np.int32)

    def load(self, theta: np.ndarray, boxes) -> None:
        """The LP at ``theta`` (working units) with the reachable ``boxes`` (:func:`.bounds.big_m`)."""
        import cvxpy as cp
        import highspy

        from .errors import ModelError

        self.mld.set_state(theta, boxes)
        data, _, _ = self.problem.get_problem_data(cp.CLARABEL)
        A, b, dims = data["A"].tocsc(), np.asarray(data["b"], dtype=float), data["dims"]
        m, n = A.shape
        if dims.zero + dims.nonneg != m:  # pragma: no cover - the MLD relaxation is linear
            raise ModelError("probing: the hull relaxation has rows that are not linear")
        inf = highspy.kHighsInf
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = n, m
        lp.col_cost_ = np.zeros(n)
        lp.col_lower_, lp.col_upper_ = np.full(n, -inf), np.full(n, inf)
        lp.row_lower_ = np.concatenate([b[:dims.zero], np.full(dims.nonneg, -inf)])
        lp.row_upper_ = b
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n, m
        lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = A.indptr, A.indices, A.data
        highs = highspy.Highs()
        highs.setOptionValue("output_flag", False)
        highs.passModel(lp)
        self.highs = highs
        N, nm = self.delta.shape
        first = data[cp.settings.PARAM_PROB].var_id_to_col[self.delta.id]
        # (stage, mode) -> column, CVXPY's column-major layout of the (N, nm) variable
        self.cols = (first + np.arange(N * nm).reshape(nm, N).T).ravel().astype(np.int32)

    def solve(self, allowed: np.ndarray, fixed: list[tuple[int, int]]) -> np.ndarray | None:
        """The binaries (N, nm) of a feasible point with the modes outside ``allowed`` at 0 and
        those of ``fixed`` at 1; None when HiGHS proves the LP infeasible (an undecided LP gives
        no point: an empty array)."""
        import highspy

        inf = highspy.kHighsInf
        lo = np.where(allowed.ravel(), -inf, 0.0)
        hi = np.where(allowed.ravel(), inf, 0.0)
        nm = allowed.shape[1]
        for j, i in fixed:
            lo[j * nm + i] = hi[j * nm + i] = 1.0
        highs = self.highs
        highs.changeColsBounds(self.cols.size, self.cols, lo, hi)
        highs.run()
        status = highs.getModelStatus()
        if status == highspy.HighsModelStatus.kInfeasible:
            return None
        if status != highspy.HighsModelStatus.kOptimal:
            return np.empty(0)
        return np.asarray(highs.getSolution().col_value)[self.cols].reshape(allowed.shape)

    def cut(self, j: int, a: int, k: int, b: int) -> None:
        """The conflict cut ``delta[j, a] + delta[k, b] <= 1``."""
        import highspy

        nm = self.delta.shape[1]
        cols = np.array([self.cols[j * nm + a], self.cols[k * nm + b]], dtype=np.int32)
        self.highs.addRow(-highspy.kHighsInf, 1.0, 2, cols, np.ones(2))


def allowed_table(problem: HorizonProblem) -> np.ndarray:
    """The problem's allowed modes as an (N, n_modes) bool table (0-based columns)."""
    allowed = np.zeros((problem.horizon, problem.system.n_modes), dtype=bool)
    for j in range(problem.horizon):
        allowed[j, list(problem.allowed_modes(j))] = True
    return allowed


def hull_lp(problem: HorizonProblem, theta: np.ndarray) -> HullLP | None:
    """The hull's feasibility LP of ``problem`` at ``theta`` (caller's units), loaded afresh (a cold
    model without cuts: its LP points, so probing's and a dive's results, are reproducible); None
    when no box is reachable (no stage has a mode). The CVXPY problem is kept in the working
    problem's cache (one canonicalization per problem), the HiGHS model is rebuilt per call."""
    from .bounds import big_m

    theta = np.asarray(theta, dtype=float)
    unit = problem.unit_for(theta)
    working, th = problem.working_at(unit), theta / unit
    lp = working.cache.get(_CACHE_KEY)
    if lp is None:
        lp = working.cache[_CACHE_KEY] = HullLP(working)
    boxes = big_m(working, th)  # (the hull takes the boxes only, as method 'miqp' gives them)
    if boxes.empty:
        return None
    lp.load(th, boxes)
    return lp


class _Deadline:
    """A time limit on probing: :meth:`passed` says when no LP should start (and remembers it)."""

    def __init__(self, time_limit: float | None) -> None:
        self.at = np.inf if time_limit is None else time.perf_counter() + float(time_limit)
        self.stopped = False

    def passed(self) -> bool:
        self.stopped = self.stopped or time.perf_counter() > self.at
        return self.stopped


def _singles(lp: HullLP, allowed: np.ndarray, max_rounds: int, deadline: _Deadline) -> tuple[int | None, int, int]:
    """Rounds of single probes on ``allowed`` (changed in place) until none excludes a mode or the
    ``deadline`` passes: ``(empty_stage, probes, rounds)``."""
    N = allowed.shape[0]
    probes = rounds = 0
    while rounds < max_rounds:
        rounds += 1
        excluded = 0
        for j in range(N):
            for i in np.flatnonzero(allowed[j]):
                if deadline.passed():
                    return None, probes, rounds
                probes += 1
                if lp.solve(allowed, [(j, i)]) is None:
                    allowed[j, i] = False
                    excluded += 1
            if not allowed[j].any():
                return j, probes, rounds
        if excluded == 0:
            break
    return None, probes, rounds


def _pairs(lp: HullLP, allowed: np.ndarray, conflict: np.ndarray, deadline: _Deadline) -> tuple[int, int]:
    """One round of pair probes on ``allowed`` (until the ``deadline`` passes): each new
    conflict marked in ``conflict`` (N, nm, N, nm) and cut at once; ``(new conflicts, probes)``."""
    N, nm = allowed.shape
    witnessed = np.zeros_like(conflict)
    new = probes = 0
    for j in range(N):
        for a in np.flatnonzero(allowed[j]):
            for k in range(j + 1, N):
                for b in np.flatnonzero(allowed[k]):
                    if conflict[j, a, k, b] or witnessed[j, a, k, b]:
                        continue
                    if deadline.passed():
                        return new, probes
                    probes += 1
                    point = lp.solve(allowed, [(j, a), (k, b)])
                    if point is None:
                        conflict[j, a, k, b] = True
                        lp.cut(j, a, k, b)
                        new += 1
                    elif point.size:  # every pair at 1 in this point is feasible (until the next cut)
                        at_one = np.flatnonzero(point.ravel() >= 1.0 - 1e-9)
                        witnessed.reshape(N * nm, N * nm)[np.ix_(at_one, at_one)] = True
    return new, probes


def probe_modes(problem: HorizonProblem, theta: np.ndarray, max_rounds: int = 10, pairs: bool = False,
                time_limit: float | None = None) -> Probed:
    """Probe every allowed (stage, mode) of ``problem`` at ``theta`` on the convex hull (module docstring).

    Parameters
    ----------
    problem : HorizonProblem
    theta : array_like
        ``[u_{-1}; x_0]`` (:meth:`HorizonProblem.theta`), in the caller's units.
    max_rounds : int
        Rounds of single probes at most, each time they run (each probes every mode still
        allowed, with the exclusions so far).
    pairs : bool
        Then probe pairs of (stage, mode) too, with their conflicts as cuts, alternating with
        single probes until a round of pairs finds no new conflict or the single probes after it
        exclude nothing (a quadratic number of LPs: 3278 at N = 15 on the flip, 78 s on one
        core). Each round of pairs is logged (INFO, logger ``hybridmpc.probing``).
    time_limit : float, optional
        Seconds: no LP starts after them (then ``complete`` is False; what was found holds).

    Returns
    -------
    Probed
    """
    t0 = time.perf_counter()
    if time_limit is not None and (isinstance(time_limit, (bool, np.bool_)) or not time_limit > 0):
        from .errors import ModelError

        raise ModelError(f"time_limit: expected a positive number of seconds, got {time_limit!r}")
    N, nm = problem.horizon, problem.system.n_modes
    allowed = allowed_table(problem)
    total = int(allowed.sum())
    lp = hull_lp(problem, theta)
    if lp is None:  # no reachable box: no stage has a mode
        return Probed(np.zeros_like(allowed), 0, 0, 0, time.perf_counter() - t0, total)
    deadline = _Deadline(None if time_limit is None else float(time_limit) - (time.perf_counter() - t0))
    empty, probes, rounds = _singles(lp, allowed, max_rounds, deadline)
    conflict = np.zeros((N, nm, N, nm), dtype=bool)
    while pairs and empty is None and not deadline.stopped:
        new, n = _pairs(lp, allowed, conflict, deadline)
        probes += n
        _LOG.info("probing: %d conflicts among the pairs (%d LPs, %.1f s)", int(conflict.sum()), probes,
                  time.perf_counter() - t0)
        if new == 0:
            break
        before = int(allowed.sum())
        empty, n, r = _singles(lp, allowed, max_rounds, deadline)
        probes, rounds = probes + n, rounds + r
        if int(allowed.sum()) == before:
            break
    return Probed(allowed, empty, probes, rounds, time.perf_counter() - t0, total - int(allowed.sum()),
                  np.argwhere(conflict), empty is not None or not deadline.stopped)
