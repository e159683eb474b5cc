"""Methods layer ('bnb'): the compiled control step -- one receding-horizon step without Python around the search.

A controller calls 'bnb' at every sampling instant with a new state. Through the full path
(:func:`hybridmpc.methods.full_path`) each call validates the state and the options again, chooses
the working unit, validates the incumbent sequences and re-simulates the answer in Python: a
single solve at N = 5 takes 85 us that way against 40 us through this step
(``benchmarks/control_step/``, commit 031f9de). :class:`CompiledStep` does that work once,
at construction (the problem's data, the tables, the compilation), and per state runs three
compiled calls:

1. :func:`begin` writes ``theta = [u_{-1}; x_0]`` in the working unit of the problem's data
   (:attr:`HorizonProblem.unit`; a state that needs another unit, :meth:`HorizonProblem.unit_for`,
   takes the full path) and shifts the previous plan into incumbent sequences
   (:func:`.method.shift_modes` at the last stage, as :meth:`.solver.BnBSolver.candidates` does);
2. the compiled search (:func:`.kernel.search`) runs on the problem's packed tables -- called
   from Python, not from compiled code, so that numba does not compile the search a second time
   into the step (measured: 13.7 s of a 51 s first use) -- and with a regularised lifted Hessian
   the winning leaf is then re-solved as its condensed QP (by DAQP, in Python, as the full path
   does);
3. :func:`finish` re-simulates the inputs through the true system (:func:`verify` and
   :func:`check_plan`: the backlash (3) itself for a :class:`~hybridmpc.BacklashSystem`, else
   the first region that contains ``(x_j, u_j)``, as :meth:`PWASystem.step`), with the cost
   (13), the constraint violation and the checks of :func:`hybridmpc.methods.bnb.solve_bnb` (the
   feasibility tolerance of :meth:`HorizonProblem.feasibility_tol`; for the backlash and for a
   discontinuous system, the re-simulated cost within :data:`.rules.COST_TOL` of the search's QP
   value, so that an answer on a boundary its mode does not own takes the full path, which
   solves it again with margins).

Anything outside that path -- another working unit, a search that did not end optimal, a check
that fails, a state of the wrong shape, a step whose compilation the child process of the first
compilation has not finished (:meth:`CompiledStep._ready`) -- returns None, and the caller takes the full path
(``problem.solve(..., method='bnb')``), which is exact and raises the errors. So the answer is
the same; only the Python around it is gone.
"""

from __future__ import annotations

import math
import time
from collections import namedtuple

import numpy as np
from numba import njit, typeof

from ..._compile import aside_pending, await_aside, compiling, watch_compilation
from ...errors import SolverError
from ...problem import HorizonProblem, Solution
from ...status import NAMES, OPTIMAL, USER_LIMIT
from ...systems import REGION_TOL, BacklashSystem
from . import rules
from .kernel import _SEARCH, cache_dir  # (_SEARCH, the search itself: tests may wrap kernel.search)
from .method import STEP_PART, shift_modes
from .packing import pack, positions
from .progress import live_array
from .readers import scalar, view1, view2, view3
from .rules import COST_TOL  # (re-exported)

__all__ = ["CompiledStep", "begin", "finish", "verify", "check_plan", "plan_data", "compile_step", "step_signatures",
           "STEP_LAYOUT", "FIRST_PLAN", "COST_TOL", "COMPILE_SECONDS", "COMPILING"]

#: Seconds the compilation of the step's parts (:func:`step_signatures`) takes from an empty cache
#: on the 2-core development machines (fastest, slowest: :data:`hybridmpc._compile.Seconds`) when
#: this process compiles them (the first compiled solve leaves them to the child process that
#: compiles the node QPs, :func:`.kernel.compile_search`, and :func:`compile_step` then loads
#: them): ``python -c "from hybridmpc.methods.bnb.compiled_step import compile_step;
#: compile_step()"`` with a fresh ``NUMBA_CACHE_DIR`` took 4.4 s (2026-12-24) and 6.5 s (an earlier
#: machine; wall and CPU, idle; ``docs/bnb.md``, "Compilation"), quoted by its notice
#: (:func:`hybridmpc._compile.compiling`).
COMPILE_SECONDS = (4, 7)
#: The part the notice names.
COMPILING = "the branch and bound's compiled control step"


