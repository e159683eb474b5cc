"""Method 'miqp': the MLD model (:mod:`hybridmpc.mld`) solved as one MIQP through CVXPY.

SCIP (shipped by the ``pyscipopt`` wheel, no licence) is the default; Gurobi, CPLEX, Xpress and
MOSEK are used when named and installed. The relative and absolute MIP gaps are tightened to
1e-9, and SCIP's feasibility tolerance to 1e-7, so that the answer is exact to about 1e-7
relative: with SCIP's defaults, relative errors of 1e-5 were measured on states near the origin
(small costs); at 1e-8 SCIP stalls on some states of the two-mode PWA example.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from ..bounds import big_m
from ..errors import ModelError, SolverError
from ..mld import MLDModel
from ..problem import HorizonProblem, Solution
from ..qp import solve_qp
from ._common import check_options, finish, raise_infeasible

__all__ = ["solve_miqp", "MIQP_SOLVERS", "installed_miqp_solvers"]

#: MIQP solvers known to the library, the options that tighten their gap, and the pip extra.
MIQP_SOLVERS = {
    "SCIP": ({"scip_params": {"limits/gap": 1e-9, "limits/absgap": 1e-10, "numerics/feastol": 1e-7}},
             "pyscipopt"),
    "GUROBI": ({"MIPGap": 1e-9, "MIPGapAbs": 1e-10}, "gurobipy"),
    "CPLEX": ({"cplex_params": {"mip.tolerances.mipgap": 1e-9, "mip.tolerances.absmipgap": 1e-10}}, "cplex"),
    "XPRESS": ({"miprelstop": 1e-9, "mipabsstop": 1e-10}, "xpress"),
    "MOSEK": ({"mosek_params": {"MSK_DPAR_MIO_TOL_REL_GAP": 1e-9, "MSK_DPAR_MIO_TOL_ABS_GAP": 1e-10}}, "mosek"),
}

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


def model(problem: HorizonProblem) -> MLDModel:
    """The problem's MLD model, built on first use and cached."""
    mld = problem.cache.get("mld")
    if mld is None:
        mld = problem.cache["mld"] = MLDModel(problem)
    return mld


def solve_miqp(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
               time_limit: float | None = None, polish: bool = True, **options) -> Solution:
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

    Notes
    -----
    ``extra`` carries the big-M constants used (:class:`hybridmpc.bounds.BigM`), the native
    status, the solver's own objective value and the node count where the backend reports it.
    """
    check_options("miqp", options, ())
    name = _resolve_solver(solver)
    mld = model(problem)
    bigm = big_m(problem, theta)
    if bigm.empty:
        raise_infeasible(problem, theta, "the rate limit and the terminal constraint leave no input box")
    mld.set_state(theta, bigm)
    opts = MIQP_SOLVERS[name][0]
    if time_limit is not None:
        opts = _merge(opts, _TIME_LIMIT[name](float(time_limit)))
    t0 = time.perf_counter()
    try:
        mld.problem.solve(solver=name, **opts)
    except cp.error.SolverError as exc:
        raise SolverError(f"{name} failed on the MIQP at theta = {theta.tolist()}: {exc}") from exc
    elapsed = time.perf_counter() - t0
    status = mld.problem.status
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise_infeasible(problem, theta, f"{name} reports the MIQP {status}")
    if mld.u.value is None:
        raise SolverError(f"{name} returned status {status!r} and no inputs at theta = {theta.tolist()}")
    if status == cp.OPTIMAL:
        out_status = "optimal"
    elif status == cp.USER_LIMIT or (time_limit is not None and status == cp.OPTIMAL_INACCURATE
                                     and elapsed >= 0.95 * time_limit):
        # CVXPY reports SCIP's time limit with an incumbent as 'optimal_inaccurate'; the
        # incumbent is still re-simulated and checked by `finish` below
        out_status = "user_limit"
    else:
        raise SolverError(f"{name} returned status {status!r} at theta = {theta.tolist()}")
    stats = mld.problem.solver_stats
    sequence = np.argmax(mld.delta.value, axis=1)
    inputs = np.asarray(mld.u.value, dtype=float)
    t1 = time.perf_counter()
    polished = _polish(problem, theta, sequence) if polish else None
    elapsed += time.perf_counter() - t1
    extra = {"big_m": bigm, "native_status": status, "objective": float(mld.problem.value),
             "nodes": getattr(stats, "num_iters", None), "polished": polished is not None,
             "unpolished_inputs": inputs}
    return finish(problem, theta, inputs if polished is None else polished, sequence, method="miqp", solver=name,
                  status=out_status, solve_time=elapsed, n_sequences=problem.n_sequences, extra=extra)


def _polish(problem: HorizonProblem, theta: np.ndarray, sequence) -> np.ndarray | None:
    """The exact inputs of the MIQP's mode sequence: its condensed QP (16)-(17), solved by DAQP.

    The MIQP solver's continuous answer is only as accurate as its feasibility tolerance (it can
    gain cost by violating a constraint by 1e-7); the mode sequence it picked is kept and the
    inputs are taken from that sequence's QP. None when that QP is infeasible (the solver's
    answer leaned on its tolerance): the solver's own inputs are then returned.
    """
    qp = problem.condenser.qp(tuple(int(s) for s in sequence))
    if not qp.admits(theta):
        return None
    res = solve_qp(qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta), solver="daqp")
    return qp.inputs(res.w, theta) if res.status == "optimal" else None
