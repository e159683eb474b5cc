"""Formulations layer: the MLD form of a horizon problem in CVXPY, binary modes, big-M or convex-hull constraints.

The PWA system of (4)-(6) (combined with the plant (1)) has, for each mode ``i``, dynamics
``x_{j+1} = A_i x_j + B_i u_j + c_i`` valid on the region ``Ex_i x_j + Eu_i u_j <= e_i`` (the
paper's ``R_i`` of (6)). Variables: inputs ``u`` (N), states ``x`` (N + 1, nx) and mode indicators
``delta`` (N, modes), binary, one mode per stage (``sum_i delta[j, i] = 1``). Three formulations
of the disjunction "mode ``i`` is active at stage ``j``" are available (``formulation=``):

``"bigm"`` (default)
    For mode ``i`` at stage ``j``, with ``d = delta[j, i]``::

        Ex_i x_j + Eu_i u_j - e_i                  <= Mreg (1 - d)              (region (6))
        x_{j+1} - (A_i x_j + B_i u_j + c_i)  in  [-Mdown, Mup] (1 - d)          (dynamics (4), (1))

    The constants are those of :func:`hybridmpc.bounds.big_m` at the current state: interval
    bounds over the reachable boxes.

``"bigm-lp"``
    The same constraints with the constants of :func:`hybridmpc.bounds.lp_big_m`: each row
    maximised by an LP over the ``"hull"`` relaxation with ``delta[j, i] = 0``. The LPs see the
    coupling of ``u_j``, ``x_j`` and ``x_{j+1}`` that the boxes ignore (rate limit (10), the
    backlash's band), so the constants are smaller, by a factor that grows with N (2-5x on the
    region rows, 4-10x on the ``z`` dynamics rows at N = 3 ... 12 on the Section 4 problem), and
    the root relaxation is about as tight as the hull's; the price is ``10 N`` LPs per solve.

``"hull"``
    The convex-hull (disaggregated, perspective) formulation: per stage and mode, copies
    ``(x^i_j, u^i_j)`` that are ``(x_j, u_j)`` when the mode is active and 0 otherwise::

        x_j = sum_i x^i_j,   u_j = sum_i u^i_j
        Ex_i x^i_j + Eu_i u^i_j <= e_i d                                       (region (6))
        x_lo_j d <= x^i_j <= x_hi_j d,   u_lo_j d <= u^i_j <= u_hi_j d           (reachable box)
        x_{j+1} = sum_i (A_i x^i_j + B_i u^i_j + c_i d)                         (dynamics (4), (1))
        L (A_i x^i_{N-1} + B_i u^i_{N-1} + c_i d) = 0   for each i               (terminal, per copy)

    The backlash regions are unbounded (R_1 and R_3 are half-planes of (u, z)), and the
    perspective of an unbounded polyhedron is not closed, so each region is intersected with the
    reachable box of :func:`hybridmpc.bounds.big_m` (``u_lo, u_hi, x_lo, x_hi``), valid for every
    feasible trajectory at the current state. With the box every disjunct is a polytope, and the
    relaxation of each stage's disjunction is exactly the convex hull of its modes. Only the
    state columns that a region row or a switched successor row reads are disaggregated (``z``
    for the backlash); the other columns get the plain box ``x_lo_j <= x_j <= x_hi_j``, which is
    what the full disaggregation implies for them (each disjunct is ``P_i x box``, and
    ``conv(U_i P_i x box) = conv(U_i P_i) x box``), so the relaxation is the same with fewer
    variables.

    The terminal equality ``T x_N = 0`` holds for ``x_N`` (the sum of the copies' successors) and,
    as the source of the flip writes its convex hull (Marcucci & Tedrake 2019, pympc's
    ``build_mip_ch.py``: ``X_N`` on each copy, ``A_N z^i <= b_N d``), for each mode's successor
    copy ``z^i = A_i x^i_{N-1} + B_i u^i_{N-1} + c_i d`` in the directions ``L`` it can be written in:
    the rows of ``T``'s row space that read only the switched state rows (all of them when ``T``
    has full rank). Valid: at an integer point the active copy's ``z^i`` is ``x_N`` and the others
    are 0 (their boxes scale with ``d = 0``); tighter: the sum no longer lets copies cancel. With
    ``T`` the identity it is the convex hull of the last stage's disjunction intersected with
    ``x_N = 0``.

Soft state bounds (``HorizonProblem(soft_weight=w)``) add a slack per softened component and
stage, in cost units (``t = w s >= 0``: ``lo - t / w <= x <= hi + t / w``, cost
``sum t + rho |t / w|^2``), the exact l1 penalty of (13) with its quadratic term.

In all three, state directions whose dynamics are the same in every mode are plain equalities (for
the backlash only ``z`` switches: ``xi_{j+1} - B z_{j+1} = A xi_j`` in every mode). The state
dependent data (big-M constants, boxes) are ``cp.Parameter`` objects set at every solve, so each model
is built once and is DPP: a re-solve at a new state does not recompile.

**A two-binary backlash model is not a separate formulation.** With binaries ``up`` (mode 3) and
``down`` (mode 1), ``up + down <= 1`` and the dead zone active when both are 0, the dead-zone
indicator is ``delta_2 = 1 - delta_1 - delta_3``; substituting it into the big-M rows above gives
the same constraints, and ``delta_2 >= 0`` is ``up + down <= 1``. The linear map
``(delta_1, delta_3) -> (delta_1, 1 - delta_1 - delta_3, delta_3)`` is a bijection between the two
relaxations, with the same integer points and the same objective, so the root relaxation, hence
the root gap, is identical to ``"bigm"`` with ``sum(delta) = 1`` (measured: the root values agree
to 1e-9 on the Section 4 problem). Only the solver's branching can differ (it may branch on
``delta_2``, i.e. on ``up + down``); SCIP's node counts then differ state by state, in both
directions. It is therefore not offered as a formulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import pandas as pd

from .errors import ModelError
from .problem import HorizonProblem
from .stages import agreeing_directions

__all__ = ["MLDModel", "BigM", "FORMULATIONS", "DEFAULT_FORMULATION", "check_formulation", "model"]

#: The formulations of the mode disjunction, with a one-line description.
FORMULATIONS = {
    "bigm": "big-M constraints with constants from the reachable boxes (bounds.big_m)",
    "bigm-lp": "the same big-M constraints with constants from LP bounds over the hull relaxation (bounds.lp_big_m)",
    "hull": "convex hull: disaggregated (perspective) copies of (x_j, u_j) per mode, regions cut by the "
            "reachable box",
}

_BIGM = ("bigm", "bigm-lp")

#: The formulation of :func:`model` when none is named.
DEFAULT_FORMULATION = "bigm"


@dataclass(frozen=True)
class BigM:
    """Big-M constants at one state, per stage ``j`` and mode ``i`` (0-based).

    Attributes
    ----------
    u_lo, u_hi : input box, (N,) for a scalar input, (N, nu) otherwise; x_lo, x_hi : (N + 1, nx) state box.
    region : list over modes of (N, rows_i) arrays: upper bounds of ``Ex x_j + Eu u_j - e``.
    up, down : list over modes of (N, nx) arrays: bounds of ``x_{j+1} - f_i(x_j, u_j)`` from
        above and of ``f_i(x_j, u_j) - x_{j+1}``.
    """

    u_lo: np.ndarray
    u_hi: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray
    region: list[np.ndarray]
    up: list[np.ndarray]
    down: list[np.ndarray]

    @property
    def empty(self) -> bool:
        """Whether the input box is empty (the problem is then infeasible)."""
        return bool(np.any(self.u_lo > self.u_hi + 1e-12))

    def to_frame(self) -> pd.DataFrame:
        """One row per (stage, mode, kind, row): the constants for inspection."""
        recs = []
        for i, (reg, up, dn) in enumerate(zip(self.region, self.up, self.down)):
            for j in range(reg.shape[0]):
                recs += [dict(stage=j, mode=i + 1, kind="region", row=k, M=float(v)) for k, v in enumerate(reg[j])]
                recs += [dict(stage=j, mode=i + 1, kind="dynamics_up", row=k, M=float(v)) for k, v in enumerate(up[j])]
                recs += [dict(stage=j, mode=i + 1, kind="dynamics_down", row=k, M=float(v))
                         for k, v in enumerate(dn[j])]
        return pd.DataFrame.from_records(recs)


def check_formulation(formulation) -> str:
    """The formulation name, or :class:`ModelError` naming the argument and listing the valid ones."""
    if not isinstance(formulation, str) or formulation not in FORMULATIONS:
        raise ModelError(f"formulation: expected one of {sorted(FORMULATIONS)}, got {formulation!r}")
    return formulation


def _factor(M: np.ndarray) -> np.ndarray:
    """A matrix ``F`` with ``F'F = M`` for a PSD ``M`` (rows of zero weight dropped)."""
    lam, V = np.linalg.eigh(M)
    keep = lam > 1e-14 * max(1.0, lam.max(initial=0.0))
    return (V[:, keep] * np.sqrt(lam[keep])).T


