"""Formulations layer: the condensed QPs of mode sequences, eq. (16)-(17), the one place they are built.

For a fixed mode sequence ``s = (s_0, ..., s_{N-1})`` the PWA system is affine at every stage,
so the predicted states, the cost (13) and every constraint are affine or quadratic functions of
the augmented vector ``zeta = [u_0 ... u_{N-1}; s; theta; 1]`` with ``theta = [u_{-1}; x_0]`` (each
``u_j`` has ``nu`` entries, stage by stage; ``s`` are the slacks of soft state bounds, stage by
stage, none without them).
Eliminating the terminal equality (12) (e.g. ``u_{N-1} = l`` or ``r`` by (15)) leaves the paper's
QP (16)-(17) in the free inputs (and slacks) ``w``, written as the QP solvers take it (the library's one QP
convention, ``1/2 w'Hw + f'w``)::

    V_N = 1/2 w'Hw + w'(F theta + a) + b(theta),   b(theta) = theta'Y theta + 2 y'theta + c,
    L w + J theta <= W.

(The paper's (16) writes ``w'Hw + 2 w'(F theta + a)``: its ``H``, ``F`` and ``a`` are half of these.)

``H, F, a, L, J, W`` (and the maps back to inputs and states) depend only on the sequence: they
are built once per sequence, lazily, and cached. Prefixes share their work through a tree.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg

from .stages import bound_rows, reference_map, region_rows, slack_cost, slack_map, successor

if TYPE_CHECKING:  # pragma: no cover
    from .problem import HorizonProblem

__all__ = ["ModeSequenceQP", "Condenser", "condenser"]

_ZERO_ROW_TOL = 1e-12


@dataclass(frozen=True)
class ModeSequenceQP:
    """The QP (16)-(17) of one mode sequence (modes 0-based in ``sequence``).

    Attributes
    ----------
    sequence : tuple of int
        Mode index (0-based) at each stage.
    H, F, a : cost data of (16) in the form ``1/2 w'Hw + w'(F theta + a)``; ``Y, y, c`` give ``b(theta)``.
    L, J, W : inequalities (17) on the free inputs ``w``.
    J0, W0 : rows ``J0 theta <= W0`` that involve no free input (checked before any solve).
    E0, e0 : equalities ``E0 theta = e0`` left after eliminating the terminal constraint.
    U : (N nu, nw + ntheta + 1) map ``u = U [w; theta; 1]`` (stage by stage).
    X : (N + 1, nx, nw + ntheta + 1) map ``x_j = X[j] [w; theta; 1]``.
    """

    sequence: tuple[int, ...]
    H: np.ndarray
    F: np.ndarray
    a: np.ndarray
    Y: np.ndarray
    y: np.ndarray
    c: float
    L: np.ndarray
    J: np.ndarray
    W: np.ndarray
    J0: np.ndarray
    W0: np.ndarray
    E0: np.ndarray
    e0: np.ndarray
    U: np.ndarray
    X: np.ndarray

    @property
    def n_free(self) -> int:
        """Number of free inputs ``w`` (``N - 1`` for the paper's sequences with (15))."""
        return self.H.shape[0]

    def linear_term(self, theta: np.ndarray) -> np.ndarray:
        """``F theta + a`` of (16)."""
        return self.F @ theta + self.a

    def offset(self, theta: np.ndarray) -> float:
        """``b(theta)`` of (16): the cost of the fixed part, needed for the optimal value."""
        return float(theta @ self.Y @ theta + 2.0 * self.y @ theta + self.c)

    def rhs(self, theta: np.ndarray) -> np.ndarray:
        """``W - J theta`` of (17)."""
        return self.W - self.J @ theta

    def admits(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether the rows without free inputs hold at ``theta``."""
        if self.J0.size and np.any(self.J0 @ theta > self.W0 + tol * (1.0 + np.abs(self.W0))):
            return False
        if self.E0.size and np.any(np.abs(self.E0 @ theta - self.e0) > tol * (1.0 + np.abs(self.e0))):
            return False
        return True

    def value(self, w: np.ndarray, theta: np.ndarray) -> float:
        """``V_N`` of (13) for free inputs ``w``: the objective (16) including ``b``."""
        return float(0.5 * w @ self.H @ w + w @ self.linear_term(theta) + self.offset(theta))

    def inputs(self, w: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """The full input sequence ``u_0 ... u_{N-1}`` stacked, (N nu,) (fixed inputs from (15) included)."""
        return self.U @ np.concatenate([w, theta, [1.0]])

    def states(self, w: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Predicted states ``x_0 ... x_N`` as an (N + 1, nx) array."""
        return self.X @ np.concatenate([w, theta, [1.0]])

    @cached_property
    def eig(self) -> tuple[np.ndarray, np.ndarray]:
        """``(S, V)`` with ``H = V diag(S) V'`` (18), singular values in decreasing order.

        ``H`` is the Hessian of the ``1/2 w'Hw`` form, twice the paper's; ``V`` is the same."""
        S, V = np.linalg.eigh(self.H)
        order = np.argsort(S)[::-1]
        return S[order], V[:, order]


@dataclass(frozen=True)
class _Prefix:
    X: np.ndarray      # (nx, D): x_j as a function of zeta
    rows: np.ndarray   # (k, D): region and state-bound rows so far, rows @ zeta <= 0
    M: np.ndarray      # (D, D): stage cost so far


class Condenser:
    """Builds and caches the condensed data of every mode prefix and sequence of a problem.

    Parameters
    ----------
    problem : HorizonProblem
    """

    def __init__(self, problem: HorizonProblem) -> None:
        self.problem = problem
        sys = problem.system
        self.N = N = problem.horizon
        self.nx = sys.nx
        self.nu = nu = sys.nu
        self.nU = N * nu
        #: variables before theta in zeta: the inputs and the slacks of soft state bounds
        self.nV = self.nU + problem.n_slack
        self.ntheta = problem.ntheta
        self.D = self.nV + self.ntheta + 1
        self._prefixes: dict[tuple[int, ...], _Prefix] = {}
        self._qps: dict[tuple[int, ...], ModeSequenceQP] = {}
        self.common_rows = self._input_rows()

    # column helpers -------------------------------------------------------------------------
    def _u(self, j: int) -> np.ndarray:
        """``u_j`` as an (nu, D) map of ``zeta``."""
        E = np.zeros((self.nu, self.D))
        E[:, j * self.nu:(j + 1) * self.nu] = np.eye(self.nu)
        return E

    def _const(self) -> np.ndarray:
        e = np.zeros(self.D)
        e[-1] = 1.0
        return e

    def _x_ref(self, j: int) -> np.ndarray:
        """``x_ref_j`` as an (nx, D) map of ``zeta`` (zero without tracking)."""
        return reference_map(self.problem, self.nV, self.D, "x", j)

    def _u_ref(self, j: int) -> np.ndarray:
        """``u_ref_j`` as an (nu, D) map of ``zeta`` (zero without tracking)."""
        return reference_map(self.problem, self.nV, self.D, "u", j)

    def _input_rows(self) -> np.ndarray:
        """Rate limit (10)-(11) and magnitude bounds (footnote 1): rows with ``row @ zeta <= 0``
        (only for the finite entries)."""
        p = self.problem
        N, D, nu = self.N, self.D, self.nu
        one = self._const()
        uprev = np.zeros((nu, D))
        uprev[:, self.nV:self.nV + nu] = np.eye(nu)
        rows = []
        for j in range(N):
            du = self._u(j) - (uprev if j == 0 else self._u(j - 1))
            for i in np.flatnonzero(np.isfinite(p.rate)):
                rows += [du[i] - p.rate[i] * one, -du[i] - p.rate[i] * one]
        for j in range(N):
            Uj = self._u(j)
            for i in range(nu):
                if np.isfinite(p.u_hi[i]):
                    rows.append(Uj[i] - p.u_hi[i] * one)
                if np.isfinite(p.u_lo[i]):
                    rows.append(-Uj[i] + p.u_lo[i] * one)
        return np.array(rows).reshape(-1, D)

    # prefixes ---------------------------------------------------------------------------------
    def prefix(self, modes: tuple[int, ...]) -> _Prefix:
        """Condensed data of a mode prefix (cached): the state after it, its rows and its cost."""
        node = self._prefixes.get(modes)
        if node is not None:
            return node
        if not modes:
            X = np.zeros((self.nx, self.D))
            X[:, self.nV + self.nu:self.nV + self.nu + self.nx] = np.eye(self.nx)
            node = _Prefix(X, np.zeros((0, self.D)), np.zeros((self.D, self.D)))
        else:
            parent = self.prefix(modes[:-1])
            j, mode = len(modes) - 1, self.problem.system.modes[modes[-1]]
            Uj, one = self._u(j), self._const()
            p = self.problem
            ex, eu = parent.X - self._x_ref(j), Uj - self._u_ref(j)
            M = parent.M + ex.T @ p.Q @ ex + eu.T @ p.Rm @ eu
            X = successor(mode, parent.X, Uj, one)
            rows = [parent.rows, region_rows(mode, parent.X, Uj, one)]
            if p.state_bounds is not None:
                S = slack_map(p, self.nU, self.D, j) if p.n_soft else None
                rows.append(bound_rows(X, p.x_lo, p.x_hi, one, S))
                if S is not None:
                    M = M + slack_cost(p, S, one)
            node = _Prefix(X, np.vstack(rows), M)
        self._prefixes[modes] = node
        return node

    def prefix_constraints(self, modes: tuple[int, ...], theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h)`` with ``G v <= h`` over the variables ``v`` (all N nu inputs, then the slacks):
        input rows and the prefix's regions."""
        rows = np.vstack([self.common_rows, self.prefix(modes).rows])
        tail = np.concatenate([theta, [1.0]])
        return rows[:, :self.nV], -rows[:, self.nV:] @ tail

    # full sequences ---------------------------------------------------------------------------
    def qp(self, sequence: tuple[int, ...]) -> ModeSequenceQP:
        """The condensed QP (16)-(17) of a full mode sequence (built once, then cached)."""
        sequence = tuple(int(s) for s in sequence)
        qp = self._qps.get(sequence)
        if qp is None:
            qp = self._build(sequence)
            self._qps[sequence] = qp
        return qp

    def _build(self, sequence: tuple[int, ...]) -> ModeSequenceQP:
        p, N, D, nt = self.problem, self.N, self.D, self.ntheta
        if len(sequence) != N:
            raise ValueError(f"sequence: expected {N} modes, got {len(sequence)}")
        node = self.prefix(sequence)
        Xs = [self.prefix(sequence[:j]).X for j in range(N + 1)]
        eN = node.X - self._x_ref(N)
        M = node.M + eN.T @ p.P @ eN
        rows = np.vstack([self.common_rows, node.rows])
        Eq = p.terminal @ node.X if p.terminal is not None else np.zeros((0, D))
        T, E0 = self._eliminate(Eq)
        nw = T.shape[1] - nt - 1
        Mw = T.T @ M @ T
        Mw = 0.5 * (Mw + Mw.T)
        rw = rows @ T
        Lall, Jall, Wall = rw[:, :nw], rw[:, nw:nw + nt], -rw[:, -1]
        scale = 1.0 + np.abs(rw).max(axis=1) if rw.size else np.ones(0)
        free = np.abs(Lall).max(axis=1, initial=0.0) > _ZERO_ROW_TOL * scale
        return ModeSequenceQP(
            sequence=sequence,
            H=2.0 * Mw[:nw, :nw], F=2.0 * Mw[:nw, nw:nw + nt], a=2.0 * Mw[:nw, -1],
            Y=Mw[nw:nw + nt, nw:nw + nt], y=Mw[nw:nw + nt, -1], c=float(Mw[-1, -1]),
            L=Lall[free], J=Jall[free], W=Wall[free], J0=Jall[~free], W0=Wall[~free],
            E0=E0[:, :nt], e0=-E0[:, -1],
            U=T[:self.nU], X=np.stack([X @ T for X in Xs]),
        )

    def _eliminate(self, Eq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eliminate equalities ``Eq zeta = 0``: ``zeta = T [w; theta; 1]``.

        Where each equality fixes one input (the paper's (15)) the free inputs are the others,
        unchanged; otherwise ``w`` are coordinates in an orthonormal basis of the null space.
        Returns ``T`` and the rows left on ``[theta; 1]`` alone (``E0 [theta; 1] = 0``).
        """
        n, nt = self.nV, self.ntheta
        if Eq.shape[0] == 0:
            return np.eye(self.D), np.zeros((0, nt + 1))
        Eu, Er = Eq[:, :n], Eq[:, n:]
        tol = _ZERO_ROW_TOL * (1.0 + np.abs(Eq).max())
        nz = np.abs(Eu) > tol
        pivots = [int(np.flatnonzero(r)[0]) for r in nz if r.sum() == 1]
        if len(pivots) == nz.any(axis=1).sum() and len(set(pivots)) == len(pivots):
            Z = np.delete(np.eye(n), pivots, axis=1)
        else:
            Z = scipy.linalg.null_space(Eu, rcond=1e-12)
        Ptheta = -np.linalg.pinv(Eu, rcond=1e-12) @ Er
        residual = Er + Eu @ Ptheta
        keep = np.abs(residual).max(axis=1) > tol
        nw = Z.shape[1]
        T = np.zeros((self.D, nw + nt + 1))
        T[:n, :nw] = Z
        T[:n, nw:] = Ptheta
        T[n:, nw:] = np.eye(nt + 1)
        return T, residual[keep]

    # sequences ------------------------------------------------------------------------------
    def sequences(self) -> Iterator[tuple[int, ...]]:
        """Every allowed mode sequence, in lexicographic order."""
        def walk(prefix):
            if len(prefix) == self.N:
                yield prefix
                return
            for m in self.problem.allowed_modes(len(prefix)):
                yield from walk(prefix + (m,))
        yield from walk(())


def condenser(problem: HorizonProblem) -> Condenser:
    """The problem's cache of condensed QPs (16)-(17), shared by every method (built on first use,
    kept in ``problem.cache``)."""
    cond = problem.cache.get("condenser")
    if cond is None:
        cond = problem.cache["condenser"] = Condenser(problem)
    return cond
