"""Method 'bnb': exact best-first branch and bound over mode prefixes (the enumeration tree).

A node of the tree is a mode prefix ``(s_0, ..., s_{k-1})``; its lower bound is the optimal
value of a convex QP in which stages ``0 .. k-1`` follow the prefix's modes exactly (dynamics and
regions (6)) and every later stage follows a *relaxation* valid in every allowed mode
(:func:`stage_relaxation`).

Relaxation (why the bound is valid)
-----------------------------------
For the backlash (Section 2) a relaxed stage keeps ``z_{j+1} = v_j`` and the plant
``xi_{j+1} = A xi_j + B v_j`` exactly and replaces (3) by the band

    m (u_j - r) <= v_j <= m (u_j - l),

which every mode satisfies: mode 1 has ``v = m(u - l)`` and ``m(u - l) <= z``, hence
``v >= m(u - r)``; mode 3 symmetrically; mode 2 has ``v = z`` with ``z`` in the band. So each
true trajectory that completes the prefix is feasible for the node's QP, with the same inputs,
states and therefore the same cost (13); the QP's minimum is a lower bound on the cost of every
sequence below the node. The band is the convex hull of the graph of (3) over all ``z``: the
tightest relaxation that forgets ``z_j``. For a general PWA system a relaxed stage keeps the
directions ``K`` in which all allowed modes' successors agree (``K x+ = K(A_i x + B_i u + c_i)``
for every ``i``: exact equalities) and leaves the other state rows free. The relaxed stages'
costs are kept: they are the true cost of the relaxed trajectory, and the relaxation only
enlarges the feasible set, so nothing about the cost-to-go has to be bounded separately. A
stage with one allowed mode is not relaxed.

Lifted coordinates
------------------
Every QP of the tree is written in the same variables ``w = [u_0 .. u_{N-1}; v]``, with ``v``
the relaxation variables of every stage (for the backlash ``v_j = z_{j+1}``). The states are the
same affine maps of ``[w; theta; 1]`` at every node, so the cost ``w'Hw + 2 w'(F theta + a) +
b(theta)`` is *one* quadratic for the whole tree: per step ``F theta + a`` and ``b(theta)`` are
computed once. A node only selects rows: the rate limit (10)-(11) and bounds, the prefix's
regions and the equalities ``v_j = f_{s_j}(x_j, u_j)`` of its exact stages, the relaxation rows
of the others, and the terminal equality (12). A leaf is the node with every stage exact: the
QP (16)-(17) of its sequence before the elimination of (12) (``leaves='condensed'`` solves the
condenser's :class:`~hybridmpc.condense.ModeSequenceQP` instead; the two agree). Node data are
row blocks cut from per-problem tables (no condensing per node), kept in ``problem.cache``, and
each node keeps a :class:`daqp.Model` (factorizations done once) that only receives the linear
term and the right-hand side at a solve.

Search
------
Best first, lazy: a node's QP is solved when it is popped, and it is not popped once its key
reaches the incumbent. A child's key is a bound obtained from its parent's optimum without a
QP: the child adds rows ``c'w <= d`` (its mode's region and dynamics at the branching stage) to
the parent's QP, and by weak duality, with the parent's multipliers kept,
``value + (c'w* - d)_+^2 / (c'H^-1 c)`` bounds the child (best row; :meth:`_Lifted.child_bounds`).
When the relaxed optimum of a node is a true trajectory (each relaxed stage reproduces
``x_{j+1} = f_i(x_j, u_j)`` for a mode ``i`` whose region holds ``(x_j, u_j)``), its leaf is
solved at once and closes the node (near an equilibrium the root closes the search with two
QPs). Best first expands exactly the nodes whose key is below the optimum, whatever the
incumbent; the ``incumbent`` option (e.g. the previous plan shifted, :class:`BnBController`)
and, when ``max_nodes`` or ``time_limit`` may stop the search, the leaf whose modes best match
the first relaxed optimum give a feasible answer early, they do not cut nodes.

Engines
-------
The search runs compiled by default (``engine='compiled'``, :mod:`._kernel`): the same tables,
order, child bounds, realizability test and pruning rule in one numba call, with every node QP
solved by the Goldfarb–Idnani dual method (:mod:`._activeset`) on the lifted Hessian, factored
once per problem. ``engine='python'`` is the search below in Python with one DAQP workspace per
node; it is the fallback whenever the kernel reports a numerical failure or no feasible
sequence, or its answer does not survive re-simulation. Measured with
``python benchmarks/bnb_engines.py`` (15 states, the two engines interleaved): the Python search
takes about 2× the compiled one's time at N = 5, 1.2× at N = 10 and 0.86–1.0× at N = 15 (two
runs), where the node QPs have 30 variables and DAQP's per-node workspaces (warm from the
node's previous solve) are as fast as the compiled solver.

Exactness: a node is pruned when its bound is at least ``UB - 1e-9 max(1, |UB|)``; the cost is
within 1e-9 relative of the optimum over the allowed sequences (the exact 3^N problem by
default). The heuristics (realizability, incumbents, order) change the work, never the pruning
test. Where the lifted Hessian is singular (a relaxed state without cost, e.g. ``x_N`` with no
terminal weight), ``1e-10 lambda_max`` is added on its null space only; node bounds then exceed
the unregularized ones by at most ``1e-10 lambda_max |P_null w*|^2`` (reported as
``extra['regularization']``) and leaves default to the condensed QPs, which are strictly convex.
"""

from __future__ import annotations

import functools
import heapq
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..control import ControlStep, _modes_str
from ..errors import ModelError, SolverError
from ..problem import HorizonProblem, Solution
from ..systems import BacklashSystem, PWASystem
from ._common import check_options, finish, raise_infeasible

__all__ = ["solve_bnb", "BnBController", "prepare", "StageRelaxation", "stage_relaxation", "PRUNE_TOL"]

