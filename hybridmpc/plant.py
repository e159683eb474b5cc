"""Systems layer: :class:`LinearPlant`, the linear plant (1) of the paper, ``xi+ = A xi + B v``,
``y = C xi`` (re-exported by :mod:`hybridmpc.systems`): stable as in the paper, or marginally
stable (an integrator: a position servo) or unstable, as long as ``(A, B)`` is stabilisable."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ._validate import as_matrix, as_scalar, as_vector
from .errors import ModelError

__all__ = ["LinearPlant"]


def _column(value, name: str, n: int, matrix_shape: tuple[int, int]) -> np.ndarray:
    """An (n,) vector, also given as the (n, 1) column or (1, n) row of state-space notation
    (``matrix_shape``); every other shape is an error naming the expected ones."""
    if np.ndim(value) == 2 and np.shape(value) == matrix_shape:
        value = np.asarray(value).reshape(n)
    elif np.ndim(value) == 2:
        raise ModelError(f"{name}: expected shape ({n},) or {matrix_shape}, got {np.shape(value)}")
    return as_vector(value, name, n)


@dataclass(frozen=True)
class LinearPlant:
    """Single-input linear plant (1): ``xi_{k+1} = A xi_k + B v_k``, ``y_k = C xi_k``.

    Parameters
    ----------
    A : (n, n) array_like
        State matrix. The paper's plant is Schur stable, which its terminal weight (14) needs
        (:meth:`terminal_weight`); a marginally stable or unstable ``A`` is accepted when
        ``(A, B)`` is stabilisable, and a problem on it takes ``P="lqr"`` or the user's ``P``.
    B : (n,) array_like, or an (n, 1) column
        Input vector.
    C : (n,) array_like, or a (1, n) row, optional
        Output vector; defaults to the first state, ``[1, 0, ..., 0]``.

    Raises
    ------
    ModelError
        If a matrix has the wrong shape or a non-finite entry, or ``(A, B)`` is not
        stabilisable (an eigenvalue ``|lambda| >= 1`` that ``B`` cannot move).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        A = as_matrix(self.A, "A")
        if A.shape[0] != A.shape[1]:
            raise ModelError(f"A: expected a square matrix, got shape {A.shape}")
        n = A.shape[0]
        B = _column(self.B, "B", n, (n, 1))
        C = np.eye(n)[0] if self.C is None else _column(self.C, "C", n, (1, n))
        for lam in np.linalg.eigvals(A):
            if abs(lam) >= 1.0 - 1e-9 and np.linalg.matrix_rank(np.column_stack([A - lam * np.eye(n), B]),
                                                                 tol=1e-9 * max(1.0, np.abs(A).max())) < n:
                raise ModelError(
                    f"A, B: expected a stabilisable pair, but the eigenvalue {lam:.6g} of A (|lambda| = "
                    f"{abs(lam):.6g} >= 1) cannot be moved by B (rank [A - lambda I, B] < {n}): no input "
                    f"can stabilise the plant")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "_lifted", {})

    @property
    def n(self) -> int:
        """Number of plant states."""
        return self.A.shape[0]

    @property
    def spectral_radius(self) -> float:
        """``max |lambda_i(A)|``: below 1 for a Schur stable plant, 1 for an integrator."""
        return float(np.max(np.abs(np.linalg.eigvals(self.A))))

    @property
    def stable(self) -> bool:
        """Whether ``A`` is Schur stable (every eigenvalue strictly inside the unit circle), the
        condition of the terminal weight (14)."""
        return self.spectral_radius < 1.0

    @classmethod
    def from_statespace(cls, sys) -> LinearPlant:
        """Build a plant from a discrete-time single-input, single-output ``control.StateSpace``."""
        A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
        if B.ndim != 2 or B.shape[1] != 1:
            raise ModelError(f"sys: expected a single-input system, got B of shape {B.shape}")
        if C.shape[0] != 1:
            raise ModelError(f"sys: expected a single-output system, got C of shape {C.shape}")
        if np.any(D != 0):
            raise ModelError("sys: expected D = 0 (the paper's plant (1) has no feedthrough)")
        if getattr(sys, "dt", 1) in (0, None):
            raise ModelError("sys: expected a discrete-time system (dt > 0), got a continuous one")
        return cls(A, B[:, 0], C[0])

    def steady_state(self, y: float) -> tuple[np.ndarray, float]:
        """The equilibrium ``(xi, v)`` with output ``y``: ``xi = A xi + B v``, ``C xi = y``.

        The set-point of a tracking loop: ``x_ref`` from ``xi``, ``u_ref`` from ``v``.

        Raises
        ------
        ModelError
            When the equilibria do not fix the output (``[[A - I, B], [C, 0]]`` singular: e.g. a
            zero of the plant at 1), so no unique steady state has output ``y``.
        """
        n = self.n
        M = np.block([[self.A - np.eye(n), self.B[:, None]], [self.C[None, :], np.zeros((1, 1))]])
        rhs = np.zeros(n + 1)
        rhs[n] = as_scalar(y, "y")
        if np.linalg.matrix_rank(M) < n + 1:
            raise ModelError("y: the plant's equilibria xi = A xi + B v do not fix the output C xi (the matrix "
                             "[[A - I, B], [C, 0]] is singular), so no unique steady state has output y")
        sol = np.linalg.solve(M, rhs)
        return sol[:n], float(sol[n])

    def lifted(self, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Matrices ``Phi`` (N n, n) and ``Gamma`` (N n, N) of the stacked response (1).

        ``[xi_1; ...; xi_N] = Phi xi_0 + Gamma [v_0; ...; v_{N-1}]``, i.e. ``xi_j = A^j xi_0 +
        sum_{k<j} A^(j-1-k) B v_k``; computed once per horizon and cached (read-only arrays).
        """
        out = self._lifted.get(horizon)
        if out is None:
            n = self.n
            powers = [np.eye(n)]
            for _ in range(horizon):
                powers.append(self.A @ powers[-1])
            Phi = np.vstack(powers[1:])
            Gamma = np.zeros((horizon * n, horizon))
            for j in range(1, horizon + 1):
                for k in range(j):
                    Gamma[(j - 1) * n:j * n, k] = powers[j - 1 - k] @ self.B
            Phi.flags.writeable = Gamma.flags.writeable = False
            out = self._lifted[horizon] = (Phi, Gamma)
        return out

    def terminal_weight(self, Q_xi: np.ndarray) -> np.ndarray:
        """``Pbar`` solving the Lyapunov equation ``Pbar = A' Pbar A + Q_xi`` of (14).

        Raises
        ------
        ModelError
            If ``A`` is not Schur stable: (14) has no (positive semidefinite) solution then; a
            problem takes ``P="lqr"`` (:func:`hybridmpc.terminal.lqr_weight`) instead.
        """
        if not self.stable:
            raise ModelError(f"A: the terminal weight (14) needs a Schur stable plant, got spectral radius "
                             f"{self.spectral_radius:.6g}; use P='lqr' (the Riccati weight) or give P")
        P = scipy.linalg.solve_discrete_lyapunov(self.A.T, Q_xi)
        return 0.5 * (P + P.T)
