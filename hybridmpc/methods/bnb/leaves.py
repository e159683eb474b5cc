"""Methods layer ('bnb'): the QPs of single mode prefixes solved by DAQP -- the answer's leaf as the caller asks for it.

The compiled search (:mod:`.kernel`) ranks leaves by their lifted QPs, solved by the library's
Goldfarb-Idnani method; where the caller asks for another leaf QP (``leaves='condensed'``) or
the lifted Hessian is regularised (``docs/bnb.md``), the winning leaf is solved again here:

* :class:`StateTerms` -- the per-state data shared by every QP of the tree at one ``theta``;
* :class:`NodeQP` -- the lifted QP of a mode prefix (a leaf when it has N modes) over its rows
  (:func:`.tree.node_blocks`): (10)-(11), the regions (6) and dynamics (4)-(5) of its exact
  stages, the relaxations of the others, (12); by DAQP, one workspace per QP (factorizations
  done once, a solve only updates the linear term and the right-hand side), Clarabel where DAQP
  fails (the tests' oracle of the compiled node QPs too);
* :class:`CondensedLeaf` -- a leaf as the condenser's :class:`~hybridmpc.condense.ModeSequenceQP`
  (16)-(17);
* :class:`Outcome` -- what a search found.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...condense import condenser
from ...errors import SolverError
from ...problem import HorizonProblem
from ...qp import solve_qp
from .tables import Tables, independent, split
from .tree import blocks_ok, node_blocks

__all__ = ["StateTerms", "NodeQP", "CondensedLeaf", "Outcome", "PRIMAL_TOL"]

#: DAQP's primal feasibility tolerance (as in :func:`hybridmpc.qp.solve_qp`).
PRIMAL_TOL = 1e-9


class StateTerms:
    """The per-state data shared by every QP of the tree at one ``theta`` (as :func:`.kernel.search`
    computes them): ``t = [theta; 1]``, the linear term ``f``, the constant ``offset``, the scale
    of the tolerances, the right-hand sides ``d``, tolerances ``tol`` and variable-free values
    ``fixv`` of the packed table, and the state offsets ``xt``."""

    __slots__ = ("t", "f", "offset", "scale", "d", "tol", "fixv", "xt")

    def __init__(self, tables: Tables, theta: np.ndarray) -> None:
        t = np.empty(theta.size + 1)
        t[:-1] = theta
        t[-1] = 1.0
        self.t = t
        self.f = tables.Kf @ t
        self.offset = float(t @ (tables.Yhat @ t))
        self.scale = max(1.0, max(map(abs, theta.tolist())))
        self.d = tables.Rt @ t
        self.tol = tables.tol * self.scale
        self.fixv = tables.Fx @ t
        self.xt = np.ascontiguousarray(tables.Xt @ t)


class NodeQP:
    """A node or lifted leaf: the lifted QP over the rows of ``prefix`` (:func:`.tree.node_blocks`),
    solved by DAQP. ``A w <= / = Rt t`` (equalities first, DAQP sense 5); the blocks' rows
    without variables are checked by :func:`.tree.blocks_ok`, those left by the rewrite of
    dependent equalities (``fix t = 0``) here."""

    __slots__ = ("sequence", "depth", "tables", "ids", "has_fix", "A", "Rt", "sense", "fix", "fix_tol", "model",
                 "independent", "backend")

    def __init__(self, tables: Tables, prefix: tuple[int, ...]) -> None:
        self.sequence = prefix
        self.depth = k = len(prefix)
        self.tables = tables
        N = tables.N
        p = np.zeros(N, dtype=np.int64)
        p[:k] = prefix
        ids = np.empty(2 * N + 2, dtype=np.int64)
        nb, nqb = node_blocks(p, k, N, tables.common, tables.term, tables.relax, tables.region, tables.dyn_eq, ids)
        self.ids = ids[:nb].copy()
        B = tables.blocks[self.ids]
        self.has_fix = bool(np.any(B[:, 3] > B[:, 2]))
        rows = np.concatenate([np.arange(s, e) for s, e in B[:, :2]]).astype(np.int64)
        self.A = np.ascontiguousarray(tables.C[rows])
        self.Rt = np.ascontiguousarray(tables.Rt[rows])
        self.sense = np.zeros(rows.size, dtype=np.intc)
        self.sense[:int((B[:nqb, 1] - B[:nqb, 0]).sum())] = 5
        self.fix = None
        self.fix_tol = None
        self.model = None
        self.independent = False
        self.backend = "daqp"

    def _make_independent(self) -> None:
        """Rewrite dependent equalities (DAQP exit flag -6) as an equivalent independent set."""
        n = self.tables.n
        eq = self.sense == 5
        Ae, Re, fe = split(independent(np.hstack([self.A[eq], -self.Rt[eq]]), n), n)
        self.A = np.ascontiguousarray(np.vstack([Ae, self.A[~eq]]))
        self.Rt = np.ascontiguousarray(np.vstack([Re, self.Rt[~eq]]))
        self.sense = np.zeros(self.A.shape[0], dtype=np.intc)
        self.sense[:Ae.shape[0]] = 5
        if fe.shape[0]:
            self.fix = np.ascontiguousarray(fe)
            self.fix_tol = 1e-9 * (1.0 + np.abs(fe).sum(axis=1))
        self.model = None
        self.independent = True

    def solve(self, terms: StateTerms):
        """``(value, w)``: the optimal value of (13) over the node's set and the lifted ``w``; None
        if the set is empty."""
        model = self.model
        if model is None or self.has_fix or self.fix is not None:
            return self._first_or_checked(terms)
        return self._run(terms, self.Rt @ terms.t)  # the hot path: a workspace and no variable-free rows

    def _run(self, terms: StateTerms, rhs: np.ndarray):
        """Solve on the set-up workspace with the state's linear term and ``rhs``."""
        self.model.update(f=terms.f, bupper=rhs)
        x, fval, flag, _ = self.model.solve()
        if flag == 1 or flag == 2:
            self.backend = "daqp"
            return fval + terms.offset, x
        return self._failed(terms, rhs, flag)

    def _first_or_checked(self, terms: StateTerms):
        """:meth:`solve` with the workspace set up on first use and the variable-free rows checked."""
        t = terms.t
        tables = self.tables
        if self.model is None and not self.independent and np.any(self.sense == 5):
            # equalities can be dependent (the all-dead-zone leaf chains v_j = z_j from z_0 to
            # z_N = 0); DAQP only reports that (flag -6) when they disagree, and otherwise drops
            # one silently, so reduce them to an independent set before the first setup
            self._make_independent()
        if self.has_fix and not blocks_ok(self.ids, self.ids.size, tables.blocks, terms.fixv, tables.ftol, terms.scale):
            return None
        if self.fix is not None and np.any(np.abs(self.fix @ t) > self.fix_tol * terms.scale):
            return None
        rhs = self.Rt @ t
        model = self.model
        if model is None:
            import daqp

            model = daqp.Model()
            flag, _ = model.setup(tables.H, terms.f.copy(), self.A, rhs, None, self.sense)
            if flag == -6 and not self.independent:
                self._make_independent()
                return self._first_or_checked(terms)
            if flag == -1:
                # DAQP's setup already found the QP infeasible (measured: the root QP of the pendulum
                # against a wall at N = 8 from a state outside its feasible set); decided as a solve's
                # 'infeasible' is (Clarabel confirms it where the Hessian is regularised)
                return self._failed(terms, rhs, flag)
            if flag < 0:
                # independent equalities that fix w, over a regularised Hessian (eigenvalues ~1e-11:
                # a zero plant with Q = 0 at N = 1) fail DAQP's factorisation (flag -6): Clarabel decides
                return self._fallback(terms, rhs, flag)
            model.settings = {"primal_tol": PRIMAL_TOL}
            self.model = model
        return self._run(terms, rhs)

    def _failed(self, terms: StateTerms, rhs: np.ndarray, flag: int):
        """DAQP did not report an optimum: infeasible (None), or retried / handed to Clarabel."""
        if flag == -1 and not self.tables.regularization:
            return None
        # with a regularised (ill-conditioned) Hessian DAQP's 'infeasible' is not trusted:
        # Clarabel decides (below)
        if flag == -6 and not self.independent:
            self._make_independent()
            return self._first_or_checked(terms)
        return self._fallback(terms, rhs, flag)

    def _name(self) -> str:
        kind = "mode sequence" if self.depth == self.tables.N else "mode prefix"
        return f"the {kind} {[s + 1 for s in self.sequence]}"

    def _fallback(self, terms: StateTerms, rhs: np.ndarray, flag: int):
        """Clarabel on the same QP (equalities as two inequalities) when DAQP reports a failure."""
        eq = self.sense == 5
        L = np.vstack([self.A, -self.A[eq]])
        b = np.concatenate([rhs, -rhs[eq]])
        res = solve_qp(self.tables.H, terms.f, L, b, solver="clarabel")
        if res.status == "optimal":
            self.backend = "clarabel"
            return res.value + terms.offset, res.w
        if res.status == "infeasible":
            return None
        raise SolverError(f"DAQP (exit flag {flag}) and Clarabel ({res.status}) failed on the QP of "
                          f"{self._name()}")  # pragma: no cover

    def inputs(self, w: np.ndarray, terms: StateTerms) -> np.ndarray:
        return np.asarray(w[:self.tables.N * self.tables.nu], dtype=float)  # [u_0; ...; u_{N-1}]


