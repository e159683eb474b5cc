"""Methods layer, method 'miqp' on SCIP: the MLD model handed to SCIP as a pyscipopt model of our own.

Why not CVXPY's SCIP interface (issue #25). CVXPY is a conic front end: it passes a quadratic
cost to SCIP as second-order cones (``tests/test_miqp_scip.py`` checks that it still does), each
written as the nonconvex quadratic ``sum_i y_i^2 - t^2 <= 0`` with ``t = 1 + s``, ``y_0 = 1 - s``
for a cost term ``s``. SCIP bounds that by branching on continuous variables and its dual bound
creeps up: on ``coulomb_friction`` at N = 3 from ``x0 = [-0.3326, -1.0188]``, ``u_(-1) = 1.1932``
(8 mode sequences) 5.3e4 nodes in 20 s, primal and dual bound 1.4e-8 apart, the gap 1e-9 not
reached; on this model 3 nodes. At N = 4 (10 states per problem, benchmarks/miqp_scip.py) 9 of
110 solves through CVXPY ran into 10 s (humanoid_walls 4, ball_and_paddle 3, the cart 2), none here.

The model:

* **the cost** ``c'w + sum_k a_k w_k^2`` (``a_k > 0``; a non-diagonal block of the Hessian is
  factored, ``y = F w`` with ``F'F`` the block) as one epigraph variable per square,
  ``a_k w_k^2 <= eta_k``, objective ``c'w + sum_k eta_k``, and their sum
  ``sum_k a_k w_k^2 <= sum_k eta_k``: convex, and SCIP separates them by gradient cuts (its convex
  handler on the whole sum, :data:`hybridmpc.methods.miqp.MIQP_SOLVERS`). Each alone is not
  enough: with the sum only, SCIP cut at one node without end (dead_zone at N = 8 from the
  harness's first state: 6e4 cuts in 15 s; 0.3 s with both), with the squares only the tolerance
  1e-7 on each adds up and 3 of 110 states at N = 4 ran into 10 s (humanoid_walls 2,
  two_mass_backlash 1; none with both; measured with an earlier estimate of the cost's scale,
  the cost of the relaxation's sequence).
* **scaled**, because SCIP's tolerances are absolute: inputs and states divided by the largest
  value their reachable box allows (:meth:`MLDModel.magnitudes`), the cost by ``scale`` (an
  estimate of the optimum, the caller's), the cost's own variables (CVXPY's factors, slacks) so
  that each square reads ``w_k^2`` at the estimate, each row by its largest coefficient; all
  factors are powers of two. Measured at N = 4 (110 states): without the first, the cart's nodes
  rose from at most 5 to 1.4e3; without the cost's scale, 21 solves had to be repeated at the
  scale of a cost below 1e-4 (the working unit's; ``RESCALE_BELOW`` of ``miqp``), where SCIP's
  objective is as far as 4e-4 (relative) from the optimum.

The data are CVXPY's own (``get_problem_data`` of the model's continuous relaxation for a QP
solver, DPP, so nothing is compiled again at a new state): nothing of the MLD model is written
twice. The binaries are the columns of ``delta``.
"""

from __future__ import annotations

import warnings
import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import ModelError, ModelWarning
from ..mld import BigM, MLDModel
from ..problem import HorizonProblem

__all__ = ["Answer", "solve", "warn_if_slow", "SCIP_WARN_SEQUENCES"]

#: Above this many mode sequences 'miqp' on SCIP warns before a solve without a time limit
#: (:func:`warn_if_slow`). Measured (3 states each, the harness's, as in benchmarks/miqp_scip.py):
#: at most 7 s up to 1.2e5 sequences (every problem of the set at N = 8, four at N = 10,
#: ball_and_paddle at N = 6: 7^6), 3 - 17 s at 7^7 = 8.2e5 (ball_and_paddle, N = 7), 4 s to beyond
#: 30 s at 7^8 (N = 8) and at 3^12 (dead_zone, N = 12; 1 - 6 s on four others), where 'bnb' takes
#: milliseconds.
SCIP_WARN_SEQUENCES = 2e5


