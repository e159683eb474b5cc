"""Problem layer: what a solve returns -- the :class:`Solution` every method builds and the
:class:`Evaluation` of an input sequence re-simulated through the true system.

Pure data, re-exported by :mod:`hybridmpc.problem`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .status import SOLUTION_STATUSES

__all__ = ["Solution", "Evaluation", "STATUSES"]

#: The statuses a :class:`Solution` can carry (:data:`hybridmpc.status.SOLUTION_STATUSES`).
STATUSES = SOLUTION_STATUSES


@dataclass(frozen=True)
class Evaluation:
    """An input sequence re-simulated through the true system (not the solver's model).

    Attributes
    ----------
    cost : V_N of (13) along the simulated trajectory.
    states : (N + 1, nx) simulated states.
    violation : largest violation of the rate limit (10), the hard bounds, the terminal set (12) and
        the regions (a point in no region counts by its excess over the nearest,
        :meth:`~hybridmpc.PWASystem.locate`).
    slack : (N, nx) violation of the soft state bounds by ``x_1 .. x_N`` (zero on hard components),
        whose penalty is part of ``cost``; None when the problem has no soft bound.
    """

    cost: float
    states: np.ndarray
    violation: float
    slack: np.ndarray | None = None


@dataclass(frozen=True)
class Solution:
    """Result of one horizon solve.

    Attributes
    ----------
    inputs : (N,) input sequence u_0 ... u_{N-1} ((N, nu) for ``nu > 1`` inputs).
    states : (N + 1, nx) predicted states x_0 ... x_N (re-simulated through the true system).
    modes : (N,) mode numbers, 1-based (the paper's regions 1, 2, 3 for the backlash).
    cost : V_N of (13) for these inputs, evaluated by simulation.
    status : one of :data:`STATUSES`.
    method, solver : what computed it.
    solve_time : seconds spent in the method (model building excluded).
    n_sequences : mode sequences in the problem; n_pruned : sequences discarded without a QP;
    n_qp : QPs solved; extra : method-specific information (nodes, native status, big-M, ...).
    violation : constraint violation found when re-simulating ``inputs``.
    slack : (N, nx) slack used on the soft state bounds (``soft_weight``): how far ``x_1 .. x_N``
        lie outside them, zero on hard components; None when the problem has no soft bound.
    """

    inputs: np.ndarray
    states: np.ndarray
    modes: np.ndarray
    cost: float
    status: str
    method: str
    solver: str
    solve_time: float
    n_sequences: int = 0
    n_pruned: int = 0
    n_qp: int = 0
    violation: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    slack: np.ndarray | None = None

    @classmethod
    def trusted(cls, **values) -> Solution:
        """The Solution with these field ``values`` (every field, by name), built without the frozen
        dataclass's ``object.__setattr__`` per field (about 0.3 us instead of 1.9 us): for
        compiled code that returns at microsecond rates (:mod:`hybridmpc.methods.bnb.compiled_step`).
        Nothing is checked or converted, as in the dataclass's own ``__init__``.

        Raises
        ------
        TypeError
            When ``values`` do not name exactly the Solution's fields.
        """
        if values.keys() != _SOLUTION_FIELDS:
            raise TypeError(f"Solution.trusted: expected the fields {sorted(_SOLUTION_FIELDS)}, got {sorted(values)}")
        sol = object.__new__(cls)
        sol.__dict__.update(values)
        return sol

    @property
    def first_input(self):
        """The input a receding-horizon controller applies, ``u_0`` (a float, or an (nu,) array)."""
        return float(self.inputs[0]) if self.inputs.ndim == 1 else self.inputs[0].copy()


#: The names of the Solution's fields (:meth:`Solution.trusted`).
_SOLUTION_FIELDS = frozenset(f.name for f in fields(Solution))
