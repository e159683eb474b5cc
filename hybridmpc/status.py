"""The one status vocabulary of hybridmpc (base layer: imports nothing of the package).

Every outcome — of a :class:`~hybridmpc.Solution`, a QP backend (:mod:`hybridmpc.qp`), the
compiled branch and bound and its active-set QP solver, and a benchmark row — is one of the
names below. Compiled code cannot return strings, so each name has an integer code; the
codes are the indices into :data:`NAMES` and ``NAMES[code]`` is the name.

==============  ====  ==========================================================================
name            code  meaning
==============  ====  ==========================================================================
optimal         0     the optimum, to the method's tolerance
feasible        1     feasible, not proven optimal (a suboptimal method, e.g. ``svd``)
user_limit      2     a node or time limit stopped the method; the best point found is returned
infeasible      3     no point meets the constraints (methods raise :class:`InfeasibleError`)
solver_error    4     a numerical failure (methods raise :class:`SolverError`)
error           5     benchmark rows only: a library error other than the two above
completed       6     benchmark rows only: a closed loop ran all its steps
failed          7     benchmark rows only: a closed loop stopped early (:class:`~hybridmpc.simulate.SimulationError`)
skipped         8     benchmark rows only: not run (the sequence count is above the cap)
==============  ====  ==========================================================================

A :class:`~hybridmpc.Solution` carries one of :data:`SOLUTION_STATUSES` only: infeasibility and
numerical failure are exceptions, never a solution.
"""

from __future__ import annotations

__all__ = [
    "OPTIMAL", "FEASIBLE", "USER_LIMIT", "INFEASIBLE", "SOLVER_ERROR", "ERROR", "COMPLETED", "FAILED",
    "SKIPPED", "NAMES", "SOLUTION_STATUSES", "QP_STATUSES", "ROW_STATUSES", "name",
]

OPTIMAL, FEASIBLE, USER_LIMIT, INFEASIBLE, SOLVER_ERROR, ERROR, COMPLETED, FAILED, SKIPPED = range(9)

#: Every status name, indexed by its code.
NAMES = ("optimal", "feasible", "user_limit", "infeasible", "solver_error", "error", "completed", "failed",
         "skipped")

#: What a :class:`~hybridmpc.Solution` can carry.
SOLUTION_STATUSES = NAMES[:USER_LIMIT + 1]

#: What a QP backend or the compiled search returns (failures beyond these raise SolverError).
QP_STATUSES = (NAMES[OPTIMAL], NAMES[USER_LIMIT], NAMES[INFEASIBLE], NAMES[SOLVER_ERROR])

#: What a benchmark row can carry.
ROW_STATUSES = NAMES


def name(code: int) -> str:
    """The status name of an integer ``code`` (e.g. from compiled code)."""
    return NAMES[int(code)]
