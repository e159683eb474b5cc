"""Method 'bnb': exact best-first branch and bound over mode prefixes (the enumeration tree).

A node of the tree is a mode prefix ``(s_0, ..., s_{k-1})``. Its lower bound is the optimal
value of a convex QP: stages ``0 .. k-1`` follow the prefix's modes exactly (affine dynamics and
regions (6)), and every later stage follows a *relaxation* that holds in every allowed mode
(:func:`stage_relaxation`). For the backlash (Section 2) the later backlash outputs become free
variables ``v_j`` in the band

    m (u_j - r) <= v_j <= m (u_j - l),        z_{j+1} = v_j,   xi_{j+1} = A xi_j + B v_j,

which every mode of (3) satisfies, so the relaxed QP's feasible set contains every completion
of the prefix and its minimum is a valid lower bound on their costs (13). The band is the convex
hull of the graph of (3) over all ``z``: the tightest relaxation that ignores ``z_j``. For a
general PWA system the relaxation keeps the directions in which every allowed mode's dynamics
agree (exact linear equalities) and leaves the switching state rows free; the stage costs of the
relaxed stages are kept (they are the true cost of the relaxed trajectory, so the bound is the
minimum of the true cost over a superset of the true trajectories). A stage with one allowed mode
is not relaxed at all.

Leaves (full sequences) are the cached condensed QPs (16)-(17) of :mod:`hybridmpc.condense`,
the same QPs that 'enumerate' solves. Every QP is solved by DAQP through a :class:`daqp.Model`
that is set up once per node (Hessian factorized once) and only receives the state-dependent
linear term and right-hand side at a solve (a few microseconds).

Search: best first on the parent's bound (lazy: a node's QP is solved when it is popped, so a
node whose parent's bound already reaches the incumbent costs nothing). Two devices cut QPs:

* *realizable runs*: when the relaxed optimum of a node is a true trajectory of some mode at
  stage ``k`` (``x_{k+1} = f_i(x_k, u_k)`` and ``(x_k, u_k)`` in region ``i``), the child with
  that mode has the same optimum; it inherits it without a QP. When the relaxed optimum is a
  true trajectory to the end of the horizon, its leaf is solved at once, and it closes the node.
* *incumbents*: the leaf whose modes best match the first relaxed optimum (cold start), or the
  ``incumbent`` option (e.g. the previous step's optimal sequence shifted by one, as
  :class:`BnBController` does), gives an upper bound before the search.

A node is pruned when its bound is at least ``UB - 1e-9 max(1, |UB|)``: the returned cost is
within 1e-9 relative of the optimum over the allowed sequences (the exact 3^N problem by
default). Pruning never depends on the realizability test or on the incumbent heuristics; they
only change the order and the number of QPs.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from ..control import ControlStep, _modes_str
from ..errors import ModelError, SolverError
from ..problem import HorizonProblem, Solution
from ..systems import BacklashSystem, PWASystem
from ._common import check_options, finish, raise_infeasible

__all__ = ["solve_bnb", "BnBController", "StageRelaxation", "stage_relaxation", "NodeQP", "node_qp"]

_ZERO_ROW_TOL = 1e-12
#: Relative pruning tolerance: a node is pruned when its bound reaches UB - PRUNE_TOL max(1, |UB|).
PRUNE_TOL = 1e-9
#: Regularization added to a singular node Hessian, relative to its largest eigenvalue.
REG_EPS = 1e-10
_CACHE_KEY = "bnb"


# ----------------------------------------------------------------------------------------------
# relaxation of one stage
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StageRelaxation:
    """A convex outer model of one stage, valid in every allowed mode.

    ``x_{j+1} = Ax x_j + Bu u_j + Bv v_j + c`` with auxiliary variables ``v_j`` (``nv`` of them)
    and ``Gx x_j + Gu u_j + Gv v_j <= g``. Every true transition of an allowed mode is such a
    transition for some ``v_j``.
    """

    nv: int
    Ax: np.ndarray
    Bu: np.ndarray
    Bv: np.ndarray
    c: np.ndarray
    Gx: np.ndarray
    Gu: np.ndarray
    Gv: np.ndarray
    g: np.ndarray
    kind: str


def stage_relaxation(system: PWASystem, modes: Sequence[int]) -> StageRelaxation:
    """The relaxation of one stage whose allowed modes (0-based) are ``modes``.

    * One allowed mode: that mode exactly (its dynamics and region), ``nv = 0``.
    * :class:`~hybridmpc.BacklashSystem`: the band ``m(u - r) <= v <= m(u - l)`` with
      ``z+ = v`` and ``xi+ = A xi + B v`` (``nv = 1``); every mode of (3) satisfies it.
    * Any other PWA system: the directions ``K`` in which every allowed mode's successor agrees
      (``K x+ = K (A_i x + B_i u + c_i)`` for all ``i``) are kept as equalities, the remaining
      state rows ``s`` are free variables ``v = x+_s``; no inequality (``nv = len(s)``).
    """
    nx = system.nx
    modes = tuple(modes)
    if len(modes) == 1:
        m = system.modes[modes[0]]
        return StageRelaxation(0, m.A, m.B, m.c, np.zeros((nx, 0)), m.Ex, m.Eu, np.zeros((m.e.size, 0)),
                               m.e, "exact")
    if isinstance(system, BacklashSystem):
        bl, plant = system.backlash, system.plant
        mm, r, l = bl.slope, bl.right, bl.left
        Ax = np.zeros((nx, nx))
        Ax[1:, 1:] = plant.A
        Bv = np.concatenate([[1.0], plant.B])[:, None]
        Gx = np.zeros((2, nx))
        return StageRelaxation(1, Ax, np.zeros(nx), Bv, np.zeros(nx), Gx, np.array([-mm, mm]),
                               np.array([[1.0], [-1.0]]), np.array([-mm * l, mm * r]), "band")
    base = np.column_stack([system.modes[modes[0]].A, system.modes[modes[0]].B, system.modes[modes[0]].c])
    diffs = np.hstack([np.column_stack([system.modes[i].A, system.modes[i].B, system.modes[i].c]) - base
                       for i in modes[1:]])
    U, s, _ = np.linalg.svd(diffs)
    rank = int(np.sum(s > 1e-12 * max(1.0, s.max(initial=0.0))))
    K = U[:, rank:].T
    switched: list[int] = []
    basis = K
    for row in range(nx):
        if len(switched) == rank:
            break
        trial = np.vstack([basis, np.eye(nx)[row]])
        if np.linalg.matrix_rank(trial) > basis.shape[0]:
            switched.append(row)
            basis = trial
    # x+ = Tinv [K (A x + B u + c); v] with T = [K; E_s]
    Tinv = np.linalg.inv(np.vstack([K, np.eye(nx)[switched]]))
    nk, nv = K.shape[0], len(switched)
    m0 = system.modes[modes[0]]
    Ax = Tinv[:, :nk] @ K @ m0.A
    Bu = Tinv[:, :nk] @ K @ m0.B
    c = Tinv[:, :nk] @ K @ m0.c
    Bv = Tinv[:, nk:]
    return StageRelaxation(nv, Ax, Bu, Bv, c, np.zeros((0, nx)), np.zeros(0), np.zeros((0, nv)), np.zeros(0),
                           "agreeing-directions")


# ----------------------------------------------------------------------------------------------
# node QPs
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NodeQP:
    """The relaxed QP of a mode prefix, in the form of (16)-(17) (see :class:`ModeSequenceQP`).

    ``min w'Hw + 2 w'(F theta + a) + b(theta)`` subject to ``L w <= W - J theta``, with rows
    ``J0 theta <= W0`` and ``E0 theta = e0`` that involve no variable; ``u = U [w; theta; 1]``
    and ``x_j = X[j] [w; theta; 1]`` map back to the inputs and the (relaxed) states.
    ``regularization`` is the multiple of the identity added to a singular ``H`` (0 if none).
    ``children`` lists, for each mode allowed at the first relaxed stage, the rows
    ``C [w; theta; 1] <= 0`` that turn this QP into the child's QP (the mode's region and its
    dynamics at that stage): the child's feasible set is this one's intersected with them.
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
    regularization: float = 0.0
    children: tuple[tuple[int, np.ndarray], ...] = ()


