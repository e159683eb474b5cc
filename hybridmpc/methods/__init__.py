"""Solution methods of :meth:`HorizonProblem.solve`, one module each, registered by name."""

from __future__ import annotations

from .bnb import solve_bnb
from .enumerate import solve_enumerate
from .miqp import solve_miqp
from .svd import solve_svd

#: Every method name accepted by ``problem.solve(..., method=name)``.
METHODS = {
    "enumerate": solve_enumerate,
    "miqp": solve_miqp,
    "bnb": solve_bnb,
    "svd": solve_svd,
}

#: Methods that return the exact optimum of the (allowed-sequence) problem.
EXACT_METHODS = ("enumerate", "miqp", "bnb")

__all__ = ["METHODS", "EXACT_METHODS"]
