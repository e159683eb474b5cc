"""Methods layer ('bnb'): the lifted tables of one problem, the data every QP of the tree is cut from.

Every QP of the branch and bound (``docs/bnb.md``) is written in the same variables
``w = [u_0 .. u_{N-1}; v; s]``, ``v`` the relaxation variables of every stage
(:mod:`hybridmpc.relaxation`) and ``s`` the slacks of soft state bounds (none without them),
and the states are the same affine maps of ``zeta = [w; theta; 1]`` at every node. So the cost
(13) is one quadratic for the whole tree, in the library's QP convention
``1/2 w'Hw + w'(Kf t) + t'Yhat t`` with ``t = [theta; 1]``, and a node only selects row
blocks ``G zeta <= 0`` / ``= 0``:

* the rate limit (10)-(11), the input bounds and the state bounds (``common``),
* per exact stage ``j`` with mode ``i``: the region (6) (``region[j, i]``) and the equalities
  ``v_j = S f_i(x_j, u_j)`` of its dynamics (4)-(5) (``dyn_eq[j, i]``),
* per relaxed stage: the relaxation's rows (``relax[j]``),
* the terminal equality (12) (``term``).

Where a relaxed stage's transitions all lie on two parallel faces of its relaxation (the band of
a backlash stage without the dead zone, :attr:`~hybridmpc.relaxation.StageRelaxation.two_valued`:
``s_j = u_j - v_j / m`` is ``l`` or ``r``), the quadratic gains ``mu_j (s_j - l)(r - s_j)``: zero on
every true trajectory, so every leaf's value is its cost (13), and positive inside the band, so
a node's bound rises (a convexified binary constraint as in quadratic convex reformulation,
Hammer & Rubin 1970, Billionnet & Elloumi 2007). The terms are concave; :func:`edge_weights`
keeps the Hessian at least ``1 - EDGE_SHARE`` of itself.

:class:`Lifted` builds those maps and blocks; :class:`Tables` packs them into the flat arrays
that the compiled search of :mod:`.kernel` reads (:class:`SearchTables`): one global row table
``C w <= / = Rt t`` and one table of rows without
variables ``Fx t >= 0 / = 0``, every block a range of each. This module imports no numba.
"""

from __future__ import annotations

import functools
from collections import namedtuple

import numpy as np

from ...condense import condenser
from ...problem import HorizonProblem
from ...relaxation import relaxation
from ...stages import bound_rows, reference_map, region_rows, slack_cost, slack_map, successor
from .packing import example, flat, pack, positions

__all__ = ["SearchTables", "TABLE_LAYOUT", "TP", "example_tables", "StateData", "Lifted", "Tables", "independent",
           "split", "REG_EPS"]

_ZERO_ROW_TOL = 1e-12
#: Regularization added on the null space of a singular lifted Hessian, relative to the largest
#: eigenvalue of the cost's quadratic form in ``w``.
REG_EPS = 1e-10
#: Share of the lifted Hessian that the edge terms may take (:func:`edge_weights`): the Hessian
#: with them is at least ``1 - EDGE_SHARE`` times the one without.
EDGE_SHARE = 0.99


#: The packed tables of one problem as the compiled search reads them, by field (numba types a
#: named tuple of arrays field by field: the search's signature is ``numba.typeof`` of one).
#: ``N, nm`` the horizon and the number of modes; ``H, J0, Kf, Yhat`` the lifted cost and the
#: Goldfarb-Idnani initial factor; ``Cs, Rt, tol`` the global row table (compressed rows, right-hand
#: side in ``t``, round-off margins) and ``Fx, ftol`` its rows without variables; ``blocks`` the
#: row ranges of each block and ``ginv`` each row's ``1 / (c'H^-1 c)`` factor; ``common, term,
#: relax, region, dyn_eq`` block ids (the rows of every node, the terminal equality (12), the
#: relaxation of stage j, the region (6) and the dynamics equalities (4)-(5) of mode i at stage
#: j); ``Xw, Xt, allowed, A, B, c, reg_ptr, Ex, Eu, e`` the states as maps of ``w`` and ``t`` and
#: the modes' data of the realizability test (:func:`.tree.match`).
SearchTables = namedtuple("SearchTables", (
    "N", "nm", "H", "J0", "Kf", "Yhat", "Cs", "Rt", "tol", "Fx", "ftol", "blocks", "ginv", "common", "term", "relax",
    "region", "dyn_eq", "Xw", "Xt", "allowed", "A", "B", "c", "reg_ptr", "Ex", "Eu", "e"))
