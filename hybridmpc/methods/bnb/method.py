"""Methods layer ('bnb'): :func:`solve_bnb` and :func:`prepare` -- options, engines, the tree cache, checks.

Method 'bnb' is an exact best-first branch and bound over mode prefixes of the horizon problem
(7)-(14): a node's lower bound is the lifted QP of the cost (13) in which the prefix's stages
follow their modes exactly ((4)-(6)) and the later stages a relaxation valid in every allowed
mode (:mod:`hybridmpc.relaxation`); a leaf is the QP (16)-(17) of its sequence. Full notes
(why the bounds are valid, the lifted coordinates, the search, the two engines, measured
numbers): ``docs/bnb.md``.

This module validates the method's options and incumbents, keeps the per-problem tree
(:class:`.tables.Tables`, the Python engine's node workspaces) in ``problem.cache``, runs the
compiled search (:mod:`.kernel`, imported with numba on first use) or the Python one
(:mod:`.search`), and checks the answer by re-simulation before it is returned.
"""

from __future__ import annotations

import contextlib
import functools
import time
from typing import TYPE_CHECKING

import numpy as np

from ...errors import ModelError, SolverError
from ...problem import HorizonProblem, Solution
from ...status import INFEASIBLE, NAMES, SOLVER_ERROR, USER_LIMIT
from ...systems import BacklashSystem
from .._common import finish, raise_infeasible
from .tables import Tables

if TYPE_CHECKING:  # pragma: no cover
    from .search import Outcome, Step

__all__ = ["solve_bnb", "prepare", "shift_modes", "PRUNE_TOL", "LEAF_KINDS", "ENGINES"]

#: Relative pruning tolerance: a node is pruned when its bound reaches UB - PRUNE_TOL max(1, |UB|).
PRUNE_TOL = 1e-9
_CACHE_KEY = "bnb"
LEAF_KINDS = ("lifted", "condensed")
ENGINES = ("auto", "compiled", "python")
#: Nodes (and, separately, leaves) kept with their DAQP workspaces per problem (about 30 kB each
#: at N = 15); past it the cache is emptied and refilled on demand.
MAX_CACHED = 20000
#: ``Solution.solver`` of the compiled engine: its node QPs are the library's own Goldfarb–Idnani
#: solver (:mod:`.activeset`).
ACTIVESET = "hybridmpc-activeset"


@functools.cache
def _kernel():
    """:mod:`.kernel`, imported (with numba) on first use."""
    from . import kernel

    return kernel


#: Seconds the first run of the Python engine (:mod:`.search`) spends compiling the tree helpers
#: it calls (:mod:`.tree`: ``node_blocks``, ``blocks_ok``, ``match``, ``child_bounds``; and the
#: tables' ``sparse_rows``) from an empty cache: ``problem.solve(x0, u_prev, method='bnb',
#: engine='python')`` on ``examples.seron2005(5)`` with a fresh ``NUMBA_CACHE_DIR`` took 4.8 s
#: (wall, load 4.0), 2.3 s of CPU (commit 75ac41b; ``docs/bnb.md``, "Compilation").
PYTHON_COMPILE_SECONDS = 3
#: The part the notice names.
PYTHON_COMPILING = "the branch and bound's Python-engine helpers"
_PYTHON_WATCHED: list[bool] = []


def _python_compiling():
    """A context manager announcing the first compilation of the Python engine's helpers
    (:func:`.._compile.compiling`; the logger ``hybridmpc.methods.bnb``). Watched on the first
    run of the process only: the notice is once per process anyway."""
    if _PYTHON_WATCHED:
        return contextlib.nullcontext()
    _PYTHON_WATCHED.append(True)
    from .._compile import compiling

    return compiling(PYTHON_COMPILING, PYTHON_COMPILE_SECONDS, _kernel().cache_dir, "hybridmpc.methods.bnb")


@functools.cache
def _search():
    """:mod:`.search` (the Python engine; it calls the kernel's njit tree logic), imported on first use."""
    from . import search

    return search


