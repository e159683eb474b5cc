"""Methods layer ('bnb'): :func:`solve_bnb` and :func:`prepare` -- options, the per-problem cache, checks.

Method 'bnb' is an exact best-first branch and bound over mode prefixes of the horizon problem
(7)-(14): a node's lower bound is the lifted QP of the cost (13) in which the prefix's stages
follow their modes exactly ((4)-(6)) and the later stages a relaxation valid in every allowed
mode (:mod:`hybridmpc.relaxation`); a leaf is the QP (16)-(17) of its sequence. Full notes
(why the bounds are valid, the lifted coordinates, the search, measured numbers): ``docs/bnb.md``.

This module validates the method's options and incumbents, keeps the per-problem data
(:class:`.tables.Tables`, the DAQP workspaces of re-solved leaves) in ``problem.cache``, runs the
compiled search (:mod:`.kernel`, imported with numba on first use), and checks the answer by
re-simulation before it is returned.
"""

from __future__ import annotations

import functools
import time
from typing import TYPE_CHECKING

import numpy as np

from ...errors import ModelError, SolverError
from ...problem import HorizonProblem, Solution
from ...status import INFEASIBLE, NAMES, SOLVER_ERROR, USER_LIMIT
from ...systems import BacklashSystem
from .._common import finish, raise_infeasible
from . import rules
from .improve import WIDTH, follow_modes, local_search
from .progress import _LOG, LIVE, check_progress, live_array, watching  # (_LOG: the dive's, improve's results too)
from .rules import PRUNE_TOL  # (re-exported)
from .tables import TP, Tables

if TYPE_CHECKING:  # pragma: no cover
    from ...diving import Dive
    from ...probing import Probed
    from .improve import Improved
    from .leaves import Outcome, StateTerms
    from .tables import SearchTables

__all__ = ["solve_bnb", "prepare", "shift_modes", "PRUNE_TOL", "LEAF_KINDS", "ENGINES"]

_CACHE_KEY = "bnb"
LEAF_KINDS = ("lifted", "condensed")
ENGINES = ("auto", "compiled")
#: Leaves kept with their DAQP workspaces per problem (about 30 kB each at N = 15); past it the
#: cache is emptied and refilled on demand.
MAX_CACHED = 20000
#: ``Solution.solver`` of the compiled engine: its node QPs are the library's own Goldfarb–Idnani
#: solver (:mod:`.activeset`).
ACTIVESET = "hybridmpc-activeset"
#: The compiled control step's compilation, run by the child process that compiles the search's
#: callees while the first search compiles, after them (:func:`.kernel.compile_search`;
#: :func:`.compiled_step.compile_step` waits for it), and its part's name.
STEP_COMPILATION = "from hybridmpc.methods.bnb.compiled_step import compile_step; compile_step(on_compile=lambda: None)"
STEP_PART = "bnb control step"


@functools.cache
def _kernel():
    """:mod:`.kernel`, imported (with numba) on first use."""
    from . import kernel

    return kernel


@functools.cache
def _leaves():
    """:mod:`.leaves` (the leaf QPs by DAQP), imported on first use."""
    from . import leaves

    return leaves