#: The entries of :class:`SearchTables` as :func:`.packing.pack` packs them for :func:`.kernel.search`
#: (``Cs`` as its three arrays ``Cp, Ci, Cv``): name, number of dimensions, kind ('f' float,
#: 'i' integer, 'b' boolean).
TABLE_LAYOUT = (
    ("N", 0, "i"), ("nm", 0, "i"), ("H", 2, "f"), ("J0", 2, "f"), ("Kf", 2, "f"), ("Yhat", 2, "f"), ("Cp", 1, "i"),
    ("Ci", 1, "i"), ("Cv", 1, "f"), ("Rt", 2, "f"), ("tol", 1, "f"), ("Fx", 2, "f"), ("ftol", 1, "f"),
    ("blocks", 2, "i"), ("ginv", 1, "f"), ("common", 0, "i"), ("term", 0, "i"), ("relax", 1, "i"),
    ("region", 2, "i"), ("dyn_eq", 2, "i"), ("Xw", 3, "f"), ("Xt", 3, "f"), ("allowed", 2, "b"), ("A", 3, "f"),
    ("B", 3, "f"), ("c", 2, "f"), ("reg_ptr", 1, "i"), ("Ex", 2, "f"), ("Eu", 2, "f"), ("e", 1, "f"))
#: The position of each entry of :data:`TABLE_LAYOUT`, by name.
TP = positions("TablePositions", TABLE_LAYOUT)


def example_tables() -> SearchTables:
    """:class:`SearchTables` of zeros with the types of every problem's (:data:`TABLE_LAYOUT`): what
    the search's callees are compiled for, without a problem."""
    values = example(TABLE_LAYOUT)
    values["Cs"] = (values.pop("Cp"), values.pop("Ci"), values.pop("Cv"))
    return SearchTables(**values)


#: The search's data at one state ``t = [theta; 1]``: the linear term ``f = Kf t``, the right-hand
#: sides ``d = Rt t``, the round-off margins ``tol`` (times ``scale``, the state's largest entry
#: and at least 1), the values ``fixv = Fx t`` of the rows without variables, and the state
#: offsets ``xt[j] = Xt[j] t``.
StateData = namedtuple("StateData", ("f", "d", "tol", "fixv", "scale", "xt"))