def _eliminate(Eq: np.ndarray, n: int, nt: int) -> tuple[np.ndarray, np.ndarray]:
    """Eliminate ``Eq [y; theta; 1] = 0`` (``n`` variables y): ``[y; theta; 1] = T [w; theta; 1]``.

    Rows that fix one variable each are eliminated by deletion (structure kept); otherwise ``w``
    are coordinates of an orthonormal null-space basis. Returns ``T`` and the rows left on
    ``[theta; 1]`` alone.
    """
    D = n + nt + 1
    if Eq.shape[0] == 0:
        return np.eye(D), np.zeros((0, nt + 1))
    Ey, Er = Eq[:, :n], Eq[:, n:]
    tol = _ZERO_ROW_TOL * (1.0 + np.abs(Eq).max())
    nz = np.abs(Ey) > tol
    pivots = [int(np.flatnonzero(r)[0]) for r in nz if r.sum() == 1]
    if len(pivots) == nz.any(axis=1).sum() and len(set(pivots)) == len(pivots):
        Z = np.delete(np.eye(n), pivots, axis=1)
    else:
        import scipy.linalg

        Z = scipy.linalg.null_space(Ey, rcond=1e-12)
    Pt = -np.linalg.pinv(Ey, rcond=1e-12) @ Er
    residual = Er + Ey @ Pt
    keep = np.abs(residual).max(axis=1) > tol
    nw = Z.shape[1]
    T = np.zeros((D, nw + nt + 1))
    T[:n, :nw] = Z
    T[:n, nw:] = Pt
    T[n:, nw:] = np.eye(nt + 1)
    return T, residual[keep]