def _hull_columns(sys, switched: np.ndarray) -> np.ndarray:
    """State columns read by some mode's region rows or switched successor rows (``z`` for the backlash)."""
    used = np.zeros(sys.nx, dtype=bool)
    for m in sys.modes:
        used |= np.any(m.Ex != 0, axis=0)
        if switched.size:
            used |= np.any(m.A[switched] != 0, axis=0)
    return np.flatnonzero(used)


def _copy_terminal(T: np.ndarray | None, switched: np.ndarray, nx: int) -> np.ndarray:
    """The rows ``L`` (on the switched state rows) of ``T``'s row space that are 0 off them: ``L x[s] = 0``
    for every ``x`` with ``T x = 0`` (an orthonormal basis, (k, s.size); k = 0 without ``T``)."""
    if T is None or not switched.size:
        return np.zeros((0, switched.size))
    rest = np.setdiff1d(np.arange(nx), switched)
    rows = T
    if rest.size:  # y' T with y' T[:, rest] = 0
        u, sv, _ = np.linalg.svd(T[:, rest])
        rank = int(np.sum(sv > 1e-12 * max(1.0, sv.max(initial=0.0))))
        rows = u[:, rank:].T @ T
    _, sv, vt = np.linalg.svd(rows[:, switched])
    rank = int(np.sum(sv > 1e-12 * max(1.0, sv.max(initial=0.0))))
    return vt[:rank]