class _Tree:
    """Everything 'bnb' keeps for one problem (in ``problem.cache['bnb']``)."""

    def __init__(self, problem: HorizonProblem) -> None:
        self.problem = problem
        self.tables = tables = Tables(problem)
        self.N = N = problem.horizon
        self.nodes: dict[tuple[int, ...], object] = {}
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
        most once, so no search of either engine pops more nodes; the QPs are at most twice as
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
    def kernel_unavailable(self) -> str:
        """Why the compiled engine does not apply here ('' when it does)."""
        if not _kernel().HAS_CLOCK:  # pragma: no cover - platform without clock_gettime
            return "the C library has no clock_gettime (the kernel's clock for time_limit)"
        if self.problem.system.n_modes ** self.N >= 2 ** 62:
            return f"n_modes**N = {self.problem.system.n_modes}**{self.N} does not fit the kernel's int64 codes"
        return ""

    @functools.cached_property
    def kernel_args(self) -> tuple:
        """The packed tables as :func:`.kernel.search` takes them (the Hessian factored on first use)."""
        return self.tables.kernel_args()

    def step(self, theta: np.ndarray) -> "Step":
        """The per-state data of every QP of the tree at ``theta``."""
        return _search().Step(self.tables, theta)

    def node(self, prefix: tuple[int, ...]):
        node = self.nodes.get(prefix)
        if node is None:
            if len(self.nodes) >= MAX_CACHED:
                self.nodes.clear()  # bounded memory over long runs; rebuilt on demand
            node = self.nodes[prefix] = _search().NodeQP(self.tables, prefix)
        return node

    def leaf(self, sequence: tuple[int, ...], kind: str):
        key = (kind, sequence)
        leaf = self.leaves.get(key)
        if leaf is None:
            if len(self.leaves) >= MAX_CACHED:
                self.leaves.clear()
            search = _search()
            leaf = search.NodeQP(self.tables, sequence) if kind == "lifted" \
                else search.CondensedLeaf(self.problem, sequence)
            self.leaves[key] = leaf
        return leaf


    def resolve(self, theta: np.ndarray, sequence: tuple[int, ...], kind: str) -> tuple | None:
        """The leaf QP of ``sequence`` (0-based) solved as ``kind`` asks at ``theta``:
        ``(value, inputs, backend)`` (``inputs`` stacked stage by stage), None when infeasible.
        (The compiled search ranks lifted leaves; its winner is re-solved this way.)"""
        step = self.step(theta)
        leaf = self.leaf(sequence, kind)
        res = leaf.solve(step)
        if res is None:
            return None
        return res[0], leaf.inputs(res[1], step), leaf.backend


def _tree(problem: HorizonProblem) -> _Tree:
    tree = problem.cache.get(_CACHE_KEY)
    if tree is None:
        tree = problem.cache[_CACHE_KEY] = _Tree(problem)
    return tree


def prepare(problem: HorizonProblem, max_qps: int = 1000, leaves: str | None = None) -> int:
    """Build the tree's QPs ahead of the first solves (what depends only on the mode prefixes).

    Compiles the nodes breadth first, depth by depth, and the leaves when the whole tree fits,
    while the total stays within ``max_qps``, and sets up each one's DAQP workspace (the
    factorizations). Solves then only pay for nodes deeper than that; the compiled engine's
    tables are packed and its kernel compiled. Returns the number of (DAQP) QPs prepared. Call
    it where a benchmark builds a method's model (e.g. 'enumerate' builds its condensed QPs): it
    changes timings, never results.
    """
    if isinstance(max_qps, bool) or not isinstance(max_qps, (int, np.integer)) or max_qps < 0:
        raise ModelError(f"max_qps: expected a non-negative integer, got {max_qps!r}")
    if leaves is not None and leaves not in LEAF_KINDS:
        raise ModelError(f"leaves: expected one of {LEAF_KINDS}, got {leaves!r}")
    tree = _tree(problem)
    kind = leaves or tree.default_leaves
    step = tree.step(np.zeros(tree.tables.nt))
    level, count = [()], 0
    with _python_compiling():  # the node QPs' tree helpers
        for depth in range(tree.N + 1):
            if count + len(level) > max_qps:
                break
            for prefix in level:
                qp = tree.node(prefix) if depth < tree.N else tree.leaf(prefix, kind)
                qp.solve(step)  # sets the workspace up; the value at theta = 0 is not used
            count += len(level)
            level = [p + (m,) for p in level for m in tree.allowed[depth]] if depth < tree.N else []
    if not tree.kernel_unavailable:
        # the compiled engine's tables, and its compilation (once per process; cached on disk)
        _search_compiled(tree, np.zeros(tree.tables.nt), [], None, None, kind)
    return count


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


