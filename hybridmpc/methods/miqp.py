"""Methods layer, method 'miqp': the MLD model (:mod:`hybridmpc.mld`) solved as one MIQP.

SCIP (shipped by the ``pyscipopt`` wheel, no licence) is the default; Gurobi, CPLEX, Xpress and
MOSEK are used when named and installed, through CVXPY. SCIP gets a model of our own
(:mod:`hybridmpc.methods._scip`: the cost's squares as convex constraints, the model scaled to
order one), because CVXPY's SCIP interface passes the cost as second-order cones written as
nonconvex quadratics, on which SCIP branched for minutes on problems of 81 mode sequences
(issue #25; the measurements are in that module and in ``benchmarks/miqp_scip.py``). The cost
is divided by an estimate of the optimum (:func:`_cost_estimate`) so that SCIP's absolute
tolerances are relative to it (:data:`MIQP_SOLVERS` has its parameters). Over more than
``_scip.SCIP_WARN_SEQUENCES`` mode sequences a solve without a time limit warns first.

Whatever the solver, the answer is the exact QP of the mode sequence it picked (:func:`_polish`),
re-simulated and checked by :func:`~hybridmpc.methods._common.finish`: the cost is exact
whenever the solver's sequence is an optimal one (measured with SCIP: within 2e-15 of
'enumerate', relative, on 110 states of the problem set and the cart of
``tests/test_miqp_scip.py`` at N = 4), and otherwise within the gap of it.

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
from . import _scip
from ._common import finish, raise_infeasible
from ._miqp_solvers import MIQP_SOLVERS, Backend, installed_miqp_solvers, node_count, resolve_solver
from ._scip import Answer as _Answer

__all__ = ["solve_miqp", "prepare", "MIQP_SOLVERS", "DEFAULT_FORMULATIONS", "default_formulation",
           "installed_miqp_solvers", "model", "constants", "root_relaxation", "root_gap", "node_count"]

#: The formulation each solver uses when none is named: 'bigm' everywhere (the formulation
#: validated on the most data). Measured and rejected: SCIP on 'hull' with its aggregation (c-MIR)
#: separator off is 3.4x faster at N = 5 but returned 'optimal' answers up to 7.4e-4 above the
#: optimum on the restricted problem (4 of 20 states at N = 6, 7; tests/test_formulations.py keeps
#: one as a regression case); 'hull' with SCIP's default separators is slower than 'bigm' beyond
#: N = 3, and on Gurobi 20-25 % slower (benchmarks/formulations).
DEFAULT_FORMULATIONS: dict[str, str] = {}

def default_formulation(solver: str | None = None) -> str:
    """The formulation ``solve_miqp`` uses for ``solver`` (default SCIP) when none is named."""
    return DEFAULT_FORMULATIONS.get("SCIP" if solver is None else str(solver).upper(), DEFAULT_FORMULATION)


def prepare(problem: HorizonProblem, formulation: str | None = None) -> None:
    """Build the MLD model of ``formulation`` (the default solver's when None) once, with its
    relaxation (SCIP's model and the cost estimate come from it); 'bigm-lp' also builds the hull
    model's relaxation that its LP bounds come from."""
    formulation = default_formulation() if formulation is None else check_formulation(formulation)
    _ = model(problem, formulation).relaxation
    if formulation == "bigm-lp":
        _ = model(problem, "hull").relaxation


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

    When SCIP reports the MIQP infeasible it solves it once more with one round of presolve
    (``RETRY_PARAMS`` of ``hybridmpc.methods._miqp_solvers``): its presolve had found a feasible
    set as thin as a point empty; a problem that is infeasible pays for the second solve.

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
        relaxation. Default: the solver's (:data:`DEFAULT_FORMULATIONS`; 'bigm'). The LP bounds of
        'bigm-lp' (:func:`hybridmpc.bounds.lp_big_m`) are part of the method: their time is in
        ``solve_time`` and is taken off ``time_limit``.
    root : bool
        Also solve the continuous relaxation (:func:`root_relaxation`, one Clarabel QP) and
        report ``root_value`` and ``root_gap`` in ``extra``; its time is not in ``solve_time``.
        Like the other cost-valued entries of ``extra``, ``root_value`` is in the units of the
        problem the method solved (``problem.working``); ``root_gap`` is relative.

    Notes
    -----
    ``extra`` carries the formulation, the big-M constants and boxes used
    (:class:`hybridmpc.bounds.BigM`), the native status, the solver's own objective value,
    ``nodes`` (:func:`node_count`: SCIP and Gurobi; NaN for the others), ``scale`` (the divisor
    of the cost in the solver's model: SCIP's :func:`_cost_estimate`, 1 for the others),
    ``rescaled`` (whether the MIQP was solved again with its cost scaled to 1, below
    :data:`RESCALE_BELOW`, or on SCIP below :data:`RESCALE_OFF` times ``scale``) and, with ``root``,
    ``root_value`` and ``root_gap = (cost - root_value) / max(|cost|, 1e-12)`` of the returned cost (:func:`root_gap`).
    """
    theta = problem.check_theta(theta)
    if not isinstance(root, (bool, np.bool_)):
        raise ModelError(f"root: expected True or False, got {root!r}")
    name = resolve_solver(solver)
    formulation = check_formulation(default_formulation(name) if formulation is None else formulation)
    mld = model(problem, formulation)
    t0 = time.perf_counter()
    bigm = constants(problem, theta, formulation)  # timed: the LP bounds of 'bigm-lp' are part of the method
    if bigm.empty:
        raise_infeasible(problem, theta, "the rate limit and the terminal constraint leave no input box")
    _check_resolvable(problem, bigm, name)
    if name == "SCIP":
        _scip.warn_if_slow(problem, time_limit)
    mld.set_state(theta, bigm)
    backend = Backend(name, mld, bigm, _cost_estimate(problem, theta, mld) if name == "SCIP" else 1.0)
    limit = _remaining(time_limit, t0)
    # the limit is on the whole solve: the LP bounds' (and the estimate's) time is taken off it
    first = backend.solve((), backend.scale, limit)
    if first.kind == "infeasible" and backend.can_retry:
        # SCIP's presolve can find a thin feasible set empty: once more with less of it (its answers
        # are checked by their sequences' own QPs below, as every answer is)
        backend.retry = True
        first = backend.solve((), backend.scale, _remaining(time_limit, t0))
    elapsed = time.perf_counter() - t0
    _raise_unless_answered(first, problem, theta, name)
    out_status = NAMES[OPTIMAL] if first.kind == "optimal" else NAMES[USER_LIMIT]
    sequence, inputs, objective = first.sequence, first.inputs, first.objective
    t1 = time.perf_counter()
    polished = _polish(problem, theta, sequence) if polish else None
    excluded: list[tuple[int, ...]] = []
    while (polish and polished is None and out_status == NAMES[OPTIMAL]
           and not _strictly_feasible(problem, theta, inputs)):
        # the solver's sequence is feasible only within its tolerance: exclude it and re-solve
        excluded.append(tuple(int(m) + 1 for m in sequence))
        if len(excluded) > MAX_EXCLUDED:
            raise SolverError(f"{name}: {len(excluded)} mode sequences in a row were feasible only within the "
                              f"solver's tolerance at theta = {theta.tolist()}: {excluded}")
        sequence, inputs, objective = _resolve_without(backend, excluded, limit, problem, theta)
        polished = _polish(problem, theta, sequence)
    rescaled = None
    # the answer's own cost decides (the solver's objective can be below it by its tolerance, even 0)
    cost = _cost(problem, theta, inputs if polished is None else polished) if polish else 0.0
    if polish and out_status == NAMES[OPTIMAL] and backend.can_rescale and cost > 0.0 and (
            cost < RESCALE_BELOW or (name == "SCIP" and cost < RESCALE_OFF * backend.scale)):
        left = None if time_limit is None else float(time_limit) - (time.perf_counter() - t0)
        if left is not None and left <= 0.0:
            out_status = NAMES[USER_LIMIT]  # no time left to vouch for a cost this small
        else:
            rescaled = _rescaled(backend, problem, theta, cost, min(cost, objective), left)
        if rescaled == "user_limit":
            out_status, rescaled = NAMES[USER_LIMIT], None
        elif rescaled is not None and rescaled[2] < cost:
            sequence, polished, _, objective = rescaled
    elapsed += time.perf_counter() - t1
    extra = {"formulation": formulation, "big_m": bigm, "native_status": first.native, "objective": objective,
             "nodes": first.nodes, "scale": backend.scale, "polished": polished is not None,
             "unpolished_inputs": inputs, "excluded_sequences": excluded, "rescaled": rescaled is not None}
    sol = finish(problem, theta, inputs if polished is None else polished, sequence, method="miqp", solver=name,
                 status=out_status, solve_time=elapsed, n_sequences=problem.n_sequences, extra=extra)
    if root:
        sol.extra["root_value"] = value = _solve_relaxation(mld)
        sol.extra["root_gap"] = root_gap(sol.cost, value)
    return sol


def _remaining(time_limit: float | None, t0: float) -> float | None:
    """What is left at this moment of ``time_limit`` seconds counted from ``t0`` (at least 1 ms)."""
    return None if time_limit is None else max(float(time_limit) - (time.perf_counter() - t0), 1e-3)


def _raise_unless_answered(answer: _Answer, problem: HorizonProblem, theta: np.ndarray, name: str) -> None:
    """Raise for an answer without a usable sequence: infeasible, a failure, no solution in time."""
    if answer.kind == "infeasible":  # the cost is bounded below: 'infeasible or unbounded' is infeasible
        raise_infeasible(problem, theta, f"{name} reports the MIQP {answer.native}")
    if answer.kind == "failed":
        raise SolverError(f"{name} failed on the MIQP at theta = {theta.tolist()}: {answer.native}; "
                          f"'enumerate' and 'bnb' solve the same problem without it")


def _resolve_without(backend: Backend, excluded: list[tuple[int, ...]], limit: float | None,
                     problem: HorizonProblem, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Re-solve the MIQP with no-good cuts ``sum_j delta[j, s_j] <= N - 1`` for each excluded sequence.

    Used when the solver's sequence is infeasible in its exact QP (16)-(17) and its inputs violate
    the constraints by more than DAQP's tolerance: the solver leaned on its feasibility tolerance
    (SCIP: 1e-7), and a problem infeasible by less than that, or a cheaper sequence infeasible by
    less than that, would otherwise come back as 'optimal'. Rare; through CVXPY each re-solve
    compiles a new problem (the cuts change its structure). Returns the new sequence, inputs and
    objective.
    """
    name = backend.name
    answer = backend.solve(tuple(excluded), backend.scale, limit)
    if answer.kind == "infeasible":
        raise_infeasible(problem, theta, f"{name}'s mode sequences {excluded} meet the constraints only within its "
                                         f"feasibility tolerance, and none other is feasible")
    if answer.kind != "optimal":
        raise SolverError(f"{name} returned status {answer.native!r} with {len(excluded)} sequences excluded")
    return answer.sequence, answer.inputs, answer.objective


def _cost_estimate(problem: HorizonProblem, theta: np.ndarray, mld: MLDModel) -> float:
    """An estimate of the optimal cost (13) at ``theta``, from below: the divisor of the cost in SCIP's model.

    The value of the continuous relaxation (Clarabel, a few ms), a lower bound on the optimum, or
    1e-3 times the cost of the sequence it points to (its ``delta`` rounded to the largest entry
    per stage; that sequence's exact QP, an upper bound) where that is larger: the cost divided
    by it is then between 1 and 1e3 at the optimum (unless that sequence costs more than 1e3
    times the optimum). Measured on the problem set at N = 4 with the cost divided by ``F`` times
    the optimum (5 states each, benchmarks/miqp_scip.py --oracle-scale F): every state optimal
    and exact for ``F`` from 1e-4 to 20, SCIP's own objective within 9e-7 of the optimum
    (relative) for ``F`` from 1e-3 to 0.03, 1.8e-6 at 1e-4 and 3.5e-6 at 20: an estimate from
    above is worse than one from below (:data:`RESCALE_OFF`). An estimate below
    :data:`RESCALE_BELOW` (or none) gives 1: a cost that small is solved at scale 1 first and
    then at its own (:func:`_rescaled`).
    """
    relaxed = mld.relaxation
    try:
        relaxed.solve(solver="CLARABEL")
    except cp.error.SolverError:
        return 1.0
    if relaxed.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return 1.0
    estimate = float(relaxed.value)
    delta = next(v for v in relaxed.variables() if v.name() == "delta").value
    planned = _sequence_qp(problem, theta, np.argmax(delta, axis=1)) if delta is not None else None
    if planned is not None:
        estimate = max(estimate, 1e-3 * planned[1])
    return estimate if np.isfinite(estimate) and estimate >= RESCALE_BELOW else 1.0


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


#: Below this cost (13) of its answer (in the working unit) the MIQP is solved again with its cost
#: scaled to 1 at the answer (:func:`_rescaled`): the solvers' absolute tolerances (SCIP's
#: feasibility tolerance 1e-7 holds on the cost's constraint too) are then relative to the
#: cost. Measured: Q = 0, r = 1e-3, u_(-1) on the rate limit (tests/test_edge_cases.py): SCIP
#: 'optimal' at 1e-8 (through CVXPY; 2e-8 on its own model, objective 0) where 0 is reachable;
#: with the cost times 1e2 or more it finds 0.
RESCALE_BELOW = 1e-4
#: On SCIP, also below this fraction of the estimate its cost was divided by
#: (:func:`_cost_estimate`): the estimate was too large, and SCIP's objective (to its tolerance
#: 1e-7 absolute at the scale of the estimate) could not tell the answer from others close to it.
#: Measured with the cost divided by 20 times the optimum (benchmarks/miqp_scip.py --oracle-scale
#: 20): SCIP's objective up to 3.5e-6 off the optimum (relative), 9e-7 at 1e-3 to 0.03 times it.
RESCALE_OFF = 0.05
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


def _rescaled(backend: Backend, problem: HorizonProblem, theta: np.ndarray, cost: float, objective: float,
              left: float | None) -> tuple[np.ndarray, np.ndarray, float, float] | str | None:
    """The MIQP solved again with its cost divided by ``max(objective, 1 / MAX_RESCALE)``: the first
    answer's ``cost``, or the solver's objective where that is smaller (by its tolerance, down to
    0), then 1.

    Returns the new answer's sequence, its polished inputs, their cost (13) and the solver's
    objective, or None where the re-solve fails (an error, another status, or a sequence without
    a feasible QP) and the first answer's cost is below :data:`RESCALE_TRUST` (it stands), or
    ``'user_limit'`` where a re-solve under a time limit (``left``: what is left of it, None
    without one) stopped without a proven optimum (the first answer then stands as 'user_limit').

    Raises
    ------
    SolverError
        Where the re-solve fails and the first answer's cost is not below :data:`RESCALE_TRUST`.
    """
    scale = max(objective, 1.0 / MAX_RESCALE)
    answer = backend.solve((), scale, left)
    sequence = polished = None
    failure = None
    if answer.kind == "failed":
        failure = answer.native
    elif answer.kind != "optimal":
        failure = f"status {answer.native!r}"
    else:
        sequence = answer.sequence
        polished = _polish(problem, theta, sequence)
        if polished is None:
            failure = f"its mode sequence {(sequence + 1).tolist()} has no feasible QP"
    if failure is not None:
        if cost < RESCALE_TRUST:
            return None
        if left is not None and (answer.kind == "user_limit" or answer.timed_out):
            return "user_limit"
        raise SolverError(f"{backend.name}: the MIQP's optimal cost {cost:.3g} is small enough for the solver's "
                          f"absolute tolerances at the scale it was solved at ({backend.scale:.3g}), and its "
                          f"re-solve with the cost times {1.0 / scale:.3g} failed "
                          f"({failure}) at theta = {theta.tolist()}; use 'enumerate' or 'bnb'")
    return sequence, polished, _cost(problem, theta, polished), answer.objective


def _polish(problem: HorizonProblem, theta: np.ndarray, sequence) -> np.ndarray | None:
    """The exact inputs of the MIQP's mode sequence: its condensed QP (16)-(17), solved by DAQP.

    The MIQP solver's continuous answer is only as accurate as its feasibility tolerance (it can
    gain cost by violating a constraint by 1e-7); the mode sequence it picked is kept and the
    inputs are taken from that sequence's QP. None when that QP is infeasible: the solver's
    answer leaned on its tolerance; unless its inputs are feasible to 1e-9 anyway, the sequence
    is then excluded and the MIQP solved again (:func:`_resolve_without`).
    """
    out = _sequence_qp(problem, theta, sequence)
    return None if out is None else out[0]


def _sequence_qp(problem: HorizonProblem, theta: np.ndarray, sequence) -> tuple[np.ndarray, float] | None:
    """The inputs and the planned cost of ``sequence``'s (0-based) condensed QP; None when infeasible."""
    qp = condenser(problem).qp(tuple(int(s) for s in sequence))
    if not qp.admits(theta):
        return None
    res = solve_qp(qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta), solver="daqp")
    return (qp.inputs(res.w, theta), qp.value(res.w, theta)) if res.status == NAMES[OPTIMAL] else None