def _col(v) -> cp.Expression:
    """A length-N vector expression as an (N, 1) column."""
    return cp.reshape(v, (v.shape[0], 1), order="C")


class MLDModel:
    """The MIQP of a :class:`HorizonProblem`, built once with parameters for the state.

    Parameters
    ----------
    hp : HorizonProblem
    formulation : {'bigm', 'bigm-lp', 'hull'}
        How the mode disjunction is written (see the module docstring); all give the same
        optimum, they differ in the continuous relaxation the MIQP solver branches on.
        'bigm' and 'bigm-lp' build the same model (they differ in the constants passed to
        :meth:`set_state`).

    Attributes
    ----------
    problem : cp.Problem
        DPP problem with parameters ``x0``, ``u_prev`` and the big-M constants or boxes.
    u, x, delta : cp.Variable
        Inputs, states and the binary mode indicators of :attr:`problem`.
    cost_scale : cp.Parameter or None
        A factor (default 1) on the cost of :attr:`problem`; None on a tracking problem (its cost
        holds the reference parameters).
    relaxation : cp.Problem
        The continuous relaxation of the same model (``delta`` in [0, 1]), sharing the
        parameters; built on first use.
    """

    def __init__(self, hp: HorizonProblem, formulation: str = "bigm") -> None:
        self.hp = hp
        self.formulation = check_formulation(formulation)
        sys, N, nx, nm, nu = hp.system, hp.horizon, hp.system.nx, hp.system.n_modes, hp.nu
        self.x0 = cp.Parameter(nx, name="x0")
        self.u_prev = cp.Parameter(nu, name="u_prev")
        # references to track (hp.tracking): parameters, so the model is compiled once (DPP)
        self.x_ref = cp.Parameter((N + 1, nx), name="x_ref") if hp.tracking else None
        self.u_ref = cp.Parameter((N, nu), name="u_ref") if hp.tracking else None
        # a factor on the cost (13), 1 unless a re-solve needs the cost at another scale (method
        # 'miqp'); a parameter only where the cost has none (a product of two would not be DPP)
        self.cost_scale = None if hp.tracking else cp.Parameter(nonneg=True, value=1.0, name="cost_scale")
        if self.formulation in _BIGM:
            self.M_region = [cp.Parameter((N, m.e.size), nonneg=True, name=f"Mreg{i + 1}")
                             for i, m in enumerate(sys.modes)]
            self.M_up = [cp.Parameter((N, nx), nonneg=True, name=f"Mup{i + 1}") for i in range(nm)]
            self.M_down = [cp.Parameter((N, nx), nonneg=True, name=f"Mdown{i + 1}") for i in range(nm)]
        else:
            self.box_u_lo, self.box_u_hi = cp.Parameter((N, nu), name="u_lo"), cp.Parameter((N, nu), name="u_hi")
            self.box_x_lo, self.box_x_hi = cp.Parameter((N, nx), name="x_lo"), cp.Parameter((N, nx), name="x_hi")
        # Split the successor into directions where every mode agrees (plain equalities) and
        # state rows that carry the switching.
        self.agree, self.switched = agreeing_directions(sys.modes)
        self.hull_columns = _hull_columns(sys, self.switched)
        self.problem, (self.u, self.x, self.delta) = self._build(boolean=True)
        if not self.problem.is_dpp():  # pragma: no cover - guarded by tests
            raise ModelError("the MLD model is not DPP; re-solves would recompile")
        self._relaxation: cp.Problem | None = None

    @property
    def relaxation(self) -> cp.Problem:
        """The continuous relaxation (``0 <= delta <= 1``), a second DPP problem on the same parameters."""
        if self._relaxation is None:
            self._relaxation, _ = self._build(boolean=False)
        return self._relaxation

    def _build(self, boolean: bool) -> tuple[cp.Problem, tuple[cp.Variable, cp.Variable, cp.Variable]]:
        hp = self.hp
        sys, N, nx, nm, nu = hp.system, hp.horizon, hp.system.nx, hp.system.n_modes, hp.nu
        u = cp.Variable((N, nu), name="u")
        x = cp.Variable((N + 1, nx), name="x")
        d = cp.Variable((N, nm), boolean=boolean, name="delta")
        cons = [x[0] == self.x0, cp.sum(d, axis=1) == 1]
        if not boolean:
            cons += [d >= 0, d <= 1]
        prev = cp.reshape(self.u_prev, (1, nu), order="C")
        du = u - (cp.vstack([prev, u[:-1]]) if N > 1 else prev)
        for i in np.flatnonzero(np.isfinite(hp.rate)):
            cons += [du[:, i] <= hp.rate[i], -du[:, i] <= hp.rate[i]]
        for i in range(nu):
            if np.isfinite(hp.u_lo[i]):
                cons.append(u[:, i] >= hp.u_lo[i])
            if np.isfinite(hp.u_hi[i]):
                cons.append(u[:, i] <= hp.u_hi[i])
        soft = np.flatnonzero(hp.soft)
        # soft bounds (soft_weight w): the slack in cost units, t = w s >= 0, so that the cost reads
        # sum t + rho |t / w|^2 and the bound x <= hi + t / w; with s itself (cost w s) SCIP returned
        # a sequence 7e-6 above the optimum as optimal at w = 1e3 (tests/test_soft.py), not with t
        s = cp.Variable((N, soft.size), nonneg=True, name="slack") if soft.size else None
        for i in range(nx):
            give = s[:, int(np.searchsorted(soft, i))] / hp.soft_w[i] if hp.soft[i] else 0.0
            if np.isfinite(hp.x_lo[i]):
                cons.append(x[1:, i] + give >= hp.x_lo[i])
            if np.isfinite(hp.x_hi[i]):
                cons.append(x[1:, i] - give <= hp.x_hi[i])
        if hp.terminal is not None:
            cons.append(hp.terminal @ x[N] == 0)
        for j in range(N):
            for i in set(range(nm)) - set(hp.allowed_modes(j)):
                cons.append(d[j, i] == 0)
        m0 = sys.modes[0]
        if self.agree.shape[0]:
            K = self.agree
            cons.append(x[1:] @ K.T == x[:-1] @ (K @ m0.A).T + u @ (K @ m0.Bm).T + (K @ m0.c)[None, :])
        if self.formulation in _BIGM:
            cons += self._bigm(u, x, d)
        else:
            cons += self._hull(u, x, d)
        Fq, Fp = _factor(hp.Q), _factor(hp.P)
        ex = x if self.x_ref is None else x - self.x_ref
        eu = u if self.u_ref is None else u - self.u_ref
        cost = cp.sum_squares(ex[:-1] @ Fq.T)
        Rm = hp.Rm
        if np.count_nonzero(Rm - np.diag(np.diag(Rm))) == 0:
            # a diagonal R as weights of sum_squares (SCIP's numerics suffer from the factored form
            # sum_squares(u F'): measured an LP failure on a state of the Section 4 problem)
            for i in np.flatnonzero(np.diag(Rm)):
                cost = cost + float(Rm[i, i]) * cp.sum_squares(eu[:, i])
        else:
            cost = cost + cp.sum([cp.quad_form(eu[j], cp.psd_wrap(Rm)) for j in range(N)])
        if Fp.size:
            cost = cost + cp.sum_squares(Fp @ ex[N])
        if s is not None:  # the exact l1 penalty of the soft state bounds, plus its quadratic term
            cost = cost + cp.sum(s) + hp.soft_rho * cp.sum_squares(s @ np.diag(1.0 / hp.soft_w[soft]))
        return cp.Problem(cp.Minimize(cost if self.cost_scale is None else self.cost_scale * cost), cons), (u, x, d)

    def _bigm(self, u, x, d) -> list:
        sys, s = self.hp.system, self.switched
        ones = lambda k: np.ones((1, k))  # noqa: E731
        cons = []
        for i, m in enumerate(sys.modes):
            slack = 1 - d[:, i:i + 1]
            if m.e.size:
                g = x[:-1] @ m.Ex.T + u @ m.Eum.T - m.e[None, :]
                cons.append(g <= cp.multiply(self.M_region[i], slack @ ones(m.e.size)))
            if s.size:
                gap = x[1:, s] - (x[:-1] @ m.A[s].T + u @ m.Bm[s].T + m.c[s][None, :])
                cons.append(gap <= cp.multiply(self.M_up[i][:, s], slack @ ones(s.size)))
                cons.append(-gap <= cp.multiply(self.M_down[i][:, s], slack @ ones(s.size)))
        return cons

    def _hull(self, u, x, d) -> list:
        sys, s, N, nx, nu = self.hp.system, self.switched, self.hp.horizon, self.hp.system.nx, self.hp.nu
        # only the state columns that some region row or switched successor row reads are
        # disaggregated; the others get the plain box, which is what the full disaggregation
        # implies for them (each disjunct is P_i x box, and conv(U_i P_i x box) = conv(U_i P_i) x box)
        c, rest = self.hull_columns, np.setdiff1d(np.arange(nx), self.hull_columns)
        X = [cp.Variable((N, c.size), name=f"x_mode{i + 1}") for i in range(sys.n_modes)] if c.size else []
        U = [cp.Variable((N, nu), name=f"u_mode{i + 1}") for i in range(sys.n_modes)]
        cons = [u == sum(U)]
        if c.size:
            cons.append(x[:-1, c] == sum(X))
        if rest.size:
            cons += [x[:-1, rest] >= self.box_x_lo[:, rest], x[:-1, rest] <= self.box_x_hi[:, rest]]
        succ = 0
        L = _copy_terminal(self.hp.terminal, s, nx)
        for i, m in enumerate(sys.modes):
            dc = _col(d[:, i])
            Du = dc @ np.ones((1, nu))
            cons += [U[i] >= cp.multiply(self.box_u_lo, Du), U[i] <= cp.multiply(self.box_u_hi, Du)]
            term = U[i] @ m.Eum.T
            if c.size:
                Dx = dc @ np.ones((1, c.size))
                cons += [X[i] >= cp.multiply(self.box_x_lo[:, c], Dx), X[i] <= cp.multiply(self.box_x_hi[:, c], Dx)]
                term = term + X[i] @ m.Ex[:, c].T
            if m.e.size:
                cons.append(term <= dc @ m.e[None, :])
            if s.size:
                own = U[i] @ m.Bm[s].T + dc @ m.c[s][None, :]
                if c.size:
                    own = own + X[i] @ m.A[np.ix_(s, c)].T
                succ = succ + own
                if L.shape[0]:  # the terminal equality on this copy's successor (module docstring)
                    cons.append(L @ own[N - 1] == 0)
        if s.size:
            cons.append(x[1:, s] == succ)
        return cons

    def magnitudes(self, bigm: BigM) -> dict[str, np.ndarray]:
        """How large each variable of the model can be at the state of ``bigm``, by variable name.

        The largest ``|value|`` the reachable boxes of ``bigm`` allow: ``u`` (N, nu) and ``x``
        (N + 1, nx), and in 'hull' the copies ``u_mode<i>`` and ``x_mode<i>`` (those of ``u`` and
        of ``x``'s disaggregated columns). A column scaling for a solver whose tolerances are
        absolute (method 'miqp' on SCIP, :mod:`hybridmpc.methods._scip`); the binaries, the soft
        bounds' slacks and the solver's own auxiliary variables are not listed.
        """
        N, nu = self.hp.horizon, self.hp.nu
        u = np.maximum(np.abs(np.reshape(bigm.u_lo, (N, nu))), np.abs(np.reshape(bigm.u_hi, (N, nu))))
        x = np.maximum(np.abs(bigm.x_lo), np.abs(bigm.x_hi))
        out = {"u": u, "x": x}
        if self.formulation not in _BIGM:
            for i in range(self.hp.system.n_modes):
                out[f"u_mode{i + 1}"] = u
                if self.hull_columns.size:
                    out[f"x_mode{i + 1}"] = x[:N, self.hull_columns]
        return out

    def set_state(self, theta: np.ndarray, bigm: BigM) -> None:
        """Set the parameters for ``theta = [u_{-1}; x_0]``: its big-M constants or its boxes."""
        hp = self.hp
        x0, u_prev = hp.split_theta(np.asarray(theta, dtype=float))
        nu = hp.nu
        self.u_prev.value = u_prev
        self.x0.value = x0
        if hp.tracking:
            self.x_ref.value, self.u_ref.value = hp.references(np.asarray(theta, dtype=float))
        if self.formulation in _BIGM:
            for i in range(self.hp.system.n_modes):
                self.M_region[i].value = bigm.region[i]
                self.M_up[i].value = bigm.up[i]
                self.M_down[i].value = bigm.down[i]
        else:
            N = self.hp.horizon
            u_lo, u_hi = np.reshape(bigm.u_lo, (N, nu)), np.reshape(bigm.u_hi, (N, nu))
            self.box_u_lo.value = u_lo
            self.box_u_hi.value = np.maximum(u_hi, u_lo)
            self.box_x_lo.value = bigm.x_lo[:N]
            self.box_x_hi.value = np.maximum(bigm.x_hi[:N], bigm.x_lo[:N])


def model(problem: HorizonProblem, formulation: str | None = None) -> MLDModel:
    """The problem's MLD model in ``formulation`` (:data:`DEFAULT_FORMULATION` when None), built on
    first use and cached in ``problem.cache``."""
    formulation = DEFAULT_FORMULATION if formulation is None else formulation
    key = f"mld:{check_formulation(formulation)}"
    mld = problem.cache.get(key)
    if mld is None:
        mld = problem.cache[key] = MLDModel(problem, formulation)
    return mld
