"""The MLD form of a horizon problem in CVXPY: binary modes and big-M constraints.

Variables: inputs ``u`` (N), states ``x`` (N + 1, nx), mode indicators ``delta`` (N, modes),
binary, one mode per stage. For mode ``i`` at stage ``j``, with ``d = delta[j, i]``::

    Ex x_j + Eu u_j - e          <= Mreg (1 - d)          (region (6), relaxed when d = 0)
    x_{j+1} - (A_i x_j + B_i u_j + c_i) in [-Mdown, Mup] (1 - d)   (dynamics (4), (1))

State rows whose dynamics are the same in every mode are plain equalities. The big-M constants
are ``cp.Parameter``s, set from :func:`hybridmpc.bounds.big_m` at every solve, so the model is
built once and is DPP: a re-solve at a new state does not recompile.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from .bounds import BigM
from .errors import ModelError
from .problem import HorizonProblem

__all__ = ["MLDModel"]


def _factor(M: np.ndarray) -> np.ndarray:
    """A matrix ``F`` with ``F'F = M`` for a PSD ``M`` (rows of zero weight dropped)."""
    lam, V = np.linalg.eigh(M)
    keep = lam > 1e-14 * max(1.0, lam.max(initial=0.0))
    return (V[:, keep] * np.sqrt(lam[keep])).T


def _split_dynamics(sys) -> tuple[np.ndarray, np.ndarray]:
    """Directions ``K`` with ``K f_i`` the same for every mode, and the state rows that switch.

    ``K`` spans the left null space of the differences ``[A_i - A_1, B_i - B_1, c_i - c_1]``;
    the switched rows are unit vectors chosen greedily to complete ``K`` to a basis.
    """
    base = np.column_stack([sys.modes[0].A, sys.modes[0].B, sys.modes[0].c])
    diffs = [np.column_stack([m.A, m.B, m.c]) - base for m in sys.modes[1:]]
    D = np.hstack(diffs) if diffs else np.zeros((sys.nx, 0))
    U, s, _ = np.linalg.svd(D) if D.size else (np.eye(sys.nx), np.zeros(0), None)
    rank = int(np.sum(s > 1e-12 * max(1.0, s.max(initial=0.0))))
    K = U[:, rank:].T
    rows: list[int] = []
    basis = K
    for r in range(sys.nx):
        if len(rows) == rank:
            break
        trial = np.vstack([basis, np.eye(sys.nx)[r]])
        if np.linalg.matrix_rank(trial) > basis.shape[0]:
            rows.append(r)
            basis = trial
    return K, np.array(rows, dtype=int)


class MLDModel:
    """The MIQP of a :class:`HorizonProblem`, built once with parameters for the state.

    Attributes
    ----------
    problem : cp.Problem
        DPP problem with parameters ``x0``, ``u_prev`` and the big-M constants.
    u, x, delta : cp.Variable
    """

    def __init__(self, hp: HorizonProblem) -> None:
        self.hp = hp
        sys, N, nx, nm = hp.system, hp.horizon, hp.system.nx, hp.system.n_modes
        self.x0 = cp.Parameter(nx, name="x0")
        self.u_prev = cp.Parameter(name="u_prev")
        self.u = u = cp.Variable(N, name="u")
        self.x = x = cp.Variable((N + 1, nx), name="x")
        self.delta = d = cp.Variable((N, nm), boolean=True, name="delta")
        self.M_region = [cp.Parameter((N, m.e.size), nonneg=True, name=f"Mreg{i + 1}") for i, m in enumerate(sys.modes)]
        self.M_up = [cp.Parameter((N, nx), nonneg=True, name=f"Mup{i + 1}") for i in range(nm)]
        self.M_down = [cp.Parameter((N, nx), nonneg=True, name=f"Mdown{i + 1}") for i in range(nm)]

        cons = [x[0] == self.x0, cp.sum(d, axis=1) == 1]
        du = cp.hstack([u[0] - self.u_prev, cp.diff(u)]) if N > 1 else u[0] - self.u_prev
        cons += [du <= hp.rate_limit, -du <= hp.rate_limit]
        lo, hi = hp.input_bounds
        if np.isfinite(lo):
            cons.append(u >= lo)
        if np.isfinite(hi):
            cons.append(u <= hi)
        if hp.terminal is not None:
            cons.append(hp.terminal @ x[N] == 0)
        for j in range(N):
            for i in set(range(nm)) - set(hp.allowed_modes(j)):
                cons.append(d[j, i] == 0)

        # Split the successor into directions where every mode agrees (plain equalities) and
        # state rows that carry the switching (big-M): for the backlash only z switches, and
        # xi_{j+1} - B z_{j+1} = A xi_j holds in every mode.
        self.agree, self.switched = _split_dynamics(sys)
        uc = cp.reshape(u, (N, 1), order="C")
        ones = lambda k: np.ones((1, k))  # noqa: E731
        m0 = sys.modes[0]
        if self.agree.shape[0]:
            K = self.agree
            cons.append(x[1:] @ K.T == x[:-1] @ (K @ m0.A).T + uc @ (K @ m0.B)[None, :] + (K @ m0.c)[None, :])
        s = self.switched
        for i, m in enumerate(sys.modes):
            slack = 1 - d[:, i:i + 1]
            if m.e.size:
                g = x[:-1] @ m.Ex.T + uc @ m.Eu[None, :] - m.e[None, :]
                cons.append(g <= cp.multiply(self.M_region[i], slack @ ones(m.e.size)))
            if s.size:
                gap = x[1:, s] - (x[:-1] @ m.A[s].T + uc @ m.B[s][None, :] + m.c[s][None, :])
                cons.append(gap <= cp.multiply(self.M_up[i][:, s], slack @ ones(s.size)))
                cons.append(-gap <= cp.multiply(self.M_down[i][:, s], slack @ ones(s.size)))

        Fq, Fp = _factor(hp.Q), _factor(hp.P)
        cost = cp.sum_squares(x[:-1] @ Fq.T) + hp.R * cp.sum_squares(u)
        if Fp.size:
            cost = cost + cp.sum_squares(Fp @ x[N])
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not self.problem.is_dpp():  # pragma: no cover - guarded by tests
            raise ModelError("the MLD model is not DPP; re-solves would recompile")

    def set_state(self, theta: np.ndarray, bigm: BigM) -> None:
        """Set the parameters for ``theta = [u_{-1}; x_0]`` and its big-M constants."""
        self.u_prev.value = float(theta[0])
        self.x0.value = np.asarray(theta[1:], dtype=float)
        for i in range(self.hp.system.n_modes):
            self.M_region[i].value = bigm.region[i]
            self.M_up[i].value = bigm.up[i]
            self.M_down[i].value = bigm.down[i]