class ProblemCache:
    """The per-problem cache of method 'bnb' (in ``problem.cache['bnb']``, :func:`problem_cache`): the tables,
    the DAQP workspaces of re-solved leaves, the node bound, whether the search is compiled for it."""

    def __init__(self, problem: HorizonProblem) -> None:
        self.problem = problem
        self.tables = tables = Tables(problem)
        self.N = N = problem.horizon
        self.leaves: dict[tuple[str, tuple[int, ...]], object] = {}
        self.allowed = tables.lifted.allowed
        self.n_sequences = problem.n_sequences
        self.default_leaves = "condensed" if tables.regularization else "lifted"
        self.no_seeds = np.zeros((0, N), dtype=np.int64)
        self.compiled = False  # whether the compiled search was made ready for these tables' types

    @functools.cached_property
    def node_bound(self) -> int:
        """A proven bound on the nodes of any solve: the number of allowed prefixes (lengths 0 .. N).

        Each prefix is pushed once, when its parent is expanded (the root once), and popped at
        most once, so no search pops more nodes; the QPs are at most twice as
        many plus the incumbents (each node's QP and the leaf of its matched modes). It is the
        worst case of the tree, the state decides how much of it a search sees: on the paper's
        problem the compiled control step popped at most 37 of 364 nodes at N = 5 and 49 of
        88,573 at N = 10 (``benchmarks/control_step/steps.csv``, 20 states x 40 steps).
        """
        total, level = 1, 1
        for j in range(self.N):
            level *= len(self.allowed[j])
            total += level
        return total

    @functools.cached_property
    def unavailable(self) -> str:
        """Why the compiled search does not apply here ('' when it does; :func:`solve_bnb` raises it)."""
        if not _kernel().HAS_CLOCK:  # pragma: no cover - platform without clock_gettime
            return ("the C library has no clock_gettime (the compiled search's clock for time_limit; "
                    "every POSIX system has it)")
        if self.problem.system.n_modes ** self.N >= 2 ** 62:
            return (f"n_modes**N = {self.problem.system.n_modes}**{self.N} >= 2**62: the compiled search codes "
                    f"leaves as int64 (use a shorter horizon, or method 'miqp')")
        return ""

    @functools.cached_property
    def search_tables(self) -> SearchTables:
        """The tables by name (:class:`.tables.SearchTables`; the Hessian factored on first use)."""
        return self.tables.search_tables()

    @functools.cached_property
    def packed_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tables packed as :func:`.kernel.search` takes them, ``(F, I, L)`` (:meth:`.tables.Tables.packed`)."""
        return self.tables.packed()

    def packed_allowing(self, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:attr:`packed_tables` with the search's allowed modes cut down to ``allowed`` ((N, n_modes)
        bool; the relaxations and row blocks stay those of the problem's allowed modes, valid for
        any subset)."""
        F, I, L = self.packed_tables
        I = I.copy()
        o, N, nm = L[TP.allowed, 1], L[TP.allowed, 2], L[TP.allowed, 3]
        I[o:o + N * nm] = (self.tables.allowed & np.asarray(allowed, dtype=bool)).ravel()
        return F, I, L

    def terms(self, theta: np.ndarray) -> StateTerms:
        """The per-state data of every QP of the tree at ``theta``."""
        return _leaves().StateTerms(self.tables, theta)

    def leaf(self, sequence: tuple[int, ...], kind: str):
        key = (kind, sequence)
        leaf = self.leaves.get(key)
        if leaf is None:
            if len(self.leaves) >= MAX_CACHED:
                self.leaves.clear()
            leaves = _leaves()
            leaf = leaves.NodeQP(self.tables, sequence) if kind == "lifted" \
                else leaves.CondensedLeaf(self.problem, sequence)
            self.leaves[key] = leaf
        return leaf

    def resolve(self, theta: np.ndarray, sequence: tuple[int, ...], kind: str) -> tuple | None:
        """The leaf QP of ``sequence`` (0-based) solved as ``kind`` asks at ``theta``:
        ``(value, inputs, backend)`` (``inputs`` stacked stage by stage), None when infeasible.
        (The compiled search ranks lifted leaves; its winner is re-solved this way.)"""
        terms = self.terms(theta)
        leaf = self.leaf(sequence, kind)
        res = leaf.solve(terms)
        if res is None:
            return None
        return res[0], leaf.inputs(res[1], terms), leaf.backend


def problem_cache(problem: HorizonProblem) -> ProblemCache:
    """The :class:`ProblemCache` of ``problem`` (built on first use)."""
    tree = problem.cache.get(_CACHE_KEY)
    if tree is None:
        tree = problem.cache[_CACHE_KEY] = ProblemCache(problem)
    return tree