def _compiling():
    """The notice of the step's compilation (once per process; the logger ``hybridmpc.methods.bnb``)."""
    return compiling(COMPILING, COMPILE_SECONDS, cache_dir, "hybridmpc.methods.bnb")


#: What :func:`check_plan` re-simulates and checks, by field (:func:`plan_data`).
PlanData = namedtuple("PlanData", ("backlash", "Ap", "Bp", "A", "B", "c", "reg_ptr", "Ex", "Eu", "e", "W", "Rm", "rate",
                                   "u_lo", "u_hi", "x_lo", "x_hi", "T"))


@njit(cache=True, inline="always")
def check_plan(x0, U, u_prev, plan, states):
    """Re-simulate the inputs ``U`` (N, nu) from ``x0`` through the true system and evaluate them.

    ``plan`` a :class:`PlanData`: ``backlash`` = ``[slope, left, right]`` for a backlash system
    (then ``Ap``, ``Bp`` are the plant (1) and ``states`` gets ``[z; xi]``), empty otherwise
    (then each step takes the first mode whose region ``Ex x + Eu u <= e`` contains the point,
    up to ``REGION_TOL (1 + |e|)``).
    ``W`` is ``blkdiag(Q, ..., Q, P)``; ``T`` the terminal rows (0 rows for none).

    Returns ``(ok, cost, violation)``: ``ok`` False when a point lies in no region; ``cost`` the
    cost (13) along the re-simulated states; ``violation`` the largest violation of the rate
    limit (10), the input bounds, the state bounds on ``x_1 .. x_N`` and ``T x_N = 0``.
    """
    backlash, Ap, Bp, A, B, c = plan.backlash, plan.Ap, plan.Bp, plan.A, plan.B, plan.c
    reg_ptr, Ex, Eu, e, W, Rm = plan.reg_ptr, plan.Ex, plan.Eu, plan.e, plan.W, plan.Rm
    rate, u_lo, u_hi, x_lo, x_hi, T = plan.rate, plan.u_lo, plan.u_hi, plan.x_lo, plan.x_hi, plan.T
    N, nu = U.shape
    nx = x0.shape[0]
    for i in range(nx):
        states[0, i] = x0[i]
    for j in range(N):
        if backlash.shape[0] > 0:
            m, left, right = backlash[0], backlash[1], backlash[2]
            u = U[j, 0]
            v = min(max(states[j, 0], m * (u - right)), m * (u - left))
            states[j + 1, 0] = v
            for r in range(nx - 1):
                acc = Bp[r] * v
                for q in range(nx - 1):
                    acc += Ap[r, q] * states[j, 1 + q]
                states[j + 1, 1 + r] = acc
            continue
        mode = -1
        for i in range(A.shape[0]):
            inside = True
            for r in range(reg_ptr[i], reg_ptr[i + 1]):
                lhs = 0.0
                for q in range(nx):
                    lhs += Ex[r, q] * states[j, q]
                for q in range(nu):
                    lhs += Eu[r, q] * U[j, q]
                if lhs > e[r] + 1e-9 * (1.0 + abs(e[r])):
                    inside = False
                    break
            if inside:
                mode = i
                break
        if mode < 0:
            return False, np.inf, np.inf
        for r in range(nx):
            acc = c[mode, r]
            for q in range(nx):
                acc += A[mode, r, q] * states[j, q]
            for q in range(nu):
                acc += B[mode, r, q] * U[j, q]
            states[j + 1, r] = acc
    # the cost (13): x'Wx over the stacked states, plus u_j'R u_j
    # (loops: a matrix product compiles numba's BLAS binding, about 0.7 s of a first use)
    flat = states.ravel()
    cost = 0.0
    for a in range(flat.shape[0]):
        acc = 0.0
        for b in range(flat.shape[0]):
            acc += W[a, b] * flat[b]
        cost += flat[a] * acc
    for j in range(N):
        for a in range(nu):
            acc = 0.0
            for b in range(nu):
                acc += Rm[a, b] * U[j, b]
            cost += U[j, a] * acc
    viol = 0.0
    for j in range(N):
        for i in range(nu):
            du = abs(U[j, i] - (u_prev[i] if j == 0 else U[j - 1, i]))
            viol = max(viol, du - rate[i], u_lo[i] - U[j, i], U[j, i] - u_hi[i])
        for i in range(nx):
            viol = max(viol, x_lo[i] - states[j + 1, i], states[j + 1, i] - x_hi[i])
    for r in range(T.shape[0]):
        acc = 0.0
        for q in range(nx):
            acc += T[r, q] * states[N, q]
        viol = max(viol, abs(acc))
    return True, cost, viol