def node_qp(problem: HorizonProblem, prefix: tuple[int, ...]) -> NodeQP:
    """Build the relaxed QP of ``prefix`` (0-based modes, ``len(prefix) < N``).

    Stages before ``len(prefix)`` use the prefix's modes (from ``problem.condenser``); later
    stages use :func:`stage_relaxation` of their allowed modes. The cost is (13) of the relaxed
    trajectory, the constraints are the rate limit (10)-(11), the bounds, the prefix's regions,
    the relaxations' rows and the terminal equality (12).
    """
    cond = problem.condenser
    sys, N, nx, nt = problem.system, problem.horizon, problem.system.nx, cond.ntheta
    k = len(prefix)
    if not 0 <= k < N:
        raise ValueError(f"prefix: expected fewer than {N} modes, got {len(prefix)}")
    rel = [_relaxation(problem, j) for j in range(k, N)]
    offs = np.cumsum([0] + [r.nv for r in rel])
    V = int(offs[-1])
    n = N + V
    D = n + nt + 1
    # embed the prefix's coordinates [u; theta; 1] into [u; v; theta; 1]
    S = np.zeros((cond.D, D))
    S[:N, :N] = np.eye(N)
    S[N:, n:] = np.eye(nt + 1)
    node = cond.prefix(prefix)
    Xs = [cond.prefix(prefix[:j]).X @ S for j in range(k + 1)]
    M = S.T @ node.M @ S
    rows = [np.vstack([cond.common_rows, node.rows]) @ S]
    Q, R = problem.Q, problem.R
    one = np.zeros(D)
    one[-1] = 1.0
    Xj = Xs[-1]
    for i, j in enumerate(range(k, N)):
        r = rel[i]
        Uj = np.zeros(D)
        Uj[j] = 1.0
        Vj = np.zeros((r.nv, D))
        Vj[:, N + offs[i]:N + offs[i + 1]] = np.eye(r.nv)
        M = M + Xj.T @ Q @ Xj + R * np.outer(Uj, Uj)
        if r.g.size:
            rows.append(r.Gx @ Xj + np.outer(r.Gu, Uj) + r.Gv @ Vj - np.outer(r.g, one))
        Xj = r.Ax @ Xj + np.outer(r.Bu, Uj) + r.Bv @ Vj + np.outer(r.c, one)
        Xs.append(Xj)
    M = M + Xj.T @ problem.P @ Xj
    rows_all = np.vstack(rows)
    Eq = problem.terminal @ Xj if problem.terminal is not None else np.zeros((0, D))
    T, E0 = _eliminate(Eq, n, nt)
    nw = T.shape[1] - nt - 1
    Mw = T.T @ M @ T
    Mw = 0.5 * (Mw + Mw.T)
    rw = rows_all @ T
    Lall, Jall, Wall = rw[:, :nw], rw[:, nw:nw + nt], -rw[:, -1]
    scale = 1.0 + np.abs(rw).max(axis=1) if rw.size else np.ones(0)
    free = np.abs(Lall).max(axis=1, initial=0.0) > _ZERO_ROW_TOL * scale
    H = Mw[:nw, :nw].copy()
    reg = 0.0
    if nw:
        lam = np.linalg.eigvalsh(H)
        if lam[0] <= 1e-9 * max(1.0, lam[-1]):
            reg = REG_EPS * max(1.0, lam[-1])
            H = H + reg * np.eye(nw)
    # rows that each child (mode i at stage k) adds: region (6) and x_{k+1} = f_i(x_k, u_k)
    children = []
    Uk = np.zeros(D)
    Uk[k] = 1.0
    for i in problem.allowed_modes(k):
        mode = sys.modes[i]
        gap = Xs[k + 1] - (mode.A @ Xs[k] + np.outer(mode.B, Uk) + np.outer(mode.c, one))
        C = np.vstack([mode.Ex @ Xs[k] + np.outer(mode.Eu, Uk) - np.outer(mode.e, one), gap, -gap]) @ T
        C = C[np.abs(C).max(axis=1, initial=0.0) > _ZERO_ROW_TOL * (1.0 + np.abs(C).max(initial=0.0))]
        children.append((i, C))
    return NodeQP(
        sequence=tuple(prefix), H=H, F=Mw[:nw, nw:nw + nt], a=Mw[:nw, -1],
        Y=Mw[nw:nw + nt, nw:nw + nt], y=Mw[nw:nw + nt, -1], c=float(Mw[-1, -1]),
        L=Lall[free], J=Jall[free], W=Wall[free], J0=Jall[~free], W0=Wall[~free],
        E0=E0[:, :nt], e0=-E0[:, -1], U=T[:N], X=np.stack([X @ T for X in Xs]), regularization=reg,
        children=tuple(children),
    )