def prepare(problem: HorizonProblem, leaves: str | None = None) -> None:
    """Build the problem's tables and compile (or load) the search ahead of the first solves.

    Call it where a benchmark builds a method's model (e.g. 'enumerate' builds its condensed
    QPs): it changes timings, never results. ``leaves`` is checked as :func:`solve_bnb` checks it.
    """
    if leaves is not None and leaves not in LEAF_KINDS:
        raise ModelError(f"leaves: expected one of {LEAF_KINDS}, got {leaves!r}")
    tree = problem_cache(problem)
    if not tree.unavailable:
        # the tables, and the search's compilation (once per process; cached on disk)
        _search_compiled(tree, np.zeros(tree.tables.nt), [], None, None, leaves or tree.default_leaves)


def shift_modes(problem: HorizonProblem) -> list[int]:
    """The modes (0-based) tried at the last stage of a shifted plan: the dead zone for the backlash
    (the shifted plan ends at ``z = 0`` (12) and the dead zone holds it), where it is allowed there;
    every mode allowed at the last stage otherwise. (:class:`.solver.BnBSolver` and the compiled step.)"""
    last = list(problem.allowed_modes(problem.horizon - 1))
    hold = BacklashSystem.DEADZONE - 1
    if isinstance(problem.system, BacklashSystem) and hold in last:
        return [hold]
    return last


def _incumbents(problem: HorizonProblem, incumbent) -> list[tuple[int, ...]]:
    """Validate the ``incumbent`` option: one sequence or several, 1-based modes, allowed ones."""
    if incumbent is None:
        return []
    if isinstance(incumbent, str):
        raise ModelError(f"incumbent: expected a mode sequence (N = {problem.horizon} mode numbers), a list of them "
                         f"or 'dive', got {incumbent!r}")
    arr = incumbent
    if isinstance(arr, np.ndarray):
        arr = arr.tolist()
    try:
        seqs = list(arr)
    except TypeError:
        raise ModelError(f"incumbent: expected a mode sequence (N = {problem.horizon} mode numbers) or a list "
                         f"of them, got {incumbent!r}") from None
    if seqs and not isinstance(seqs[0], (list, tuple, np.ndarray)):
        seqs = [seqs]
    out = []
    for s in seqs:
        s = list(np.asarray(s).tolist()) if isinstance(s, np.ndarray) else list(s)
        if len(s) != problem.horizon:
            raise ModelError(f"incumbent: expected mode sequences of length N = {problem.horizon}, got {s!r}")
        seq = []
        for j, m in enumerate(s):
            integral = isinstance(m, (int, np.integer)) or (isinstance(m, float) and m.is_integer())
            if isinstance(m, (bool, np.bool_)) or not integral:
                raise ModelError(f"incumbent: expected integer mode numbers (1-based), got {m!r} in {s!r}")
            if int(m) - 1 not in problem.allowed_modes(j):
                raise ModelError(f"incumbent: mode {int(m)} is not allowed at stage {j} (allowed: "
                                 f"{[i + 1 for i in problem.allowed_modes(j)]}) in {s!r}")
            seq.append(int(m) - 1)
        out.append(tuple(seq))
    return out


def _improve_width(improve, diving: bool) -> int:
    """The window of the ``improve`` option (0: off); None is on with a dive."""
    if improve is None:
        improve = diving
    if isinstance(improve, (bool, np.bool_)):
        return WIDTH if improve else 0
    if not isinstance(improve, (int, np.integer)) or improve < 1:
        raise ModelError(f"improve: expected True, False or a window width (a positive integer), got {improve!r}")
    return int(improve)


