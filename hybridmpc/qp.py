"""Backends layer: dense QP solvers shared by every method, ``min 1/2 w'Hw + f'w  s.t.  L w <= rhs``.

The library's one QP convention (``1/2 w'Hw + f'w``, as the solvers take it) from the condensed
QPs (16)-(17) (:mod:`hybridmpc.condense`) to every backend. One function per backend, called with
the cached condensed data of a mode sequence; no modelling layer in between. Outcomes are the
names of :mod:`hybridmpc.status`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import ModelError, SolverError
from .status import INFEASIBLE, NAMES, OPTIMAL, USER_LIMIT

__all__ = ["QPResult", "solve_qp", "QP_SOLVERS"]

QP_SOLVERS = ("clarabel", "daqp")


@dataclass(frozen=True)
class QPResult:
    """Outcome of one QP: ``status`` is 'optimal', 'infeasible' or 'user_limit' (:mod:`hybridmpc.status`);
    ``value`` is ``1/2 w'Hw + f'w`` (inf without an optimum)."""

    status: str
    w: np.ndarray | None
    value: float


_OPTIMAL, _INFEASIBLE, _USER_LIMIT = NAMES[OPTIMAL], NAMES[INFEASIBLE], NAMES[USER_LIMIT]


def _value(H, f, w) -> float:
    return float(0.5 * w @ H @ w + f @ w)


#: A Clarabel answer whose largest entry is below this is solved again in the variables ``w / s``
#: (:func:`_clarabel`).
SMALL_ANSWER = 1.0 / 64.0


def _clarabel(H, f, L, rhs, time_limit):
    """Clarabel, and again at the answer's own scale where that is small.

    Clarabel's gap tolerances are absolute as well as relative: a QP whose answer is of size
    ``s`` has a value of size ``s^2``, and below ``s`` of about 1e-4 the absolute test (1e-9)
    passes early. Measured on the two-mode example of notebooks/03 at a state of 6e-5 (a cost of
    4.8e-9): 'enumerate' picked a sequence 4.4e-4 (relative) above the optimum that DAQP, 'bnb'
    and 'miqp' found. So an answer whose largest entry is below :data:`SMALL_ANSWER` is solved
    again in ``y = w / s`` (``s`` that entry as a power of two: ``min 1/2 y'Hy + (f/s)'y`` subject
    to ``(s L) y <= rhs``, the same QP divided by ``s^2``), where the tests are relative to it.
    """
    t0 = time.perf_counter()
    first = _clarabel_once(H, f, L, rhs, time_limit)
    if first.w is None or first.w.size == 0:
        return first
    size = float(np.max(np.abs(first.w)))
    if not 0.0 < size < SMALL_ANSWER:
        return first
    left = None if time_limit is None else float(time_limit) - (time.perf_counter() - t0)
    if left is not None and left <= 0.0:  # no time for the second solve: the first answer stands
        return first
    s = float(np.exp2(np.round(np.log2(size))))
    try:
        again = _clarabel_once(H, f / s, s * L, rhs, left)
    except SolverError:  # (e.g. 'DualInfeasible': the rescaled QP is worse conditioned) the first stands
        return first
    if again.status != _OPTIMAL:  # the first answer stands
        return first
    w = s * again.w
    # an answer that is zero up to round-off (not small) scales the rows by ~1e-12: Clarabel then
    # calls points 'Solved' that violate them by O(1) (measured: 0.5 on a 1-variable QP of the
    # restricted zero plant, whose answer is u = 0); the first answer stands unless the second
    # is as feasible
    if L.shape[0] and np.max(L @ w - rhs) > max(np.max(L @ first.w - rhs), 0.0) + 1e-9 * (1.0 + np.max(np.abs(rhs))):
        return first
    return QPResult(_OPTIMAL, w, _value(H, f, w))


def _clarabel_once(H, f, L, rhs, time_limit):
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = 1e-9
    settings.tol_gap_rel = 1e-9
    settings.tol_feas = 1e-9
    settings.presolve_enable = False
    if time_limit is not None:
        settings.time_limit = float(time_limit)
    P = sp.triu(sp.csc_matrix(H), format="csc")
    A = sp.csc_matrix(L)
    cones = [clarabel.NonnegativeConeT(L.shape[0])] if L.shape[0] else []
    try:
        solver = clarabel.DefaultSolver(P, f, A, rhs, cones, settings)
        sol = solver.solve()
    except Exception as exc:  # pragma: no cover - backend failure
        raise SolverError(f"Clarabel failed on a {H.shape[0]}-variable QP: {exc}") from exc
    status = str(sol.status)
    if status in ("Solved", "AlmostSolved"):
        w = np.asarray(sol.x, dtype=float)
        return QPResult(_OPTIMAL, w, _value(H, f, w))
    if status in ("PrimalInfeasible", "AlmostPrimalInfeasible"):
        return QPResult(_INFEASIBLE, None, np.inf)
    if status == "MaxTime":
        return QPResult(_USER_LIMIT, None, np.inf)
    if status in ("NumericalError", "InsufficientProgress", "MaxIterations"):
        # degenerate QPs (feasible set of one point, e.g. near the origin): an active-set
        # method decides them exactly
        return _daqp(H, f, L, rhs, time_limit)
    raise SolverError(f"Clarabel returned status {status} on a {H.shape[0]}-variable QP")


def _daqp(H, f, L, rhs, time_limit):
    import daqp

    opts = {"primal_tol": 1e-9}
    if time_limit is not None:
        opts["time_limit"] = float(time_limit)
    m = L.shape[0]
    A = np.ascontiguousarray(L, dtype=float)
    x, _, flag, _ = daqp.solve(np.ascontiguousarray(H), np.ascontiguousarray(f, dtype=float), A,
                               np.ascontiguousarray(rhs, dtype=float),
                               np.full(m, -1e30), np.zeros(m, dtype=np.intc), **opts)
    if flag in (1, 2):
        w = np.asarray(x, dtype=float)
        return QPResult(_OPTIMAL, w, _value(H, f, w))
    if flag == -1:
        return QPResult(_INFEASIBLE, None, np.inf)
    if flag == -4 and time_limit is not None:  # pragma: no cover - depends on timing
        return QPResult(_USER_LIMIT, None, np.inf)
    raise SolverError(f"DAQP returned exit flag {flag} on a {H.shape[0]}-variable QP")


def solve_qp(H: np.ndarray, f: np.ndarray, L: np.ndarray, rhs: np.ndarray,
             solver: str = "clarabel", time_limit: float | None = None) -> QPResult:
    """Solve ``min 1/2 w'Hw + f'w`` subject to ``L w <= rhs`` (the form of (16)-(17)).

    Parameters
    ----------
    H : (k, k) positive definite matrix
    f : (k,) vector (``F theta + a`` of :class:`~hybridmpc.condense.ModeSequenceQP`)
    L : (m, k) matrix; rhs : (m,) vector (``W - J theta`` in (17))
    solver : {'clarabel', 'daqp'}
    time_limit : seconds, optional

    Returns
    -------
    QPResult
    """
    if H.shape[0] == 0:  # every input fixed: feasible iff 0 <= rhs
        ok = bool(np.all(rhs >= -1e-9 * (1.0 + np.abs(rhs))))
        return QPResult(_OPTIMAL, np.zeros(0), 0.0) if ok else QPResult(_INFEASIBLE, None, np.inf)
    if solver == "clarabel":
        return _clarabel(H, f, L, rhs, time_limit)
    if solver == "daqp":
        return _daqp(H, f, L, rhs, time_limit)
    raise ModelError(f"solver: expected one of {QP_SOLVERS} for a QP, got {solver!r}")