# ----------------------------------------------------------------------------------------------
# the step's constants, packed (:mod:`.packing`): three arrays instead of 30 arguments
# ----------------------------------------------------------------------------------------------
#: The step's constants, in the order of :func:`.packing.pack`, with their number of dimensions and kind:
#: the step's own (``last`` the modes tried at the last stage of the shifted plan, the working
#: ``unit``, ...; ``N, nm, allowed`` of the search's tables), then :func:`plan_data` (the
#: re-simulation, in the caller's units). The search's tables travel packed on their own
#: (:data:`.tables.TABLE_LAYOUT`).
STEP_LAYOUT = (
    ("last", 1, "i"), ("auto", 0, "b"), ("unit", 0, "f"), ("data_scale", 0, "f"), ("rate_matters", 0, "b"),
    ("check_value", 0, "b"), ("resolve", 0, "b"), ("N", 0, "i"), ("nm", 0, "i"), ("allowed", 2, "b"),
    # the re-simulation (the caller's units)
    ("backlash", 1, "f"), ("Ap", 2, "f"), ("Bp", 1, "f"), ("A", 3, "f"), ("B", 3, "f"), ("c", 2, "f"),
    ("reg_ptr", 1, "i"), ("Ex", 2, "f"), ("Eu", 2, "f"), ("e", 1, "f"), ("W", 2, "f"), ("Rm", 2, "f"),
    ("rate", 1, "f"), ("u_lo", 1, "f"), ("u_hi", 1, "f"), ("x_lo", 1, "f"), ("x_hi", 1, "f"), ("T", 2, "f"))
#: The index in :data:`STEP_LAYOUT` of the first entry of :func:`plan_data`.
FIRST_PLAN = 10
#: The position of each entry of :data:`STEP_LAYOUT`, by name.
K = positions("StepPositions", STEP_LAYOUT)


@njit(cache=True)
def begin(x, u_prev, previous, warm, F, I, L):
    """The search's arguments at ``(x, u_prev)``: ``(ok, theta, seeds)``.

    ``theta = [u_{-1}; x_0]`` in the working ``unit``; ``seeds`` the previous plan's modes
    ``previous`` (N,) (1-based; read when ``warm``) shifted by one, each mode of ``last`` at the
    last stage (:func:`.method.shift_modes`). ``ok`` is False where the full path must decide: a
    state that is not finite, one whose working unit (:meth:`HorizonProblem.unit_for`, with
    ``auto``) is not ``unit``, or a mode of ``previous`` outside ``1 .. nm`` (the full path reports
    it). ``F, I, L`` the step's constants (:data:`STEP_LAYOUT`).
    """
    last = view1(I, L, K.last)
    auto, unit, data_scale = scalar(I, L, K.auto) != 0, scalar(F, L, K.unit), scalar(F, L, K.data_scale)
    rate_matters, N, nm = scalar(I, L, K.rate_matters) != 0, scalar(I, L, K.N), scalar(I, L, K.nm)
    allowed = view2(I, L, K.allowed)
    nx, nu = x.shape[0], u_prev.shape[0]
    theta = np.empty(nu + nx)
    big = 0.0
    for i in range(nu):
        theta[i] = u_prev[i] / unit
        if rate_matters:
            big = max(big, abs(u_prev[i]))
    for i in range(nx):
        theta[nu + i] = x[i] / unit
        big = max(big, abs(x[i]))
    no_seeds = np.empty((0, N), dtype=np.int64)
    if not np.isfinite(big):
        return False, theta, no_seeds
    if auto:
        scale = max(data_scale, big)
        here = 1.0
        if scale != 0.0 and not 2.0 ** -6 <= scale <= 2.0 ** 6:
            here = 2.0 ** round(math.log2(scale))  # (HorizonProblem.unit_for's rule)
        if here != unit:
            return False, theta, no_seeds  # another unit
    if not warm:
        return True, theta, no_seeds
    shiftable = True
    for j in range(N):
        if not 1 <= previous[j] <= nm:
            return False, theta, no_seeds  # not a plan
        if j > 0 and allowed[j - 1, previous[j] - 1] == 0:
            shiftable = False
    seeds = np.empty((last.shape[0] if shiftable else 0, N), dtype=np.int64)
    for s in range(seeds.shape[0]):
        for j in range(N - 1):
            seeds[s, j] = previous[j + 1] - 1
        seeds[s, N - 1] = last[s]
    return True, theta, seeds


