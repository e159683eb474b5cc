"""Base layer: the exceptions raised by hybridmpc.

One base class, :class:`HybridMPCError`; each subclass also inherits the built-in exception a
caller would naturally catch (``ValueError`` for bad data, ``RuntimeError`` for solver faults).
"""

from __future__ import annotations

__all__ = ["HybridMPCError", "ModelError", "InfeasibleError", "SolverError", "ModelWarning"]


class HybridMPCError(Exception):
    """Base class of every error raised by hybridmpc."""


class ModelError(HybridMPCError, ValueError):
    """Bad model or problem data: wrong shape, non-finite value, unstable plant, bad option.

    The message names the offending argument and says what was expected and what came.
    """


class InfeasibleError(HybridMPCError):
    """No input sequence meets the constraints (rate limit (10), bounds, terminal set (12)).

    Attributes
    ----------
    x0, u_prev : the state and previous input for which the problem is infeasible.
    detail : what the method found (e.g. "all 243 mode sequences are infeasible").
    """

    def __init__(self, message: str, *, x0=None, u_prev=None, detail: str = "") -> None:
        super().__init__(message)
        self.x0 = x0
        self.u_prev = u_prev
        self.detail = detail


class SolverError(HybridMPCError, RuntimeError):
    """A numerical backend failed, or returned an answer that fails the library's own checks.

    The backend's exception, when there is one, is chained as ``__cause__``.
    """


class ModelWarning(UserWarning):
    """Model data the library can solve but probably not as meant: e.g. regions of two modes with
    different dynamics that overlap (:func:`hybridmpc.boundaries.check_regions`)."""