_ZERO_ROW_TOL = 1e-12
#: Relative pruning tolerance: a node is pruned when its bound reaches UB - PRUNE_TOL max(1, |UB|).
PRUNE_TOL = 1e-9
#: Regularization added on the null space of a singular lifted Hessian, relative to its largest eigenvalue.
REG_EPS = 1e-10
#: DAQP's primal feasibility tolerance (as in :func:`hybridmpc.qp.solve_qp`).
PRIMAL_TOL = 1e-9
_CACHE_KEY = "bnb"
LEAF_KINDS = ("lifted", "condensed")
ENGINES = ("auto", "compiled", "python")
#: Nodes (and, separately, leaves) kept with their DAQP workspaces per problem (about 30 kB each
#: at N = 15); past it the cache is emptied and refilled on demand.
MAX_CACHED = 20000


# ----------------------------------------------------------------------------------------------
# relaxation of one stage
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StageRelaxation:
    """A convex outer model of one stage, valid in every allowed mode.

    ``x_{j+1} = Ax x_j + Bu u_j + Bv v_j + c`` with auxiliary variables ``v_j = S x_{j+1}``
    (``nv`` of them) and ``Gx x_j + Gu u_j + Gv v_j <= g``. Every true transition of an allowed
    mode is such a transition for some ``v_j``, and mode ``i`` is the relaxed transition with
    ``v_j = S (A_i x_j + B_i u_j + c_i)``.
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
    S: np.ndarray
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
                               m.e, np.zeros((0, nx)), "exact")
    if isinstance(system, BacklashSystem):
        bl, plant = system.backlash, system.plant
        mm, r, l = bl.slope, bl.right, bl.left
        Ax = np.zeros((nx, nx))
        Ax[1:, 1:] = plant.A
        Bv = np.concatenate([[1.0], plant.B])[:, None]
        Gx = np.zeros((2, nx))
        return StageRelaxation(1, Ax, np.zeros(nx), Bv, np.zeros(nx), Gx, np.array([-mm, mm]),
                               np.array([[1.0], [-1.0]]), np.array([-mm * l, mm * r]), np.eye(nx)[:1], "band")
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
                           np.eye(nx)[switched], "agreeing-directions")


def _relaxation(problem: HorizonProblem, stage: int) -> StageRelaxation:
    cache = problem.cache.setdefault("bnb_relaxations", {})
    modes = problem.allowed_modes(stage)
    rel = cache.get(modes)
    if rel is None:
        rel = cache[modes] = stage_relaxation(problem.system, modes)
    return rel


def _independent(E: np.ndarray, n: int) -> np.ndarray:
    """Equalities ``E zeta = 0`` rewritten so that their first ``n`` columns are independent.

    DAQP needs independent equality rows; dependent ones (e.g. ``z_N = z_{N-1}`` and ``z_N = 0``
    with ``z_{N-1}`` a state of the prefix) are replaced by rows on ``[theta; 1]`` alone, an
    equivalent system (a rotation of the rows by the left singular vectors of the variable part).
    """
    if E.shape[0] <= 1:
        return E
    U, sv, _ = np.linalg.svd(E[:, :n])
    rank = int(np.sum(sv > 1e-10 * max(1.0, sv.max(initial=0.0))))
    if rank == E.shape[0]:
        return E
    R = U.T @ E
    R[rank:, :n] = 0.0
    return R


# ----------------------------------------------------------------------------------------------
# the lifted tables of one problem
# ----------------------------------------------------------------------------------------------
class _Lifted:
    """Per-problem tables in the lifted coordinates ``zeta = [u (N); v (V); theta; 1]``.

    Row blocks are ``(k, D)`` arrays ``G`` meaning ``G zeta <= 0`` (inequalities) or
    ``G zeta = 0`` (equalities).
    """

    def __init__(self, problem: HorizonProblem) -> None:
        cond = problem.condenser
        sys = problem.system
        self.problem = problem
        self.N = N = problem.horizon
        self.nx = nx = sys.nx
        self.nt = nt = cond.ntheta
        self.allowed = [problem.allowed_modes(j) for j in range(N)]
        rel = [_relaxation(problem, j) for j in range(N)]
        voff = np.concatenate([[0], np.cumsum([r.nv for r in rel])]).astype(int) + N
        self.n = n = int(voff[-1])
        self.D = D = n + nt + 1
        one = np.zeros(D)
        one[-1] = 1.0
        X = np.zeros((N + 1, nx, D))
        X[0][:, n + 1:n + 1 + nx] = np.eye(nx)
        Us = np.eye(D)[:N]
        M = np.zeros((D, D))
        self.relax, self.region, self.gap = [], [], []
        for j, r in enumerate(rel):
            Vj = np.eye(D)[voff[j]:voff[j + 1]]
            Uj = Us[j]
            M += X[j].T @ problem.Q @ X[j] + problem.R * np.outer(Uj, Uj)
            X[j + 1] = r.Ax @ X[j] + np.outer(r.Bu, Uj) + r.Bv @ Vj + np.outer(r.c, one)
            self.relax.append(r.Gx @ X[j] + np.outer(r.Gu, Uj) + r.Gv @ Vj - np.outer(r.g, one))
            reg, gap = {}, {}
            for i in self.allowed[j]:
                mode = sys.modes[i]
                reg[i] = mode.Ex @ X[j] + np.outer(mode.Eu, Uj) - np.outer(mode.e, one)
                # v_j = S f_i(x_j, u_j): nv independent rows (the other directions agree already)
                gap[i] = r.S @ (X[j + 1] - (mode.A @ X[j] + np.outer(mode.B, Uj) + np.outer(mode.c, one)))
            self.region.append(reg)
            self.gap.append(gap)
        M += X[N].T @ problem.P @ X[N]
        M = 0.5 * (M + M.T)
        cr = cond.common_rows
        common = np.zeros((cr.shape[0], D))
        common[:, :N] = cr[:, :N]
        common[:, n:] = cr[:, N:]
        self.common = common
        self.term = problem.terminal @ X[N] if problem.terminal is not None else np.zeros((0, D))
        self.X = X
        H = M[:n, :n].copy()
        lam, V = np.linalg.eigh(H)
        null = lam <= 1e-9 * max(1.0, lam[-1])
        self.regularization = 0.0
        if null.any():
            self.regularization = REG_EPS * max(1.0, lam[-1])
            H = H + self.regularization * (V[:, null] @ V[:, null].T)
        self.H = H
        self.H2 = np.ascontiguousarray(2.0 * H)
        self.Kf = np.ascontiguousarray(2.0 * M[:n, n:])       # f = 2 (F theta + a) = Kf t
        self.Yhat = np.ascontiguousarray(M[n:, n:])           # b(theta) = t' Yhat t
        self.KfY = np.ascontiguousarray(np.vstack([self.Kf, self.Yhat]))
        Hinv = np.linalg.inv(H)
        # per branching stage k: the children's rows, then the trajectory [u_k..u_{N-1}; x_k..x_N]
        self.Zw, self.Zt, self.groups, self.child_modes, self.ginv, self.ctol, self.n_ch = [], [], [], [], [], [], []
        for k in range(N):
            blocks, groups, modes = [], [], []
            for i in self.allowed[k]:
                gap = self.gap[k][i]
                C = np.vstack([self.region[k][i], gap, -gap])
                if not C.shape[0]:
                    C = np.zeros((1, D))
                groups.append((sum(b.shape[0] for b in blocks), sum(b.shape[0] for b in blocks) + C.shape[0]))
                modes.append(i)
                blocks.append(C)
            C = np.vstack(blocks)
            Cw = C[:, :n]
            G = np.einsum("ij,ij->i", Cw, Cw @ Hinv)
            big = np.abs(C).max(axis=1)
            ginv = np.where(G > 1e-12 * (1.0 + big) ** 2, 1.0 / np.maximum(G, 1e-300), 0.0)
            # a row with no variable and a violation is an infeasible child
            zero_w = np.abs(Cw).max(axis=1, initial=0.0) <= _ZERO_ROW_TOL * (1.0 + big)
            ginv[zero_w & (big > 0)] = np.inf
            traj = np.vstack([Us[k:], X[k:].reshape(-1, D)])
            Z = np.vstack([C, traj])
            self.Zw.append(np.ascontiguousarray(Z[:, :n]))
            self.Zt.append(np.ascontiguousarray(Z[:, n:]))
            self.groups.append(tuple(groups))
            self.child_modes.append(tuple(modes))
            self.ginv.append(ginv.tolist())
            self.ctol.append((1e-9 * (1.0 + np.abs(C).sum(axis=1))).tolist())
            self.n_ch.append(C.shape[0])

        # every block split once into rows with variables (A w <= / = Rt t) and rows without
        self.s_common = self._split(self.common)
        self.s_relax = [self._split(b) for b in self.relax]
        self.s_region = [{i: self._split(b) for i, b in d.items()} for d in self.region]
        self.s_gap = [{i: self._split(b) for i, b in d.items()} for d in self.gap]
        self.s_term = self._split(self.term)

    def _split(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.n
        big = np.abs(rows).max(axis=1, initial=0.0)
        zero = np.abs(rows[:, :n]).max(axis=1, initial=0.0) <= _ZERO_ROW_TOL * (1.0 + big)
        return rows[~zero, :n], -rows[~zero, n:], -rows[zero, n:]

    def rows(self, prefix: tuple[int, ...]) -> tuple[list, list]:
        """The split row blocks of the node (or leaf) ``prefix``: inequalities, equalities."""
        k = len(prefix)
        ineq = [self.s_common] + [self.s_region[j][s] for j, s in enumerate(prefix)] + self.s_relax[k:]
        eq = [self.s_gap[j][s] for j, s in enumerate(prefix)] + [self.s_term]
        return ineq, eq

    def child_bounds(self, k: int, value: float, aux: list[float], scale: float) -> list[float]:
        """Lower bounds on the children of a node at depth ``k`` from the node's optimum ``w*``.

        With the node's multipliers ``lambda*`` the Lagrangian equals ``value + (w - w*)'H(w -
        w*)``. A child adds rows ``c'w <= d``; the dual function at ``(lambda*, mu)`` for one
        row is ``value + mu (c'w* - d) - mu^2 c'H^-1 c / 4``, largest at
        ``value + (c'w* - d)_+^2 / c'H^-1 c``: a lower bound by weak duality. Each child takes
        its best row, the violation reduced by a round-off margin. (Combining the rows with the
        exact small NNQP was measured: no gain on the backlash.)
        """
        ginv, tol = self.ginv[k], self.ctol[k]
        bounds = []
        for a, b in self.groups[k]:
            gain = 0.0
            for i in range(a, b):
                v = aux[i] - tol[i] * scale
                if v > 0.0:
                    g = v * v * ginv[i]
                    if g > gain:
                        gain = g
            bounds.append(value + gain)
        return bounds


class _Solve:
    """The per-step data shared by every QP of the tree at one ``theta``."""

    __slots__ = ("t", "f", "offset", "scale", "zt")

    def __init__(self, lifted: _Lifted, theta: np.ndarray) -> None:
        t = np.empty(theta.size + 1)
        t[:-1] = theta
        t[-1] = 1.0
        self.t = t
        out = lifted.KfY @ t
        n = lifted.n
        self.f = out[:n]
        self.offset = float(out[n:] @ t)
        self.scale = max(1.0, max(map(abs, theta.tolist())))
        self.zt = [None] * lifted.N


class _QP:
    """A node or lifted leaf: the lifted QP with the rows of ``prefix``, solved by DAQP."""

    __slots__ = ("sequence", "depth", "A", "Rt", "sense", "fix", "fix_eq", "fix_tol", "model", "lifted",
                 "independent")

    def __init__(self, lifted: _Lifted, prefix: tuple[int, ...]) -> None:
        self.sequence = prefix
        self.depth = len(prefix)
        self.lifted = lifted
        self.independent = False
        self._build(*lifted.rows(prefix))

    def _build(self, ineq: list, eq: list) -> None:
        """Stack the split blocks: ``A w <= Rt t`` then ``A w = Rt t`` (DAQP sense 5), and the
        rows without variables, ``fix t >= 0`` (``= 0`` where ``fix_eq``)."""
        A = [b[0] for b in ineq] + [b[0] for b in eq]
        Rt = [b[1] for b in ineq] + [b[1] for b in eq]
        fi = [b[2] for b in ineq]
        fe = [b[2] for b in eq]
        mi = sum(a.shape[0] for a in A[:len(ineq)])
        self.A = np.ascontiguousarray(np.vstack(A))
        self.Rt = np.ascontiguousarray(np.vstack(Rt))
        sense = np.zeros(self.A.shape[0], dtype=np.intc)
        sense[mi:] = 5
        self.sense = sense
        fix = np.vstack(fi + fe)
        self.fix = np.ascontiguousarray(fix) if fix.shape[0] else None
        self.fix_eq = np.arange(fix.shape[0]) >= sum(f.shape[0] for f in fi)
        self.fix_tol = 1e-9 * (1.0 + np.abs(fix).sum(axis=1))
        self.model = None

    def _make_independent(self) -> None:
        """Rewrite dependent equalities (DAQP exit flag -6) as an equivalent independent set."""
        lifted = self.lifted
        eq = self.sense == 5
        rows = np.hstack([self.A[eq], -self.Rt[eq]])
        ineq_rows = (self.A[~eq], self.Rt[~eq], np.zeros((0, self.Rt.shape[1])))
        fix_i = self.fix[~self.fix_eq] if self.fix is not None else np.zeros((0, self.Rt.shape[1]))
        fix_e = self.fix[self.fix_eq] if self.fix is not None else np.zeros((0, self.Rt.shape[1]))
        eq_rows = lifted._split(_independent(rows, lifted.n))
        self._build([ineq_rows, (np.zeros((0, lifted.n)), np.zeros((0, self.Rt.shape[1])), fix_i)],
                    [eq_rows, (np.zeros((0, lifted.n)), np.zeros((0, self.Rt.shape[1])), fix_e)])
        self.independent = True

    def solve(self, ctx: _Solve):
        """``(value, w)``: the optimal value of (13) over the node's set and the lifted ``w``; None
        if the set is empty."""
        model = self.model
        if model is None or self.fix is not None:
            return self._first_or_checked(ctx)
        rhs = self.Rt @ ctx.t  # the hot path: a workspace and no variable-free rows
        model.update(f=ctx.f, bupper=rhs)
        x, fval, flag, _ = model.solve()
        if flag == 1 or flag == 2:
            return fval + ctx.offset, x
        return self._failed(ctx, rhs, flag)

    def _first_or_checked(self, ctx: _Solve):
        """:meth:`solve` with the workspace set up on first use and the variable-free rows checked."""
        t = ctx.t
        if self.model is None and not self.independent and np.any(self.sense == 5):
            # equalities can be dependent (the all-dead-zone leaf chains v_j = z_j from z_0 to
            # z_N = 0); DAQP only reports that (flag -6) when they disagree, and otherwise drops
            # one silently, so reduce them to an independent set before the first setup
            self._make_independent()
        if self.fix is not None:
            r = self.fix @ t
            tol = self.fix_tol * ctx.scale
            if np.any((r < -tol) | (self.fix_eq & (np.abs(r) > tol))):
                return None
        rhs = self.Rt @ t
        model = self.model
        if model is None:
            import daqp

            model = daqp.Model()
            flag, _ = model.setup(self.lifted.H2, ctx.f.copy(), self.A, rhs, None, self.sense)
            if flag == -6 and not self.independent:
                self._make_independent()
                return self._first_or_checked(ctx)
            if flag < 0:  # pragma: no cover - H2 is positive definite by construction
                raise SolverError(f"DAQP setup failed (flag {flag}) on the QP of {self._name()}")
            model.settings = {"primal_tol": PRIMAL_TOL}
            self.model = model
        else:
            model.update(f=ctx.f, bupper=rhs)
        x, fval, flag, _ = model.solve()
        if flag == 1 or flag == 2:
            return fval + ctx.offset, x
        return self._failed(ctx, rhs, flag)

    def _failed(self, ctx: _Solve, rhs: np.ndarray, flag: int):
        """DAQP did not report an optimum: infeasible (None), or retried / handed to Clarabel."""
        if flag == -1 and not self.lifted.regularization:
            return None
        # with a regularised (ill-conditioned) Hessian DAQP's 'infeasible' is not trusted:
        # Clarabel decides (below)
        if flag == -6 and not self.independent:
            self._make_independent()
            return self._first_or_checked(ctx)
        return self._fallback(ctx, rhs, flag)

    def _name(self) -> str:
        kind = "mode sequence" if self.depth == self.lifted.N else "mode prefix"
        return f"the {kind} {[s + 1 for s in self.sequence]}"

    def _fallback(self, ctx: _Solve, rhs: np.ndarray, flag: int):
        """Clarabel on the same QP (equalities as two inequalities) when DAQP reports a failure."""
        from ..qp import solve_qp

        eq = self.sense == 5
        L = np.vstack([self.A, -self.A[eq]])
        b = np.concatenate([rhs, -rhs[eq]])
        res = solve_qp(self.lifted.H, 0.5 * ctx.f, L, b, solver="clarabel")
        if res.status == "optimal":
            return res.value + ctx.offset, res.w
        if res.status == "infeasible":
            return None
        raise SolverError(f"DAQP (exit flag {flag}) and Clarabel ({res.status}) failed on the QP of "
                          f"{self._name()}")  # pragma: no cover

    def inputs(self, w: np.ndarray, ctx: _Solve) -> np.ndarray:
        return np.asarray(w[:self.lifted.N], dtype=float)


class _CondensedLeaf:
    """A leaf solved as the condenser's :class:`~hybridmpc.condense.ModeSequenceQP` (16)-(17)."""

    __slots__ = ("sequence", "qp", "H2", "L", "K", "n", "m", "nt", "i_fix", "i_eq", "fix_tol", "eq_tol", "model")

    def __init__(self, problem: HorizonProblem, sequence: tuple[int, ...]) -> None:
        qp = problem.condenser.qp(sequence)
        self.sequence = sequence
        self.qp = qp
        n, m, nt = qp.H.shape[0], qp.L.shape[0], qp.F.shape[1]
        self.n, self.m, self.nt = n, m, nt
        self.H2 = np.ascontiguousarray(2.0 * qp.H)
        self.L = np.ascontiguousarray(qp.L)
        # [f; rhs; fixed rows; equalities] = K t, t = [theta; 1]
        self.K = np.ascontiguousarray(np.vstack([
            np.column_stack([2.0 * qp.F, 2.0 * qp.a]), np.column_stack([-qp.J, qp.W]),
            np.column_stack([-qp.J0, qp.W0]), np.column_stack([-qp.E0, qp.e0])]))
        self.i_fix = n + m + qp.W0.size
        self.i_eq = self.i_fix + qp.e0.size
        self.fix_tol = 1e-9 * (1.0 + np.abs(qp.W0))
        self.eq_tol = 1e-9 * (1.0 + np.abs(qp.e0))
        self.model = None

    def solve(self, ctx: _Solve):
        t = ctx.t
        out = self.K @ t
        n, m = self.n, self.m
        if self.i_eq > n + m:
            if np.any(out[n + m:self.i_fix] < -self.fix_tol) or np.any(np.abs(out[self.i_fix:]) > self.eq_tol):
                return None
        offset = self.qp.offset(t[:-1])
        if n == 0 or m == 0:
            from ..qp import solve_qp

            res = solve_qp(self.H2 / 2.0, out[:n] / 2.0, self.L, out[n:n + m], solver="daqp")
            return None if res.status != "optimal" else (res.value + offset, res.w)
        if self.model is None:
            import daqp

            self.model = daqp.Model()
            self.model.setup(self.H2, out[:n].copy(), self.L, out[n:n + m].copy())
            self.model.settings = {"primal_tol": PRIMAL_TOL}
        else:
            self.model.update(f=out[:n], bupper=out[n:n + m])
        x, fval, flag, _ = self.model.solve()
        if flag == 1 or flag == 2:
            return fval + offset, x
        if flag == -1:
            return None
        from ..qp import solve_qp

        res = solve_qp(self.qp.H, out[:n] / 2.0, self.L, out[n:n + m], solver="clarabel")
        if res.status == "optimal":
            return res.value + offset, res.w
        if res.status == "infeasible":
            return None
        raise SolverError(f"DAQP (exit flag {flag}) and Clarabel ({res.status}) failed on the condensed QP of "
                          f"the mode sequence {[s + 1 for s in self.sequence]}")  # pragma: no cover

    def inputs(self, w: np.ndarray, ctx: _Solve) -> np.ndarray:
        return self.qp.inputs(w, ctx.t[:-1])


class _Tree:
    """Everything 'bnb' keeps for one problem (in ``problem.cache['bnb']``)."""

    def __init__(self, problem: HorizonProblem) -> None:
        self.problem = problem
        self.lifted = _Lifted(problem)
        sys = problem.system
        self.N = N = problem.horizon
        self.nx = sys.nx
        self.nodes: dict[tuple[int, ...], _QP] = {}
        self.leaves: dict[tuple[str, tuple[int, ...]], object] = {}
        self.allowed = self.lifted.allowed
        self.n_sequences = problem.n_sequences
        self.default_leaves = "condensed" if self.lifted.regularization else "lifted"
        self.no_seeds = np.zeros((0, N), dtype=np.int64)
        nm = sys.n_modes
        mask = np.zeros((N, nm), dtype=bool)
        for j, modes in enumerate(self.allowed):
            mask[j, list(modes)] = True
        self.mask = mask
        self.A = np.stack([m.A for m in sys.modes])            # (nm, nx, nx)
        self.B = np.stack([m.B for m in sys.modes])            # (nm, nx)
        self.c = np.stack([m.c for m in sys.modes])            # (nm, nx)
        self.regions = [(np.column_stack([m.Ex, m.Eu]), m.e, 1e-7 * (1.0 + np.abs(m.e))) for m in sys.modes]
        if isinstance(sys, BacklashSystem) and nm == 3:
            bl = sys.backlash
            self.backlash = (bl.slope, bl.right, bl.left)
            self.match = self._match_backlash

    @functools.cached_property
    def kernel_unavailable(self) -> str:
        """Why the compiled engine does not apply here ('' when it does)."""
        if _kernel().CLOCK is None:  # pragma: no cover - platform without clock_gettime
            return "the C library has no clock_gettime (the kernel's clock for time_limit)"
        if self.problem.system.n_modes ** self.N >= 2 ** 62:
            return f"n_modes**N = {self.problem.system.n_modes}**{self.N} does not fit the kernel's int64 codes"
        return ""

    @functools.cached_property
    def kernel_args(self) -> tuple:
        """The packed tables of :mod:`._kernel`, as :func:`._kernel.search` takes them (built on
        first use)."""
        return _kernel().Tables(self.lifted, self.problem.system).args()

    def node(self, prefix: tuple[int, ...]) -> _QP:
        node = self.nodes.get(prefix)
        if node is None:
            if len(self.nodes) >= MAX_CACHED:
                self.nodes.clear()  # bounded memory over long runs; rebuilt on demand
            node = self.nodes[prefix] = _QP(self.lifted, prefix)
        return node

    def leaf(self, sequence: tuple[int, ...], kind: str):
        key = (kind, sequence)
        leaf = self.leaves.get(key)
        if leaf is None:
            if len(self.leaves) >= MAX_CACHED:
                self.leaves.clear()
            leaf = _QP(self.lifted, sequence) if kind == "lifted" else _CondensedLeaf(self.problem, sequence)
            self.leaves[key] = leaf
        return leaf

    def match(self, traj: list[float], k: int, guess: bool) -> tuple[bool, list[int]]:
        """Whether the relaxed trajectory from stage ``k`` on is a true one, and its modes.

        ``traj = [u_k .. u_{N-1}, x_k, ..., x_N]``. Returns ``(realizable, modes)``:
        ``modes[i]`` is, for stage ``k + i``, the allowed mode whose region holds
        ``(x_j, u_j)`` with the smallest dynamics error (the allowed mode with the smallest
        error if no region holds); ``realizable`` says whether each reproduces ``x_{j+1}`` (up
        to 1e-7 relative). Without ``guess`` the modes may stop after the first failing stage.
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
        """:meth:`match` for the backlash: only ``z`` switches, and ``z+ = B(z, u)`` of (3) decides."""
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


def prepare(problem: HorizonProblem, max_qps: int = 1000, leaves: str | None = None) -> int:
    """Build the tree's QPs ahead of the first solves (what depends only on the mode prefixes).

    Compiles the nodes breadth first, depth by depth, and the leaves when the whole tree fits,
    while the total stays within ``max_qps``, and sets up each one's DAQP workspace (the
    factorizations). Solves then only pay for nodes deeper than that; the compiled engine's
    tables are packed and its kernel compiled. Returns the number of (DAQP) QPs prepared. Call
    it where a benchmark builds a method's model (e.g. 'enumerate' builds its condensed QPs): it
    changes timings, never results.
    """
    if isinstance(max_qps, bool) or not isinstance(max_qps, (int, np.integer)) or max_qps < 0:
        raise ModelError(f"max_qps: expected a non-negative integer, got {max_qps!r}")
    if leaves is not None and leaves not in LEAF_KINDS:
        raise ModelError(f"leaves: expected one of {LEAF_KINDS}, got {leaves!r}")
    tree = _tree(problem)
    kind = leaves or tree.default_leaves
    ctx = _Solve(tree.lifted, np.zeros(tree.lifted.nt))
    level, count = [()], 0
    for depth in range(tree.N + 1):
        if count + len(level) > max_qps:
            break
        for prefix in level:
            qp = tree.node(prefix) if depth < tree.N else tree.leaf(prefix, kind)
            qp.solve(ctx)  # sets the workspace up; the value at theta = 0 is not used
        count += len(level)
        level = [p + (m,) for p in level for m in tree.allowed[depth]] if depth < tree.N else []
    if not tree.kernel_unavailable:
        # the compiled engine's tables, and its compilation (once per process; cached on disk)
        _search_compiled(tree, np.zeros(tree.lifted.nt), [], None, None, kind)
    return count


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
            integral = isinstance(m, (int, np.integer)) or (isinstance(m, float) and m.is_integer())
            if isinstance(m, (bool, np.bool_)) or not integral:
                raise ModelError(f"incumbent: expected integer mode numbers (1-based), got {m!r} in {s!r}")
            if int(m) - 1 not in problem.allowed_modes(j):
                raise ModelError(f"incumbent: mode {int(m)} is not allowed at stage {j} (allowed: "
                                 f"{[i + 1 for i in problem.allowed_modes(j)]}) in {s!r}")
            seq.append(int(m) - 1)
        out.append(tuple(seq))
    return out


def solve_bnb(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
              incumbent=None, max_nodes: int | None = None, time_limit: float | None = None,
              leaves: str | None = None, engine: str = "auto", **options) -> Solution:
    """Exact best-first branch and bound over mode prefixes with relaxed-stage QP bounds.

    Parameters
    ----------
    solver : {'daqp'}, optional
        The QP backend of the Python engine and of condensed leaves (only DAQP: node workspaces
        are kept between solves); the compiled engine solves its node QPs itself.
    incumbent : sequence of int, or list of them, optional
        Mode sequences (1-based modes, length N) solved first for an upper bound, e.g. the
        previous step's optimal sequence shifted by one. They change the work, not the result.
    max_nodes : int, optional
        Stop after this many nodes with the best sequence found (status 'user_limit'); a
        :class:`SolverError` if none was found by then.
    time_limit : float, optional
        Seconds; the same as ``max_nodes`` when the search runs out of time (checked at every
        node, so the overrun is one QP).
    leaves : {'lifted', 'condensed'}, optional
        How a full sequence is solved: the lifted QP (default) or the condenser's
        :class:`~hybridmpc.condense.ModeSequenceQP` (default when the lifted Hessian is singular).
    engine : {'auto', 'compiled', 'python'}
        Who runs the search. 'compiled' (:mod:`hybridmpc.methods._kernel`): the same tree,
        bounds and pruning rule in numba, node QPs by Goldfarb–Idnani on the shared Hessian;
        its answer is re-simulated, and a numerical failure, no feasible sequence, infeasible
        inputs or (for the backlash) a re-simulated cost off the kernel's QP value by more than
        1e-7 relative fall back to 'python'. 'auto' is 'compiled' wherever it applies
        (``n_modes**N < 2**62``: leaves are coded as integers) and 'python' otherwise. With a
        regularised lifted Hessian (module notes) the kernel ranks leaves by their lifted QPs
        and the winner is re-solved as ``leaves`` says (the condensed QP by default).
        ``extra['engine']`` says which engine ran.

    Returns
    -------
    Solution
        ``n_qp`` QPs solved (nodes and leaves); ``extra``: ``nodes`` (nodes popped),
        ``child_pruned`` (children discarded by their dual bound without a QP),
        ``lower_bound`` (the root relaxation), ``qp_value`` (the optimum as the QP gives it),
        ``incumbent_value`` (the upper bound from the ``incumbent`` option before the search,
        inf without one), ``regularization`` (see the module notes), ``leaves``, ``engine``.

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
    if max_nodes is not None and (isinstance(max_nodes, (bool, np.bool_))
                                  or not isinstance(max_nodes, (int, np.integer)) or max_nodes < 1):
        raise ModelError(f"max_nodes: expected a positive integer, got {max_nodes!r}")
    if time_limit is not None:
        if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float, np.integer, np.floating)) \
                or not time_limit > 0:
            raise ModelError(f"time_limit: expected a positive number of seconds, got {time_limit!r}")
    if leaves is not None and leaves not in LEAF_KINDS:
        raise ModelError(f"leaves: expected one of {LEAF_KINDS}, got {leaves!r}")
    if engine not in ENGINES:
        raise ModelError(f"engine: expected one of {ENGINES}, got {engine!r}")
    seeds = _incumbents(problem, incumbent)
    tree = _tree(problem)
    if engine != "python":
        why = tree.kernel_unavailable
        if why and engine == "compiled":
            raise ModelError(f"engine: 'compiled' does not apply to this problem: {why}")
        engine = "python" if why else "compiled"
    leaf_kind = leaves or tree.default_leaves
    t0 = time.perf_counter()
    if engine == "compiled":
        out = _search_compiled(tree, theta, seeds, max_nodes, time_limit, leaf_kind)
        if out is not None:
            sol = _conclude(problem, tree, theta, out, t0, engine, max_nodes, time_limit, leaf_kind,
                            check=isinstance(problem.system, BacklashSystem))
            if sol is not None:
                return sol
        engine = "python (compiled: numerical failure)"
    deadline = None if time_limit is None else t0 + float(time_limit)
    out = _search_python(tree, _Solve(tree.lifted, theta), seeds, max_nodes, deadline, leaf_kind)
    return _conclude(problem, tree, theta, out, t0, engine, max_nodes, time_limit, leaf_kind)


