"""Bench layer: the peers suite -- the horizon problems as native models of other tools, against ``bnb``.

What a user after speed would write instead of hybridmpc, each timed per solve as the wall time of
one call, state in, answer out (model building and a warm-up solve excluded), and each answer
re-simulated through the true system and checked against the exact reference (``verdict``):

* ``daqp-bnb`` -- DAQP's own branch and bound (binary constraints, ``sense`` 16) on the MLD model
  condensed once per (problem, N): the equalities are eliminated over the continuous variables,
  so the binaries and a few free directions are left, with a positive definite Hessian and rows
  of unit length; a solve updates the linear term and the bounds (affine in the state) and calls
  DAQP's C solver, at its default settings.
* ``gurobipy`` -- a persistent Gurobi model of the same MLD (built once, right-hand sides updated
  per solve, ``Threads=1``, tolerances 1e-9, Gurobi's defaults otherwise), when ``gurobipy``
  imports and has a licence; 'skipped' rows otherwise, and for a model over the size-limited
  licence that pip's gurobipy bundles (200 variables with a quadratic objective, as here; 2000
  variables or linear constraints otherwise). The model is not reset
  between solves: a repeat at the same state may start from the previous answer (Gurobi's own
  re-solve; ``bnb`` starts each call afresh).
* CVXPY + each installed MIQP solver: the library's own method ``miqp``, and ``enumerate`` (the
  exact reference), through :meth:`HorizonProblem.solve`; hybridmpc's ``bnb`` as its persistent
  solver, :class:`hybridmpc.methods.bnb.BnBSolver` (built once per problem like the peers' models;
  the compiled step, the same answers as ``problem.solve``).

The MLD is the library's (:class:`hybridmpc.mld.MLDModel`, formulation 'bigm'), taken as matrices
from CVXPY's canonical form of its continuous relaxation (:func:`dense_mld`): nothing of the
formulation is written twice. Its big-M constants are fixed in the matrices; they are those of
:func:`hybridmpc.bounds.big_m` at the states solved so far (elementwise the largest, so valid at
each of them), and a state that needs larger ones rebuilds the model first (untimed, counted in
``build_time_s``).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import HybridMPCError, ModelError
from ..mld import BigM
from ..problem import HorizonProblem
from ..status import ERROR, FEASIBLE, INFEASIBLE, NAMES, OPTIMAL, SKIPPED, SOLVER_ERROR, USER_LIMIT
from .configs import MethodConfig, parse_methods

__all__ = ["PEERS", "REPEAT", "BUDGET_S", "DEFAULT_METHODS", "DenseMLD", "dense_mld", "covers", "union", "DaqpBnB",
           "GurobiMLD", "parse_peers", "solve_peer", "gurobi_unavailable", "licence_limit"]

#: The native peers: method name -> (solver label, formulation label).
PEERS = {"daqp-bnb": ("daqp", "bigm-condensed"), "gurobipy": ("GUROBI", "bigm")}
#: Timed solves per row, at most (the row keeps their median, p95 and max) ...
REPEAT = 20
#: ... and no more once this many seconds are spent on the row (slow peers get one or two).
BUDGET_S = 1.0
#: hybridmpc's methods in the suite by default: the method, and the exact reference beside it.
DEFAULT_METHODS = ("bnb", "enumerate:daqp", "miqp")
#: Gurobi's parameters of the persistent model.
GUROBI_PARAMS = {"OutputFlag": 0, "Threads": 1, "MIPGap": 1e-9, "MIPGapAbs": 1e-9, "FeasibilityTol": 1e-9,
                 "IntFeasTol": 1e-9, "OptimalityTol": 1e-9}


# ----------------------------------------------------------------------------------------------
# the MLD as matrices
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DenseMLD:
    """``min 1/2 v'Pv + q'v  s.t.  A v = b0 + Bt theta,  F v <= g0 + Gt theta``, ``v[binary]`` in {0, 1}.

    ``theta = [u_{-1}; x_0]`` (:meth:`HorizonProblem.theta`); ``inputs`` and ``delta`` are the
    columns of ``u`` (N, nu) and of the mode indicators (N, modes), in CVXPY's column-major
    order; ``bigm`` the constants in the matrices.
    """

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b0: np.ndarray
    Bt: np.ndarray
    F: np.ndarray
    g0: np.ndarray
    Gt: np.ndarray
    binary: np.ndarray
    inputs: np.ndarray
    shape_u: tuple[int, int]
    shape_delta: tuple[int, int]
    bigm: BigM

    def answer(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inputs ((N,) or (N, nu)) and the 1-based mode sequence of a solution ``v``."""
        N, nu = self.shape_u
        u = v[self.inputs].reshape((nu, N)).T
        d = v[self.binary].reshape((self.shape_delta[1], N)).T
        return (u[:, 0] if nu == 1 else u), np.argmax(d, axis=1) + 1


