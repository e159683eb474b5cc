"""What every method does at the end: re-simulate, check, and package a Solution."""

from __future__ import annotations

import numpy as np

from ..errors import InfeasibleError, ModelError, SolverError
from ..problem import HorizonProblem, Solution


def check_options(method: str, options: dict, allowed: tuple[str, ...]) -> None:
    """Reject unknown keyword arguments, listing the valid ones."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ModelError(f"{unknown[0]}: unknown option of method {method!r}; valid options: {sorted(allowed)}")


def raise_infeasible(problem: HorizonProblem, theta: np.ndarray, detail: str) -> None:
    """Raise :class:`InfeasibleError` saying why, with the state."""
    x0, u_prev = theta[1:], float(theta[0])
    hint = problem.system.infeasibility_hint(x0, u_prev, problem.horizon, problem.rate_limit)
    terminal = "" if problem.terminal is None else " and the terminal constraint (12)"
    msg = (f"no input sequence meets the rate limit |du| <= {problem.rate_limit:g}{terminal} "
           f"from x0 = {np.round(x0, 12).tolist()}, u_prev = {u_prev:g} (N = {problem.horizon}): {detail}")
    if hint:
        msg += f"; {hint}"
    raise InfeasibleError(msg, x0=x0, u_prev=u_prev)


def finish(problem: HorizonProblem, theta: np.ndarray, inputs: np.ndarray, sequence, *,
           method: str, solver: str, status: str, solve_time: float, **counts) -> Solution:
    """Re-simulate ``inputs`` through the true system and build the :class:`Solution`.

    Raises
    ------
    SolverError
        If the re-simulated inputs violate the constraints beyond
        :meth:`HorizonProblem.feasibility_tol`: a wrong input is never returned silently.
    """
    inputs = np.asarray(inputs, dtype=float)
    ev = problem.evaluate_theta(theta, inputs)
    tol = problem.feasibility_tol(theta[1:], theta[0])
    if ev.violation > tol:
        raise SolverError(
            f"{method} ({solver}) returned inputs that violate the constraints by {ev.violation:.3g} "
            f"(> {tol:.1g}) when re-simulated through the true system; inputs = {np.asarray(inputs).tolist()}"
        )
    extra = counts.pop("extra", {})
    return Solution(
        inputs=np.asarray(inputs, dtype=float), states=ev.states,
        modes=np.asarray(sequence, dtype=int) + 1, cost=ev.cost, status=status, method=method,
        solver=solver, solve_time=solve_time, violation=ev.violation, extra=extra, **counts,
    )