def solve_bnb(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
              incumbent=None, max_nodes: int | None = None, time_limit: float | None = None,
              leaves: str | None = None, engine: str = "auto") -> Solution:
    """Exact best-first branch and bound over mode prefixes with relaxed-stage QP bounds (``docs/bnb.md``).

    Parameters
    ----------
    solver : {'daqp'}, optional
        The QP backend of the Python engine and of condensed leaves (only DAQP: node workspaces
        are kept between solves); the compiled engine solves its node QPs itself.
    incumbent : sequence of int, or list of them, optional
        Mode sequences (1-based modes, length N) solved first for an upper bound, e.g. the
        previous step's optimal sequence shifted by one. They change the work, not the result.
    max_nodes : int, optional
        Stop after this many nodes with the best sequence found (status 'user_limit'); a
        :class:`SolverError` if none was found by then.
    time_limit : float, optional
        Seconds; the same as ``max_nodes`` when the search runs out of time (checked at every
        node, so the overrun is one QP).
    leaves : {'lifted', 'condensed'}, optional
        How a full sequence is solved: the lifted QP (default) or the condenser's
        :class:`~hybridmpc.condense.ModeSequenceQP` (default when the lifted Hessian is singular).
    engine : {'auto', 'compiled', 'python'}
        Who runs the search. 'compiled' (:mod:`hybridmpc.methods.bnb.kernel`): the search in
        numba, node QPs by the library's Goldfarb–Idnani solver on the shared Hessian; its answer
        is re-simulated, and a numerical failure, no feasible sequence, infeasible inputs or (for
        the backlash) a re-simulated cost off the kernel's QP value by more than 1e-7 relative
        fall back to 'python' (:mod:`hybridmpc.methods.bnb.search`: the same tree logic driven
        from Python, node QPs by DAQP). 'auto' is 'compiled' wherever it applies
        (``n_modes**N < 2**62``: leaves are coded as integers) and 'python' otherwise. With a
        regularised lifted Hessian (``docs/bnb.md``) the kernel ranks leaves by their lifted QPs
        and the winner is re-solved as ``leaves`` says (the condensed QP by default).
        ``extra['engine']`` says which engine ran.

    Returns
    -------
    Solution
        ``solver`` names the QP solver of the answer: 'hybridmpc-activeset' (compiled engine,
        lifted leaves: every QP by :mod:`hybridmpc.methods.bnb.activeset`),
        'hybridmpc-activeset+daqp' (compiled search, the winning leaf re-solved by DAQP as
        ``leaves`` asks), 'daqp' (Python engine; 'clarabel' in the rare case that DAQP failed on
        the winning leaf and Clarabel solved it). ``n_qp`` QPs solved (nodes and leaves);
        ``extra``: ``nodes`` (nodes popped), ``child_pruned`` (children discarded by their dual
        bound without a QP), ``lower_bound`` (the root relaxation), ``qp_value`` (the optimum as
        the QP gives it), ``incumbent_value`` (the upper bound from the ``incumbent`` option
        before the search, inf without one), ``node_bound`` (a proven bound on ``nodes``: the
        number of allowed prefixes, every one popped at most once; :attr:`_Tree.node_bound`),
        ``regularization`` (``docs/bnb.md``), ``leaves``, ``qp_iterations`` (the Goldfarb-Idnani
        steps -- constraint additions and drops -- of the compiled search's QPs; None from the
        Python engine, whose QPs DAQP solves), ``deferred`` (node QPs of the compiled search
        stopped once their dual value passed the next node's bound and pushed back, resumed if
        popped again; None from the Python engine), ``engine``.

    Raises
    ------
    InfeasibleError
        When no allowed mode sequence is feasible.
    ModelError
        For bad option values.
    """
    if solver not in (None, "daqp"):
        raise ModelError(f"solver: expected 'daqp' (or None) for method 'bnb', got {solver!r}")
    if max_nodes is not None and (isinstance(max_nodes, (bool, np.bool_))
                                  or not isinstance(max_nodes, (int, np.integer)) or max_nodes < 1):
        raise ModelError(f"max_nodes: expected a positive integer, got {max_nodes!r}")
    if time_limit is not None:
        if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float, np.integer, np.floating)) \
                or not time_limit > 0:
            raise ModelError(f"time_limit: expected a positive number of seconds, got {time_limit!r}")
    if leaves is not None and leaves not in LEAF_KINDS:
        raise ModelError(f"leaves: expected one of {LEAF_KINDS}, got {leaves!r}")
    if engine not in ENGINES:
        raise ModelError(f"engine: expected one of {ENGINES}, got {engine!r}")
    seeds = _incumbents(problem, incumbent)
    tree = _tree(problem)
    if engine != "python":
        why = tree.kernel_unavailable
        if why and engine == "compiled":
            raise ModelError(f"engine: 'compiled' does not apply to this problem: {why}")
        engine = "python" if why else "compiled"
    leaf_kind = leaves or tree.default_leaves
    t0 = time.perf_counter()
    if engine == "compiled":
        out = _search_compiled(tree, theta, seeds, max_nodes, time_limit, leaf_kind)
        if out is not None:
            sol = _conclude(problem, tree, theta, out, t0, engine, max_nodes, time_limit, leaf_kind,
                            check=isinstance(problem.system, BacklashSystem))
            if sol is not None:
                return sol
        engine = "python (compiled: numerical failure)"
    deadline = None if time_limit is None else t0 + float(time_limit)
    with _python_compiling():
        out = _search().search_python(tree, tree.step(theta), seeds, max_nodes, deadline, leaf_kind, PRUNE_TOL)
    return _conclude(problem, tree, theta, out, t0, engine, max_nodes, time_limit, leaf_kind)