def dense_mld(problem: HorizonProblem, bigm: BigM) -> DenseMLD:
    """The big-M MLD model of ``problem`` (:class:`hybridmpc.mld.MLDModel`) as matrices.

    CVXPY's canonical QP form of the model's continuous relaxation (the data CVXPY hands DAQP) is
    taken at ``theta = 0`` and at each unit vector: the matrices do not depend on the state, the
    right-hand sides are affine in it. The relaxation's bound rows ``0 <= delta <= 1`` are dropped
    (the peers make ``delta`` binary).
    """
    import cvxpy as cp

    from ..mld import MLDModel

    if problem.tracking:
        raise ModelError("peers: tracking problems are not modelled (the references would enter the cost)")
    mld = MLDModel(problem, "bigm")
    rel = mld.relaxation
    n_theta = problem.nu + problem.nx
    data = []
    for k in range(n_theta + 1):
        theta = np.zeros(n_theta)
        if k:
            theta[k - 1] = 1.0
        mld.set_state(theta, bigm)
        d, _, inverse = rel.get_problem_data(cp.DAQP)
        data.append(d)
    d0 = data[0]
    dense = {key: np.asarray(d0[key].toarray() if hasattr(d0[key], "toarray") else d0[key], dtype=float)
             for key in ("P", "q", "A", "F")}
    for d in data[1:]:
        for key in ("P", "q", "A", "F"):
            other = d[key].toarray() if hasattr(d[key], "toarray") else d[key]
            if not np.array_equal(np.asarray(other, dtype=float), dense[key]):  # pragma: no cover - DPP guard
                raise ModelError(f"peers: the MLD's {key} depends on the state")
    Bt = np.column_stack([d["b"] - d0["b"] for d in data[1:]])
    Gt = np.column_stack([d["G"] - d0["G"] for d in data[1:]])
    offsets = [i for i in inverse if hasattr(i, "var_offsets")][-1].var_offsets
    var = {v.name(): v for v in rel.variables()}

    def columns(name: str) -> np.ndarray:
        start = offsets[var[name].id]
        return np.arange(start, start + var[name].size)

    binary = columns("delta")
    F = dense["F"]
    bound_row = (np.count_nonzero(F, axis=1) == 1) & np.isin(np.argmax(np.abs(F), axis=1), binary)
    P = dense["P"]
    return DenseMLD(P=0.5 * (P + P.T), q=dense["q"], A=dense["A"], b0=np.asarray(d0["b"], dtype=float), Bt=Bt,
                    F=F[~bound_row], g0=np.asarray(d0["G"], dtype=float)[~bound_row], Gt=Gt[~bound_row],
                    binary=binary, inputs=columns("u"), shape_u=var["u"].shape, shape_delta=var["delta"].shape,
                    bigm=bigm)


def covers(model: BigM, state: BigM) -> bool:
    """Whether the constants of ``model`` are at least those ``state`` needs (then valid there)."""
    return all(np.all(a >= b) for f in ("region", "up", "down") for a, b in zip(getattr(model, f), getattr(state, f)))


def union(a: BigM, b: BigM) -> BigM:
    """Elementwise the larger constants of two states: valid at both."""
    return dataclasses.replace(a, **{f: [np.maximum(x, y) for x, y in zip(getattr(a, f), getattr(b, f))]
                                     for f in ("region", "up", "down")})