@njit(cache=True)
def finish(x, u_prev, seq, w, value, check, F, I, L):
    """The search's best leaf ``seq`` (0-based), its lifted minimizer ``w`` and QP ``value`` (working
    unit) as an answer: ``(ok, modes, U, states, cost, violation)``, ``modes`` 1-based, ``U`` the
    inputs stage by stage (flat) in the caller's units, checked by :func:`verify`. With ``resolve``
    (a regularised lifted Hessian) they are returned unchecked (``cost`` the lifted QP value,
    ``states`` not written) unless ``check``: the caller re-solves the leaf of ``modes`` and checks
    its inputs by a second call, with ``check``. (:func:`verify` and :func:`check_plan` are inlined
    here: one compiled function, compiled once.)
    """
    unit, resolve = scalar(F, L, K.unit), scalar(I, L, K.resolve) != 0 and not check
    N, nx, nu = seq.shape[0], x.shape[0], u_prev.shape[0]
    modes = np.empty(N, dtype=np.int64)
    for j in range(N):
        modes[j] = seq[j] + 1
    U = np.empty((N, nu))
    for j in range(N):
        for i in range(nu):
            U[j, i] = w[j * nu + i] * unit
    states = np.empty((N + 1, nx))
    if resolve:
        return True, modes, U.reshape(N * nu), states, value, np.nan
    ok, cost, viol = verify(x, u_prev, U, value, states, F, I, L)
    return ok, modes, U.reshape(N * nu), states, cost, viol


_cost_differs = njit(cache=True, inline="always")(rules.cost_differs)


@njit(cache=True, inline="always")
def verify(x, u_prev, U, value, states, F, I, L):
    """Re-simulate the inputs ``U`` (N, nu) from ``(x, u_prev)`` with :func:`check_plan` (the states
    into ``states``) and check them as :func:`hybridmpc.methods.bnb.solve_bnb` does: a point in
    every region, the violation within :meth:`HorizonProblem.feasibility_tol`, and for the backlash
    and a discontinuous system (``check_value``) the cost within :data:`COST_TOL` of the search's
    QP value ``value`` (in the working unit). Returns ``(ok, cost, violation)``.
    """
    unit, data_scale, check_value = scalar(F, L, K.unit), scalar(F, L, K.data_scale), scalar(I, L, K.check_value) != 0
    plan = PlanData(view1(F, L, K.backlash), view2(F, L, K.Ap), view1(F, L, K.Bp), view3(F, L, K.A),
                    view3(F, L, K.B), view2(F, L, K.c), view1(I, L, K.reg_ptr), view2(F, L, K.Ex), view2(F, L, K.Eu),
                    view1(F, L, K.e), view2(F, L, K.W), view2(F, L, K.Rm), view1(F, L, K.rate), view1(F, L, K.u_lo),
                    view1(F, L, K.u_hi), view1(F, L, K.x_lo), view1(F, L, K.x_hi), view2(F, L, K.T))
    ok, cost, viol = check_plan(x, U, u_prev, plan, states)
    big = unit
    for i in range(u_prev.shape[0]):
        big = max(big, abs(u_prev[i]))
    for i in range(x.shape[0]):
        big = max(big, abs(x[i]))
    if not ok or viol > 1e-6 * max(big, data_scale):  # HorizonProblem.feasibility_tol
        return False, cost, viol
    cost_w = cost / (unit * unit)  # in the working unit, as the search's value
    if check_value and _cost_differs(cost_w, value):
        return False, cost, viol
    return True, cost, viol


