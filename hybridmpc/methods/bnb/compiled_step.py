"""Methods layer ('bnb'): the compiled control step -- one receding-horizon step without Python around the search.

A controller calls 'bnb' at every sampling instant with a new state. Through the full path
(:func:`hybridmpc.methods.full_path`) each call validates the state and the options again, chooses
the working unit, validates the incumbent sequences and re-simulates the answer in Python: a
single solve at N = 5 takes 85 us that way against 40 us through this step
(``benchmarks/control_step/``, commit 031f9de). :class:`CompiledStep` does that work once,
at construction (the problem's data, the tables, the compilation), and per state only

1. writes ``theta = [u_{-1}; x_0]`` in the working unit of the problem's data
   (:attr:`HorizonProblem.unit`; a state that needs another unit, :meth:`HorizonProblem.unit_for`,
   takes the full path),
2. shifts the previous plan into incumbent sequences (:func:`.method.shift_modes` at the last
   stage, as :meth:`.solver.BnBSolver.candidates` does),
3. runs the compiled search (:func:`.kernel.search`) -- with a regularised lifted Hessian the
   winning leaf is then re-solved as its condensed QP (by DAQP, in Python, as the full path
   does) -- and
4. re-simulates the inputs through the true system in compiled code (:func:`verify` and
   :func:`check_plan`: the
   backlash (3) itself for a :class:`~hybridmpc.BacklashSystem`, else the first region that
   contains ``(x_j, u_j)``, as :meth:`PWASystem.step`), with the cost (13), the constraint
   violation and the checks of :func:`hybridmpc.methods.bnb.solve_bnb` (the feasibility
   tolerance of :meth:`HorizonProblem.feasibility_tol`; for the backlash and for a discontinuous
   system, the re-simulated cost within :data:`.rules.COST_TOL` of the search's QP value, so that an answer on a
   boundary its mode does not own takes the full path, which solves it again with margins).

Anything outside that path -- another working unit, a search that did not end optimal, a check
that fails, a state of the wrong shape -- returns None, and the caller takes the full path
(``problem.solve(..., method='bnb')``), which is exact and raises the errors. So the answer is
the same; only the Python around it is gone.
"""

from __future__ import annotations

import time
from collections import namedtuple

import numpy as np
from numba import njit, typeof

from ..._compile import compiling, watch_compilation
from ...errors import SolverError
from ...problem import HorizonProblem, Solution
from ...status import NAMES, OPTIMAL, USER_LIMIT
from ...systems import REGION_TOL, BacklashSystem
from . import rules
from .kernel import _SEARCH, cache_dir  # the compiled search itself (tests may wrap the module attribute)
from .method import shift_modes
from .rules import (
    COST_TOL,  # (re-exported)
    SearchLimits,
)
from .tables import SearchTables

__all__ = ["CompiledStep", "control_step", "verify", "check_plan", "plan_data", "compile_check", "pack", "flat",
           "STEP_LAYOUT", "FIRST_TABLE", "FULL_PATH", "COST_TOL", "COMPILE_SECONDS", "COMPILING"]

#: :func:`control_step`'s code for "take the full path".
FULL_PATH = -100
#: Seconds the compilation of the step (:func:`check_plan`, :func:`control_step`) from an empty
#: cache takes on the development machine, after the search's (:data:`.kernel.COMPILE_SECONDS`),
#: quoted by its notice (:func:`hybridmpc._compile.compiling`): ``BnBSolver(examples.seron2005(5))`` after
#: ``bnb.prepare`` of it in a process with a fresh ``NUMBA_CACHE_DIR`` took 15.5 s (wall; load
#: 1.5-1.7), 15.4 s of CPU (issue 26; before it, commit 75ac41b: 12.6 s at load 0.9, 13.1 s of CPU;
#: ``docs/bnb.md``, "Compilation"). Since issue 26 the first ``problem.solve(..., method='bnb')``
#: compiles it (the front door takes this step), and the first ``BnBController`` nothing more.
COMPILE_SECONDS = 15
#: The part the notice names.
COMPILING = "the branch and bound's compiled control step"


def _compiling():
    """The notice of the step's compilation (once per process; the logger ``hybridmpc.methods.bnb``)."""
    return compiling(COMPILING, COMPILE_SECONDS, cache_dir, "hybridmpc.methods.bnb")


