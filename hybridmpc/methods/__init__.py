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



def _prepare_enumerate(problem, max_qps: int = 6561) -> None:
    if problem.n_sequences <= max_qps:
        for seq in problem.condenser.sequences():
            problem.condenser.qp(seq)


def _prepare_miqp(problem) -> None:
    from .miqp import model

    model(problem)  # the default formulation of the default solver


def _prepare_bnb(problem) -> None:
    from .bnb import prepare as bnb_prepare

    bnb_prepare(problem)


def _prepare_svd(problem) -> None:
    from .svd import prepare as svd_prepare

    svd_prepare(problem)


_PREPARE = {"enumerate": _prepare_enumerate, "miqp": _prepare_miqp, "bnb": _prepare_bnb, "svd": _prepare_svd}


def prepare(problem, method: str) -> None:
    """Build what ``method`` needs that does not depend on the state (condensed QPs, the MLD
    model, the branch-and-bound tree), so that later solves pay only for the solve itself.

    Changes timings, never results.
    """
    from ..errors import ModelError

    if method not in METHODS:
        raise ModelError(f"method: expected one of {sorted(METHODS)}, got {method!r}")
    fn = _PREPARE.get(method)
    if fn is not None:
        fn(problem.working)  # what the methods solve (the problem in its unit, HorizonProblem.unit)


__all__ = ["METHODS", "EXACT_METHODS", "prepare"]