def _relaxation(problem: HorizonProblem, stage: int) -> StageRelaxation:
    cache = problem.cache.setdefault("bnb_relaxations", {})
    modes = problem.allowed_modes(stage)
    rel = cache.get(modes)
    if rel is None:
        rel = cache[modes] = stage_relaxation(problem.system, modes)
    return rel


# ----------------------------------------------------------------------------------------------
# compiled QPs: one DAQP workspace each, one matrix-vector product per solve
# ----------------------------------------------------------------------------------------------
class _Compiled:
    """A QP of the (16)-(17) form prepared for repeated solves at new ``theta``.

    A solve multiplies one matrix ``K`` by ``s = [t; vec(t t')]`` with ``t = [theta; 1]``; the
    product stacks DAQP's linear term ``2 (F theta + a)`` (n rows), the right-hand side
    ``W - J theta`` (m), ``b(theta)`` (1), the fixed rows ``W0 - J0 theta`` and
    ``e0 - E0 theta``, the children's rows' ``theta`` part, and the ``theta`` part of the
    trajectory ``[u_k .. u_{N-1}; x_k .. x_N]`` (k: the node's depth), which is then
    ``Z w + (K s)[i_ch:]`` together with the children's rows.
    """

    __slots__ = ("sequence", "n", "m", "H2", "L", "K", "i_rhs", "i_off", "i_fix", "i_eq", "i_ch",
                 "fix_tol", "eq_tol", "Z", "model", "leaf", "regularization", "ch_ginv", "ch_tol",
                 "ch_groups", "ch_modes", "n_ch")

    def __init__(self, qp, leaf: bool, depth: int) -> None:
        self.sequence = tuple(qp.sequence)
        self.leaf = leaf
        n, m, nt = qp.H.shape[0], qp.L.shape[0], qp.F.shape[1]
        self.n, self.m = n, m
        H = np.array(qp.H, dtype=float)
        self.regularization = float(getattr(qp, "regularization", 0.0))
        if leaf and n:
            lam = np.linalg.eigvalsh(H)
            if lam[0] <= 1e-9 * max(1.0, lam[-1]):  # pragma: no cover - R > 0 makes leaves definite
                self.regularization = REG_EPS * max(1.0, lam[-1])
                H = H + self.regularization * np.eye(n)
        self.H2 = np.ascontiguousarray(2.0 * H)
        self.L = np.ascontiguousarray(qp.L, dtype=float)
        D = qp.U.shape[1]
        # children's rows (nodes only): C [w; t] <= 0, one dummy row for a child without rows
        ch_rows, ch_starts, ch_modes = [], [], []
        for mode, C in getattr(qp, "children", ()):
            ch_starts.append(sum(r.shape[0] for r in ch_rows))
            ch_modes.append(mode)
            ch_rows.append(C if C.shape[0] else np.zeros((1, D)))
        C = np.vstack(ch_rows) if ch_rows else np.zeros((0, D))
        traj = np.zeros((0, D)) if leaf else np.vstack([qp.U[depth:], qp.X[depth:].reshape(-1, D)])
        lin = np.vstack([np.column_stack([2.0 * qp.F, 2.0 * qp.a]), np.column_stack([-qp.J, qp.W]),
                         np.zeros((1, nt + 1)),
                         np.column_stack([-qp.J0, qp.W0]), np.column_stack([-qp.E0, qp.e0]),
                         C[:, n:], traj[:, n:]])
        quad = np.zeros((lin.shape[0], (nt + 1) ** 2))
        Yhat = np.block([[qp.Y, qp.y[:, None]], [qp.y[None, :], np.array([[qp.c]])]])
        quad[n + m] = Yhat.ravel()
        self.K = np.ascontiguousarray(np.hstack([lin, quad]))
        self.i_rhs = n + m
        self.i_off = n + m
        self.i_fix = n + m + 1 + qp.W0.size
        self.i_eq = self.i_fix + qp.e0.size
        self.i_ch = self.i_eq
        self.n_ch = C.shape[0]
        self.fix_tol = 1e-9 * (1.0 + np.abs(qp.W0))
        self.eq_tol = 1e-9 * (1.0 + np.abs(qp.e0))
        # [children's rows; trajectory] = Z w + (K s)[i_ch:]
        self.Z = np.ascontiguousarray(np.vstack([C[:, :n], traj[:, :n]]))
        if C.shape[0] and n:
            Cw = C[:, :n]
            G = np.einsum("ij,ij->i", Cw, np.linalg.solve(H, Cw.T).T)
            big = np.abs(C).max(axis=1)
            ok = G > 1e-12 * (1.0 + big) ** 2
            ginv = np.where(ok, 1.0 / np.where(ok, G, 1.0), 0.0)
            tol = 1e-9 * (1.0 + np.abs(C).sum(axis=1))
        else:
            ginv = tol = np.zeros(C.shape[0])
        self.ch_ginv = ginv.tolist()
        self.ch_tol = tol.tolist()
        ends = ch_starts[1:] + [C.shape[0]]
        self.ch_groups = tuple(zip(ch_starts, ends))
        self.ch_modes = tuple(ch_modes)
        self.model = None

    def solve(self, s: np.ndarray):
        """``(value, w, K s)`` with the value of (13) including ``b(theta)``; None if infeasible."""
        out = self.K @ s
        n, i_rhs = self.n, self.i_rhs
        if self.i_eq > i_rhs + 1:
            if np.any(out[i_rhs + 1:self.i_fix] < -self.fix_tol):
                return None
            if np.any(np.abs(out[self.i_fix:self.i_eq]) > self.eq_tol):
                return None
        offset = out[i_rhs]
        if n == 0 or self.m == 0:
            res = self._solve_small(out)
            return None if res is None else (res[0] + offset, res[1], out)
        model = self.model
        if model is None:
            import daqp

            model = daqp.Model()
            flag, _ = model.setup(self.H2, out[:n].copy(), self.L, out[n:i_rhs].copy())
            if flag < 0:  # pragma: no cover - H2 is positive definite by construction
                raise SolverError(f"DAQP setup failed (flag {flag}) on a {n}-variable node QP")
            model.settings = {"primal_tol": 1e-9}
            self.model = model
        else:
            model.update(f=out[:n], bupper=out[n:i_rhs])
        x, fval, flag, _ = model.solve()
        if flag == 1 or flag == 2:
            return fval + offset, x, out
        if flag == -1:
            return None
        res = self._fallback(out, flag)
        return None if res is None else (res[0] + offset, res[1], out)

    def _solve_small(self, out: np.ndarray):
        n = self.n
        rhs = out[n:self.i_rhs]
        if n == 0:
            if np.all(rhs >= -1e-9 * (1.0 + np.abs(rhs))):
                return 0.0, np.zeros(0)
            return None
        w = np.linalg.solve(self.H2, -out[:n])  # no constraint rows
        return float(0.5 * w @ self.H2 @ w + out[:n] @ w), w

    def _fallback(self, out: np.ndarray, flag: int):
        """A fresh DAQP solve (no workspace reuse) when the warm workspace reports a failure."""
        import daqp

        n = self.n
        x, fval, flag2, _ = daqp.solve(self.H2, out[:n].copy(), self.L, out[n:self.i_rhs].copy(), primal_tol=1e-9)
        if flag2 in (1, 2):
            return fval, x
        if flag2 == -1:
            return None
        raise SolverError(f"DAQP returned exit flags {flag} and {flag2} on the {n}-variable QP of the mode "
                          f"{'sequence' if self.leaf else 'prefix'} {[s + 1 for s in self.sequence]}")

    def expand(self, w: np.ndarray, out: np.ndarray) -> list[float]:
        """The children's rows ``C [w; t]`` followed by the trajectory
        ``[u_k .. u_{N-1}, x_k (nx), ..., x_N (nx)]`` at the QP's solution (k: the depth)."""
        aux = self.Z @ w
        aux += out[self.i_ch:]
        return aux.tolist()

    def child_bounds(self, value: float, aux: list[float], scale: float) -> list[float]:
        """Lower bounds on the children's QPs from this QP's optimum, without solving them.

        With ``w*`` optimal here and ``lambda*`` its multipliers, the Lagrangian is
        ``value + (w - w*)'H(w - w*)``; a child adds rows ``c'w <= d``, and the dual function
        at ``(lambda*, mu)`` for one added row is ``value + mu (c'w* - d) - mu^2 c'H^-1 c / 4``,
        maximal at ``value + (c'w* - d)_+^2 / c'H^-1 c``: a valid bound by weak duality. The best
        row of each child is taken (its violation reduced by a round-off margin).
        """
        ginv, tol = self.ch_ginv, self.ch_tol
        bounds = []
        for a, b in self.ch_groups:
            gain = 0.0
            for i in range(a, b):
                v = aux[i] - tol[i] * scale
                if v > 0.0:
                    g = v * v * ginv[i]
                    if g > gain:
                        gain = g
            bounds.append(value + gain)
        return bounds


