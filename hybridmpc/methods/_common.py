"""Methods layer: what every method does at the end — re-simulate, check, and package a Solution —
and the one place where an answer on a region boundary is solved again with margins.

Boundaries (see :mod:`hybridmpc.systems`): on a discontinuous PWA system a method that models
closed regions can return states on a boundary that their planned mode does not own; the true
system then follows the other mode. :func:`finish` finds it (the planned trajectory against the
true one) and raises :class:`BoundaryMismatch`, carrying the planned cost, a lower bound on the
true system's infimum where the method proved its answer optimal. :func:`solve_in_units` then
solves :meth:`HorizonProblem.strict_at` (the jump rows tightened by the boundary margin), whose
answer the true system follows, and labels it ``optimal`` only within :data:`OPTIMAL_RTOL` of that
bound (``extra['bound']``, ``extra['gap']``); otherwise ``feasible``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InfeasibleError, ModelError, SolverError
from ..problem import HorizonProblem, Solution
from ..status import FEASIBLE, NAMES, OPTIMAL

#: Relative tolerance of an ``optimal`` answer against the bound its method proved, where the
#: answer had to be moved off a region boundary (:func:`solve_in_units`); the absolute floor is
#: :data:`OPTIMAL_ATOL` in the working unit's cost scale (``unit**2``).
OPTIMAL_RTOL = 1e-6
OPTIMAL_ATOL = 1e-9


class BoundaryMismatch(SolverError):
    """A method's answer whose planned states sit on a region boundary that their mode does not
    own, where the dynamics jump: the true system follows other modes (:func:`finish`).

    Raised inside the methods layer and handled by :func:`solve_in_units`; a caller of a method
    function (not the front door) sees it as the :class:`SolverError` it subclasses.

    Attributes
    ----------
    bound : float or None
        The planned (closed-region) cost, a lower bound on the true system's infimum when the
        method's status was 'optimal'; None otherwise.
    planned, followed : (N,) int arrays
        The planned modes and those the true system follows.
    inputs : array
        The method's inputs (in the units of the problem it was given).
    fields : dict
        The rest of :func:`finish`'s arguments (``method``, ``solver``, ``solve_time``, counts,
        ``extra``), so that the inputs can still be returned as followed.
    """

    def __init__(self, message: str, *, bound, planned, followed, inputs, fields) -> None:
        super().__init__(message)
        self.bound = bound
        self.planned = planned
        self.followed = followed
        self.inputs = inputs
        self.fields = fields


def raise_infeasible(problem: HorizonProblem, theta: np.ndarray, detail: str) -> None:
    """Raise :meth:`HorizonProblem.infeasible` for ``theta``: which constraints, from which state, why."""
    raise problem.infeasible(theta, detail)


def finish(problem: HorizonProblem, theta: np.ndarray, inputs: np.ndarray, sequence, *,
           method: str, solver: str, status: str, solve_time: float, **counts) -> Solution:
    """Re-simulate ``inputs`` through the true system and build the :class:`Solution`.

    On a system with jump rows (:attr:`PWASystem.continuous` False) the states the method planned
    (``sequence``'s dynamics) are compared with the true system's: ``modes`` are the modes the
    true system follows (``extra['planned_modes']`` beside them where a continuous boundary made
    them differ), and a plan the true system does not follow raises :class:`BoundaryMismatch`.

    Raises
    ------
    BoundaryMismatch
        If the true system's states leave the planned ones (a boundary the planned mode does
        not own).
    SolverError
        If the re-simulated inputs violate the constraints beyond
        :meth:`HorizonProblem.feasibility_tol`, or lead the true system to a point in no mode's
        region (a system whose regions leave gaps): a wrong input is never returned silently.
    """
    inputs = problem.input_array(inputs)
    modes = np.asarray(sequence, dtype=int) + 1
    extra = counts.pop("extra", {})
    x0, u_prev = problem.split_theta(theta)
    tol = problem.feasibility_tol(x0, u_prev)
    if not problem.system.true_system.continuous:
        followed, same = followed_modes(problem, theta, inputs, modes, tol)
        if not same:
            bound = problem.evaluate_theta(theta, inputs, modes).cost if status == NAMES[OPTIMAL] else None
            where = _mismatch(problem, x0, inputs, modes, followed, tol)
            raise BoundaryMismatch(
                f"{method} ({solver}) planned modes {modes.tolist()} {where}",
                bound=bound, planned=modes, followed=followed, inputs=inputs,
                fields=dict(method=method, solver=solver, solve_time=solve_time, extra=extra, **counts))
        if not np.array_equal(followed, modes):
            extra = {**extra, "planned_modes": modes}
        modes = followed
    try:
        ev = problem.evaluate_theta(theta, inputs)
    except ModelError as exc:  # the true system left every region: the method's answer, not the data, is off
        raise SolverError(f"{method} ({solver}) returned inputs that the true system cannot follow: {exc}; "
                          f"inputs = {inputs.tolist()}") from exc
    if ev.violation > tol:
        raise SolverError(
            f"{method} ({solver}) returned inputs that violate the constraints by {ev.violation:.3g} "
            f"(> {tol:.1g}) when re-simulated through the true system; inputs = {inputs.tolist()}"
        )
    return Solution(
        inputs=inputs, states=ev.states, modes=modes, cost=ev.cost, status=status, method=method,
        solver=solver, solve_time=solve_time, violation=ev.violation, extra=extra, slack=ev.slack, **counts,
    )


def _mismatch(problem: HorizonProblem, x0: np.ndarray, inputs: np.ndarray, planned: np.ndarray,
              followed: np.ndarray, tol: float) -> str:
    """The message's tail for a plan the true system leaves (1-based ``planned``, ``followed``): at the
    first stage where they differ, the planned point on the boundary of the followed mode's region
    (a jump row) or inside it, at more than ``tol`` from its boundary (overlapping regions)."""
    system = problem.system.true_system
    U = inputs if problem.nu > 1 else inputs.reshape(-1)
    plan = system.rollout_modes(x0, U, planned)
    k = int(np.flatnonzero(planned != followed)[0])
    mode = system.modes[int(followed[k]) - 1]
    rows = np.hstack([mode.Ex, mode.Eum])
    slack = mode.e - rows @ np.concatenate([plan[k], np.atleast_1d(U[k])])
    depth = float(np.min(slack / np.maximum(np.linalg.norm(rows, axis=1), 1e-300), initial=np.inf))
    if depth > tol:
        return (f"inside overlapping regions that the true system gives to other modes ({followed.tolist()}): at "
                f"stage {k} mode {planned[k]}'s planned point lies {depth:.3g} inside the region of mode "
                f"{followed[k]}, listed first; the regions overlap on a full-dimensional set where their dynamics "
                f"differ (the system's ModelWarning; see Boundaries in hybridmpc.systems)")
    return (f"on region boundaries that the true system gives to other modes ({followed.tolist()}): the dynamics "
            f"jump there (see Boundaries in hybridmpc.systems)")


def followed_modes(problem: HorizonProblem, theta: np.ndarray, inputs: np.ndarray, planned: np.ndarray,
                    tol: float) -> tuple[np.ndarray, bool]:
    """The modes the true system follows under ``inputs``, and whether its states are the planned
    ones (to ``tol``; they are on a boundary where the modes' dynamics agree)."""
    system = problem.system.true_system
    x0, _ = problem.split_theta(theta)
    U = inputs if problem.nu > 1 else inputs.reshape(-1)
    plan = system.rollout_modes(x0, U, planned)
    followed = system.modes_followed(plan, U)
    if np.array_equal(followed, planned):
        return followed, True
    states, _ = system.rollout_checked(x0, U)
    return system.modes_followed(states, U), bool(np.max(np.abs(states - plan)) <= tol)


def solve_in_units(problem: HorizonProblem, theta: np.ndarray, method, **options) -> Solution:
    """Run ``method`` on the problem in its working unit at ``theta`` (:meth:`HorizonProblem.unit_for`),
    map the answer back, and move it off any region boundary it does not own.

    With unit 1 the method's own Solution is returned. Otherwise the inputs are multiplied by the
    unit and re-simulated through the true system in the caller's units by :func:`finish` (cost,
    states and the feasibility check are the caller's); the mode sequence is the same.
    ``extra['unit']`` records the unit: the method's other cost-valued entries of ``extra``
    (bounds, QP values) are in the working problem's units, i.e. divided by ``unit**2``. Errors
    name the caller's state.

    When the answer's planned states sit on a boundary whose owner has other dynamics
    (:class:`BoundaryMismatch`), the method solves :meth:`HorizonProblem.strict_at` the working
    unit instead. Its answer is ``optimal`` when the first answer was and its cost is within
    :data:`OPTIMAL_RTOL` of the first's planned cost (a lower bound on the true infimum), else
    ``feasible``; ``extra`` adds ``bound`` (None without a proven one), ``gap`` (relative to the
    cost) and ``boundary_margin``.
    """
    unit = problem.unit_for(theta)
    work = problem.working_at(unit)
    try:
        return _solve_at(problem, work, theta, unit, method, options)
    except BoundaryMismatch as closed:
        return _solve_strict(problem, theta, unit, method, options, closed)


def _solve_at(problem: HorizonProblem, work: HorizonProblem, theta: np.ndarray, unit: float, method,
              options: dict) -> Solution:
    """``method`` on ``work`` (``problem`` or a twin of it in ``unit``) at ``theta``, re-simulated
    in the caller's units."""
    if unit == 1.0 and work is problem:
        return method(problem, theta, **options)
    try:
        sol = method(work, theta / unit, **options)
    except InfeasibleError as exc:
        raise problem.infeasible(theta, exc.detail) from None
    except BoundaryMismatch as exc:  # into the caller's units
        if exc.bound is not None:
            exc.bound *= unit * unit
        exc.inputs = exc.inputs * unit
        raise
    except SolverError as exc:
        raise SolverError(f"{exc} (solved in units of {unit:g}: HorizonProblem.unit_for)") from exc
    extra = {**sol.extra, "unit": unit} if unit != 1.0 else dict(sol.extra)
    planned = extra.pop("planned_modes", sol.modes)
    return finish(problem, theta, sol.inputs * unit, planned - 1, method=sol.method, solver=sol.solver,
                  status=sol.status, solve_time=sol.solve_time, n_sequences=sol.n_sequences,
                  n_pruned=sol.n_pruned, n_qp=sol.n_qp, extra=extra)


def _solve_strict(problem: HorizonProblem, theta: np.ndarray, unit: float, method, options: dict,
                  closed: BoundaryMismatch) -> Solution:
    """The answer of :meth:`HorizonProblem.strict_at` after ``closed`` (see :func:`solve_in_units`)."""
    strict = problem.strict_at(unit)
    try:
        sol = _solve_at(problem, strict, theta, unit, method, options)
    except BoundaryMismatch as exc:
        raise SolverError(f"{exc}, even with the boundary margin {problem.boundary_margin:g}") from exc
    except InfeasibleError as exc:
        try:  # the first answer as the true system follows it, where that meets the constraints
            sol = finish(problem, theta, closed.inputs, closed.followed - 1, status=NAMES[FEASIBLE], **closed.fields)
        except SolverError:
            raise problem.infeasible(
                theta, f"{exc.detail}; the closed regions admit answers only on boundaries that their modes do "
                       f"not own (where the dynamics jump), and none keeps boundary_margin = "
                       f"{problem.boundary_margin:g} off them (a smaller HorizonProblem boundary_margin admits "
                       f"thinner sides)") from None
        return dataclasses.replace(sol, extra={**sol.extra, "planned_modes": closed.planned, "bound": closed.bound,
                                               "boundary_margin": problem.boundary_margin})
    bound = closed.bound
    proven = bound is not None and sol.status == NAMES[OPTIMAL]
    status = sol.status
    if sol.status == NAMES[OPTIMAL] and not (
            proven and sol.cost <= bound + OPTIMAL_RTOL * abs(bound) + OPTIMAL_ATOL * unit * unit):
        status = NAMES[FEASIBLE]
    gap = None if bound is None else max(0.0, sol.cost - bound) / max(abs(sol.cost), 1e-300)
    extra = {**sol.extra, "bound": bound, "gap": gap, "boundary_margin": problem.boundary_margin}
    return dataclasses.replace(sol, status=status, extra=extra)
