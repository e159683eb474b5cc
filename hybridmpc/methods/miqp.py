"""Methods layer, method 'miqp': the MLD model (:mod:`hybridmpc.mld`) solved as one MIQP through CVXPY.

SCIP (shipped by the ``pyscipopt`` wheel, no licence) is the default; Gurobi, CPLEX, Xpress and
MOSEK are used when named and installed. The relative and absolute MIP gaps are tightened to
1e-9, and SCIP's feasibility tolerance to 1e-7, so that the answer is exact to about 1e-7
relative: with SCIP's defaults, relative errors of 1e-5 were measured on states near the origin
(small costs); at 1e-8 SCIP stalls on some states of the two-mode PWA example.

The model is written in one of :data:`hybridmpc.mld.FORMULATIONS` (``formulation=``: 'bigm', the
default, 'bigm-lp' or 'hull'); each is built once per problem and cached. Two diagnostics of a
formulation are available: the root relaxation (:func:`root_relaxation`, the same model with
``delta`` in [0, 1]) and its gap to the optimum (:func:`root_gap`), and the solver's
branch-and-bound node count (:func:`node_count`).
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from ..bounds import BigM, big_m, lp_big_m
from ..condense import condenser
from ..errors import ModelError, SolverError
from ..mld import DEFAULT_FORMULATION, MLDModel, check_formulation, model
from ..problem import HorizonProblem, Solution
from ..qp import solve_qp
from ..status import NAMES, OPTIMAL, USER_LIMIT
from ._common import finish, raise_infeasible

__all__ = ["solve_miqp", "prepare", "MIQP_SOLVERS", "DEFAULT_FORMULATIONS", "default_formulation",
           "installed_miqp_solvers", "model", "constants", "root_relaxation", "root_gap", "node_count"]

#: MIQP solvers known to the library, the options that tighten their gap, and the pip extra.
MIQP_SOLVERS = {
    "SCIP": ({"scip_params": {"limits/gap": 1e-9, "limits/absgap": 1e-10, "numerics/feastol": 1e-7}},
             "pyscipopt"),
    "GUROBI": ({"MIPGap": 1e-9, "MIPGapAbs": 1e-10}, "gurobipy"),
    "CPLEX": ({"cplex_params": {"mip.tolerances.mipgap": 1e-9, "mip.tolerances.absmipgap": 1e-10}}, "cplex"),
    "XPRESS": ({"miprelstop": 1e-9, "mipabsstop": 1e-10}, "xpress"),
    "MOSEK": ({"mosek_params": {"MSK_DPAR_MIO_TOL_REL_GAP": 1e-9, "MSK_DPAR_MIO_TOL_ABS_GAP": 1e-10}}, "mosek"),
}

#: The formulation each solver uses when none is named: 'bigm' everywhere (the formulation
#: validated on the most data). Measured and rejected: SCIP on 'hull' with its aggregation (c-MIR)
#: separator off is 3.4x faster at N = 5 but returned 'optimal' answers up to 7.4e-4 above the
#: optimum on the restricted problem (4 of 20 states at N = 6, 7; tests/test_formulations.py keeps
#: one as a regression case); 'hull' with SCIP's default separators is slower than 'bigm' beyond
#: N = 3, and on Gurobi 20-25 % slower (benchmarks/formulations).
DEFAULT_FORMULATIONS: dict[str, str] = {}

_TIME_LIMIT = {
    "SCIP": lambda t: {"scip_params": {"limits/time": t}},
    "GUROBI": lambda t: {"TimeLimit": t},
    "CPLEX": lambda t: {"cplex_params": {"timelimit": t}},
    "XPRESS": lambda t: {"maxtime": -int(np.ceil(t))},
    "MOSEK": lambda t: {"mosek_params": {"MSK_DPAR_OPTIMIZER_MAX_TIME": t}},
}


def installed_miqp_solvers() -> list[str]:
    """The MIQP solvers of :data:`MIQP_SOLVERS` that CVXPY can use here."""
    have = set(cp.installed_solvers())
    return [s for s in MIQP_SOLVERS if s in have]


def _resolve_solver(solver: str | None) -> str:
    name = "SCIP" if solver is None else str(solver).upper()
    if name not in MIQP_SOLVERS:
        raise ModelError(f"solver: expected one of the MIQP solvers {sorted(MIQP_SOLVERS)}, got {solver!r}; "
                         f"installed: {installed_miqp_solvers()}")
    if name not in installed_miqp_solvers():
        raise ModelError(f"solver: {name} is not installed (installed MIQP solvers: {installed_miqp_solvers()}); "
                         f"`pip install {MIQP_SOLVERS[name][1]}` provides it")
    return name


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = {**out[k], **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _scip_interrupt_params() -> dict:
    """SCIP's own Ctrl-C handling for this solve (interrupt handling, see :func:`_raise_if_interrupted`).

    SCIP replaces the SIGINT handler while it solves. With Python's default handler in place it
    may (``misc/catchctrlc``): SCIP then stops within milliseconds with status 'userinterrupt',
    which :func:`_raise_if_interrupted` turns back into ``KeyboardInterrupt``. Under any other
    handler (``SIG_IGN`` in benchmark workers, an application's own) SCIP leaves SIGINT alone.
    """
    import signal

    return {"scip_params": {"misc/catchctrlc": signal.getsignal(signal.SIGINT) is signal.default_int_handler}}


def _raise_if_interrupted(name: str, source) -> None:
    """Raise ``KeyboardInterrupt`` when SCIP stopped on Ctrl-C (status 'userinterrupt').

    ``source`` is the solved CVXPY problem (an incumbent was found: CVXPY reports
    'optimal_inaccurate') or the ``cvxpy.error.SolverError`` CVXPY raised (none was: the raw
    result, with SCIP's status, is a local of CVXPY's frames in the traceback).
    """
    if name != "SCIP":
        return
    statuses = []
    if isinstance(source, BaseException):
        tb = source.__traceback__
        while tb is not None:
            statuses += [v.get("scip_status") for v in tb.tb_frame.f_locals.values() if isinstance(v, dict)]
            tb = tb.tb_next
    else:
        extra = getattr(getattr(source, "solver_stats", None), "extra_stats", None)
        if isinstance(extra, dict):
            statuses.append(extra.get("scip_status"))
    if "userinterrupt" in statuses:
        raise KeyboardInterrupt("SCIP was interrupted (Ctrl-C)") from (source if isinstance(source, BaseException)
                                                                        else None)


def default_formulation(solver: str | None = None) -> str:
    """The formulation ``solve_miqp`` uses for ``solver`` (default SCIP) when none is named."""
    return DEFAULT_FORMULATIONS.get("SCIP" if solver is None else str(solver).upper(), DEFAULT_FORMULATION)


def prepare(problem: HorizonProblem, formulation: str | None = None) -> None:
    """Build the MLD model of ``formulation`` (the default solver's when None) once; 'bigm-lp'
    also builds the hull model's relaxation that its LP bounds come from."""
    formulation = default_formulation() if formulation is None else check_formulation(formulation)
    model(problem, formulation)
    if formulation == "bigm-lp":
        _ = model(problem, "hull").relaxation


def node_count(solver: str, stats) -> float:
    """The branch-and-bound node count of the last solve, from CVXPY's ``solver_stats``.

    Parameters
    ----------
    solver : str
        The CVXPY solver name.
    stats : cvxpy.problems.problem.SolverStats

    Returns
    -------
    float
        SCIP: ``Model.getNTotalNodes()`` of the pyscipopt model that CVXPY keeps in
        ``extra_stats["model"]`` (nodes of every run, restarts included; the root node counts,
        so 1 means solved at the root). Gurobi: the model's ``NodeCount`` (CVXPY's
        ``extra_stats`` is the gurobipy model; the root is not counted, 0 means solved at the
        root). NaN for CPLEX and Xpress, whose CVXPY interfaces keep no solver object, and for
        MOSEK, whose ``extra_stats`` holds iteration counts only (``num_iters`` adds the number
        of relaxations to them), and whenever the count cannot be read.
    """
    extra = getattr(stats, "extra_stats", None)
    try:
        if solver == "SCIP" and isinstance(extra, dict) and "model" in extra:
            return float(extra["model"].getNTotalNodes())
        if solver == "GUROBI" and extra is not None:
            return float(extra.NodeCount)
    except Exception:  # a freed or foreign model object: no count, not an error
        pass
    return float("nan")


def root_gap(cost: float, root_value: float) -> float:
    """``(cost - root_value) / max(|cost|, 1e-12)``: how far the relaxation is below the optimum."""
    if cost is None or root_value is None or not (np.isfinite(cost) and np.isfinite(root_value)):
        return float("nan")
    return (float(cost) - float(root_value)) / max(abs(float(cost)), 1e-12)


def _solve_relaxation(mld: MLDModel) -> float:
    relaxed = mld.relaxation
    try:
        relaxed.solve(solver="CLARABEL")
    except cp.error.SolverError:
        return float("nan")
    if relaxed.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return float("nan")
    return float(relaxed.value)


def constants(problem: HorizonProblem, theta: np.ndarray, formulation: str = "bigm") -> BigM:
    """The big-M constants and boxes of ``formulation`` at ``theta``.

    :func:`hybridmpc.bounds.big_m` (boxes) for 'bigm' and 'hull' (which uses only the boxes),
    :func:`hybridmpc.bounds.lp_big_m` (LP bounds) for 'bigm-lp'.
    """
    bigm = big_m(problem, theta)
    if check_formulation(formulation) == "bigm-lp" and not bigm.empty:
        bigm = lp_big_m(problem, theta, bigm)
    return bigm


def root_relaxation(problem: HorizonProblem, theta: np.ndarray, formulation: str | None = None) -> float:
    """The optimal value of the continuous relaxation of the MIQP at ``theta``.

    The same CVXPY model as :func:`solve_miqp` (same formulation, constants and boxes set for
    ``theta``) with the binaries relaxed to ``0 <= delta <= 1``: a convex QP, solved by Clarabel.
    It is what the MIQP solver's branch and bound starts from (before its own presolve and
    cuts), so ``(V* - root) / V*`` measures how tight a formulation is. The relaxed model is
    built once per problem and formulation (DPP, parameters shared with the MIQP). Like the
    methods, it works on ``problem.working`` (:attr:`HorizonProblem.unit`); the value is
    returned in the caller's units.

    Returns
    -------
    float
        The relaxed optimum; NaN when Clarabel fails or the box is empty.
    """
    formulation = default_formulation() if formulation is None else formulation
    theta = np.asarray(theta, dtype=float)
    unit = problem.unit_for(theta)
    working, theta = problem.working_at(unit), theta / unit
    mld = model(working, formulation)
    bigm = constants(working, theta, formulation)
    if bigm.empty:
        return float("nan")
    mld.set_state(theta, bigm)
    return _solve_relaxation(mld) * unit ** 2


def solve_miqp(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
               time_limit: float | None = None, polish: bool = True, formulation: str | None = None,
               root: bool = False) -> Solution:
    """Solve the MLD model as one MIQP.

    Parameters
    ----------
    solver : {'SCIP', 'GUROBI', 'CPLEX', 'XPRESS', 'MOSEK'}, default 'SCIP'
    time_limit : float, optional
        Seconds; on expiry the best feasible sequence found is returned with status
        'user_limit'.
    polish : bool
        Take the inputs from the exact QP of the mode sequence the MIQP picked (see
        :func:`_polish`); its time is included in ``solve_time``.
    formulation : {'bigm', 'bigm-lp', 'hull'}, optional
        The MLD formulation (:data:`hybridmpc.mld.FORMULATIONS`); same optimum, different
        relaxation. Default: the solver's (:data:`DEFAULT_FORMULATIONS`; 'bigm'). The LP bounds of 'bigm-lp' (:func:`hybridmpc.bounds.lp_big_m`) are part of
        the method: their time is in ``solve_time`` and is taken off ``time_limit``.
    root : bool
        Also solve the continuous relaxation (:func:`root_relaxation`, one Clarabel QP) and
        report ``root_value`` and ``root_gap`` in ``extra``; its time is not in ``solve_time``.
        Like the other cost-valued entries of ``extra``, ``root_value`` is in the units of the
        problem the method solved (``problem.working``); ``root_gap`` is relative.

    Notes
    -----
    ``extra`` carries the formulation, the big-M constants and boxes used
    (:class:`hybridmpc.bounds.BigM`), the native status, the solver's own objective value,
    ``nodes`` (:func:`node_count`: SCIP and Gurobi; NaN for the others), ``rescaled`` (whether
    the MIQP was solved again with its cost scaled to 1, below :data:`RESCALE_BELOW`) and, with ``root``,
    ``root_value`` and ``root_gap = (cost - root_value) / max(|cost|, 1e-12)`` of the returned
    cost (:func:`root_gap`).
    """
    if not isinstance(root, (bool, np.bool_)):
        raise ModelError(f"root: expected True or False, got {root!r}")
    name = _resolve_solver(solver)
    formulation = check_formulation(default_formulation(name) if formulation is None else formulation)
    mld = model(problem, formulation)
    t0 = time.perf_counter()
    bigm = constants(problem, theta, formulation)  # timed: the LP bounds of 'bigm-lp' are part of the method
    if bigm.empty:
        raise_infeasible(problem, theta, "the rate limit and the terminal constraint leave no input box")
    _check_resolvable(problem, bigm, name)
    mld.set_state(theta, bigm)
    opts = MIQP_SOLVERS[name][0]
    if name == "SCIP":
        opts = _merge(opts, _scip_interrupt_params())
    if time_limit is not None:  # the limit is on the whole solve: the LP bounds' time is taken off it
        opts = _merge(opts, _TIME_LIMIT[name](max(float(time_limit) - (time.perf_counter() - t0), 1e-3)))
    try:
        mld.problem.solve(solver=name, **opts)
    except cp.error.SolverError as exc:
        _raise_if_interrupted(name, exc)
        raise SolverError(f"{name} failed on the MIQP at theta = {theta.tolist()}: {exc}") from exc
    _raise_if_interrupted(name, mld.problem)
    elapsed = time.perf_counter() - t0
    status = mld.problem.status
    if status in _INFEASIBLE:  # the cost is bounded below: 'infeasible or unbounded' is infeasible
        raise_infeasible(problem, theta, f"{name} reports the MIQP {status}")
    if mld.u.value is None:
        raise SolverError(f"{name} returned status {status!r} and no inputs at theta = {theta.tolist()}")
    if status == cp.OPTIMAL:
        out_status = NAMES[OPTIMAL]
    elif status == cp.USER_LIMIT or (time_limit is not None and status == cp.OPTIMAL_INACCURATE
                                     and elapsed >= 0.95 * time_limit):
        # CVXPY reports SCIP's time limit with an incumbent as 'optimal_inaccurate'; the
        # incumbent is still re-simulated and checked by `finish` below
        out_status = NAMES[USER_LIMIT]
    else:
        raise SolverError(f"{name} returned status {status!r} at theta = {theta.tolist()}")
    nodes = node_count(name, mld.problem.solver_stats)
    sequence = np.argmax(mld.delta.value, axis=1)
    inputs = np.asarray(mld.u.value, dtype=float)
    objective = float(mld.problem.value)
    t1 = time.perf_counter()
    polished = _polish(problem, theta, sequence) if polish else None
    excluded: list[tuple[int, ...]] = []
    while polish and polished is None and out_status == NAMES[OPTIMAL] and not _strictly_feasible(problem, theta, inputs):
        # the solver's sequence is feasible only within its tolerance: exclude it and re-solve
        excluded.append(tuple(int(m) + 1 for m in sequence))
        if len(excluded) > MAX_EXCLUDED:
            raise SolverError(f"{name}: {len(excluded)} mode sequences in a row were feasible only within the "
                              f"solver's tolerance at theta = {theta.tolist()}: {excluded}")
        sequence, inputs, objective = _resolve_without(mld, excluded, name, opts, problem, theta)
        polished = _polish(problem, theta, sequence)
    rescaled = None
    if polish and out_status == NAMES[OPTIMAL] and mld.cost_scale is not None and 0.0 < objective < RESCALE_BELOW:
        left = None if time_limit is None else float(time_limit) - (time.perf_counter() - t0)
        if left is not None and left <= 0.0:
            out_status = NAMES[USER_LIMIT]  # no time left to vouch for a cost this small
        else:
            again = opts if left is None else _merge(opts, _TIME_LIMIT[name](left))
            rescaled = _rescaled(mld, name, again, problem, theta, objective, timed=left is not None)
        if rescaled == "user_limit":
            out_status, rescaled = NAMES[USER_LIMIT], None
        elif rescaled is not None and rescaled[2] < _cost(problem, theta, inputs if polished is None else polished):
            sequence, polished, _, objective = rescaled
    elapsed += time.perf_counter() - t1
    extra = {"formulation": formulation, "big_m": bigm, "native_status": status, "objective": objective,
             "nodes": nodes, "polished": polished is not None, "unpolished_inputs": inputs,
             "excluded_sequences": excluded, "rescaled": rescaled is not None}
    sol = finish(problem, theta, inputs if polished is None else polished, sequence, method="miqp", solver=name,
                 status=out_status, solve_time=elapsed, n_sequences=problem.n_sequences, extra=extra)
    if root:
        sol.extra["root_value"] = value = _solve_relaxation(mld)
        sol.extra["root_gap"] = root_gap(sol.cost, value)
    return sol


#: Statuses of an infeasible MIQP (Gurobi reports 'infeasible_or_unbounded'; the cost (13) is
#: bounded below, so it is infeasible).
_INFEASIBLE = (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, getattr(cp, "INFEASIBLE_OR_UNBOUNDED", "infeasible_or_unbounded"))

#: The largest big-M constant (or box width of 'hull'), in the working unit of the solve, that
#: the MIQP solvers' feasibility tolerances (1e-7 .. 1e-6) can resolve: beyond it a constraint
#: switched off by its binary can be violated by tolerance x M, more than the answer's own
#: feasibility tolerance, and the solver's choice of mode sequence cannot be trusted (measured:
#: a rate limit of 1e6 as "no limit" gave 'optimal' answers 10x the optimum from SCIP).
MAX_BIG_M = 1e5


def _check_resolvable(problem: HorizonProblem, bigm: BigM, name: str) -> None:
    """Raise :class:`SolverError` when the big-M constants are too large for ``name``'s tolerances."""
    parts = [np.ravel(a) for a in (*bigm.region, *bigm.up, *bigm.down)] + [
        np.ravel(bigm.u_hi) - np.ravel(bigm.u_lo), np.ravel(bigm.x_hi) - np.ravel(bigm.x_lo)]
    big = max((float(np.max(a)) for a in parts if a.size), default=0.0)
    if big > MAX_BIG_M:
        raise SolverError(
            f"{name}: the MLD model's big-M constants reach {big:.3g} (in the working unit), beyond what the "
            f"solver's feasibility tolerance can resolve ({MAX_BIG_M:g}); the answer could not be vouched for. "
            f"They come from the reachable input box: give tighter input_bounds (a loose rate limit such as "
            f"{_fmt_rate(problem)} bounds nothing), or use 'enumerate' or 'bnb'")


def _fmt_rate(problem: HorizonProblem) -> str:
    rate = problem.rate_limit
    return f"rate_limit = {rate:g}" if np.ndim(rate) == 0 else f"rate_limit = {np.asarray(rate).tolist()}"


#: Mode sequences excluded in a row (see :func:`_resolve_without`) before :func:`solve_miqp` gives up.
MAX_EXCLUDED = 20


def _strictly_feasible(problem: HorizonProblem, theta: np.ndarray, inputs: np.ndarray) -> bool:
    """Whether the solver's own inputs meet the constraints to DAQP's primal tolerance (1e-9,
    relative to the data's scale), the accuracy at which the other methods decide feasibility."""
    ev = problem.evaluate_theta(theta, inputs)
    return ev.violation <= 1e-3 * problem.feasibility_tol(theta[1:], theta[0])


#: Below this optimal cost (13) (in the working unit) the MIQP is solved again with its cost
#: scaled to 1 at the answer (:func:`_rescaled`): the solvers' absolute tolerances (SCIP's
#: feasibility tolerance 1e-7 holds on CVXPY's epigraph of the cost too) are then relative to the
#: cost. Measured: Q = 0, r = 1e-3, u_(-1) on the rate limit (tests/test_edge_cases.py): SCIP
#: 'optimal' at 1e-8 where 0 is reachable; with the cost times 1e2 or more it finds 0.
RESCALE_BELOW = 1e-4
#: The largest factor of that re-solve (SCIP refuses the data of a cost times 1e17: 'error in
#: input data'); a first answer below ``1 / MAX_RESCALE`` (1e-8) is scaled to
#: ``objective * MAX_RESCALE`` (below 1) rather than to 1.
MAX_RESCALE = 1e8
#: Where the re-solve fails, the first answer stands only if its cost is below this (the
#: optimum is >= 0, so the answer is that close to it); above, a SolverError.
RESCALE_TRUST = 1e-9


def _cost(problem: HorizonProblem, theta: np.ndarray, inputs: np.ndarray) -> float:
    """The cost (13) of ``inputs`` at ``theta``, re-simulated through the true system."""
    return float(problem.evaluate_theta(theta, inputs).cost)


def _rescaled(mld: MLDModel, name: str, opts: dict, problem: HorizonProblem, theta: np.ndarray,
              objective: float, timed: bool = False) -> tuple[np.ndarray, np.ndarray, float, float] | str | None:
    """The MIQP solved again with its cost times ``min(1 / objective, MAX_RESCALE)`` (the first
    answer's cost then 1).

    Returns the new answer's sequence, its polished inputs, their cost (13) and the solver's
    objective in the cost's own scale, or None where the re-solve fails (an error, another status,
    or a sequence without a feasible QP) and the first answer's cost is below
    :data:`RESCALE_TRUST` (it stands), or ``'user_limit'`` where a ``timed`` re-solve (``opts``
    holding what is left of the time limit) stopped without a proven optimum (the first answer
    then stands as 'user_limit').

    Raises
    ------
    SolverError
        Where the re-solve fails and the first answer's cost is not below :data:`RESCALE_TRUST`.
    """
    scale = min(1.0 / objective, MAX_RESCALE)
    mld.cost_scale.value = scale
    failure = None
    try:
        mld.problem.solve(solver=name, **opts)
    except Exception as exc:  # a solver's own errors too (SCIP: 'error in input data')
        _raise_if_interrupted(name, exc)
        failure = f"{type(exc).__name__}: {exc}"
    finally:
        mld.cost_scale.value = 1.0
    sequence = polished = None
    if failure is None:
        _raise_if_interrupted(name, mld.problem)
        if mld.problem.status != cp.OPTIMAL or mld.delta.value is None:
            failure = f"status {mld.problem.status!r}"
        else:
            sequence = np.argmax(mld.delta.value, axis=1)
            polished = _polish(problem, theta, sequence)
            if polished is None:
                failure = f"its mode sequence {(sequence + 1).tolist()} has no feasible QP"
    if failure is not None:
        if objective < RESCALE_TRUST:
            return None
        if timed and mld.problem.status in (cp.USER_LIMIT, cp.OPTIMAL_INACCURATE):
            return "user_limit"
        raise SolverError(f"{name}: the MIQP's optimal cost {objective:.3g} is small enough for the solver's "
                          f"absolute tolerances, and its re-solve with the cost times {scale:.3g} failed "
                          f"({failure}) at theta = {theta.tolist()}; use 'enumerate' or 'bnb'")
    return sequence, polished, _cost(problem, theta, polished), float(mld.problem.value) / scale


def _resolve_without(mld: MLDModel, excluded: list[tuple[int, ...]], name: str, opts: dict,
                     problem: HorizonProblem, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Re-solve the MIQP with no-good cuts ``sum_j delta[j, s_j] <= N - 1`` for each excluded sequence.

    Used when the solver's sequence is infeasible in its exact QP (16)-(17) and its inputs violate
    the constraints by more than DAQP's tolerance: the solver leaned on its feasibility tolerance
    (SCIP: 1e-7), and a problem infeasible by less than that, or a cheaper sequence infeasible by
    less than that, would otherwise come back as 'optimal'. Rare; each re-solve compiles a new
    CVXPY problem (the cuts change its structure). Returns the new sequence, inputs and objective.
    """
    N = problem.horizon
    cuts = [cp.sum(cp.hstack([mld.delta[j, s - 1] for j, s in enumerate(seq)])) <= N - 1 for seq in excluded]
    cut_problem = cp.Problem(mld.problem.objective, mld.problem.constraints + cuts)
    try:
        cut_problem.solve(solver=name, **opts)
    except cp.error.SolverError as exc:
        _raise_if_interrupted(name, exc)
        raise SolverError(f"{name} failed on the MIQP with {len(excluded)} sequences excluded: {exc}") from exc
    _raise_if_interrupted(name, cut_problem)
    if cut_problem.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise_infeasible(problem, theta, f"{name}'s mode sequences {excluded} meet the constraints only within its "
                                         f"feasibility tolerance, and none other is feasible")
    if cut_problem.status != cp.OPTIMAL or mld.u.value is None:
        raise SolverError(f"{name} returned status {cut_problem.status!r} with {len(excluded)} sequences excluded")
    return (np.argmax(mld.delta.value, axis=1), np.asarray(mld.u.value, dtype=float), float(cut_problem.value))


def _polish(problem: HorizonProblem, theta: np.ndarray, sequence) -> np.ndarray | None:
    """The exact inputs of the MIQP's mode sequence: its condensed QP (16)-(17), solved by DAQP.

    The MIQP solver's continuous answer is only as accurate as its feasibility tolerance (it can
    gain cost by violating a constraint by 1e-7); the mode sequence it picked is kept and the
    inputs are taken from that sequence's QP. None when that QP is infeasible: the solver's
    answer leaned on its tolerance; unless its inputs are feasible to 1e-9 anyway, the sequence
    is then excluded and the MIQP solved again (:func:`_resolve_without`).
    """
    qp = condenser(problem).qp(tuple(int(s) for s in sequence))
    if not qp.admits(theta):
        return None
    res = solve_qp(qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta), solver="daqp")
    return qp.inputs(res.w, theta) if res.status == NAMES[OPTIMAL] else None