def split(rows: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ``G zeta <= 0`` (or ``= 0``) split into ``A w <= Rt t`` (rows with variables) and
    ``fix t >= 0`` (rows without): ``(A, Rt, fix)``."""
    big = np.abs(rows).max(axis=1, initial=0.0)
    zero = np.abs(rows[:, :n]).max(axis=1, initial=0.0) <= _ZERO_ROW_TOL * (1.0 + big)
    return rows[~zero, :n], -rows[~zero, n:], -rows[zero, n:]


def independent(E: np.ndarray, n: int) -> np.ndarray:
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


def edge_weights(Mww: np.ndarray, A: np.ndarray, share: float = EDGE_SHARE) -> np.ndarray:
    """Weights ``mu_j >= 0`` of concave terms ``-mu_j (A_j w)^2`` that keep ``Mww`` positive definite.

    With ``kappa_j = 1 / (A_j Mww^-1 A_j')`` (the largest weight of term ``j`` alone) and ``c`` the
    largest factor with ``c sum_j kappa_j A_j'A_j <= Mww``, ``mu_j = share c kappa_j`` gives
    ``Mww - sum_j mu_j A_j'A_j >= (1 - share) Mww``.

    Parameters
    ----------
    Mww : (n, n) positive definite matrix
    A : (k, n) rows ``A_j`` (none zero)
    share : float in [0, 1)
    """
    Mi = np.linalg.inv(Mww)
    kappa = 1.0 / np.einsum("ij,ij->i", A, A @ Mi)
    L = np.linalg.cholesky(Mi)                       # Mi = L L'
    S = (A @ L) * np.sqrt(kappa)[:, None]
    c = 1.0 / np.linalg.eigvalsh(S @ S.T)[-1]        # lambda_max(Mww^-1 sum kappa A'A) = lambda_max(S S')
    return share * c * kappa


class Lifted:
    """Per-problem maps and row blocks in the lifted coordinates ``zeta = [u (N nu); v (V); s; theta; 1]``.

    ``X[j]`` (``(nx, D)``) gives ``x_j = X[j] zeta``. The cost (13) is ``zeta' M zeta``; ``H``
    (``n x n``) is its Hessian in ``w`` in the 1/2 form (``2 M_ww``, regularized where singular),
    ``Kf t`` the linear term and ``t' Yhat t`` the constant, all three with the edge terms
    ``mu_j (s_j - lo_j)(hi_j - s_j)`` of two-valued stages (``edge_mu``; empty without them). Row
    blocks are split triples (:func:`split`): ``common``, ``term``, ``relax[j]``, ``region[j][i]``,
    ``dyn_eq[j][i]``.
    """

    def __init__(self, problem: HorizonProblem) -> None:
        cond = condenser(problem)
        sys = problem.system
        self.N = N = problem.horizon
        self.nx = nx = sys.nx
        self.nu = nu = sys.nu
        self.nU = nU = N * nu
        self.nt = nt = cond.ntheta
        self.allowed = [problem.allowed_modes(j) for j in range(N)]
        rel = [relaxation(problem, j) for j in range(N)]
        voff = np.concatenate([[0], np.cumsum([r.nv for r in rel])]).astype(int) + nU
        soff = int(voff[-1])                       # the slacks of soft state bounds follow v
        self.n = n = soff + problem.n_slack
        self.D = D = n + nt + 1
        one = np.zeros(D)
        one[-1] = 1.0
        X = np.zeros((N + 1, nx, D))
        X[0][:, n + nu:n + nu + nx] = np.eye(nx)
        eye = np.eye(D)
        M = np.zeros((D, D))
        relax, region, dyn_eq = [], [], []
        for j, r in enumerate(rel):
            Vj = eye[voff[j]:voff[j + 1]]
            Uj = eye[j * nu:(j + 1) * nu]
            ex, eu = X[j] - reference_map(problem, n, D, "x", j), Uj - reference_map(problem, n, D, "u", j)
            M += ex.T @ problem.Q @ ex + eu.T @ problem.Rm @ eu
            X[j + 1] = r.Ax @ X[j] + r.Bu @ Uj + r.Bv @ Vj + np.outer(r.c, one)
            Up = eye[(j - 1) * nu:j * nu] if j else eye[n:n + nu]       # u_{j-1} (u_{-1}: in theta)
            relax.append(r.Gx @ X[j] + r.Gu @ Uj + r.Gp @ Up + r.Gv @ Vj - np.outer(r.g, one))
            reg, gp = {}, {}
            for i in self.allowed[j]:
                mode = sys.modes[i]
                reg[i] = region_rows(mode, X[j], Uj, one)
                # v_j = S f_i(x_j, u_j): nv independent rows (the other directions agree already)
                gp[i] = r.S @ (X[j + 1] - successor(mode, X[j], Uj, one))
            region.append(reg)
            dyn_eq.append(gp)
        eN = X[N] - reference_map(problem, n, D, "x", N)
        M += eN.T @ problem.P @ eN
        M = 0.5 * (M + M.T)
        cr = cond.common_rows
        common = np.zeros((cr.shape[0], D))
        common[:, :nU] = cr[:, :nU]
        common[:, n:] = cr[:, cond.nV:]
        if problem.state_bounds is not None:
            # x_{j+1} = X[j+1] zeta is the same map at every node: the state bounds are common rows
            slacks = [slack_map(problem, soff, D, j) if problem.n_soft else None for j in range(N)]
            common = np.vstack([common] + [bound_rows(X[j + 1], problem.x_lo, problem.x_hi, one, slacks[j])
                                           for j in range(N)])
            for S in slacks:
                if S is not None:
                    M += slack_cost(problem, S, one)
        term = problem.terminal @ X[N] if problem.terminal is not None else np.zeros((0, D))
        self.X = X
        # the Hessian of the cost in w; where it is singular, REG_EPS lambda_max on its null
        # space: the cost gains regularization |P_null w|^2
        Mww = M[:n, :n].copy()
        lam, V = np.linalg.eigh(Mww)
        null = lam <= 1e-9 * max(1.0, lam[-1])
        self.regularization = 0.0
        if null.any():
            self.regularization = REG_EPS * max(1.0, lam[-1])
            Mww = Mww + self.regularization * (V[:, null] @ V[:, null].T)
        # edge terms mu_j (s_j - lo)(hi - s_j) = mu_j (-s_j^2 + (lo + hi) s_j - lo hi), s_j = E_j zeta
        edges = [(j, r.two_valued) for j, r in enumerate(rel) if r.two_valued is not None]
        self.edge_mu = np.zeros(len(edges))
        if edges:
            E = np.zeros((len(edges), D))
            mid2, lohi = np.zeros(len(edges)), np.zeros(len(edges))
            for k, (j, (du, dv, lo, hi)) in enumerate(edges):
                E[k, j * nu:(j + 1) * nu] = du
                E[k, voff[j]:voff[j + 1]] = dv
                mid2[k], lohi[k] = lo + hi, lo * hi
            mu = self.edge_mu = edge_weights(Mww, E[:, :n], EDGE_SHARE)
            lin = E.T @ (0.5 * mu * mid2)
            M = M - (E.T * mu) @ E + np.outer(lin, one) + np.outer(one, lin) - (mu @ lohi) * np.outer(one, one)
            Mww = Mww - (E[:, :n].T * mu) @ E[:, :n]
        self.H = np.ascontiguousarray(2.0 * Mww)               # 1/2 w'Hw
        self.Kf = np.ascontiguousarray(2.0 * M[:n, n:])        # + w'(Kf t)
        self.Yhat = np.ascontiguousarray(M[n:, n:])            # + t'Yhat t
        self.common = split(common, n)
        self.term = split(term, n)
        self.relax = [split(b, n) for b in relax]
        self.region = [{i: split(b, n) for i, b in d.items()} for d in region]
        self.dyn_eq = [{i: split(b, n) for i, b in d.items()} for d in dyn_eq]


class Tables:
    """The lifted tables of one problem packed into flat arrays (built once per problem).

    Blocks are rows of ``blocks`` (``[start, end, fix_start, fix_end, is_eq]``: a range of the
    global table ``C w <= / = Rt t`` with absolute tolerances ``tol`` (times the state's scale)
    and a range of ``Fx t >= 0 / = 0`` with ``ftol``); ``common``, ``term``, ``relax[j]``,
    ``region[j, i]`` and ``dyn_eq[j, i]`` are block ids (-1 where mode ``i`` is not allowed at stage
    ``j``). ``ginv[r] = 1 / (2 C_r H^-1 C_r')`` is the dual gain of a violated row
    (:func:`.tree.child_bounds`). ``Xw, Xt`` split ``X``; ``A, B, c, reg_ptr, Ex, Eu, e`` are
    the system's modes (4)-(6) for the realizability test (:func:`.tree.match`), ``B`` stacked
    as (nm, nx, nu) and ``Eu`` as (rows, nu) (one input: nu = 1).
    """

    def __init__(self, problem: HorizonProblem) -> None:
        lifted = Lifted(problem)
        system = problem.system
        self.lifted = lifted
        N, n, nx = lifted.N, lifted.n, lifted.nx
        nm = system.n_modes
        self.N, self.n, self.nx, self.nu, self.nt, self.nm = N, n, nx, lifted.nu, lifted.nt, nm
        self.regularization = lifted.regularization
        C, Rt, tol, Fx, ftol = [], [], [], [], []
        starts, ends, fstarts, fends, is_eq = [], [], [], [], []

        def block(triple, eq: bool) -> int:
            A, R, fix = triple
            starts.append(sum(len(c) for c in C))
            fstarts.append(sum(len(f) for f in Fx))
            C.append(A)
            Rt.append(R)
            tol.append(1e-9 * (1.0 + np.abs(A).sum(axis=1) + np.abs(R).sum(axis=1)))
            Fx.append(fix)
            ftol.append(1e-9 * (1.0 + np.abs(fix).sum(axis=1)))
            ends.append(starts[-1] + len(A))
            fends.append(fstarts[-1] + len(fix))
            is_eq.append(eq)
            return len(starts) - 1

        self.common = block(lifted.common, False)
        self.term = block(lifted.term, True)
        self.relax = np.array([block(b, False) for b in lifted.relax], dtype=np.int64)
        self.region = np.full((N, nm), -1, dtype=np.int64)
        self.dyn_eq = np.full((N, nm), -1, dtype=np.int64)
        for j in range(N):
            for i in lifted.allowed[j]:
                self.region[j, i] = block(lifted.region[j][i], False)
                self.dyn_eq[j, i] = block(lifted.dyn_eq[j][i], True)
        nt1 = lifted.nt + 1
        self.C = np.ascontiguousarray(np.vstack(C))
        self.Rt = np.ascontiguousarray(np.vstack(Rt))
        self.tol = np.concatenate(tol)
        self.Fx = np.ascontiguousarray(np.vstack(Fx).reshape(-1, nt1))
        self.ftol = np.concatenate(ftol)
        self.blocks = np.array([starts, ends, fstarts, fends, is_eq], dtype=np.int64).T.copy()
        self.H = lifted.H
        # a child's bound gains (c'w - d)^2 / (2 c'H^-1 c) from a violated row (tree.child_bounds)
        g = 2.0 * np.einsum("ij,ij->i", self.C, self.C @ np.linalg.inv(self.H))
        big = np.maximum(np.abs(self.C).max(axis=1, initial=0.0), np.abs(self.Rt).max(axis=1, initial=0.0))
        self.ginv = np.where(g > 1e-12 * (1.0 + big) ** 2, 1.0 / np.maximum(g, 1e-300), 0.0)
        self.Kf = lifted.Kf
        self.Yhat = lifted.Yhat
        X = lifted.X                                              # (N + 1, nx, D)
        self.Xw = np.ascontiguousarray(X[:, :, :n])
        self.Xt = np.ascontiguousarray(X[:, :, n:])
        self.allowed = np.zeros((N, nm), dtype=np.bool_)
        for j in range(N):
            self.allowed[j, list(lifted.allowed[j])] = True
        modes = system.modes
        self.A = np.ascontiguousarray(np.stack([m.A for m in modes]))
        nu = lifted.nu
        self.B = np.ascontiguousarray(np.stack([m.Bm for m in modes]))      # (nm, nx, nu)
        self.c = np.ascontiguousarray(np.stack([m.c for m in modes]))
        counts = [m.e.size for m in modes]
        self.reg_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.Ex = np.ascontiguousarray(np.vstack([m.Ex for m in modes]).reshape(-1, nx))
        self.Eu = np.ascontiguousarray(np.vstack([m.Eum for m in modes]).reshape(-1, nu))  # (rows, nu)
        self.e = np.concatenate([m.e for m in modes])

    @functools.cached_property
    def Cs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows of ``C`` compressed, ``(ptr, idx, val)`` (:func:`.activeset.sparse_rows`, numba, on
        first use): the node QPs' row format (a lifted row has a few coefficients: two or fewer on
        the backlash)."""
        from ...backends.activeset import sparse_rows

        return sparse_rows(self.C)

    @functools.cached_property
    def J0(self) -> np.ndarray:
        """``inv(L).T`` with ``H = L L'``, the Goldfarb–Idnani solver's initial factor (numba, on first use)."""
        from ...backends.activeset import factor

        return factor(self.H)

    def search_tables(self) -> SearchTables:
        """The tables as :func:`.kernel.search` reads them (:class:`SearchTables`)."""
        return SearchTables(self.N, self.nm, self.H, self.J0, self.Kf, self.Yhat, self.Cs, self.Rt, self.tol, self.Fx,
                self.ftol, self.blocks, self.ginv, self.common, self.term, self.relax, self.region, self.dyn_eq,
                self.Xw, self.Xt, self.allowed, self.A, self.B, self.c, self.reg_ptr, self.Ex, self.Eu, self.e)

    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tables as :func:`.kernel.search` takes them: :meth:`search_tables` packed
        (:func:`.packing.pack`, :data:`TABLE_LAYOUT`) into ``(F, I, L)``."""
        values = flat(tuple(self.search_tables()))
        return pack(dict(zip([entry[0] for entry in TABLE_LAYOUT], values, strict=True)), TABLE_LAYOUT)