# ----------------------------------------------------------------------------------------------
# the native peers
# ----------------------------------------------------------------------------------------------
#: DAQP's exit flags -> row status: 1, 2 optimal (soft optimal); another positive flag (DAQP 0.11
#: returns 4 and 5, undocumented) 'feasible', its answer read and checked like any other; -1
#: infeasible; -4 and -7 the iteration and time limits (no answer read); the rest solver errors.
_DAQP_STATUS = {1: NAMES[OPTIMAL], 2: NAMES[OPTIMAL], -1: NAMES[INFEASIBLE], -4: NAMES[USER_LIMIT],
                -7: NAMES[USER_LIMIT]}
#: Weight of ``|delta|^2`` added to the condensed Hessian. With one mode per stage
#: (``sum_i delta[j, i] = 1``) it is ``eps N`` at every binary point: the optimum is unchanged,
#: and the Hessian DAQP needs is positive definite in the binaries too.
BINARY_WEIGHT = 1e-6
#: DAQP's settings of the peer (its defaults otherwise).
DAQP_SETTINGS: dict[str, Any] = {}


class DaqpBnB:
    """DAQP's branch and bound on the condensed MLD; ``solve(theta)`` is one call, state in, answer out.

    Condensing: with ``v = (c, b)`` (continuous, binary), the equality rows that read a continuous
    variable give ``c = s(theta) - G b + Z y`` (``Z`` a basis of their null space in ``c``); the
    rows on binaries alone (one mode per stage) stay equalities. DAQP's variables are ``(b, y)``,
    the binaries first, as simple bounds ``0 <= b <= 1`` with ``sense`` 16; every other row is
    scaled to unit length.
    """

    def __init__(self, mld: DenseMLD, time_limit: float | None = None, theta: np.ndarray | None = None,
                 settings: dict | None = None) -> None:
        import daqp

        n = mld.P.shape[0]
        b = mld.binary
        c = np.setdiff1d(np.arange(n), b)
        Ac, Ab = mld.A[:, c], mld.A[:, b]
        only_binary = ~np.any(Ac != 0, axis=1)
        E, e0, eT = Ab[only_binary], mld.b0[only_binary], mld.Bt[only_binary]
        Ac, Ab, be0, beT = Ac[~only_binary], Ab[~only_binary], mld.b0[~only_binary], mld.Bt[~only_binary]
        U, sv, Vt = np.linalg.svd(Ac) if Ac.size else (np.zeros((0, 0)), np.zeros(0), np.eye(c.size))
        r = int(np.sum(sv > 1e-10 * sv[0])) if sv.size else 0
        pinv = Vt[:r].T @ ((U[:, :r] / sv[:r]).T)
        Z = Vt[r:].T
        # dependent rows among them: U_2'(be - Ab b) = 0, conditions on the binaries alone
        E = np.vstack([E, U[:, r:].T @ Ab])
        e0, eT = np.concatenate([e0, U[:, r:].T @ be0]), np.vstack([eT, U[:, r:].T @ beT])
        nb, ny = b.size, Z.shape[1]
        T = np.zeros((n, nb + ny))  # v = s0 + sT theta + T w,  w = (b, y)
        T[np.ix_(c, np.arange(nb))] = -pinv @ Ab
        T[np.ix_(c, nb + np.arange(ny))] = Z
        T[b, np.arange(nb)] = 1.0
        s0, sT = np.zeros(n), np.zeros((n, mld.Bt.shape[1]))
        s0[c], sT[c] = pinv @ be0, pinv @ beT
        H = T.T @ mld.P @ T
        H[np.arange(nb), np.arange(nb)] += BINARY_WEIGHT
        self.f0, self.fT = T.T @ (mld.P @ s0 + mld.q), T.T @ (mld.P @ sT)
        Fw = mld.F @ T
        h0, hT = mld.g0 - mld.F @ s0, mld.Gt - mld.F @ sT
        # rows of unit length: DAQP's tolerances are absolute (unscaled, the humanoid's rows of
        # size 3e3 next to the one-mode rows made it report feasible states infeasible)
        fn, en = _norms(Fw), _norms(E)
        Fw, self.h0, self.hT = Fw / fn[:, None], h0 / fn, hT / fn[:, None]
        E, self.e0, self.eT = E / en[:, None], e0 / en, eT / en[:, None]
        self.T, self.s0, self.sT, self.mld = T, s0, sT, mld
        A = np.vstack([Fw, np.hstack([E, np.zeros((E.shape[0], ny))])])
        self.m_ineq, self.nb = Fw.shape[0], nb
        self.sense = np.concatenate([np.full(nb, 16), np.zeros(self.m_ineq), np.full(E.shape[0], 5)]).astype(np.int32)
        self._lower_ineq = np.full(self.m_ineq, -1e30)
        self._ones, self._zeros = np.ones(nb), np.zeros(nb)
        theta = np.zeros(mld.Bt.shape[1]) if theta is None else np.asarray(theta, dtype=float)
        upper, lower = self._bounds(theta)
        self.model = daqp.Model()
        self.model.settings = dict(DAQP_SETTINGS, **(settings or {}))
        flag, _ = self.model.setup(np.ascontiguousarray(H), self.f0 + self.fT @ theta, np.ascontiguousarray(A),
                                   upper, lower, self.sense)
        if flag < 0:
            raise ModelError(f"peers: DAQP setup failed (flag {flag}) on the condensed MLD")
        if time_limit is not None:
            self.model.settings = {"time_limit": float(time_limit)}
        self.n_variables, self.n_constraints = H.shape[0], A.shape[0] + nb

    def _bounds(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        eq = self.e0 + self.eT @ theta
        upper = np.concatenate([self._ones, self.h0 + self.hT @ theta, eq])
        return upper, np.concatenate([self._zeros, self._lower_ineq, eq])

    def solve(self, theta: np.ndarray) -> tuple[str, np.ndarray | None, dict]:
        """``(status, v, info)`` at ``theta``: the MLD's variables ``v`` (None without a solution)."""
        upper, lower = self._bounds(theta)
        self.model.update(f=self.f0 + self.fT @ theta, bupper=upper, blower=lower)
        x, _, flag, info = self.model.solve()
        status = _DAQP_STATUS.get(int(flag), NAMES[FEASIBLE] if flag > 0 else NAMES[SOLVER_ERROR])
        v = self.s0 + self.sT @ theta + self.T @ np.asarray(x) if flag > 0 else None
        return status, v, {"nodes": info.get("nodes"), "flag": int(flag)}


def _norms(M: np.ndarray) -> np.ndarray:
    """The length of each row of ``M`` (1 for a zero row)."""
    n = np.linalg.norm(M, axis=1)
    return np.where(n > 0, n, 1.0)


def gurobi_unavailable() -> str:
    """Why the gurobipy peer cannot run here ('' when it can): not installed, or no usable licence."""
    if importlib.util.find_spec("gurobipy") is None:
        return "skipped: gurobipy is not installed (`pip install gurobipy`; its bundled licence limits the model size)"
    try:
        _gurobi_env()
    except Exception as exc:  # a licence error, typically
        return f"skipped: gurobipy has no usable licence ({type(exc).__name__}: {exc})"[:300]
    return ""


_ENV: dict[str, Any] = {}


def _gurobi_env() -> Any:
    """One Gurobi environment per process (silent)."""
    if "env" not in _ENV:
        import gurobipy as gp

        env = gp.Env(empty=True)
        env.setParam("OutputFlag", 0)
        env.start()
        _ENV["env"] = env
    return _ENV["env"]


class GurobiMLD:
    """A persistent gurobipy model of the MLD: built once, right-hand sides updated per solve
    (``theta``, the state of the first solve, is not needed to build it)."""

    #: Gurobi's status codes -> row status: 2 optimal; 3, 4 infeasible (4, infeasible or unbounded:
    #: the cost is bounded below, so infeasible); 7-10 the iteration, node, time and solution
    #: limits; 13 'feasible' (a suboptimal answer, read and checked); the rest solver errors.
    _STATUS = {2: NAMES[OPTIMAL], 3: NAMES[INFEASIBLE], 4: NAMES[INFEASIBLE], 7: NAMES[USER_LIMIT],
               8: NAMES[USER_LIMIT], 9: NAMES[USER_LIMIT], 10: NAMES[USER_LIMIT], 13: NAMES[FEASIBLE]}

    def __init__(self, mld: DenseMLD, time_limit: float | None = None, theta: np.ndarray | None = None) -> None:
        import gurobipy as gp

        self.mld = mld
        m = gp.Model(env=_gurobi_env())
        for key, value in GUROBI_PARAMS.items():
            m.setParam(key, value)
        if time_limit is not None:
            m.setParam("TimeLimit", float(time_limit))
        n = mld.P.shape[0]
        vtype = np.full(n, gp.GRB.CONTINUOUS)
        vtype[mld.binary] = gp.GRB.BINARY
        self.v = m.addMVar(n, lb=-gp.GRB.INFINITY, ub=gp.GRB.INFINITY, vtype=vtype)
        m.setObjective(0.5 * (self.v @ mld.P @ self.v) + mld.q @ self.v, gp.GRB.MINIMIZE)
        self.eq = m.addMConstr(mld.A, self.v, "=", mld.b0)
        self.ineq = m.addMConstr(mld.F, self.v, "<", mld.g0)
        m.update()
        self.model = m

    def solve(self, theta: np.ndarray) -> tuple[str, np.ndarray | None, dict]:
        """``(status, v, info)`` at ``theta`` (see :meth:`DaqpBnB.solve`)."""
        mld = self.mld
        self.eq.RHS = mld.b0 + mld.Bt @ theta
        self.ineq.RHS = mld.g0 + mld.Gt @ theta
        self.model.optimize()
        status = self._STATUS.get(int(self.model.Status), NAMES[SOLVER_ERROR])
        v = np.asarray(self.v.X) if self.model.SolCount > 0 and status != NAMES[INFEASIBLE] else None
        return status, v, {"nodes": float(self.model.NodeCount), "flag": int(self.model.Status)}


_BUILDERS: dict[str, Callable[..., Any]] = {"daqp-bnb": DaqpBnB, "gurobipy": GurobiMLD}


def licence_limit(method: str, exc: BaseException) -> str:
    """The 'skipped' message of a gurobipy failure for want of a licence ('' for another failure).

    Gurobi raises the size limit of its bundled licence (error 10010, 'Model too large for
    size-limited license') at the first ``optimize``, not when the model is built.
    """
    if method != "gurobipy" or not (getattr(exc, "errno", None) == 10010 or "icense" in str(exc)):
        return ""
    return f"skipped: gurobipy: {exc}"[:500]


# ----------------------------------------------------------------------------------------------
# the suite: configurations, tasks, rows
# ----------------------------------------------------------------------------------------------
def parse_peers(tokens: Iterable[str] | None, quick: bool = False) -> list[MethodConfig]:
    """The configurations of the peers suite from ``--methods`` tokens (None: every one).

    Native peers by name (:data:`PEERS`: ``daqp-bnb``, ``gurobipy``); hybridmpc's methods as for
    the other suites (``bnb``, ``enumerate:daqp``, ``miqp``, ``miqp:SCIP`` ...,
    :func:`hybridmpc.bench.configs.parse_methods`). Default: :data:`DEFAULT_METHODS` (``miqp``
    with every installed MIQP solver) and both native peers.
    """
    tokens = list(DEFAULT_METHODS) + list(PEERS) if tokens is None else [str(t) for t in tokens]
    if "linear" in tokens:
        raise ModelError("methods: the linear baseline is a closed-loop controller, not a peer; "
                         f"peers: {sorted(PEERS)} and the methods of hybridmpc")
    native = [MethodConfig(t, PEERS[t][0], None, PEERS[t][1]) for t in dict.fromkeys(tokens) if t in PEERS]
    others = [t for t in tokens if t not in PEERS]
    configs = parse_methods(others, quick)[0] if others else []
    return [c for c in configs if c.method != "svd"] + native


_CACHE: dict[tuple, dict[str, Any]] = {}


def _peer(task: Any, problem: HorizonProblem, theta: np.ndarray, bigm: BigM) -> tuple[dict[str, Any], float]:
    """The task's native peer, built for constants that cover ``bigm`` (rebuilt when they do not);
    the seconds spent building it so far in this worker."""
    key = (task.problem, task.variant, task.horizon, task.method, task.time_limit)
    entry = _CACHE.get(key)
    if entry is None or not covers(entry["peer"].mld.bigm, bigm):
        t0 = time.perf_counter()
        wanted = bigm if entry is None else union(entry["peer"].mld.bigm, bigm)
        peer = _BUILDERS[task.method](dense_mld(problem, wanted), task.time_limit, theta)
        spent = (entry["build"] if entry else 0.0) + time.perf_counter() - t0
        entry = _CACHE[key] = {"peer": peer, "build": spent, "warm": None}
        while len(_CACHE) > 8:
            _CACHE.pop(next(iter(_CACHE)))
    return entry, entry["build"]


def solve_peer(task: Any, problem: HorizonProblem) -> dict:
    """The fields of a native peer's row (``task.method`` of :data:`PEERS`) on ``problem``.

    The peer's answer is re-simulated through the true system (``cost``, ``violation``, ``u0``,
    ``modes``; an answer outside the constraints gets ``verdict`` 'wrong'); ``walls`` are the
    wall times of up to ``task.repeat`` calls within :data:`BUDGET_S`, after an untimed warm-up
    (``warmup_time_s``). A failure of the peer is a status ('error' with its message for an
    exception; 'skipped' for gurobipy without a licence, or with a model over its size-limited
    licence: :func:`licence_limit`), never an exception.
    """
    from ..bounds import big_m

    x0 = np.asarray(task.x0, dtype=float)
    u = np.asarray(task.u, dtype=float)
    theta = np.concatenate([u if u.size else np.zeros(problem.nu), x0])
    try:
        entry, build = _peer(task, problem, theta, big_m(problem, theta))
    except Exception as exc:
        if licence_limit(task.method, exc):
            return {"status": NAMES[SKIPPED], "message": licence_limit(task.method, exc)}
        return {"status": NAMES[ERROR], "message": f"build: {type(exc).__name__}: {exc}"[:500]}
    peer = entry["peer"]

    def call() -> tuple[str, Any, dict]:  # the timed call: state in, answer out
        status, v, info = peer.solve(np.concatenate([u if u.size else np.zeros(problem.nu), x0]))
        return (status, None, info) if v is None else (status, peer.mld.answer(v), info)

    walls: list[float] = []
    try:
        if entry["warm"] is None:
            t0 = time.perf_counter()
            call()
            entry["warm"] = time.perf_counter() - t0
        while True:
            t0 = time.perf_counter()
            status, answer, info = call()
            walls.append(time.perf_counter() - t0)
            if answer is None or len(walls) >= task.repeat or sum(walls) >= BUDGET_S:
                break
    except Exception as exc:
        if licence_limit(task.method, exc):  # a model over the size-limited licence: a skip, not a failure
            return {"status": NAMES[SKIPPED], "build_time_s": build, "message": licence_limit(task.method, exc)}
        return {"status": NAMES[ERROR], "build_time_s": build, "message": f"{type(exc).__name__}: {exc}"[:500]}
    out = {"status": status, "build_time_s": build, "warmup_time_s": entry["warm"], "nodes": info["nodes"],
           "walls": walls}
    messages = [] if status == NAMES[OPTIMAL] else [f"{task.method}: exit status {info['flag']}"]
    if answer is not None:
        inputs, modes = answer
        out |= {"u0": inputs[0], "modes": "".join(map(str, modes))}
        try:
            ev = problem.evaluate(x0, task.u_prev, inputs)
        except HybridMPCError as exc:  # e.g. a state the inputs lead to lies in no mode's region
            out["verdict"] = "wrong"
            messages.insert(0, f"the answer cannot be re-simulated: {exc}")
        else:
            out |= {"cost": ev.cost, "violation": ev.violation}
            if ev.violation > problem.feasibility_tol(x0, theta[:problem.nu]):
                out["verdict"] = "wrong"
                messages.insert(0, f"the answer violates the constraints by {ev.violation:.3g} (re-simulated)")
    out["message"] = "; ".join(messages)[:500]
    return out