def warn_if_slow(problem: HorizonProblem, time_limit: float | None) -> None:
    """Warn (:class:`ModelWarning`) before a SCIP solve without a time limit over more than
    :data:`SCIP_WARN_SEQUENCES` mode sequences: its branch and bound may take minutes there."""
    n = problem.n_sequences
    if time_limit is None and n > SCIP_WARN_SEQUENCES:
        warnings.warn(ModelWarning(
            f"method 'miqp' (SCIP): {n:.3g} mode sequences; SCIP's branch and bound may take minutes on this many "
            f"(measured on the problem set: seconds up to 1e5 sequences, beyond 30 s from some states at 7^8 and "
            f"3^12); give time_limit= (the best sequence found is then returned as 'user_limit') or use method "
            f"'bnb' (exact, milliseconds on those problems)"), stacklevel=3)


#: Column indices of the named variables of each model's relaxation (CVXPY's variable offsets).
_COLUMNS: weakref.WeakKeyDictionary[MLDModel, dict[str, np.ndarray]] = weakref.WeakKeyDictionary()
#: Scale factors are powers of two within [2^-_POW, 2^_POW] (exact in floating point).
_POW = 30


@dataclass(frozen=True)
class Answer:
    """One MIQP solve's outcome, in the units of the caller's model (method 'miqp', every solver).

    Attributes
    ----------
    kind : str
        'optimal' (the solver's gap closed), 'user_limit' (the time limit, with a solution),
        'infeasible' or 'failed'.
    native : str
        The solver's status, or why it failed.
    sequence : (N,) int array or None
        The 0-based modes of the best solution found.
    inputs : (N, nu) array or None
        Its inputs.
    objective : float
        Its cost (13) (the solver's value times the scale its cost was divided by).
    nodes : float
        Branch-and-bound nodes (SCIP: ``getNTotalNodes()``, every run, the root counted).
    timed_out : bool
        The time limit ran out before any solution was found.
    """

    kind: str
    native: str
    sequence: np.ndarray | None = None
    inputs: np.ndarray | None = None
    objective: float = float("nan")
    nodes: float = float("nan")
    timed_out: bool = False


#: SCIP's statuses with a usable solution, and what they mean here.
_KINDS = {"optimal": "optimal", "gaplimit": "optimal", "timelimit": "user_limit"}