class _Tree:
    """Everything 'bnb' keeps for one problem (in ``problem.cache['bnb']``): compiled QPs."""

    def __init__(self, problem: HorizonProblem) -> None:
        self.problem = problem
        sys = problem.system
        self.N = N = problem.horizon
        self.nx = sys.nx
        self.nodes: dict[tuple[int, ...], _Compiled] = {}
        self.leaves: dict[tuple[int, ...], _Compiled] = {}
        self.allowed = [problem.allowed_modes(j) for j in range(N)]
        self.n_modes = nm = sys.n_modes
        mask = np.zeros((N, nm), dtype=bool)
        for j, modes in enumerate(self.allowed):
            mask[j, list(modes)] = True
        self.mask = mask
        self.A = np.stack([m.A for m in sys.modes])            # (nm, nx, nx)
        self.B = np.stack([m.B for m in sys.modes])            # (nm, nx)
        self.c = np.stack([m.c for m in sys.modes])            # (nm, nx)
        self.regions = [(np.column_stack([m.Ex, m.Eu]), m.e, 1e-7 * (1.0 + np.abs(m.e))) for m in sys.modes]
        self.backlash = None
        if isinstance(sys, BacklashSystem) and nm == 3:
            bl = sys.backlash
            self.backlash = (bl.slope, bl.right, bl.left)
            self.match = self._match_backlash

    def node(self, prefix: tuple[int, ...]) -> _Compiled:
        c = self.nodes.get(prefix)
        if c is None:
            c = self.nodes[prefix] = _Compiled(node_qp(self.problem, prefix), False, len(prefix))
        return c

    def leaf(self, sequence: tuple[int, ...]) -> _Compiled:
        c = self.leaves.get(sequence)
        if c is None:
            c = self.leaves[sequence] = _Compiled(self.problem.condenser.qp(sequence), True, self.N)
        return c

    def match(self, traj: list[float], k: int, guess: bool) -> tuple[bool, list[int]]:
        """Whether the relaxed trajectory from stage ``k`` on is a true one, and its modes.

        Returns ``(realizable, modes)``: ``modes[i]`` is, for stage ``k + i``, the allowed mode
        whose region holds ``(x_j, u_j)`` with the smallest dynamics error (any allowed mode if
        none holds); ``realizable`` says whether each of them reproduces ``x_{j+1}`` (up to
        1e-7 relative). Without ``guess`` the modes may stop at the first failing stage.
        """
        N, nx = self.N, self.nx
        S = N - k
        traj = np.asarray(traj, dtype=float)
        u = traj[:S]
        x = traj[S:].reshape(S + 1, nx)
        xs, xn = x[:-1], x[1:]
        pred = np.einsum("iab,sb->sia", self.A, xs) + self.B[None] * u[:, None, None] + self.c[None]
        err = np.abs(pred - xn[:, None, :]).max(axis=2)                      # (S, nm)
        scale = 1.0 + np.abs(xn).max(axis=1)
        inside = self.mask[k:N].copy()
        xu = np.column_stack([xs, u])
        for i, (G, e, tol) in enumerate(self.regions):
            if e.size:
                inside[:, i] &= np.all(xu @ G.T <= e + tol, axis=1)
        score = np.where(inside, err, np.inf)
        best = np.argmin(score, axis=1)
        none = ~inside.any(axis=1)
        if none.any():
            alt = np.where(self.mask[k:N], err, np.inf).argmin(axis=1)
            best = np.where(none, alt, best)
        ok = score[np.arange(S), best] <= 1e-7 * scale
        return bool(ok.all()), best.tolist()

    def _match_backlash(self, traj: list[float], k: int, guess: bool) -> tuple[bool, list[int]]:
        """:meth:`match` for the backlash: only ``z`` switches, ``z+ = B(z, u)`` of (3) decides."""
        m, r, l = self.backlash
        S = self.N - k
        u = traj[:S]
        z = traj[S::self.nx]
        allowed = self.allowed
        realizable = True
        modes = []
        for i in range(S):
            zi, ui, v = z[i], u[i], z[i + 1]
            lo, hi = m * (ui - r), m * (ui - l)
            tol = 1e-7 * (1.0 + abs(v) + abs(zi))
            ok = allowed[k + i]
            if zi >= hi - tol and 0 in ok:
                mode, pred = 0, hi
            elif zi <= lo + tol and 2 in ok:
                mode, pred = 2, lo
            elif lo - tol <= zi <= hi + tol and 1 in ok:
                mode, pred = 1, zi
            else:  # no allowed region holds (z, u): the allowed mode closest to v
                mode, pred = min((abs(p - v), md) for md, p in ((0, hi), (1, zi), (2, lo)) if md in ok)[1], None
            modes.append(mode)
            if pred is None or abs(pred - v) > tol:
                realizable = False
                if not guess:
                    break
        return realizable, modes


