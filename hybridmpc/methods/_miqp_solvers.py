"""Methods layer, method 'miqp': the MIQP solvers, their options, and one solve on each.

:data:`MIQP_SOLVERS` (the gap and tolerance options, the pip extra of each), their time limits,
SCIP's Ctrl-C handling, node counts, and :class:`Backend`: one MIQP solve of an MLD model at one
state, on SCIP through the model of :mod:`hybridmpc.methods._scip` and on the others through
CVXPY, as an :class:`~hybridmpc.methods._scip.Answer`. What the answer means (its polish, the
re-solves without a sequence or at another scale) is :mod:`hybridmpc.methods.miqp`'s.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from ..bounds import BigM
from ..errors import ModelError
from ..mld import MLDModel
from . import _scip
from ._scip import Answer

__all__ = ["MIQP_SOLVERS", "TIME_LIMIT", "installed_miqp_solvers", "resolve_solver", "merge", "scip_interrupt_params",
           "node_count", "INFEASIBLE", "Backend"]

#: MIQP solvers known to the library, the options that tighten their gap, and the pip extra. The
#: relative and absolute MIP gaps are 1e-9 and 1e-10. On SCIP (the cost divided by its estimate,
#: :mod:`._scip`): a relative gap of 1e-6 with the feasibility tolerance 1e-7, ten times below
#: it. SCIP bounds the cost by tangents of its squares, each met to the feasibility tolerance, so
#: its dual bound stays about that far below the optimum and a gap at or below the tolerance is
#: not reached: with gap 1e-9 (tests/test_scale.py, the paper's problem at data scales 1e-3 and
#: 1e3) 1.2e4 - 2.8e4 nodes in 5 s, primal and dual bound 5e-8 apart; with gap 1e-7, the
#: two-mode example of notebooks/03 at a cost of 5e-9 solved again at its own scale: 6e4 nodes in
#: 10 s, the bounds 1.4e-7 apart; 21 nodes at 1e-6. (Gap 1e-7 with tolerance 1e-8 proved those
#: too, but on a soft-constrained problem of tests/test_soft.py SCIP's objective then fell 2.6e-4
#: below the cost of its sequence, one 7e-6 above the optimum.) The answer is the exact QP of the
#: sequence found: on the 110 states of benchmarks/miqp_scip.py the costs are those of
#: 'enumerate' to 1.4e-15 at gap 1e-9, 1e-7 and 1e-6 alike; a sequence within the gap of the
#: optimum may be returned in its place.
#: With SCIP's defaults (gap 1e-4) relative errors of 1e-5 were measured on states near the
#: origin. SCIP's convex handler takes the whole sum of squares (``nlhdlr/convex/detectsum``,
#: ``handletrivial``): by default SCIP splits a sum of convex terms into one auxiliary variable
#: per term, whose tangents do not close the gap, and branches on continuous variables without
#: end: 8 of 110 states at N = 4 ran into 10 s (saturation 2, dead_zone 2, humanoid_walls 3,
#: two_mass_backlash 1; benchmarks/miqp_scip.py --ablate convex), none with the whole sum. Its
#: heuristics for nonconvex problems (``mpec``, ``multistart``: local NLP solves from many
#: points) are off: they took 0.48 of 0.58 s on the cart of tests/test_miqp_scip.py, whose cost
#: is convex. SCIP does not restart (``presolving/maxrestarts`` 0): after a restart that fixed
#: every binary, the convex QP left was branched on without end, its dual bound 8e-6 (relative)
#: below the optimum (the paper's problem at N = 2 in a closed loop, 9 sequences: 1.9e4 nodes in
#: 5 s; 1 node without the restart; tests/test_miqp_scip.py); on the 110 states no state needed it.
MIQP_SOLVERS = {
    "SCIP": ({"scip_params": {"limits/gap": 1e-6, "limits/absgap": 1e-10, "numerics/feastol": 1e-7,
                              "nlhdlr/convex/detectsum": True, "nlhdlr/convex/handletrivial": True,
                              "heuristics/mpec/freq": -1, "heuristics/multistart/freq": -1,
                              "presolving/maxrestarts": 0}},
             "pyscipopt"),
    "GUROBI": ({"MIPGap": 1e-9, "MIPGapAbs": 1e-10}, "gurobipy"),
    "CPLEX": ({"cplex_params": {"mip.tolerances.mipgap": 1e-9, "mip.tolerances.absmipgap": 1e-10}}, "cplex"),
    "XPRESS": ({"miprelstop": 1e-9, "mipabsstop": 1e-10}, "xpress"),
    "MOSEK": ({"mosek_params": {"MSK_DPAR_MIO_TOL_REL_GAP": 1e-9, "MSK_DPAR_MIO_TOL_ABS_GAP": 1e-10}}, "mosek"),
}

#: SCIP's parameters for a second solve after it found the MIQP infeasible: one round of presolve.
#: On a feasible set as thin as a point -- the flip's ball landing at rest on the paddle at N = 2
#: with ``x_N = 0`` (tests/test_miqp_scip.py) -- SCIP's presolve declared the MIQP infeasible with
#: every formulation, also at feasibility tolerances 1e-6 and 1e-5; with one or two rounds it
#: found the optimum with each (no presolve at all crashed SCIP 10 in pyscipopt 6.3). What it
#: finds is then checked by the sequence's own QP (16)-(17), as every answer is.
RETRY_PARAMS = {"presolving/maxrounds": 1}

TIME_LIMIT = {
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


def resolve_solver(solver: str | None) -> str:
    name = "SCIP" if solver is None else str(solver).upper()
    if name not in MIQP_SOLVERS:
        raise ModelError(f"solver: expected one of the MIQP solvers {sorted(MIQP_SOLVERS)}, got {solver!r}; "
                         f"installed: {installed_miqp_solvers()}")
    if name not in installed_miqp_solvers():
        raise ModelError(f"solver: {name} is not installed (installed MIQP solvers: {installed_miqp_solvers()}); "
                         f"`pip install {MIQP_SOLVERS[name][1]}` provides it")
    return name


def merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = {**out[k], **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def scip_interrupt_params() -> dict:
    """SCIP's own Ctrl-C handling for this solve.

    SCIP replaces the SIGINT handler while it solves. With Python's default handler in place it
    may (``misc/catchctrlc``): SCIP then stops within milliseconds with status 'userinterrupt',
    which :func:`hybridmpc.methods._scip.solve` turns back into ``KeyboardInterrupt``. Under any other
    handler (``SIG_IGN`` in benchmark workers, an application's own) SCIP leaves SIGINT alone.
    """
    import signal

    return {"scip_params": {"misc/catchctrlc": signal.getsignal(signal.SIGINT) is signal.default_int_handler}}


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


#: Statuses of an infeasible MIQP (Gurobi reports 'infeasible_or_unbounded'; the cost (13) is
#: bounded below, so it is infeasible).
INFEASIBLE = (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE,
              getattr(cp, "INFEASIBLE_OR_UNBOUNDED", "infeasible_or_unbounded"))


class Backend:
    """One solver on one MLD model at one state: SCIP through :mod:`._scip`, the others through CVXPY.

    ``scale`` is the divisor of the cost in the solver's model (the caller's: for SCIP an estimate
    of the optimum, so that SCIP's absolute tolerances are relative to it; 1 for the others);
    ``can_rescale`` whether the solve can be repeated at another scale.
    """

    def __init__(self, name: str, mld: MLDModel, bigm: BigM, scale: float = 1.0) -> None:
        self.name, self.mld, self.bigm, self.scale = name, mld, bigm, float(scale)
        self.can_rescale = name == "SCIP" or mld.cost_scale is not None
        self.can_retry = name == "SCIP"
        #: Whether SCIP solves with :data:`RETRY_PARAMS` (set after an infeasible verdict).
        self.retry = False

    def solve(self, excluded: tuple[tuple[int, ...], ...], scale: float, limit: float | None) -> Answer:
        """The MIQP without the ``excluded`` sequences (1-based), its cost divided by ``scale``,
        within ``limit`` seconds (None: no limit)."""
        return self._scip(excluded, scale, limit) if self.name == "SCIP" else self._cvxpy(excluded, scale, limit)

    def _scip(self, excluded, scale: float, limit: float | None) -> Answer:
        params = {**MIQP_SOLVERS["SCIP"][0]["scip_params"], **scip_interrupt_params()["scip_params"]}
        if limit is not None:
            params["limits/time"] = limit
        if self.retry:
            params.update(RETRY_PARAMS)
        return _scip.solve(self.mld, self.bigm, scale=scale, params=params, excluded=excluded)

    def _cvxpy(self, excluded, scale: float, limit: float | None) -> Answer:
        mld, name = self.mld, self.name
        opts = MIQP_SOLVERS[name][0]
        if limit is not None:
            opts = merge(opts, TIME_LIMIT[name](limit))
        prob = mld.problem
        if excluded:  # each re-solve compiles a new problem: the cuts change its structure
            N = mld.hp.horizon
            cuts = [cp.sum(cp.hstack([mld.delta[j, s - 1] for j, s in enumerate(seq)])) <= N - 1 for seq in excluded]
            prob = cp.Problem(prob.objective, prob.constraints + cuts)
        if scale != 1.0:
            mld.cost_scale.value = 1.0 / scale
        start = time.perf_counter() if limit is not None else 0.0
        try:
            prob.solve(solver=name, **opts)
        except Exception as exc:  # a solver's own errors too (SCIP: 'error in input data')
            return Answer("failed", f"{type(exc).__name__}: {exc}")
        finally:
            if mld.cost_scale is not None:
                mld.cost_scale.value = 1.0
        status = prob.status
        if status in INFEASIBLE:
            return Answer("infeasible", status)
        if mld.u.value is None:
            return Answer("failed", f"status {status!r} and no inputs")
        if status == cp.OPTIMAL:
            kind = "optimal"
        elif status == cp.USER_LIMIT or (limit is not None and status == cp.OPTIMAL_INACCURATE
                                         and time.perf_counter() - start >= 0.95 * limit):
            # CVXPY reports a time limit with an incumbent as 'optimal_inaccurate'; the incumbent
            # is still re-simulated and checked by `finish`
            kind = "user_limit"
        else:
            return Answer("failed", f"status {status!r}")
        return Answer(kind, status, np.argmax(mld.delta.value, axis=1), np.asarray(mld.u.value, dtype=float),
                       float(prob.value) * scale, node_count(name, prob.solver_stats))