@dataclass
class _Outcome:
    """What a search found: the best sequence (None if none) with its inputs and value, and counts."""

    status: str
    sequence: tuple[int, ...] | None
    inputs: np.ndarray | None
    value: float
    nodes: int
    n_qp: int
    child_pruned: int
    root_bound: float | None
    first_ub: float


def _conclude(problem: HorizonProblem, tree: _Tree, theta: np.ndarray, out: _Outcome, t0: float, engine: str,
              max_nodes: int | None, time_limit: float | None, leaf_kind: str, check: bool = False):
    """The :class:`Solution` of a search (re-simulated by :func:`finish`), or the error it calls for.

    With ``check`` (the compiled engine on the backlash) None instead of a Solution the caller
    should not trust: inputs that :func:`finish` finds infeasible, or a re-simulated cost that
    differs from the search's QP value by more than 1e-7 relative. (The backlash (3) is
    continuous, so a leaf's QP value is the cost of its inputs; a discontinuous PWA system can
    leave a region boundary in the other mode when re-simulated, and there the two differ.)
    """
    elapsed = time.perf_counter() - t0
    if out.sequence is None:
        if out.status == "user_limit":
            limit = f"max_nodes = {max_nodes} nodes" if time_limit is None or out.nodes == max_nodes \
                else f"time_limit = {time_limit:g} s"
            raise SolverError(f"bnb: no feasible mode sequence found within {limit}")
        raise_infeasible(problem, theta, f"branch and bound over the {tree.n_sequences} mode sequences "
                                         f"found none feasible")
    extra = {"nodes": out.nodes, "child_pruned": out.child_pruned, "lower_bound": out.root_bound,
             "qp_value": out.value, "incumbent_value": out.first_ub, "regularization": tree.lifted.regularization,
             "leaves": leaf_kind, "engine": engine}
    try:
        sol = finish(problem, theta, out.inputs, out.sequence, method="bnb", solver="daqp", status=out.status,
                     solve_time=elapsed, n_sequences=tree.n_sequences, n_qp=out.n_qp, extra=extra)
    except SolverError:
        if check:
            return None
        raise
    if check and abs(sol.cost - out.value) > 1e-7 * max(1.0, abs(out.value)):
        return None
    return sol