def solve_bnb(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
              incumbent=None, max_nodes: int | None = None, time_limit: float | None = None,
              leaves: str | None = None, engine: str = "auto", progress=None, progress_every: float = 1.0,
              probe: bool | str = False, improve: bool | int | None = None) -> Solution:
    """Exact best-first branch and bound over mode prefixes with relaxed-stage QP bounds (``docs/bnb.md``).

    Parameters
    ----------
    solver : {'daqp'}, optional
        The QP backend of re-solved leaves (only DAQP: their workspaces are kept between
        solves); the search solves its node QPs itself.
    incumbent : sequence of int, or list of them, or 'dive', optional
        Mode sequences (1-based modes, length N) solved first for an upper bound, e.g. the
        previous step's optimal sequence shifted by one. They change the work, not the result.
        ``'dive'``: find one first by a dive on the convex hull's LP
        (:func:`hybridmpc.diving.dive`) through the modes that probing leaves (``probe``; the
        single probes of ``probe=True`` when it is off), for a search that may not find a
        feasible leaf within its limits (the ball-and-paddle flip at N = 20: a sequence after
        1117 LPs, 54 s, where SCIP found none in 2400 s); ``extra['dive']`` holds the
        :class:`~hybridmpc.diving.Dive`. ``time_limit`` covers the dive.
    max_nodes : int, optional
        Stop after this many nodes with the best sequence found (status 'user_limit'); a
        :class:`SolverError` if none was found by then.
    time_limit : float, optional
        Seconds; the same as ``max_nodes`` when the search runs out of time (checked at every
        node, so the overrun is one QP).
    leaves : {'lifted', 'condensed'}, optional
        How a full sequence is solved: the lifted QP (default) or the condenser's
        :class:`~hybridmpc.condense.ModeSequenceQP` (default when the lifted Hessian is singular).
    engine : {'auto', 'compiled'}
        Kept for compatibility: the one engine is the compiled search
        (:mod:`hybridmpc.methods.bnb.kernel`: the search in numba, node QPs by the library's
        Goldfarb–Idnani solver on the shared Hessian). Its answer is re-simulated; a numerical
        failure, no feasible sequence, infeasible inputs or (for the backlash) a re-simulated
        cost off the search's QP value by more than :data:`.rules.COST_TOL` relative run the
        search once more with every node QP solved cold (``slot_bytes = 0``) before the error is
        raised. 'python' (the former DAQP-driven engine) was removed (issue 26): it duplicated
        the search with policies of its own. With a regularised lifted Hessian
        (``docs/bnb.md``) the search ranks leaves by their lifted QPs and the winner is re-solved
        as ``leaves`` says (the condensed QP by default). ``extra['engine']`` is 'compiled'.
    progress : callable or True, optional
        While the search runs, every ``progress_every`` seconds: called with a
        :class:`~hybridmpc.methods.bnb.progress.Progress` (nodes, incumbent, bound, gap, seconds;
        costs in the units the search works in, the caller's unless the state needed another
        working unit, :meth:`HorizonProblem.unit_for`); when it returns True the search stops
        and returns its best answer with its proven gap (status 'user_limit'), as ``time_limit``
        does. True: log it instead (INFO records of the logger ``hybridmpc.methods.bnb``).
    progress_every : float
        Seconds between two reports (default 1).
    probe : bool or 'pairs'
        Before the search, probe every allowed (stage, mode) on the convex hull of the MLD model
        (:func:`hybridmpc.probing.probe_modes`: one feasibility LP each, HiGHS, in rounds until
        none is excluded) and search only the modes left; a stage left with none proves the state
        infeasible without a search. It pays where the node bounds are loose and the constraints
        tight (the ball-and-paddle flip: its infeasibility at N = 8, 10 and 12 proved in 0.37, 0.59
        and 1.6 s, ``docs/bnb.md``, "Probing"); it costs milliseconds per (stage, mode), far
        more than a search on the paper's problem. ``'pairs'``: pairs of (stage, mode) too, their
        conflicts cut from the LP (``probe_modes(..., pairs=True)``; a quadratic number of LPs:
        the flip at N = 15 proved infeasible in 78 s). ``time_limit`` covers the probing (no LP
        starts after it) and the search gets what is left. ``extra['probe']`` holds the
        :class:`~hybridmpc.probing.Probed` (None without probing).
    improve : bool or int, optional
        Before the search, improve the first incumbent (the ``incumbent`` option's first sequence,
        or the dive's; a :class:`ModelError` without either) by a local search
        (:func:`.improve.local_search`): every window of ``improve`` consecutive stages
        (:data:`.improve.WIDTH` = 2 for True) searched exactly with the other stages' modes fixed,
        an improvement taken at once, in sweeps until one improves nothing; the search then
        starts from the improved sequence. Default: on with ``incumbent='dive'``
        (the flip at N = 20: the dive's 91.18 to 80.09 in 1.1 s), off otherwise. ``time_limit``
        covers it; ``max_nodes`` counts the main search's nodes only (the windows' are in
        ``extra['improve'].nodes``). ``extra['improve']`` holds the :class:`~.improve.Improved`
        (None without it). The dive's and the improvement's results are logged (INFO, logger
        ``hybridmpc.methods.bnb``, as ``progress=True`` logs the search's progress).

    Returns
    -------
    Solution
        ``solver`` names the QP solver of the answer: 'hybridmpc-activeset' (compiled engine,
        lifted leaves: every QP by :mod:`hybridmpc.backends.activeset`),
        'hybridmpc-activeset+daqp' (compiled search, the winning leaf re-solved by DAQP as
        ``leaves`` asks; '+clarabel' in the rare case that DAQP failed on it and Clarabel solved
        it). ``n_qp`` QPs solved (nodes and leaves);
        ``extra``: ``nodes`` (nodes popped), ``child_pruned`` (children discarded by their dual
        bound without a QP), ``lower_bound`` (the root relaxation), ``qp_value`` (the optimum as
        the QP gives it), ``incumbent_value`` (the upper bound from the ``incumbent`` option
        before the search, inf without one), ``node_bound`` (a proven bound on ``nodes``: the
        number of allowed prefixes, every one popped at most once; :attr:`ProblemCache.node_bound`),
        ``regularization`` (``docs/bnb.md``), ``leaves``, ``qp_iterations`` (the Goldfarb-Idnani
        steps -- constraint additions and drops -- of the search's QPs), ``deferred`` (node QPs
        stopped once their dual value passed the next node's bound and pushed back, resumed if
        popped again), ``gap`` (the proven relative gap ``(qp_value - bound) / qp_value``, the
        bound the least of the nodes left open: at most :data:`.rules.PRUNE_TOL` for a search that
        ran to its end, the distance to the optimum that is proved when ``max_nodes`` or
        ``time_limit`` stopped it (status 'user_limit'), ``inf`` when it stopped before the root's
        bound; :func:`.rules.proven_gap`), ``engine``, ``probe`` and ``dive`` (what the options
        ``probe`` and ``incumbent='dive'`` found, else None), ``improve`` (what the option ``improve``
        did, else None), ``excluded_sequences`` (winners of the search
        whose leaf QP, re-solved as ``leaves`` asks, was infeasible: excluded and searched again,
        up to :data:`.rules.MAX_REJECTED`; 1-based), ``follow_qps`` (leaf QPs solved after a search
        stopped by a limit, along the modes the true system follows under its answer: where they
        differ from the planned ones at boundaries on which the dynamics agree, their QP is
        cheaper or equal; :func:`follow_modes`; 0 for a search that ran to its end).

    Raises
    ------
    InfeasibleError
        When no allowed mode sequence is feasible.
    ModelError
        For bad option values, ``engine='python'``, or a problem the compiled search does not
        apply to (:attr:`ProblemCache.unavailable`: no ``clock_gettime``, ``n_modes**N >= 2**62``).
    SolverError
        When the search failed numerically twice, or stopped (``max_nodes``, ``time_limit``)
        before it found a feasible sequence.
    """
    theta = problem.check_theta(theta)
    if solver not in (None, "daqp"):
        raise ModelError(f"solver: expected 'daqp' (or None) for method 'bnb', got {solver!r}")
    if max_nodes is not None and (isinstance(max_nodes, (bool, np.bool_))
                                  or not isinstance(max_nodes, (int, np.integer)) or max_nodes < 1):
        raise ModelError(f"max_nodes: expected a positive integer, got {max_nodes!r}")
    rules.time_limit_value(time_limit)  # (validated)
    if leaves is not None and leaves not in LEAF_KINDS:
        raise ModelError(f"leaves: expected one of {LEAF_KINDS}, got {leaves!r}")
    if engine == "python":
        raise ModelError("engine: 'python' was removed (issue 26): 'bnb' has one engine, the compiled search "
                         "(engine='compiled', the default); method 'enumerate' is the reference for its answers")
    if engine not in ENGINES:
        raise ModelError(f"engine: expected one of {ENGINES}, got {engine!r}")
    check_progress(progress, progress_every)
    if not isinstance(probe, (bool, np.bool_)) and not (isinstance(probe, str) and probe == "pairs"):
        raise ModelError(f"probe: expected True, False or 'pairs', got {probe!r}")
    diving = isinstance(incumbent, str) and incumbent == "dive"
    width = _improve_width(improve, diving)
    seeds = [] if diving else _incumbents(problem, incumbent)
    if width and not diving and not seeds:
        raise ModelError("improve: improves an incumbent; give one (incumbent= a mode sequence, or 'dive')")
    tree = problem_cache(problem)
    if tree.unavailable:
        raise ModelError(f"method 'bnb' does not apply to this problem: {tree.unavailable}")
    leaf_kind = leaves or tree.default_leaves
    t0 = time.perf_counter()
    probed = None
    if probe or diving:  # (a dive goes through the modes the single probes leave, at least)
        from ...probing import probe_modes

        probed = probe_modes(problem, theta, pairs=probe == "pairs", time_limit=time_limit)
        if probed.empty_stage is not None:
            cuts = f", {len(probed.conflicts)} conflicting pairs cut" if len(probed.conflicts) else ""
            raise_infeasible(problem, theta, f"probing the convex hull of the MLD model ({probed.probes} LPs{cuts}) "
                                             f"excluded every mode of stage {probed.empty_stage}")
    dived = None
    if diving:
        from ...diving import dive

        left = None if time_limit is None else max(float(time_limit) - (time.perf_counter() - t0), 1e-9)
        dived = dive(problem, theta, None if probed is None else probed.allowed, time_limit=left)
        seeds = [] if dived.sequence is None else [dived.sequence]
        _LOG.info("bnb: the dive %s after %d LPs, %.1f s", "found a sequence" if seeds else "found none", dived.lps,
                  dived.seconds)
    improved = None
    if width and seeds:
        def search(s, allowed, limit):
            return _search_compiled(tree, theta, s, None, limit, leaf_kind, allowed=allowed)

        left = None if time_limit is None else max(float(time_limit) - (time.perf_counter() - t0), 1e-9)
        improved = local_search(tree, theta, seeds[0], None, search, None if probed is None else probed.allowed,
                                width, left, leaf_kind)
        if improved.value < np.inf:
            seeds = [improved.sequence] + [q for q in seeds if q != improved.sequence]
        _LOG.info("bnb: improve %.6g -> %.6g in %.1f s (%d windows of %d stages, %d sweeps)", improved.start,
                  improved.value, improved.seconds, improved.windows, width, improved.sweeps)
    check = isinstance(problem.system, BacklashSystem)
    # (what probing and the dive took is the search's less; a limit they used up stops the search at
    # its first node)
    limit = None if time_limit is None else max(float(time_limit) - (time.perf_counter() - t0), 1e-9)
    for slot_bytes in (_kernel().SLOT_BYTES, 0):  # a numerical failure: once more, every node QP cold
        out = _search_compiled(tree, theta, seeds, max_nodes, limit, leaf_kind, slot_bytes, progress, progress_every,
                               None if probed is None else probed.allowed)
        if out.status not in (NAMES[SOLVER_ERROR], NAMES[INFEASIBLE]):
            sol = _conclude(problem, tree, theta, out, t0, max_nodes, time_limit, leaf_kind, check, probed, dived,
                            improved)
            if sol is not None:
                return sol
        if out.stopped:
            break
        if time_limit is not None:
            limit = float(time_limit) - (time.perf_counter() - t0)
            if limit <= 0.0:
                break
    if out.status == NAMES[INFEASIBLE]:
        within = "" if not out.rejected else (
            f" (the mode sequences {[[m + 1 for m in s] for s in out.rejected]} meet the constraints only within "
            f"the search's round-off margins: their leaf QPs are infeasible)")
        raise_infeasible(problem, theta, f"branch and bound over the {tree.n_sequences} mode sequences "
                                         f"found none feasible{within}")
    raise SolverError(f"bnb: the compiled search failed numerically ({out.status}, or an answer that failed "
                      f"its re-simulation), also with every node QP solved cold")