#: What :func:`check_plan` re-simulates and checks, by field (:func:`plan_data`).
PlanData = namedtuple("PlanData", ("backlash", "Ap", "Bp", "A", "B", "c", "reg_ptr", "Ex", "Eu", "e", "W", "Rm", "rate",
                                   "u_lo", "u_hi", "x_lo", "x_hi", "T"))


@njit(cache=True)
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
    flat = states.ravel()
    cost = flat @ (W @ flat)
    for j in range(N):
        cost += U[j] @ (Rm @ U[j])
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
# the step's data, packed: three arrays instead of 60 arguments
# ----------------------------------------------------------------------------------------------
#: The index in :data:`STEP_LAYOUT` of the search's first table (after the scalars).
FIRST_TABLE = 13
#: The step's constants, in the order of :func:`pack` (scalars, then :meth:`.tables.Tables.search_tables`
#: with the compressed rows ``Cs`` as three entries, then :func:`plan_data`), with their number of
#: dimensions. :func:`control_step` and :func:`verify` read them by position.
STEP_LAYOUT = (
    ("last", 1), ("auto", 0), ("unit", 0), ("data_scale", 0), ("rate_matters", 0), ("check_value", 0),
    ("max_nodes", 0), ("time_limit", 0), ("guess_after", 0), ("prune_tol", 0), ("clock_id", 0), ("slot_bytes", 0),
    ("resolve", 0),
    # the search's tables (working unit)
    ("N", 0), ("nm", 0), ("H", 2), ("J0", 2), ("Kf", 2), ("Yhat", 2), ("Cp", 1), ("Ci", 1), ("Cv", 1), ("Rt", 2),
    ("tol", 1), ("Fx", 2), ("ftol", 1), ("blocks", 2), ("ginv", 1), ("common", 0), ("term", 0), ("relax", 1),
    ("region", 2), ("dyn_eq", 2),
    ("Xw", 3), ("Xt", 3), ("allowed", 2), ("sA", 3), ("sB", 3), ("sc", 2), ("sreg_ptr", 1), ("sEx", 2), ("sEu", 2),
    ("se", 1),
    # the re-simulation (the caller's units)
    ("backlash", 1), ("Ap", 2), ("Bp", 1), ("A", 3), ("B", 3), ("c", 2), ("reg_ptr", 1), ("Ex", 2), ("Eu", 2),
    ("e", 1), ("W", 2), ("Rm", 2), ("rate", 1), ("u_lo", 1), ("u_hi", 1), ("x_lo", 1), ("x_hi", 1), ("T", 2))
#: The position of each entry of :data:`STEP_LAYOUT`, by name (``K.H`` is the row of ``L`` that
#: locates ``H``): a named tuple of ints, which numba reads as constants.
K = namedtuple("StepLayout", [name for name, _ in STEP_LAYOUT])(*range(len(STEP_LAYOUT)))


def flat(args: tuple) -> tuple:
    """``args`` with each tuple among them (the compressed rows ``Cs``) spliced in: the values of
    ``STEP_LAYOUT[FIRST_TABLE:]`` from ``search_tables + plan_data(problem)``."""
    return tuple(x for a in args for x in (a if isinstance(a, tuple) else (a,)))