def step_signatures() -> tuple:
    """``(function, signature)`` of each compiled part of the step, in the order they compile
    (callees first): the same for every problem (the constants are packed, :data:`STEP_LAYOUT`)."""
    f1 = typeof(np.zeros(1))
    i1, i2 = typeof(np.zeros(1, dtype=np.int64)), typeof(np.zeros((1, 1), dtype=np.int64))
    packed = (f1, i1, i2)
    return ((begin, (f1, f1, i1, typeof(True), *packed)),                # (x, u_prev, previous, warm, F, I, L)
            (finish, (f1, f1, i1, f1, typeof(0.0), typeof(True), *packed)))  # (x, u_prev, seq, w, value, check, ...)


def compile_step(on_compile=None) -> None:
    """Compile the step's parts (:func:`begin`, :func:`finish` with :func:`verify` and
    :func:`check_plan` inlined) for their one signature each (:func:`step_signatures`), or load
    them from numba's disk cache;
    ``on_compile()`` runs before a compilation (default: the step's notice, once per process)."""
    await_aside(STEP_PART)  # (the first search's compilation may have started it)
    todo = [(fn, sig) for fn, sig in step_signatures() if sig not in fn.overloads]
    if not todo:
        return
    with _compiling() if on_compile is None else watch_compilation(on_compile):
        for fn, sig in todo:
            fn.compile(sig)


def plan_data(problem: HorizonProblem) -> PlanData:
    """The :class:`PlanData` of ``problem`` (:func:`check_plan`'s ``plan``): the true system, the
    cost (13) and the limits, in the caller's units, as fresh C arrays (the types
    :func:`check_plan` is compiled for)."""
    p = problem
    nx, nu = p.nx, p.nu
    if isinstance(p.system, BacklashSystem):
        blk, plant = p.system.backlash, p.system.plant
        model = ([blk.slope, blk.left, blk.right], plant.A, plant.B)
    else:
        model = (np.zeros(0), np.zeros((0, 0)), np.zeros(0))
    modes = p.system.modes
    T = p.terminal if p.terminal is not None else np.zeros((0, nx))

    def c_array(a):
        return np.array(a, dtype=float, order="C")

    assert REGION_TOL == 1e-9  # check_plan writes the region tolerance of PWASystem.mode_of
    arrays = tuple(map(c_array, (*model, [m.A for m in modes], [m.Bm for m in modes], [m.c for m in modes]))) + (
        np.concatenate([[0], np.cumsum([m.e.size for m in modes])]).astype(np.int64),) + tuple(map(c_array, (
            np.vstack([m.Ex for m in modes]).reshape(-1, nx), np.vstack([m.Eum for m in modes]).reshape(-1, nu),
            np.concatenate([m.e for m in modes]), p._trajectory_weight, p.Rm, p.rate, p.u_lo, p.u_hi,
            p.hard_x_lo, p.hard_x_hi, T)))
    return PlanData(*arrays)