def _conclude(problem: HorizonProblem, tree: ProblemCache, theta: np.ndarray, out: Outcome, t0: float,
              max_nodes: int | None, time_limit: float | None, leaf_kind: str, check: bool,
              probed: Probed | None = None, dived: Dive | None = None, improved: Improved | None = None):
    """The :class:`Solution` of a search (re-simulated by :func:`finish`), or the error it calls for.

    With ``check`` (the backlash) None instead of a Solution the caller should not trust: inputs
    that :func:`finish` finds infeasible, or a re-simulated cost that differs from the search's QP
    value by more than ``COST_TOL`` relative. (The backlash (3) is
    continuous, so a leaf's QP value is the cost of its inputs; a discontinuous PWA system can
    leave a region boundary in the other mode when re-simulated, and there the two differ.)
    """
    elapsed = time.perf_counter() - t0
    if out.sequence is None:
        if out.status == NAMES[USER_LIMIT]:
            limit = f"max_nodes = {max_nodes} nodes" if time_limit is None or out.nodes == max_nodes \
                else f"time_limit = {time_limit:g} s"
            limit = "before the progress function stopped the search" if out.stopped else f"within {limit}"
            raise SolverError(f"bnb: no feasible mode sequence found {limit}")
        raise_infeasible(problem, theta, f"branch and bound over the {tree.n_sequences} mode sequences "
                                         f"found none feasible")
    extra = {"nodes": out.nodes, "child_pruned": out.child_pruned, "lower_bound": out.root_bound,
             "qp_value": out.value, "incumbent_value": out.first_ub, "node_bound": tree.node_bound,
             "regularization": tree.tables.regularization,
             "leaves": leaf_kind, "qp_iterations": out.iterations, "deferred": out.deferred, "engine": "compiled",
             "path": "full", "gap": out.gap, "probe": probed, "dive": dived, "improve": improved,
             "excluded_sequences": [tuple(m + 1 for m in s) for s in out.rejected], "follow_qps": out.followed}
    try:
        sol = finish(problem, theta, out.inputs, out.sequence, method="bnb", solver=out.solver, status=out.status,
                     solve_time=elapsed, n_sequences=tree.n_sequences, n_qp=out.n_qp, extra=extra)
    except SolverError:  # (e.g. a BoundaryMismatch of a discontinuous PWA system: the front door decides)
        if check:
            return None
        raise
    if check and rules.cost_differs(sol.cost, out.value):
        return None
    return sol