class CondensedLeaf:
    """A leaf solved as the condenser's :class:`~hybridmpc.condense.ModeSequenceQP` (16)-(17) by DAQP
    (its ``H, F, a`` are already in the 1/2 form ``1/2 w'Hw + w'(F theta + a)``)."""

    __slots__ = ("sequence", "qp", "H", "L", "K", "n", "m", "i_fix", "i_eq", "fix_tol", "eq_tol", "model",
                 "backend")

    def __init__(self, problem: HorizonProblem, sequence: tuple[int, ...]) -> None:
        qp = condenser(problem).qp(sequence)
        self.sequence = sequence
        self.qp = qp
        n, m = qp.H.shape[0], qp.L.shape[0]
        self.n, self.m = n, m
        self.H = np.ascontiguousarray(qp.H)
        self.L = np.ascontiguousarray(qp.L)
        # [f; rhs; fixed rows; equalities] = K t, t = [theta; 1]
        self.K = np.ascontiguousarray(np.vstack([
            np.column_stack([qp.F, qp.a]), np.column_stack([-qp.J, qp.W]),
            np.column_stack([-qp.J0, qp.W0]), np.column_stack([-qp.E0, qp.e0])]))
        self.i_fix = n + m + qp.W0.size
        self.i_eq = self.i_fix + qp.e0.size
        self.fix_tol = 1e-9 * (1.0 + np.abs(qp.W0))
        self.eq_tol = 1e-9 * (1.0 + np.abs(qp.e0))
        self.model = None
        self.backend = "daqp"

    def solve(self, terms: StateTerms):
        t = terms.t
        out = self.K @ t
        n, m = self.n, self.m
        if self.i_eq > n + m and (np.any(out[n + m:self.i_fix] < -self.fix_tol)
                                  or np.any(np.abs(out[self.i_fix:]) > self.eq_tol)):
            return None
        offset = self.qp.offset(t[:-1])
        if n == 0 or m == 0:
            res = solve_qp(self.H, out[:n], self.L, out[n:n + m], solver="daqp")
            self.backend = "daqp"
            return None if res.status != "optimal" else (res.value + offset, res.w)
        if self.model is None:
            import daqp

            self.model = daqp.Model()
            self.model.setup(self.H, out[:n].copy(), self.L, out[n:n + m].copy())
            self.model.settings = {"primal_tol": PRIMAL_TOL}
        else:
            self.model.update(f=out[:n], bupper=out[n:n + m])
        x, fval, flag, _ = self.model.solve()
        if flag == 1 or flag == 2:
            self.backend = "daqp"
            return fval + offset, x
        if flag == -1:
            return None
        res = solve_qp(self.H, out[:n], self.L, out[n:n + m], solver="clarabel")
        if res.status == "optimal":
            self.backend = "clarabel"
            return res.value + offset, res.w
        if res.status == "infeasible":
            return None
        raise SolverError(f"DAQP (exit flag {flag}) and Clarabel ({res.status}) failed on the condensed QP of "
                          f"the mode sequence {[s + 1 for s in self.sequence]}")  # pragma: no cover

    def inputs(self, w: np.ndarray, terms: StateTerms) -> np.ndarray:
        return self.qp.inputs(w, terms.t[:-1])


@dataclass
class Outcome:
    """What a search found: the best sequence (None if none) with its inputs and value, counts,
    and the QP solver of the answer's leaf."""

    status: str
    sequence: tuple[int, ...] | None
    inputs: np.ndarray | None
    value: float
    nodes: int
    n_qp: int
    child_pruned: int
    root_bound: float | None
    first_ub: float
    solver: str
    iterations: int | None = None  # the Goldfarb-Idnani steps of the compiled search's QPs
    deferred: int | None = None  # its node QPs stopped at the next node's bound and pushed back
    gap: float = 0.0  # the proven relative gap of its answer (:func:`.rules.proven_gap`)
    stopped: bool = False  # stopped by its ``progress`` function (:mod:`.progress`)
    #: winners excluded because their re-solved leaf QP was infeasible (0-based sequences)
    rejected: tuple = ()
    #: leaf QPs solved after the search along the modes the true system follows (:func:`.improve.follow_modes`)
    followed: int = 0