def _tree(problem: HorizonProblem) -> _Tree:
    tree = problem.cache.get(_CACHE_KEY)
    if tree is None:
        tree = problem.cache[_CACHE_KEY] = _Tree(problem)
    return tree


def _incumbents(problem: HorizonProblem, incumbent) -> list[tuple[int, ...]]:
    """Validate the ``incumbent`` option: one sequence or several, 1-based modes, allowed ones."""
    if incumbent is None:
        return []
    arr = incumbent
    if isinstance(arr, np.ndarray):
        arr = arr.tolist()
    try:
        seqs = list(arr)
    except TypeError:
        raise ModelError(f"incumbent: expected a mode sequence (N = {problem.horizon} mode numbers) or a list "
                         f"of them, got {incumbent!r}") from None
    if seqs and not isinstance(seqs[0], (list, tuple, np.ndarray)):
        seqs = [seqs]
    out = []
    for s in seqs:
        s = list(np.asarray(s).tolist()) if isinstance(s, np.ndarray) else list(s)
        if len(s) != problem.horizon:
            raise ModelError(f"incumbent: expected mode sequences of length N = {problem.horizon}, got {s!r}")
        seq = []
        for j, m in enumerate(s):
            if isinstance(m, bool) or not isinstance(m, (int, np.integer)) and not (isinstance(m, float) and m.is_integer()):
                raise ModelError(f"incumbent: expected integer mode numbers (1-based), got {m!r} in {s!r}")
            if int(m) - 1 not in problem.allowed_modes(j):
                raise ModelError(f"incumbent: mode {int(m)} is not allowed at stage {j} (allowed: "
                                 f"{[i + 1 for i in problem.allowed_modes(j)]}) in {s!r}")
            seq.append(int(m) - 1)
        out.append(tuple(seq))
    return out