@functools.cache
def _kernel():
    """:mod:`._kernel`, imported (with numba) on first use."""
    from . import _kernel as kernel

    return kernel


def _search_compiled(tree: _Tree, theta: np.ndarray, seeds: list, max_nodes: int | None,
                     time_limit: float | None, leaf_kind: str) -> _Outcome | None:
    """The search of :mod:`._kernel`. None when it failed numerically or found nothing feasible
    (the Python search then decides)."""
    kernel = _kernel()
    seed_arr = np.array(seeds, dtype=np.int64) if seeds else tree.no_seeds
    # guessed leaves only where the search may stop early: from the root under max_nodes, from
    # node GUESS_AFTER on under a time limit (a short search does not pay for them)
    guess_after = 0 if max_nodes is not None else kernel.GUESS_AFTER if time_limit is not None else 1 << 62
    code, seq, w, value, stats = kernel.search(theta, seed_arr, max_nodes or 0, float(time_limit or 0.0),
                                               guess_after, PRUNE_TOL, kernel.CLOCK, kernel.CLOCK_ID,
                                               *tree.kernel_args)
    if code == kernel.FAILED or code == kernel.NONE_FEASIBLE:
        return None
    status = "optimal" if code == kernel.OPTIMAL else "user_limit"
    nodes, n_qp, child_pruned, root, first_ub = stats.tolist()
    root = None if root != root else root
    sequence = inputs = None
    if value < np.inf:
        sequence = tuple(seq.tolist())
        inputs = w[:tree.N]
        if leaf_kind != "lifted" or tree.lifted.regularization:
            # the kernel ranks lifted leaves; the answer is the leaf QP the caller asked for
            ctx = _Solve(tree.lifted, theta)
            leaf = tree.leaf(sequence, leaf_kind)
            res = leaf.solve(ctx)
            if res is None:
                return None
            value, inputs = res[0], leaf.inputs(res[1], ctx)
            n_qp += 1
    return _Outcome(status, sequence, inputs, value, int(nodes), int(n_qp), int(child_pruned), root, first_ub)