def _conclude(problem: HorizonProblem, tree: _Tree, theta: np.ndarray, out: "Outcome", t0: float, engine: str,
              max_nodes: int | None, time_limit: float | None, leaf_kind: str, check: bool = False):
    """The :class:`Solution` of a search (re-simulated by :func:`finish`), or the error it calls for.

    With ``check`` (the compiled engine on the backlash) None instead of a Solution the caller
    should not trust: inputs that :func:`finish` finds infeasible, or a re-simulated cost that
    differs from the search's QP value by more than 1e-7 relative. (The backlash (3) is
    continuous, so a leaf's QP value is the cost of its inputs; a discontinuous PWA system can
    leave a region boundary in the other mode when re-simulated, and there the two differ.)
    """
    elapsed = time.perf_counter() - t0
    if out.sequence is None:
        if out.status == NAMES[USER_LIMIT]:
            limit = f"max_nodes = {max_nodes} nodes" if time_limit is None or out.nodes == max_nodes \
                else f"time_limit = {time_limit:g} s"
            raise SolverError(f"bnb: no feasible mode sequence found within {limit}")
        raise_infeasible(problem, theta, f"branch and bound over the {tree.n_sequences} mode sequences "
                                         f"found none feasible")
    extra = {"nodes": out.nodes, "child_pruned": out.child_pruned, "lower_bound": out.root_bound,
             "qp_value": out.value, "incumbent_value": out.first_ub, "node_bound": tree.node_bound,
             "regularization": tree.tables.regularization,
             "leaves": leaf_kind, "qp_iterations": out.iterations, "deferred": out.deferred, "engine": engine}
    try:
        sol = finish(problem, theta, out.inputs, out.sequence, method="bnb", solver=out.solver, status=out.status,
                     solve_time=elapsed, n_sequences=tree.n_sequences, n_qp=out.n_qp, extra=extra)
    except SolverError:
        if check:
            return None
        raise
    if check and abs(sol.cost - out.value) > 1e-7 * max(1.0, abs(out.value)):
        return None
    return sol


def _search_compiled(tree: _Tree, theta: np.ndarray, seeds: list, max_nodes: int | None,
                     time_limit: float | None, leaf_kind: str) -> "Outcome | None":
    """The search of :mod:`.kernel`. None when it failed numerically or found nothing feasible
    (the Python search then decides)."""
    kernel = _kernel()
    seed_arr = np.array(seeds, dtype=np.int64) if seeds else tree.no_seeds
    # guessed leaves only where the search may stop early: from the root under max_nodes, from
    # node GUESS_AFTER on under a time limit (a short search does not pay for them)
    guess_after = 0 if max_nodes is not None else kernel.GUESS_AFTER if time_limit is not None else 1 << 62
    head = (theta, seed_arr, max_nodes or 0, float(time_limit or 0.0), guess_after, PRUNE_TOL,
            kernel.CLOCK_ID, kernel.SLOT_BYTES)
    if not tree.compiled:  # once per problem: compiled (or loaded) for its tables' types
        kernel.compile_search(lambda: head + tree.kernel_args)  # announced once per process
        tree.compiled = True
    code, seq, w, value, stats = kernel.search(*head, *tree.kernel_args)
    if code == SOLVER_ERROR or code == INFEASIBLE:
        return None  # the Python search decides
    nodes, n_qp, child_pruned, root, first_ub, iterations, deferred = stats.tolist()
    root = None if root != root else root
    sequence = inputs = None
    solver = ACTIVESET
    if value < np.inf:
        sequence = tuple(seq.tolist())
        inputs = w[:tree.N * tree.tables.nu]  # u_0 .. u_{N-1} stacked; finish reshapes them
        if leaf_kind != "lifted" or tree.tables.regularization:
            # the kernel ranks lifted leaves; the answer is the leaf QP the caller asked for
            res = tree.resolve(theta, sequence, leaf_kind)
            if res is None:
                return None
            value, inputs, backend = res
            n_qp += 1
            solver = f"{ACTIVESET}+{backend}"
    return _search().Outcome(NAMES[code], sequence, inputs, value, int(nodes), int(n_qp), int(child_pruned), root,
                             first_ub, solver, int(iterations), int(deferred))