def solve_bnb(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
              incumbent=None, max_nodes: int | None = None, **options) -> Solution:
    """Exact branch and bound over mode prefixes with relaxed-stage QP bounds (DAQP).

    Parameters
    ----------
    solver : {'daqp'}, optional
        The QP backend (only DAQP: node workspaces are kept between solves).
    incumbent : sequence of int, or list of them, optional
        Mode sequences (1-based modes, length N) solved first for an upper bound, e.g. the
        previous step's optimal sequence shifted by one. They change the work, not the result.
    max_nodes : int, optional
        Stop after this many nodes with the best sequence found (status 'user_limit'), or raise
        :class:`SolverError` if none was found.

    Returns
    -------
    Solution
        ``n_qp`` QPs solved; ``extra['nodes']`` nodes processed, ``extra['child_pruned']``
        children pruned by their dual bound without a QP, ``extra['lower_bound']`` the root bound,
        ``extra['qp_value']`` the optimal QP value, ``extra['incumbent_value']`` the first upper
        bound, ``extra['regularization']`` the largest Hessian regularization used.

    Raises
    ------
    InfeasibleError
        When no allowed mode sequence is feasible.
    ModelError
        For bad options.
    """
    check_options("bnb", options, ())
    if solver not in (None, "daqp"):
        raise ModelError(f"solver: expected 'daqp' (or None) for method 'bnb', got {solver!r}")
    if max_nodes is not None and (isinstance(max_nodes, bool) or not isinstance(max_nodes, (int, np.integer))
                                  or max_nodes < 1):
        raise ModelError(f"max_nodes: expected a positive integer, got {max_nodes!r}")
    seeds = _incumbents(problem, incumbent)
    tree = _tree(problem)
    t0 = time.perf_counter()
    t = np.append(theta, 1.0)
    s = np.concatenate([t, np.outer(t, t).ravel()])
    scale = float(np.abs(t).max())
    N = tree.N
    allowed = tree.allowed
    best_value, best, cut = np.inf, None, np.inf
    n_qp = nodes = child_pruned = 0
    solved_leaves: set[tuple[int, ...]] = set()
    max_reg = 0.0

    def try_leaf(seq):
        nonlocal best_value, best, cut, n_qp, max_reg
        if seq in solved_leaves:
            return None
        solved_leaves.add(seq)
        leaf = tree.leaf(seq)
        res = leaf.solve(s)
        n_qp += 1
        if res is None:
            return None
        max_reg = max(max_reg, leaf.regularization)
        if res[0] < best_value:
            best_value, best = res[0], (leaf, res[1])
            cut = best_value - PRUNE_TOL * max(1.0, abs(best_value))
        return res[0]

    for seq in seeds:
        try_leaf(seq)
    first_ub = best_value
    root_bound = None
    order = 0
    heap: list[tuple[float, int, tuple[int, ...]]] = [(-np.inf, 0, ())]
    status = "optimal"
    while heap:
        bound, _, prefix = heapq.heappop(heap)
        if bound >= cut:
            break
        if max_nodes is not None and nodes >= max_nodes:
            status = "user_limit"
            break
        nodes += 1
        k = len(prefix)
        if k == N:
            try_leaf(prefix)
            continue
        node = tree.node(prefix)
        res = node.solve(s)
        n_qp += 1
        if res is None:
            continue
        value, w, out = res
        if node.regularization > max_reg:
            max_reg = node.regularization
        if root_bound is None:
            root_bound = value
        if value >= cut:
            continue
        aux = node.expand(w, out)
        nch = node.n_ch
        realizable, modes = tree.match(aux[nch:], k, best is None)
        if realizable or best is None:
            leaf_value = try_leaf(prefix + tuple(modes))
            if first_ub == np.inf:
                first_ub = best_value
            if realizable and leaf_value is not None and leaf_value <= value + PRUNE_TOL * max(1.0, abs(value)):
                continue  # the relaxed optimum is a true trajectory: the node is closed
        bounds = node.child_bounds(value, aux, scale)
        guess = modes[0]
        # ties on the bound pop last-in first (depth first), the guessed mode first
        for mode, cb in zip(node.ch_modes, bounds):
            if cb >= cut:
                child_pruned += 1
            elif mode != guess:
                order += 1
                heapq.heappush(heap, (cb, -order, prefix + (mode,)))
        for mode, cb in zip(node.ch_modes, bounds):
            if mode == guess and cb < cut:
                order += 1
                heapq.heappush(heap, (cb, -order, prefix + (mode,)))
    elapsed = time.perf_counter() - t0
    if best is None:
        if status == "user_limit":
            raise SolverError(f"bnb: no feasible mode sequence found within max_nodes = {max_nodes} nodes")
        raise_infeasible(problem, theta, f"branch and bound over the {problem.n_sequences} mode sequences "
                                         f"found none feasible")
    leaf, w = best
    qp = problem.condenser.qp(leaf.sequence)
    extra = {"nodes": nodes, "child_pruned": child_pruned, "lower_bound": root_bound, "qp_value": best_value,
             "incumbent_value": first_ub, "regularization": max_reg}
    return finish(problem, theta, qp.inputs(w, theta), leaf.sequence, method="bnb", solver="daqp",
                  status=status, solve_time=elapsed, n_sequences=problem.n_sequences, n_qp=n_qp, extra=extra)