def _search_python(tree: _Tree, ctx: _Solve, seeds: list, max_nodes: int | None, deadline: float | None,
                   leaf_kind: str) -> _Outcome:
    """The best-first search (module notes) in Python, node QPs by DAQP workspaces."""
    lifted = tree.lifted
    t, scale, zt = ctx.t, ctx.scale, ctx.zt
    N = tree.N
    Zw, Zt, n_ch, child_modes = lifted.Zw, lifted.Zt, lifted.n_ch, lifted.child_modes
    nodes_cache, match, child_bounds = tree.nodes, tree.match, lifted.child_bounds
    best_value, best, cut = np.inf, None, np.inf
    # a guessed leaf (the modes that best match a relaxed optimum) gives an early incumbent; it
    # never cuts nodes in best-first order (measured: one QP more per solve), so only a search
    # that may stop early uses it
    want_guess = max_nodes is not None or deadline is not None
    n_qp = nodes = child_pruned = 0
    solved_leaves: set[tuple[int, ...]] = set()

    def try_leaf(seq):
        nonlocal best_value, best, cut, n_qp
        if seq in solved_leaves:
            return None
        solved_leaves.add(seq)
        leaf = tree.leaf(seq, leaf_kind)
        res = leaf.solve(ctx)
        n_qp += 1
        if res is None:
            return None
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
        if deadline is not None and time.perf_counter() > deadline:
            status = "user_limit"
            break
        nodes += 1
        k = len(prefix)
        if k == N:
            try_leaf(prefix)
            continue
        res = (nodes_cache.get(prefix) or tree.node(prefix)).solve(ctx)
        n_qp += 1
        if res is None:
            continue
        value, w = res
        if root_bound is None:
            root_bound = value
        if value >= cut:
            continue
        z = zt[k]
        if z is None:
            z = zt[k] = Zt[k] @ t
        aux = (Zw[k] @ w + z).tolist()
        realizable, modes = match(aux[n_ch[k]:], k, want_guess and best is None)
        if realizable or (want_guess and best is None):
            leaf_value = try_leaf(prefix + tuple(modes))
            if realizable and leaf_value is not None and leaf_value <= value + PRUNE_TOL * max(1.0, abs(value)):
                continue  # the relaxed optimum is a true trajectory: the node is closed
        guess = modes[0]
        # ties on the bound pop last-in first (depth first), the guessed mode first
        later = None
        for mode, cb in zip(child_modes[k], child_bounds(k, value, aux, scale)):
            if cb >= cut:
                child_pruned += 1
            elif mode == guess:
                later = cb
            else:
                order += 1
                heapq.heappush(heap, (cb, -order, prefix + (mode,)))
        if later is not None:
            order += 1
            heapq.heappush(heap, (later, -order, prefix + (guess,)))
    if best is None:
        return _Outcome(status, None, None, best_value, nodes, n_qp, child_pruned, root_bound, first_ub)
    leaf, w = best
    return _Outcome(status, leaf.sequence, leaf.inputs(w, ctx), best_value, nodes, n_qp, child_pruned, root_bound,
                    first_ub)


