"""Solution methods of :meth:`HorizonProblem.solve`, one module each, registered by name."""

from __future__ import annotations

from .enumerate import solve_enumerate
from .miqp import solve_miqp

#: Every method name accepted by ``problem.solve(..., method=name)``.
METHODS = {
    "enumerate": solve_enumerate,
    "miqp": solve_miqp,
}

#: Methods that return the exact optimum of the (allowed-sequence) problem.
EXACT_METHODS = ("enumerate", "miqp")

__all__ = ["METHODS", "EXACT_METHODS"]