def pack(values: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The step's constants ``values`` (name -> scalar or array, the names of :data:`STEP_LAYOUT`)
    as ``(F, I, L)``: the floats in ``F``, the integers and booleans in ``I`` (int64), and row ``k``
    of ``L`` = ``[kind (0 float, 1 int, 2 bool), offset, shape (up to 3, padded with 1)]`` for entry
    ``k`` of :data:`STEP_LAYOUT`.

    Numba unboxes each array argument into a fresh reference (about 60 ns each) and a ctypes one
    costs 1.5 us; three arrays instead of 60 arguments save about 4 us per call. The views
    :func:`control_step` cuts from them are C-contiguous, the types the search is compiled for.
    """
    floats, ints, layout = [], [], []
    n_f = n_i = 0
    for name, ndim in STEP_LAYOUT:
        a = np.asarray(values[name])
        if a.ndim != ndim:
            raise ValueError(f"pack: {name} has {a.ndim} dimensions, the layout says {ndim}")
        kind = 0 if a.dtype.kind == "f" else 2 if a.dtype.kind == "b" else 1
        if kind == 0:
            floats.append(a.astype(float).ravel())
            offset, n_f = n_f, n_f + a.size
        else:
            ints.append(a.astype(np.int64).ravel())
            offset, n_i = n_i, n_i + a.size
        layout.append([kind, offset, *a.shape, *(1,) * (3 - ndim)])
    return (np.concatenate(floats), np.concatenate(ints) if ints else np.zeros(0, dtype=np.int64),
            np.array(layout, dtype=np.int64))


@njit(cache=True, inline="always")
def _v1(buf, L, k):
    o = L[k, 1]
    return buf[o:o + L[k, 2]]


@njit(cache=True, inline="always")
def _v2(buf, L, k):
    o = L[k, 1]
    return buf[o:o + L[k, 2] * L[k, 3]].reshape((L[k, 2], L[k, 3]))


@njit(cache=True, inline="always")
def _v3(buf, L, k):
    o = L[k, 1]
    return buf[o:o + L[k, 2] * L[k, 3] * L[k, 4]].reshape((L[k, 2], L[k, 3], L[k, 4]))


@njit(cache=True, inline="always")
def _at(buf, L, k):
    """The scalar of entry ``k`` (``buf``: ``F`` for a float, ``I`` for an integer or a boolean)."""
    return buf[L[k, 1]]


@njit(cache=True, inline="always")
def _search_data(F, I, L):
    """The search's :class:`.rules.SearchLimits` and :class:`.tables.SearchTables`, cut from the packed constants."""
    limits = SearchLimits(_at(I, L, K.max_nodes), _at(F, L, K.time_limit), _at(I, L, K.guess_after),
                          _at(F, L, K.prune_tol), _at(I, L, K.clock_id), _at(I, L, K.slot_bytes))
    tables = SearchTables(
        _at(I, L, K.N), _at(I, L, K.nm), _v2(F, L, K.H), _v2(F, L, K.J0), _v2(F, L, K.Kf), _v2(F, L, K.Yhat),
        (_v1(I, L, K.Cp), _v1(I, L, K.Ci), _v1(F, L, K.Cv)), _v2(F, L, K.Rt), _v1(F, L, K.tol), _v2(F, L, K.Fx),
        _v1(F, L, K.ftol), _v2(I, L, K.blocks), _v1(F, L, K.ginv), _at(I, L, K.common), _at(I, L, K.term),
        _v1(I, L, K.relax), _v2(I, L, K.region), _v2(I, L, K.dyn_eq), _v3(F, L, K.Xw), _v3(F, L, K.Xt),
        _v2(I, L, K.allowed) != 0, _v3(F, L, K.sA), _v3(F, L, K.sB), _v2(F, L, K.sc), _v1(I, L, K.sreg_ptr),
        _v2(F, L, K.sEx), _v2(F, L, K.sEu), _v1(F, L, K.se))
    return limits, tables


@njit(cache=True, inline="always")
def _no_stats():
    """The search's statistics (:func:`.kernel.search`'s ``stats``) when it did not run."""
    return np.array([0.0, 0.0, 0.0, np.nan, np.inf, 0.0, 0.0, -np.inf])


@njit(cache=True)
def control_step(x, u_prev, previous, warm, F, I, L):
    """One step: ``theta``, the shifted incumbents, :func:`.kernel.search`, :func:`verify`.

    ``previous`` (N,) is the previous plan's modes (1-based; read when ``warm``; a mode outside
    ``1 .. nm`` takes the full path, which reports it); ``F``,
    ``I``, ``L`` the step's constants (:func:`pack`, :data:`STEP_LAYOUT`): ``last`` the modes tried
    at the last stage of the shifted plan; ``max_nodes``, ``time_limit``, ``guess_after`` are
    passed to the search. The search's tables are those of the problem in the working ``unit``;
    the re-simulation's data (``backlash`` ... ``T``) the caller's. With ``auto``, a state whose
    working unit (:meth:`HorizonProblem.unit_for`) is not ``unit`` takes the full path.

    Returns ``(code, modes, U, states, cost, violation, value, stats)`` (``modes`` 1-based, ``U``
    the inputs stage by stage, flat, ``value`` the search's QP value in the working unit, ``stats``
    the search's, :func:`.kernel.search`): ``code`` OPTIMAL
    when the answer passed every check, USER_LIMIT when the search stopped at ``time_limit``
    (with the best leaf, checked, when ``cost`` is finite; none found otherwise), else
    :data:`FULL_PATH` (the caller decides with the full path). With ``resolve`` (a regularised
    lifted Hessian) the search's leaf is returned unchecked (``cost`` its lifted QP value,
    ``states`` not written): the caller re-solves the leaf of ``modes`` and checks its inputs with
    :func:`verify`.
    """
    # the entries of STEP_LAYOUT, by name
    last = _v1(I, L, K.last)
    auto, unit, data_scale = _at(I, L, K.auto) != 0, _at(F, L, K.unit), _at(F, L, K.data_scale)
    rate_matters, resolve = _at(I, L, K.rate_matters) != 0, _at(I, L, K.resolve) != 0
    limits, tables = _search_data(F, I, L)
    N, nm, allowed = tables.N, tables.nm, tables.allowed

    nx, nu = x.shape[0], u_prev.shape[0]
    states = np.empty((N + 1, nx))
    U = np.empty((N, nu))
    modes = np.empty(N, dtype=np.int64)
    flat = U.reshape(N * nu)
    nan = np.nan
    theta = np.empty(nu + nx)
    big = 0.0
    for i in range(nu):
        theta[i] = u_prev[i] / unit
        if rate_matters:
            big = max(big, abs(u_prev[i]))
    for i in range(nx):
        theta[nu + i] = x[i] / unit
        big = max(big, abs(x[i]))
    if not np.isfinite(big):
        return FULL_PATH, modes, flat, states, np.inf, np.inf, np.inf, _no_stats()
    if auto:
        scale = max(data_scale, big)
        here = 1.0
        if scale != 0.0 and not 2.0 ** -6 <= scale <= 2.0 ** 6:
            here = 2.0 ** np.round(np.log2(scale))
        if here != unit:
            return FULL_PATH, modes, flat, states, np.inf, np.inf, np.inf, _no_stats()  # another unit
    n_seeds = 0
    if warm:
        ok = True
        for j in range(N):
            if not 1 <= previous[j] <= nm:
                return FULL_PATH, modes, flat, states, np.inf, np.inf, np.inf, _no_stats()  # not a plan
            if j > 0 and not allowed[j - 1, previous[j] - 1]:
                ok = False
        n_seeds = last.shape[0] if ok else 0
    seeds = np.empty((n_seeds, N), dtype=np.int64)
    for s in range(n_seeds):
        for j in range(N - 1):
            seeds[s, j] = previous[j + 1] - 1
        seeds[s, N - 1] = last[s]
    code, seq, w, value, stats = _SEARCH(theta, seeds, limits, tables)
    for j in range(N):
        modes[j] = seq[j] + 1
    if code == USER_LIMIT and not value < np.inf:  # the time limit, and no incumbent
        return USER_LIMIT, modes, flat, states, np.inf, np.inf, np.inf, stats
    if (code != OPTIMAL and code != USER_LIMIT) or not value < np.inf:
        return FULL_PATH, modes, flat, states, np.inf, np.inf, np.inf, stats
    for j in range(N):
        for i in range(nu):
            U[j, i] = w[j * nu + i] * unit
    if resolve:  # the caller re-solves the leaf of ``modes``, then calls verify
        return code, modes, flat, states, value, nan, value, stats
    ok, cost, viol = verify(x, u_prev, U, value, states, F, I, L)
    return code if ok else FULL_PATH, modes, flat, states, cost, viol, value, stats


_cost_differs = njit(cache=True, inline="always")(rules.cost_differs)


@njit(cache=True, _nrt=False)
def verify(x, u_prev, U, value, states, F, I, L):
    """Re-simulate the inputs ``U`` (N, nu) from ``(x, u_prev)`` with :func:`check_plan` (the states
    into ``states``) and check them as :func:`hybridmpc.methods.bnb.solve_bnb` does: a point in
    every region, the violation within :meth:`HorizonProblem.feasibility_tol`, and for the backlash
    (``check_value``) the cost within :data:`COST_TOL` of the search's QP value ``value`` (in the
    working unit). Returns ``(ok, cost, violation)``.
    """
    unit, data_scale, check_value = _at(F, L, K.unit), _at(F, L, K.data_scale), _at(I, L, K.check_value) != 0
    plan = PlanData(_v1(F, L, K.backlash), _v2(F, L, K.Ap), _v1(F, L, K.Bp), _v3(F, L, K.A), _v3(F, L, K.B),
                    _v2(F, L, K.c), _v1(I, L, K.reg_ptr), _v2(F, L, K.Ex), _v2(F, L, K.Eu), _v1(F, L, K.e),
                    _v2(F, L, K.W), _v2(F, L, K.Rm), _v1(F, L, K.rate), _v1(F, L, K.u_lo), _v1(F, L, K.u_hi),
                    _v1(F, L, K.x_lo), _v1(F, L, K.x_hi), _v2(F, L, K.T))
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


def compile_check(plan: PlanData | None = None, on_compile=None) -> None:
    """Compile :func:`check_plan` for its one signature, that of ``plan`` (default: the paper's
    problem's; every problem's :func:`plan_data` has the same types), or load it from numba's disk
    cache, so that :func:`control_step` calls that one; ``on_compile()`` runs before a compilation
    (default: the step's notice, once per process)."""
    if plan is None:
        from ... import examples

        plan = plan_data(examples.seron2005(1))
    F1, F2 = typeof(np.zeros(1)), typeof(np.zeros((1, 1)))
    sig = (F1, F2, F1, typeof(plan), F2)  # (x0, U, u_prev, plan, states)
    if sig in check_plan.overloads:
        return
    with _compiling() if on_compile is None else watch_compilation(on_compile):
        check_plan.compile(sig)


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
    the full path does, before :func:`verify` re-simulates its inputs.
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
        compile_check(plan_data(problem))
        p = problem
        self.N, self.nx, self.nu = N, nx, nu = p.horizon, p.nx, p.nu
        self._n_sequences = p.n_sequences
        self._node_bound = tree.node_bound
        self._rate_matters = p.has_rate_limit
        last = shift_modes(p)
        backlash = isinstance(p.system, BacklashSystem)
        check = plan_data(p)
        self._cold = np.zeros(N, dtype=np.int64)  # (no previous plan: not read)
        self._zero_input = np.zeros(nu)
        self._u_one = np.zeros(1)  # u_{-1} of a one-input call, written in place
        values = dict(zip([name for name, _ in STEP_LAYOUT[FIRST_TABLE:]], flat(tree.search_tables + check)))
        values.update(last=np.array(last, dtype=np.int64), auto=bool(p.auto_unit), unit=float(unit),
                      data_scale=float(p.data_scale), rate_matters=bool(p.has_rate_limit),
                      check_value=backlash or not p.system.continuous,
                      max_nodes=0, time_limit=rules.time_limit_value(time_limit),
                      guess_after=rules.guess_after(None, time_limit), prune_tol=float(rules.PRUNE_TOL),
                      clock_id=int(kernel.CLOCK_ID), slot_bytes=int(kernel.SLOT_BYTES), resolve=self._resolve)
        self._packed = pack(values)
        args = (np.zeros(nx), np.zeros(nu), self._cold, False) + self._packed
        sig = tuple(typeof(a) for a in args)
        check_sig = tuple(typeof(a) for a in (np.zeros(nx), np.zeros(nu), np.zeros((N, nu)), 0.0,
                                              np.zeros((N + 1, nx)))) + sig[4:]
        with _compiling():
            if sig not in control_step.overloads:
                control_step.compile(sig)
            if self._resolve and check_sig not in verify.overloads:
                verify.compile(check_sig)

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
        if x.shape != (self.nx,):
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
        code, modes, U, states, cost, viol, value, stats = control_step(x, u, prev, previous is not None,
                                                                        *self._packed)
        nodes, n_qp, child_pruned, root, first_ub, iterations, deferred, proven = stats.tolist()
        if code == USER_LIMIT and not cost < np.inf:
            raise SolverError(f"bnb: no feasible mode sequence found within time_limit = {self.time_limit:g} s")
        if code != OPTIMAL and code != USER_LIMIT:
            return None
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
                   "path": "compiled step", "gap": rules.proven_gap(value, proven)})

    def _resolved(self, x: np.ndarray, u: np.ndarray, modes: np.ndarray) -> tuple | None:
        """The leaf of ``modes`` (1-based) re-solved as its condensed QP and checked by :func:`verify`:
        ``(U, states, cost, violation, qp_value, solver)``, or None (the full path decides)."""
        unit = self._unit
        # theta = [u_{-1}; x_0] in the working unit
        res = self._cache.resolve(np.concatenate([u, x]) / unit, tuple((modes - 1).tolist()), "condensed")
        if res is None:
            return None
        value, inputs, backend = float(res[0]), res[1], res[2]
        U = np.ascontiguousarray(np.reshape(inputs, (self.N, self.nu)) * unit)
        states = np.empty((self.N + 1, self.nx))
        ok, cost, viol = verify(x, u, U, value, states, *self._packed)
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