# ----------------------------------------------------------------------------------------------
# closed loop with warm starts
# ----------------------------------------------------------------------------------------------
class BnBController:
    """Receding-horizon control by 'bnb', warm-started with the previous plan shifted by one.

    At each step the previous optimal mode sequence ``(s_0, ..., s_{N-1})`` becomes the
    incumbent ``(s_1, ..., s_{N-1}, i)``: for the backlash ``i`` is the dead zone (the shifted plan
    ends at ``z = 0`` and the dead zone holds it), otherwise every mode allowed at the last
    stage is tried. The incumbent only changes the work; the result is the exact optimum (the
    same as a cold solve).

    Measured (N = 5 and 10, disturbed closed loops): best-first search already expands only
    nodes whose bound is below the optimum, so the incumbent saves the cold start's guessed
    leaf but does not cut nodes; it matters when ``max_nodes`` stops the search early, since a
    feasible plan is then available from the first QP.

    Parameters
    ----------
    problem : HorizonProblem
    warm_start : bool
        Use the shifted previous plan (default); False gives cold solves.
    name : str
        Label in simulation frames.
    **options
        Further options of :func:`solve_bnb`: ``max_nodes``, ``time_limit``, ``leaves``, ``engine``.
    """

    def __init__(self, problem: HorizonProblem, warm_start: bool = True, name: str = "bnb", **options) -> None:
        if not isinstance(problem, HorizonProblem):
            raise ModelError(f"problem: expected a HorizonProblem, got {type(problem).__name__}")
        if "incumbent" in options:
            raise ModelError("incumbent: set by BnBController itself from the previous plan; do not pass it")
        check_options("bnb", options, ("max_nodes", "time_limit", "leaves", "engine"))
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
        last = [i + 1 for i in p.allowed_modes(p.horizon - 1)]
        hold = BacklashSystem.DEADZONE
        if isinstance(p.system, BacklashSystem) and hold in last:
            # the shifted plan ends at z = 0 (12): the dead zone keeps it there
            last = [hold]
        out = []
        for mode in last:
            seq = head + [mode]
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