def _search_compiled(tree: ProblemCache, theta: np.ndarray, seeds: list, max_nodes: int | None,
                     time_limit: float | None, leaf_kind: str, slot_bytes: int | None = None, progress=None,
                     progress_every: float = 1.0, allowed: np.ndarray | None = None) -> Outcome:
    """The search of :mod:`.kernel` (its status 'solver_error' also when the re-solved leaf failed),
    its progress reported to ``progress`` (:func:`.progress.watching`); ``allowed`` ((N, n_modes)
    bool, a subset of the problem's allowed modes, e.g. probing's): the modes its nodes branch on.

    The search ranks leaves by their lifted QPs, within its rows' round-off margins; the answer is
    the leaf QP that ``leaf_kind`` names (the condensed QP (16)-(17), as 'enumerate' solves it).
    A winner whose re-solved QP is infeasible (a problem infeasible by about 1e-9 of its data) is
    excluded and the search run again, up to :data:`.rules.MAX_REJECTED` times; the counts are
    those of every run."""
    kernel = _kernel()
    slot_bytes = kernel.SLOT_BYTES if slot_bytes is None else slot_bytes
    if not tree.compiled:  # once per problem: compiled (or loaded) for its tables' types
        # (announced once per process)
        kernel.compile_search(lambda: tree.packed_tables, also=(STEP_PART, STEP_COMPILATION))
        tree.compiled = True
    F, I, L = tree.packed_tables if allowed is None else tree.packed_allowing(allowed)
    resolves = leaf_kind != "lifted" or tree.tables.regularization
    t0 = time.perf_counter()
    rejected: list[tuple[int, ...]] = []
    counts = np.zeros(4)  # nodes, n_qp, iterations, deferred of the runs before the last
    first = None  # the first run's root bound and first upper bound
    while True:
        seed_arr = np.array(seeds + rejected, dtype=np.int64) if seeds or rejected else tree.no_seeds
        limit = None if time_limit is None else max(time_limit - (time.perf_counter() - t0), 1e-9)
        limits = rules.limits(max_nodes, limit, kernel.CLOCK_ID, slot_bytes, callable(progress),
                              excluded_from=len(seeds))  # (the rows after the seeds: the rejected)
        live = live_array()
        with watching(live, progress, progress_every):
            code, seq, w, value, stats = kernel.search(theta, seed_arr, limits, F, I, L, kernel.callee_addresses(),
                                                       live)
        nodes, n_qp, child_pruned, root, first_ub, iterations, deferred, proven = stats.tolist()
        first = (root, first_ub) if first is None else first
        root, first_ub = first
        root = None if root != root else root
        sequence = inputs = None
        solver = ACTIVESET
        if value < np.inf and code != SOLVER_ERROR:
            sequence = tuple(seq.tolist())
            inputs = w[:tree.N * tree.tables.nu]  # u_0 .. u_{N-1} stacked; finish reshapes them
            if resolves:
                # the kernel ranks lifted leaves; the answer is the leaf QP the caller asked for
                res = tree.resolve(theta, sequence, leaf_kind)
                n_qp += 1
                if res is None:  # infeasible by the answer's QP, within the search's margins
                    if len(rejected) < rules.MAX_REJECTED and not live[LIVE.stop]:
                        rejected.append(sequence)
                        counts += (nodes, n_qp, iterations, deferred)
                        continue
                    code, sequence, inputs, value, backend = SOLVER_ERROR, None, None, np.inf, "daqp"
                else:
                    value, inputs, backend = res
                solver = f"{ACTIVESET}+{backend}"
        followed = 0
        if code == USER_LIMIT and sequence is not None:  # not proven optimal: the true system's modes may be cheaper
            sequence, inputs, value, followed, backend = follow_modes(tree, theta, sequence, inputs, value, leaf_kind)
            n_qp += followed
            if backend is not None:
                solver = f"{ACTIVESET}+{backend}"
        nodes, n_qp, iterations, deferred = (np.array([nodes, n_qp, iterations, deferred]) + counts).tolist()
        return _leaves().Outcome(NAMES[code], sequence, inputs, value, int(nodes), int(n_qp), int(child_pruned),
                                 root, first_ub, solver, int(iterations), int(deferred),
                                 rules.proven_gap(value, proven), bool(live[LIVE.stop]), tuple(rejected), followed)