class CompiledStep:
    """One 'bnb' receding-horizon step in compiled code, for one problem (see the module docstring).

    Parameters
    ----------
    problem : HorizonProblem
        Validated once here.
    time_limit : float, optional
        Seconds per call for the search (as method 'bnb''s ``time_limit``).

    Attributes
    ----------
    unavailable : str
        Why the compiled step does not apply to ``problem`` ('' when it does): references
        (tracking), soft state bounds, or a tree the kernel cannot code. Where it does not apply,
        :meth:`__call__` always returns None.

    Notes
    -----
    With a regularised lifted Hessian (``docs/bnb.md``) the compiled search ranks the leaves by
    their lifted QPs and the winning leaf is re-solved as its condensed QP (16)-(17) by DAQP, as
    the full path does, before :func:`finish` re-simulates its inputs.
    """

    def __init__(self, problem: HorizonProblem, time_limit: float | None = None) -> None:
        from . import method  # the tree cache and the kernel's compilation

        rules.time_limit_value(time_limit)  # (validated)
        self.time_limit = time_limit
        self.problem = problem
        self.unavailable = _unavailable(problem)
        if self.unavailable:
            return
        # the search runs on the problem in its working unit for states no larger than the data
        # (HorizonProblem.unit); states that need another unit take the full path
        unit = problem.unit
        tree = method.problem_cache(problem.working_at(unit))
        self.unavailable = tree.unavailable
        if self.unavailable:
            return
        kernel = method._kernel()
        self._solver = method.ACTIVESET
        self._cache, self._unit = tree, float(unit)
        self._regularization = tree.tables.regularization
        self._resolve = bool(self._regularization)  # the winning leaf re-solved (condensed)
        # the search compiled (or loaded) for these tables, then the re-simulation and the step
        method._search_compiled(tree, np.zeros(tree.tables.nt), [], None, None, "lifted")
        p = problem
        self.N, self.nx, self.nu = p.horizon, p.nx, p.nu
        N, nu = self.N, self.nu
        self._n_sequences = p.n_sequences
        self._node_bound = tree.node_bound
        self._rate_matters = p.has_rate_limit
        self._cold = np.zeros(N, dtype=np.int64)  # (no previous plan: not read)
        self._zero_input = np.zeros(nu)
        self._u_one = np.zeros(1)  # u_{-1} of a one-input call, written in place
        backlash = isinstance(p.system, BacklashSystem)
        values = dict(zip([entry[0] for entry in STEP_LAYOUT[FIRST_PLAN:]], plan_data(p), strict=True))
        values.update(last=np.array(shift_modes(p), dtype=np.int64), auto=bool(p.auto_unit), unit=float(unit),
                      data_scale=float(p.data_scale), rate_matters=bool(p.has_rate_limit),
                      check_value=backlash or not p.system.continuous, resolve=self._resolve, N=N,
                      nm=tree.tables.nm, allowed=tree.search_tables.allowed)
        self._packed = pack(values, STEP_LAYOUT)
        self._tables = tree.packed_tables
        self._limits = rules.limits(None, time_limit, kernel.CLOCK_ID, kernel.SLOT_BYTES)
        self._callees = kernel.callee_addresses()
        self._live = live_array()  # (no progress reported: nothing reads it)
        self._step_ready = False
        self._ready()

    def _ready(self) -> bool:
        """Whether the step's compiled parts are loaded: compiled, or loaded from numba's cache,
        now -- unless the child process of the first compilation (:func:`.kernel.compile_search`)
        is still compiling them, then not yet (the caller takes the full path meanwhile: the same
        answers, without waiting for the compilation)."""
        if not self._step_ready and not aside_pending(STEP_PART):
            compile_step()
            self._step_ready = True
        return self._step_ready

    def __call__(self, x, u_prev, previous: np.ndarray | None = None) -> Solution | None:
        """The exact 'bnb' Solution at ``(x, u_prev)``, or None where the full path must decide.

        ``previous``: the previous plan's modes (1-based), or None (a cold start). The Solution's
        ``solve_time`` is the wall time of this call. Under ``time_limit`` a search that stops
        returns its best leaf with status 'user_limit'.

        Raises
        ------
        SolverError
            When ``time_limit`` stopped the search before any feasible sequence was found (as
            the full path does; the full path is not run again).
        """
        t0 = time.perf_counter()
        x = np.ascontiguousarray(x, dtype=float)  # (no copy of a float array)
        if x.shape != (self.nx,) or not (self._step_ready or self._ready()):
            return None
        if u_prev is None:
            if self._rate_matters:
                return None
            u = self._zero_input
        elif self.nu == 1 and isinstance(u_prev, (float, np.floating)):
            u = self._u_one
            u[0] = u_prev
        else:
            u = np.array(u_prev, dtype=float).reshape(-1)
            if u.shape != (self.nu,):
                return None
        prev = self._cold if previous is None else previous
        if not (type(prev) is np.ndarray and prev.dtype == np.int64 and prev.shape == (self.N,)
                and prev.flags.c_contiguous):
            prev = np.asarray(prev)
            if prev.dtype.kind not in "iu" or prev.shape != (self.N,):
                return None  # the full path validates (and reports) the plan
            prev = np.ascontiguousarray(prev, dtype=np.int64)
        ok, theta, seeds = begin(x, u, prev, previous is not None, *self._packed)
        if not ok:
            return None
        code, seq, w, value, stats = _SEARCH(theta, seeds, self._limits, *self._tables, self._callees, self._live)
        if code == USER_LIMIT and not value < np.inf:
            raise SolverError(f"bnb: no feasible mode sequence found within time_limit = {self.time_limit:g} s")
        if (code != OPTIMAL and code != USER_LIMIT) or not value < np.inf:
            return None
        ok, modes, U, states, cost, viol = finish(x, u, seq, w, value, False, *self._packed)
        if not ok:
            return None
        nodes, n_qp, child_pruned, root, first_ub, iterations, deferred, proven = stats.tolist()
        solver, qp_value, leaves = self._solver, value, "lifted"
        if self._resolve:
            resolved = self._resolved(x, u, modes)
            if resolved is None:
                return None
            U, states, cost, viol, qp_value, solver = resolved
            n_qp, leaves = n_qp + 1, "condensed"
        return Solution.trusted(
            inputs=U if self.nu == 1 else U.reshape(self.N, self.nu), states=states, modes=modes, cost=cost,
            status=NAMES[code], method="bnb", solver=solver, solve_time=time.perf_counter() - t0,
            n_sequences=self._n_sequences, n_pruned=0, n_qp=int(n_qp), violation=max(0.0, viol), slack=None,
            extra={"nodes": int(nodes), "child_pruned": int(child_pruned),
                   "lower_bound": None if root != root else root, "qp_value": qp_value,
                   "incumbent_value": first_ub,
                   "node_bound": self._node_bound, "regularization": self._regularization, "leaves": leaves,
                   "qp_iterations": int(iterations), "deferred": int(deferred), "engine": "compiled",
                   "path": "compiled step", "gap": rules.proven_gap(value, proven),
                   # (a winner whose re-solve fails goes to the full path; a stopped step returns its
                   # answer at its deadline, without the full path's follow_modes)
                   "excluded_sequences": [], "follow_qps": 0, "probe": None, "dive": None, "improve": None})

    def _resolved(self, x: np.ndarray, u: np.ndarray, modes: np.ndarray) -> tuple | None:
        """The leaf of ``modes`` (1-based) re-solved as its condensed QP and checked (:func:`finish`):
        ``(U, states, cost, violation, qp_value, solver)``, or None (the full path decides)."""
        unit = self._unit
        # theta = [u_{-1}; x_0] in the working unit
        res = self._cache.resolve(np.concatenate([u, x]) / unit, tuple((modes - 1).tolist()), "condensed")
        if res is None:
            return None
        value, inputs, backend = float(res[0]), res[1], res[2]
        # (the inputs in the working unit, as the search's w: finish scales them to the caller's)
        ok, _, U, states, cost, viol = finish(x, u, modes - 1, np.ascontiguousarray(inputs, dtype=float).reshape(-1),
                                             value, True, *self._packed)
        if not ok:
            return None
        return U.reshape(-1), states, cost, viol, value, f"{self._solver}+{backend}"


def _unavailable(problem: HorizonProblem) -> str:
    """Why the compiled step does not apply (before the tables are built); '' when it may."""
    if problem.tracking:
        return "a tracking problem (references in theta)"
    if problem.n_soft:
        return "soft state bounds"
    return ""
