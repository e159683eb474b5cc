"""Dense QP backends shared by every method: ``min w'Hw + 2 q'w  s.t.  L w <= rhs``.

One function per backend, called with the cached condensed data of a mode sequence (16)-(17);
no modelling layer in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import ModelError, SolverError

__all__ = ["QPResult", "solve_qp", "QP_SOLVERS"]

QP_SOLVERS = ("clarabel", "daqp")


@dataclass(frozen=True)
class QPResult:
    """Outcome of one QP: ``status`` is 'optimal' or 'infeasible'; ``value`` is w'Hw + 2q'w."""

    status: str
    w: np.ndarray | None
    value: float


def _clarabel(H, q, L, rhs, time_limit):
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = 1e-9
    settings.tol_gap_rel = 1e-9
    settings.tol_feas = 1e-9
    settings.presolve_enable = False
    if time_limit is not None:
        settings.time_limit = float(time_limit)
    P = sp.triu(sp.csc_matrix(2.0 * H), format="csc")
    A = sp.csc_matrix(L)
    cones = [clarabel.NonnegativeConeT(L.shape[0])] if L.shape[0] else []
    try:
        solver = clarabel.DefaultSolver(P, 2.0 * q, A, rhs, cones, settings)
        sol = solver.solve()
    except Exception as exc:  # pragma: no cover - backend failure
        raise SolverError(f"Clarabel failed on a {H.shape[0]}-variable QP: {exc}") from exc
    status = str(sol.status)
    if status in ("Solved", "AlmostSolved"):
        w = np.asarray(sol.x, dtype=float)
        return QPResult("optimal", w, float(w @ H @ w + 2.0 * q @ w))
    if status in ("PrimalInfeasible", "AlmostPrimalInfeasible"):
        return QPResult("infeasible", None, np.inf)
    if status == "MaxTime":
        return QPResult("user_limit", None, np.inf)
    if status in ("NumericalError", "InsufficientProgress", "MaxIterations"):
        # degenerate QPs (feasible set of one point, e.g. near the origin): an active-set
        # method decides them exactly
        return _daqp(H, q, L, rhs, time_limit)
    raise SolverError(f"Clarabel returned status {status} on a {H.shape[0]}-variable QP")


def _daqp(H, q, L, rhs, time_limit):
    import daqp

    opts = {"primal_tol": 1e-9}
    if time_limit is not None:
        opts["time_limit"] = float(time_limit)
    m = L.shape[0]
    A = np.ascontiguousarray(L, dtype=float)
    x, _, flag, _ = daqp.solve(np.ascontiguousarray(2.0 * H), 2.0 * q, A,
                               np.ascontiguousarray(rhs, dtype=float),
                               np.full(m, -1e30), np.zeros(m, dtype=np.intc), **opts)
    if flag in (1, 2):
        w = np.asarray(x, dtype=float)
        return QPResult("optimal", w, float(w @ H @ w + 2.0 * q @ w))
    if flag == -1:
        return QPResult("infeasible", None, np.inf)
    if flag == -4 and time_limit is not None:  # pragma: no cover - depends on timing
        return QPResult("user_limit", None, np.inf)
    raise SolverError(f"DAQP returned exit flag {flag} on a {H.shape[0]}-variable QP")


def solve_qp(H: np.ndarray, q: np.ndarray, L: np.ndarray, rhs: np.ndarray,
             solver: str = "clarabel", time_limit: float | None = None) -> QPResult:
    """Solve ``min w'Hw + 2 q'w`` subject to ``L w <= rhs`` (the form of (16)-(17)).

    Parameters
    ----------
    H : (k, k) positive definite matrix
    q : (k,) vector (``F theta + a`` in (16))
    L : (m, k) matrix; rhs : (m,) vector (``W - J theta`` in (17))
    solver : {'clarabel', 'daqp'}
    time_limit : seconds, optional

    Returns
    -------
    QPResult
    """
    if H.shape[0] == 0:  # every input fixed: feasible iff 0 <= rhs
        ok = bool(np.all(rhs >= -1e-9 * (1.0 + np.abs(rhs))))
        return QPResult("optimal", np.zeros(0), 0.0) if ok else QPResult("infeasible", None, np.inf)
    if solver == "clarabel":
        return _clarabel(H, q, L, rhs, time_limit)
    if solver == "daqp":
        return _daqp(H, q, L, rhs, time_limit)
    raise ModelError(f"solver: expected one of {QP_SOLVERS} for a QP, got {solver!r}")
