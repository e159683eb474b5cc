"""Formulations layer: what one stage of a PWA system contributes, written once for every formulation.

The condensed QPs (:mod:`.condense`), the branch and bound's lifted tables
(:mod:`hybridmpc.methods.bnb.tables`) and the MLD model (:mod:`.mld`) all write the stage
recursion of (4)-(6): with the state ``x_j = X_j zeta`` an affine map of the stacked variables
``zeta`` (inputs, auxiliaries, ``theta = [u_{-1}; x_0]``, 1), a mode's successor and region rows
are affine maps of ``zeta`` too. :func:`successor` and :func:`region_rows` are those maps;
:func:`agreeing_directions` splits the state into the directions in which every mode's successor
agrees and the rows that switch.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .systems import PWAMode

__all__ = ["successor", "region_rows", "bound_rows", "slack_map", "slack_cost", "reference_map",
           "agreeing_directions"]


def successor(mode: PWAMode, X: np.ndarray, U: np.ndarray, one: np.ndarray) -> np.ndarray:
    """``A X + B U + c one'``: the successor ``x_{j+1} = A x_j + B u_j + c`` (4) as a map of ``zeta``.

    ``X`` (nx, D) is ``x_j``, ``U`` (nu, D) is ``u_j`` and ``one`` (D,) the constant column.
    """
    return mode.A @ X + mode.Bm @ U + np.outer(mode.c, one)


def region_rows(mode: PWAMode, X: np.ndarray, U: np.ndarray, one: np.ndarray) -> np.ndarray:
    """``Ex X + Eu U - e one'``: the region (6) ``Ex x_j + Eu u_j <= e`` as rows ``G zeta <= 0``."""
    return mode.Ex @ X + mode.Eum @ U - np.outer(mode.e, one)


def bound_rows(X: np.ndarray, lo: np.ndarray, hi: np.ndarray, one: np.ndarray,
               S: np.ndarray | None = None) -> np.ndarray:
    """Bounds ``lo <= X zeta <= hi`` as rows ``G zeta <= 0``, for the finite entries only.

    With a slack map ``S`` (:func:`slack_map`, zero rows on hard components) the bounds are soft,
    ``lo - S zeta <= X zeta <= hi + S zeta``, and the rows ``S zeta >= 0`` of the softened
    components are added.
    """
    up, down = np.flatnonzero(np.isfinite(hi)), np.flatnonzero(np.isfinite(lo))
    if S is None:
        return np.vstack([X[up] - np.outer(hi[up], one), -X[down] + np.outer(lo[down], one)])
    soft = np.flatnonzero(np.abs(S).max(axis=1, initial=0.0) > 0)
    return np.vstack([X[up] - S[up] - np.outer(hi[up], one), -X[down] - S[down] + np.outer(lo[down], one),
                      -S[soft]])


def slack_map(problem, offset: int, D: int, j: int) -> np.ndarray:
    """The slack ``s_j`` of the soft state bounds on ``x_{j+1}`` as an (nx, D) map of ``zeta``
    (zero rows on hard components), the slacks stacked stage by stage from column ``offset``."""
    S = np.zeros((problem.nx, D))
    soft = np.flatnonzero(problem.soft)
    S[soft, offset + j * soft.size + np.arange(soft.size)] = 1.0
    return S


def slack_cost(problem, S: np.ndarray, one: np.ndarray) -> np.ndarray:
    """``M`` with ``zeta' M zeta = w's + rho |s|^2`` for the slack ``s = S zeta`` of one stage: the
    exact l1 penalty of the soft state bounds (``soft_weight``, ``soft_quadratic``) in (13)."""
    lin = S.T @ problem.soft_w
    return problem.soft_rho * (S.T @ S) + 0.5 * (np.outer(lin, one) + np.outer(one, lin))


def reference_map(problem, offset: int, D: int, kind: str, j: int) -> np.ndarray:
    """``x_ref_j`` (``kind='x'``, (nx, D)) or ``u_ref_j`` (``'u'``, (nu, D)) as a map of ``zeta``, whose
    ``theta = [u_{-1}; x_0; x_ref; u_ref]`` starts at column ``offset`` (zero without tracking)."""
    nx, nu, N = problem.nx, problem.nu, problem.horizon
    n = nx if kind == "x" else nu
    E = np.zeros((n, D))
    if problem.tracking:
        start = offset + nu + nx + (j * nx if kind == "x" else (N + 1) * nx + j * nu)
        E[:, start:start + n] = np.eye(n)
    return E


def agreeing_directions(modes: Sequence[PWAMode]) -> tuple[np.ndarray, np.ndarray]:
    """Directions ``K`` in which every mode's successor agrees, and the state rows that switch.

    ``K`` spans the left null space of the differences ``[A_i - A_1, B_i - B_1, c_i - c_1]``
    (``K x+ = K (A_i x + B_i u + c_i)`` is the same affine map for every mode ``i``); the switched
    rows are unit vectors that complete ``K`` to a well-conditioned basis ``[K; E_s]`` of the
    state space, chosen as by a column-pivoted QR of the switching directions with near ties
    going to the earlier row (the first choice by rank alone gave ``cond [K; E_s]`` = 4935 on the
    pendulum against a wall, and relaxed dynamics that grew tenfold per stage).

    Returns
    -------
    K : (nx - r, nx) array, r the rank of the differences
    switched : (r,) int array of state rows
    """
    base = np.column_stack([modes[0].A, modes[0].Bm, modes[0].c])
    nx = base.shape[0]
    diffs = [np.column_stack([m.A, m.Bm, m.c]) - base for m in modes[1:]]
    D = np.hstack(diffs) if diffs else np.zeros((nx, 0))
    if D.size:
        U, s, _ = np.linalg.svd(D)
    else:
        U, s = np.eye(nx), np.zeros(0)
    rank = int(np.sum(s > 1e-12 * max(1.0, s.max(initial=0.0))))
    K = U[:, rank:].T
    if rank == 0:
        return K, np.zeros(0, dtype=int)
    # [K; E_s] is invertible iff the rows s of the switching directions W = U_r are. One row at a
    # time, the first (lowest index) whose part outside the rows taken is at least half the largest
    # such part: a pivoted QR of W' whose ties (and near ties) go to the earlier state row, so the
    # backlash keeps z (row 0) as its switched row
    W = U[:, :rank].copy()
    rows: list[int] = []
    for _ in range(rank):
        share = np.linalg.norm(W, axis=1)
        share[rows] = 0.0
        r = int(np.flatnonzero(share >= 0.5 * share.max())[0])
        rows.append(r)
        q = W[r] / np.linalg.norm(W[r])
        W -= np.outer(W @ q, q)  # project the chosen direction out of every row
    return K, np.array(sorted(rows), dtype=int)