def _pow2(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    ok = np.isfinite(v) & (v > 0)
    out = np.ones_like(v)
    out[ok] = np.exp2(np.clip(np.round(np.log2(v[ok])), -_POW, _POW))
    return out


def _data(mld: MLDModel):
    """CVXPY's QP data of the relaxation at the parameters' current values, and the named columns."""
    import cvxpy as cp

    data, _, inverse = mld.relaxation.get_problem_data(cp.CLARABEL)
    cols = _COLUMNS.get(mld)
    if cols is None:
        offsets = [d for d in inverse if getattr(d, "var_offsets", None)][-1].var_offsets
        # a variable with attributes (the soft bounds' nonnegative slack) is replaced by CVXPY's
        # own and has no offset: none of those is needed here
        cols = {v.name(): offsets[v.id] + np.arange(v.size).reshape(v.shape, order="F")
                for v in mld.relaxation.variables() if v.id in offsets}
        _COLUMNS[mld] = cols
    dims = data["dims"]
    if dims.exp or dims.soc or dims.psd or dims.p3d:  # pragma: no cover - the MLD model is a QP
        raise ModelError("the MLD model's relaxation has non-linear cones; SCIP's model takes linear rows only")
    offset = float(data["param_prob"].apply_parameters(quad_obj=True)[2])
    return data, cols, offset


def _hessian(P) -> sp.csr_array:
    """The full symmetric Hessian (CVXPY may hand over its upper triangle only)."""
    P = sp.csr_array(P)
    if sp.tril(P, k=-1).nnz == 0 and sp.triu(P, k=1).nnz:
        P = P + sp.triu(P, k=1).T
    return sp.csr_array(P)


def _quadratic(model, w: list, P: sp.csr_array) -> list:
    """Terms ``(coefficient, variable)`` of ``0.5 w'Pw`` as a sum of squares (new rows for blocks)."""
    from pyscipopt import quicksum

    used = np.flatnonzero(np.asarray(abs(P).sum(axis=0)).ravel())
    if used.size == 0:
        return []
    sub = P[used][:, used]
    n_blocks, label = connected_components(sub != 0, directed=False)
    terms = []
    for k in range(n_blocks):
        idx = np.flatnonzero(label == k)
        block = sub[idx][:, idx].toarray()
        if idx.size == 1:
            if block[0, 0] > 0:
                terms.append((0.5 * float(block[0, 0]), w[int(used[idx[0]])]))
            continue
        lam, V = np.linalg.eigh(0.5 * (block + block.T))
        keep = lam > 1e-14 * max(lam.max(initial=0.0), 1e-300)
        F = (V[:, keep] * np.sqrt(0.5 * lam[keep])).T
        for row in F:
            y = model.addVar(lb=None, ub=None)
            model.addCons(y == quicksum(float(a) * w[int(used[i])] for a, i in zip(row, idx) if a != 0))
            terms.append((1.0, y))
    return terms


def solve(mld: MLDModel, bigm: BigM, *, scale: float, params: dict,
          excluded: tuple[tuple[int, ...], ...] = ()) -> Answer:
    """Solve ``mld`` (its parameters set for the state, :meth:`MLDModel.set_state`) with SCIP.

    Parameters
    ----------
    mld : MLDModel
    bigm : BigM
        The constants and boxes the parameters were set from (the columns' scale).
    scale : float
        The cost is divided by it (> 0): an estimate of the optimum, so that SCIP's absolute
        tolerances are relative to the cost.
    params : dict
        SCIP parameters (``Model.setParams``).
    excluded : sequences of 1-based modes
        Each excluded by the no-good cut ``sum_j delta[j, s_j] <= N - 1``.

    Returns
    -------
    Answer
        'failed' with SCIP's message where it raises (e.g. 'SCIP: error in LP solver!').

    Raises
    ------
    KeyboardInterrupt
        When SCIP stopped on Ctrl-C (status 'userinterrupt', ``misc/catchctrlc``).
    """
    try:
        m, w, s, D, cols = _build(mld, bigm, scale, excluded)
        m.setParams(params)
        m.optimize()
    except Exception as exc:  # SCIP's own errors
        return Answer("failed", f"{type(exc).__name__}: {exc}")
    status, nodes = m.getStatus(), float(m.getNTotalNodes())
    if status == "userinterrupt":
        raise KeyboardInterrupt("SCIP was interrupted (Ctrl-C)")
    if status in ("infeasible", "inforunbd"):  # the cost is bounded below: infeasible
        return Answer("infeasible", status, nodes=nodes)
    if m.getNSols() == 0:
        return Answer("failed", f"status {status!r} and no feasible mode sequence found", nodes=nodes,
                      timed_out=status == "timelimit")
    if status not in _KINDS:
        return Answer("failed", f"status {status!r}", nodes=nodes)
    best = m.getBestSol()
    values = np.array([m.getSolVal(best, v) for v in w]) * s
    return Answer(_KINDS[status], status, np.argmax(values[D], axis=1), values[cols["u"]],
                  float(m.getSolObjVal(best)) * scale, nodes)


def _scales(mld: MLDModel, bigm: BigM, cols: dict[str, np.ndarray], P: sp.csr_array, scale: float) -> np.ndarray:
    """The columns' scales (powers of two): inputs and states by their reachable box, the binaries
    1, the cost's own variables (CVXPY's factors of the sum of squares, the slacks) so that each
    square ``a_j w_j^2`` of the cost reads ``w_j^2`` at the estimate (``a_j s_j^2 / scale = 1``)."""
    s, named = np.ones(P.shape[0]), np.zeros(P.shape[0], dtype=bool)
    for name, mag in mld.magnitudes(bigm).items():
        if name in cols:
            s[cols[name].ravel()] = _pow2(np.ravel(mag))
            named[cols[name].ravel()] = True
    named[cols["delta"].ravel()] = True
    s[cols["delta"].ravel()] = 1.0
    diag = np.asarray(P.diagonal(), dtype=float)
    own = ~named & (diag > 0)
    s[own] = _pow2(np.sqrt(2.0 * scale / diag[own]))
    return s


def _build(mld: MLDModel, bigm: BigM, scale: float, excluded):
    """The scaled pyscipopt model, its variables, their scales, and the columns of ``delta`` and the rest."""
    from pyscipopt import Model, quicksum

    data, cols, offset = _data(mld)
    A, b, nz, nl = sp.csr_array(data["A"]), np.asarray(data["b"], dtype=float), data["dims"].zero, data["dims"].nonneg
    c, P = np.asarray(data["c"], dtype=float), _hessian(data["P"])
    n = c.size
    s = _scales(mld, bigm, cols, P, scale)
    binary = np.zeros(n, dtype=bool)
    binary[cols["delta"].ravel()] = True
    As = sp.csr_array(A @ sp.diags_array(s))
    row_max = np.zeros(As.shape[0])
    np.maximum.at(row_max, np.repeat(np.arange(As.shape[0]), np.diff(As.indptr)), np.abs(As.data))
    r = 1.0 / _pow2(row_max)
    As, bs = sp.csr_array(sp.diags_array(r) @ As), r * b
    Ps = sp.csr_array(sp.diags_array(s) @ P @ sp.diags_array(s)) / scale
    cs = s * c / scale

    m = Model()
    m.hideOutput(True)
    lower, upper = data.get("lower_bounds"), data.get("upper_bounds")
    w = []
    for j in range(n):
        if binary[j]:
            w.append(m.addVar(vtype="B", lb=0, ub=1))
            continue
        lo = None if lower is None or not np.isfinite(lower[j]) else float(lower[j]) / s[j]
        hi = None if upper is None or not np.isfinite(upper[j]) else float(upper[j]) / s[j]
        w.append(m.addVar(vtype="C", lb=lo, ub=hi))
    for i in range(nz + nl):
        lo, hi = As.indptr[i], As.indptr[i + 1]
        if lo == hi:  # a constant row: it holds, or the model is infeasible
            if (abs(bs[i]) > 1e-9 * (1.0 + abs(b[i])) if i < nz else bs[i] < -1e-9 * (1.0 + abs(b[i]))):
                m.addCons(m.addVar(lb=0.0, ub=0.0) >= 1.0)  # for SCIP to report as infeasible
            continue
        expr = quicksum(float(v) * w[int(j)] for j, v in zip(As.indices[lo:hi], As.data[lo:hi]))
        m.addCons(expr == float(bs[i]) if i < nz else expr <= float(bs[i]))
    D = cols["delta"]
    for seq in excluded:
        m.addCons(quicksum(w[int(D[j, k - 1])] for j, k in enumerate(seq)) <= len(seq) - 1)
    terms = _quadratic(m, w, Ps)
    objective = quicksum(float(cs[j]) * w[j] for j in np.flatnonzero(cs))
    if terms:
        # one epigraph per term (tangents of a square close the gap at once), and their sum over
        # the whole sum of squares (the tolerance 1e-7 then holds on the cost, not on each term)
        etas = [m.addVar(lb=0, ub=None) for _ in terms]
        for (a, v), eta in zip(terms, etas):
            m.addCons(a * v * v <= eta)
        m.addCons(quicksum(a * v * v for a, v in terms) <= quicksum(etas))
        objective = objective + quicksum(etas)
    m.setObjective(objective + offset / scale, "minimize")
    return m, w, s, D, cols