# ----------------------------------------------------------------------------------------------
# closed loop with warm starts
# ----------------------------------------------------------------------------------------------
class BnBController:
    """Receding-horizon control by 'bnb', warm-started with the previous plan shifted by one.

    At each step the previous optimal mode sequence ``(s_0, ..., s_{N-1})`` becomes the
    incumbent candidates ``(s_1, ..., s_{N-1}, i)`` for every mode ``i`` allowed at the last
    stage. The incumbents only change how many nodes the search visits; the result is the exact
    optimum (the same as a cold solve).

    Parameters
    ----------
    problem : HorizonProblem
    warm_start : bool
        Use the shifted previous plan (default); False gives cold solves.
    name : str
        Label in simulation frames.
    **options
        Further options of :func:`solve_bnb` (e.g. ``max_nodes``).
    """

    def __init__(self, problem: HorizonProblem, warm_start: bool = True, name: str = "bnb", **options) -> None:
        if not isinstance(problem, HorizonProblem):
            raise ModelError(f"problem: expected a HorizonProblem, got {type(problem).__name__}")
        if "incumbent" in options:
            raise ModelError("incumbent: set by BnBController itself from the previous plan; do not pass it")
        check_options("bnb", options, ("max_nodes",))
        self.problem = problem
        self.warm_start = bool(warm_start)
        self.options = options
        self.name = name
        self.Q, self.R = problem.Q, problem.R
        self.previous: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous plan."""
        self.previous = None

    def candidates(self) -> list[tuple[int, ...]] | None:
        """The incumbent sequences (1-based) for the next step, or None without a plan."""
        if not self.warm_start or self.previous is None:
            return None
        p = self.problem
        head = [int(m) for m in self.previous[1:]]
        out = []
        for i in p.allowed_modes(p.horizon - 1):
            seq = head + [i + 1]
            if all(seq[j] - 1 in p.allowed_modes(j) for j in range(p.horizon)):
                out.append(tuple(seq))
        return out or None

    def __call__(self, x, u_prev) -> ControlStep:
        try:
            sol = self.problem.solve(x, u_prev, method="bnb", incumbent=self.candidates(), **self.options)
        except Exception:
            self.previous = None
            raise
        self.previous = np.asarray(sol.modes, dtype=int)
        return ControlStep(sol.first_input, sol.solve_time, _modes_str(sol.modes), sol,
                           {"nodes": sol.extra["nodes"], "n_qp": sol.n_qp})
