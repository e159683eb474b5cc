"""Methods layer, method 'enumerate': one QP (16)-(17) per mode sequence, keep the best (the paper's RHOptC).

Mode prefixes are walked depth first; a prefix whose rate, bound and region constraints are
already infeasible is dropped with every sequence below it (a DAQP feasibility check, a few
microseconds). Each surviving sequence's QP is solved by Clarabel (or DAQP) through its own API
with the cached condensed matrices.
"""

from __future__ import annotations

import time

import numpy as np

from .._validate import as_scalar
from ..condense import condenser
from ..errors import ModelError, SolverError
from ..problem import HorizonProblem, Solution
from ..qp import QP_SOLVERS, solve_qp
from ..status import NAMES, OPTIMAL, USER_LIMIT
from ._common import finish, raise_infeasible

__all__ = ["solve_enumerate", "prefix_feasible", "prepare"]


def prefix_feasible(problem: HorizonProblem, prefix: tuple[int, ...], theta: np.ndarray) -> bool:
    """Whether some inputs meet the input rows and the regions of ``prefix`` (a DAQP check)."""
    G, h = condenser(problem).prefix_constraints(prefix, theta)
    res = solve_qp(np.eye(G.shape[1]), np.zeros(G.shape[1]), G, h, solver="daqp")
    return res.status == NAMES[OPTIMAL]


def prepare(problem: HorizonProblem, max_qps: int = 6561) -> None:
    """Build the condensed QP of every allowed sequence, when there are at most ``max_qps``."""
    if problem.n_sequences <= max_qps:
        cond = condenser(problem)
        for seq in cond.sequences():
            cond.qp(seq)


def solve_enumerate(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
                    prune: bool = True, time_limit: float | None = None) -> Solution:
    """Solve every mode sequence's QP and return the best (exact over the allowed sequences).

    Parameters
    ----------
    solver : {'clarabel', 'daqp'}, default 'clarabel'
    prune : bool
        Drop infeasible mode prefixes before solving their sequences' QPs.
    time_limit : float, optional
        Seconds. When it runs out the best sequence so far is returned with status
        'user_limit'; :class:`SolverError` if none was found yet.

    Notes
    -----
    ``n_sequences`` counts the allowed sequences, ``n_pruned`` those dropped without a QP
    (infeasible prefix or infeasible fixed inputs), ``n_qp`` the QPs solved;
    ``extra['n_prefix_checks']`` the prefix feasibility checks; ``extra['polished']`` whether
    the winning sequence's QP was solved again by DAQP (after Clarabel), whose answer is kept
    when it is at least as good.
    """
    theta = problem.check_theta(theta)
    if time_limit is not None:
        time_limit = as_scalar(time_limit, "time_limit", positive=True)
    solver = solver or "clarabel"
    if solver not in QP_SOLVERS:
        raise ModelError(f"solver: expected one of {QP_SOLVERS} for method 'enumerate', got {solver!r}")
    cond = condenser(problem)
    N = problem.horizon
    # sequences under a prefix of length j: product of the allowed mode counts of later stages
    counts = [len(problem.allowed_modes(j)) for j in range(N)]
    below = [int(np.prod(counts[j:])) for j in range(N + 1)]
    t0 = time.perf_counter()
    best_value, best = np.inf, None
    n_qp = n_pruned = n_checks = 0
    stack: list[tuple[int, ...]] = [()]
    timed_out = False
    while stack:
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            timed_out = True
            break
        prefix = stack.pop()
        j = len(prefix)
        if j == N:
            qp = cond.qp(prefix)
            if not qp.admits(theta):
                n_pruned += 1
                continue
            res = solve_qp(qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta), solver=solver)
            n_qp += 1
            if res.status == NAMES[OPTIMAL]:
                value = res.value + qp.offset(theta)
                if value < best_value:
                    best_value, best = value, (qp, res.w)
            continue
        for mode in reversed(problem.allowed_modes(j)):
            child = prefix + (mode,)
            if prune and j + 1 < N:
                n_checks += 1
                if not prefix_feasible(problem, child, theta):
                    n_pruned += below[j + 1]
                    continue
            stack.append(child)
    elapsed = time.perf_counter() - t0
    if best is None and timed_out:
        raise SolverError(f"enumerate found no feasible sequence within time_limit = {time_limit:g} s "
                          f"({n_qp} of {problem.n_sequences} QPs solved)")
    if best is None:
        raise_infeasible(problem, theta, f"all {problem.n_sequences} mode sequences are infeasible")
    qp, w = best
    polished = False
    if solver != "daqp":
        # an interior-point answer is exact only to its tolerances (measured: unused inputs at 1.8e-3
        # instead of their bound, 2e-6 relative above the optimum): the winner's QP again, by DAQP's
        # active-set method, which ends on the exact active set
        res = solve_qp(qp.H, qp.linear_term(theta), qp.L, qp.rhs(theta), solver="daqp")
        if res.status == NAMES[OPTIMAL] and res.value + qp.offset(theta) <= best_value:
            w, best_value, polished = res.w, res.value + qp.offset(theta), True
    elapsed = time.perf_counter() - t0
    return finish(problem, theta, qp.inputs(w, theta), qp.sequence, method="enumerate", solver=solver,
                  status=NAMES[USER_LIMIT] if timed_out else NAMES[OPTIMAL], solve_time=elapsed,
                  n_sequences=problem.n_sequences, n_pruned=n_pruned, n_qp=n_qp,
                  extra={"n_prefix_checks": n_checks, "qp_value": best_value, "polished": polished})
