"""Does the convex-hull relaxation pay as bnb's node bound? Node counts of one branch and bound
with each bound (issue #27).

Method ``bnb`` bounds a node (a mode prefix) by a QP whose relaxed stages keep only the state
directions in which every mode agrees (``docs/bnb.md``, "Relaxation"); that bound equals the
'bigm' MLD relaxation with the prefix's binaries fixed. The MLD convex-hull formulation
(:func:`hybridmpc.mld.model` ``(working, "hull")``) has a tighter root relaxation on
``ball_and_paddle`` but about five times the variables. This script measures what the tighter
bound buys: the nodes one branch and bound needs with each bound, everything else equal.

Method
------
For a problem and an initial state:

1. bnb's answer through the front door, ``problem.solve(x0, u_prev, method="bnb")``: its cost
   (the optimum), mode sequence, ``extra['nodes']`` and ``solve_time`` (``bnb_nodes``,
   ``bnb_ms``), or the proof of infeasibility (:class:`hybridmpc.InfeasibleError`; then
   ``bnb_ms`` is the wall time of the failing call, after ``hybridmpc.methods.prepare``, and
   ``bnb_nodes`` is empty: the error does not carry it).
2. A depth-first branch and bound over stage-wise mode prefixes: the root is the empty prefix; a
   node of length ``k`` branches on the (allowed) modes of stage ``k``; every child's bound is
   solved when its parent is expanded, and the children below the cut are visited lowest bound
   first. The bound of a node is the continuous relaxation of the MLD model
   (:attr:`hybridmpc.mld.MLDModel.relaxation`, the constants and boxes of
   :func:`hybridmpc.methods.miqp.constants` at the state, on ``problem.working_at(unit)`` as
   ``benchmarks/flip.py``'s ``mld_relaxation`` does) with ``delta[j, m_j] = 1`` and the other
   binaries of stage ``j`` at 0 for ``j < k``: 'hull' (the convex hull) or 'bnb' (bnb's node QP;
   it equals the 'bigm' relaxation, checked by the ``equal`` subcommand, and the 'bigm' model is
   the one solved: it takes the prefix as parameters). Each relaxation is one CVXPY problem per
   state, built once, with the binaries fixed by ``lo <= delta <= hi`` (``cp.Parameter`` arrays),
   so that each node is a DPP re-solve by Clarabel (``solver="CLARABEL"``).
   **The incumbent is bnb's optimum from the start**: a node is pruned when its bound is
   ``>= optimum - 1e-9 |optimum|``, so the count measures the bound alone (not how soon a search
   finds a good leaf). For an infeasible state only an infeasible relaxation prunes.
   ``nodes`` counts the relaxations solved (the root included); a leaf (every stage fixed) is
   the sequence's exact QP: ``leaves_below`` counts leaves below the cut (a cheaper sequence than
   bnb's optimum, or a feasible one at an infeasible state, would show there; none should), and
   ``optimum_leaf`` is the relaxation at bnb's own sequence, which must equal the optimum
   (``leaf_rel_diff``).
3. Every run has a cap (``--max-nodes``, ``--time-limit``; ``capped`` says which one stopped it).
   ``ms_per_node`` is wall time (CVXPY's parameter update and Clarabel) over nodes;
   ``clarabel_ms_per_node`` is Clarabel's own ``solve_time``; ``variables`` and ``rows`` are the
   sizes of the problem Clarabel is given (columns and constraint rows of its ``A``).

Usage (one core; ``nodes.csv`` gets one row per state and relaxation, appended)::

    python benchmarks/hull_nodes.py run --problem ball_and_paddle --horizon 5 --states 0 1 2 3 4
    python benchmarks/hull_nodes.py run --problem ball_and_paddle --horizon 10 --states 2 3 4 0 1
    python benchmarks/hull_nodes.py run --problem ball_and_paddle_flip --horizon 8
    python benchmarks/hull_nodes.py equal --problem ball_and_paddle --horizon 10 --states 0 2
    python benchmarks/hull_nodes.py table          # the markdown table of nodes.csv

Options of ``run``: ``--relaxations hull bnb`` (default both; also ``hull-sum``, the hull with
``T x_N = 0`` on the sum of the copies only, without the terminal rows on each mode's successor
copy, and ``perspective``, the hull with the perspective of the cost on each mode's copies,
:func:`perspective_objective`, an SOCP per node), ``--max-nodes 20000``,
``--time-limit 300`` (seconds per search), ``--out benchmarks/hull_nodes``. ``equal`` compares,
on bnb's prefixes k = 0 .. N and ``--random`` random prefixes per state, the 'bigm' relaxation
with bnb's node QP rebuilt in CVXPY from :func:`hybridmpc.relaxation.stage_relaxation` (as
``benchmarks/flip.py``'s ``bnb_relaxation``, without its terminal row where the problem has
none), both by Clarabel, with their times (``equal.csv``). Run pinned to one core::

    taskset -c 1 env OMP_NUM_THREADS=1 python benchmarks/hull_nodes.py run ...

Every row records the commit, whether tracked files under ``hybridmpc/`` differed from it
(``dirty``), the imported package (``library``), the date (UTC) and the command. To measure a
commit while the checkout is being edited, export it and put it first on the path::

    git archive HEAD | tar -x -C /tmp/hm_head && git rev-parse --short HEAD > /tmp/hm_head/COMMIT
    PYTHONPATH=/tmp/hm_head taskset -c 1 env OMP_NUM_THREADS=1 python benchmarks/hull_nodes.py run ...
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from flip import _append  # (benchmarks/flip.py: one CSV row appended, the header first)

import hybridmpc as hm
from hybridmpc import examples as ex

HERE = Path(__file__).resolve().parent
OUT = HERE / "hull_nodes"
PROBLEMS = ("ball_and_paddle", "ball_and_paddle_flip")
#: relaxation name -> MLD formulation solved for it ('bnb' is bnb's node QP, equal to 'bigm''s;
#: 'hull-sum' is 'hull' without the terminal rows on each mode's successor copy: ``T x_N = 0`` on
#: the sum only, to see what those rows do on a problem with a terminal equality).
#: 'perspective' is 'hull' with the perspective of the cost on each mode's copies
#: (:func:`perspective_objective`).
FORMULATION = {"hull": "hull", "bnb": "bigm", "hull-sum": "hull", "perspective": "hull"}
#: Relative tolerance of the cut ``bound >= optimum - REL |optimum|``.
REL = 1e-9
NODE_COLUMNS = ("problem", "N", "state", "relaxation", "nodes", "capped", "seconds", "ms_per_node", "root_bound",
                "optimum", "bnb_nodes", "bnb_ms", "clarabel_ms_per_node", "variables", "rows", "leaves_below",
                "best_leaf", "optimum_leaf", "leaf_rel_diff", "max_depth", "statuses", "max_nodes", "time_limit_s",
                "commit", "dirty", "library", "date", "command")
EQUAL_COLUMNS = ("problem", "N", "state", "prefix", "k", "bigm", "bigm_status", "bnb_qp", "bnb_qp_status", "rel_diff",
                 "hull", "bigm_clarabel_ms", "bnb_qp_clarabel_ms", "hull_clarabel_ms", "bigm_wall_ms", "bnb_qp_wall_ms",
                 "hull_wall_ms", "bigm_size", "bnb_qp_size", "hull_size", "commit", "dirty", "library", "date",
                 "command")


# ---------------------------------------------------------------------------------------------
# bookkeeping
# ---------------------------------------------------------------------------------------------
def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=HERE, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def _stamp() -> dict:
    """commit, dirty, library, date, command. ``library`` is the imported package's folder; one
    outside this checkout (an export of a commit on ``PYTHONPATH``, with a ``COMMIT`` file beside
    it, as ``git archive`` plus ``git rev-parse --short HEAD > COMMIT`` make) gives that commit and
    ``dirty`` 'export'."""
    library = Path(hm.__file__).resolve().parent
    if library == HERE.parent / "hybridmpc":
        commit = _git("rev-parse", "--short", "HEAD")
        dirty = bool(_git("status", "--porcelain", "--untracked-files=no", "--", str(library)))
    else:
        marker = library.parent / "COMMIT"
        commit, dirty = (marker.read_text().strip() if marker.exists() else ""), "export"
    return {"commit": commit, "dirty": dirty, "library": str(library),
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "command": "python benchmarks/hull_nodes.py " + " ".join(sys.argv[1:])}



def case(name: str, horizon: int, state: int | None):
    """``(problem, x0, u_prev)``: ``ball_and_paddle(N)`` at the ``state``-th of
    ``sample_instances(5, problem="ball_and_paddle")``, or the flip from ``FLIP_X0``."""
    if name == "ball_and_paddle_flip":
        return ex.ball_and_paddle_flip(horizon), np.asarray(ex.FLIP_X0, dtype=float), None
    from hybridmpc.bench.problems import sample_instances

    inst = sample_instances(5, problem=name)[state]
    u_prev = np.asarray(inst.u_prev, dtype=float) if inst.u_prev is not None and len(inst.u_prev) else None
    return ex.problem(name, horizon), np.asarray(inst.x0, dtype=float), u_prev


def bnb_answer(problem, x0, u_prev) -> dict:
    """bnb's front door: ``optimum`` (NaN when infeasible), ``modes`` (1-based), ``bnb_nodes``, ``bnb_ms``
    (``solve_time``; for an infeasible state the wall time of the call, after ``prepare``)."""
    hm.methods.prepare(problem, "bnb")  # the problem's tables (and any compilation) before the clock
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = problem.solve(x0, u_prev, method="bnb")
    except hm.InfeasibleError:
        return {"optimum": float("nan"), "modes": None, "bnb_nodes": "", "bnb_ms": 1e3 * (time.perf_counter() - t0),
                "status": "infeasible"}
    return {"optimum": float(sol.cost), "modes": [int(m) for m in sol.modes], "bnb_nodes": int(sol.extra["nodes"]),
            "bnb_ms": 1e3 * float(sol.solve_time), "status": sol.status}


# ---------------------------------------------------------------------------------------------
# the node bound: the MLD relaxation with the prefix's binaries fixed by parameters
# ---------------------------------------------------------------------------------------------
class NodeBound:
    """The relaxation of the MLD ``formulation`` of ``problem`` at ``(x0, u_prev)``, one CVXPY
    problem with ``lo <= delta <= hi`` (parameters): ``bound(prefix)`` (1-based modes of stages
    0 .. k-1) re-solves it by Clarabel and returns the value in the caller's units, ``inf`` when
    Clarabel reports it infeasible."""

    def __init__(self, problem, formulation: str, x0, u_prev=None, copy_terminal: bool = True,
                 perspective: bool = False) -> None:
        import cvxpy as cp

        from hybridmpc.methods.miqp import constants
        from hybridmpc.mld import model

        theta = problem.theta(x0, u_prev)
        self.unit = problem.unit_for(theta)
        working, th = problem.working_at(self.unit), theta / self.unit
        self.N, self.n_modes = problem.horizon, problem.system.n_modes
        self.allowed = [tuple(int(i) + 1 for i in problem.allowed_modes(j)) for j in range(self.N)]
        bigm = constants(working, th, formulation)
        self.empty = bool(bigm.empty)  # no reachable box: infeasible before any QP
        terminal = working.terminal
        if not copy_terminal and terminal is not None:  # the model without T, T x_N = 0 added below
            working = working.replace(terminal=None)
        mld = model(working, formulation)
        mld.set_state(th, bigm)
        relaxed = mld.relaxation
        var = {v.name(): v for v in relaxed.variables()}
        delta = var["delta"]
        self.lo = cp.Parameter(delta.shape, value=np.zeros(delta.shape), name="delta_lo")
        self.hi = cp.Parameter(delta.shape, value=np.ones(delta.shape), name="delta_hi")
        extra = [delta >= self.lo, delta <= self.hi]
        if not copy_terminal and terminal is not None:
            extra.append(terminal @ var["x"][self.N] == 0)
        objective = cp.Minimize(perspective_objective(mld, var)) if perspective else relaxed.objective
        self.prob = cp.Problem(objective, relaxed.constraints + extra)
        assert self.prob.is_dpp()
        data = self.prob.get_problem_data("CLARABEL")[0]
        self.rows, self.variables = (int(s) for s in data["A"].shape)
        self.clarabel_s = 0.0
        self.statuses: dict[str, int] = {}

    def bound(self, prefix) -> float:
        return self.bound_fixed(dict(enumerate(prefix)))

    def bound_fixed(self, fixed: dict) -> float:
        """The bound with stage ``j`` in mode ``fixed[j]`` (1-based) for each key, the other stages
        relaxed (:meth:`bound` for a prefix)."""
        import cvxpy as cp

        lo, hi = np.zeros((self.N, self.n_modes)), np.ones((self.N, self.n_modes))
        for j, m in fixed.items():
            hi[j] = 0.0
            lo[j, m - 1] = hi[j, m - 1] = 1.0
        self.lo.value, self.hi.value = lo, hi
        try:
            self.prob.solve(solver="CLARABEL")
        except cp.error.SolverError:
            status = "solver_error"
        else:
            status = self.prob.status
            if self.prob.solver_stats is not None and self.prob.solver_stats.solve_time is not None:
                self.clarabel_s += float(self.prob.solver_stats.solve_time)
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return float(self.prob.value) * self.unit ** 2
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return float("inf")
        return -float("inf")  # no answer: never prune on it


def perspective_objective(mld, var: dict):
    """The cost (13) of the 'hull' model ``mld`` with the perspective on each mode's copies.

    The hull charges the cost on the aggregated ``x_j``, ``u_j``; the perspective formulation of
    Marcucci & Tedrake (HSCC 2019) charges each mode's copy ``(x^i_j, u^i_j)`` (``var``: the
    relaxation's variables by name, ``x_mode<i>``, ``u_mode<i>``, ``delta``) the perspective
    ``|F [x^i_j; u^i_j]|^2 / delta_ji`` of the stage cost, an SOC per stage and mode. The state
    columns that are not disaggregated and ``x_N`` keep the aggregated cost. By convexity the sum
    of the perspectives is at least the aggregated cost, and equal to it at an integer point: a
    valid bound, at least the hull's. For diagonal Q, R, P without tracking or soft bounds (the
    ball and paddle); anything else raises."""
    import cvxpy as cp

    hp = mld.hp
    if hp.tracking or np.any(hp.soft) or any(np.count_nonzero(M - np.diag(np.diag(M))) for M in (hp.Q, hp.Rm, hp.P)):
        raise ValueError("perspective_objective: diagonal Q, R, P only, without tracking or soft bounds")
    q, r, p = np.diag(hp.Q), np.diag(hp.Rm), np.diag(hp.P)
    cols = mld.hull_columns
    rest = np.setdiff1d(np.arange(hp.nx), cols)
    x, d, N = var["x"], var["delta"], hp.horizon
    terms = [cp.sum_squares(x[:-1, rest] @ np.diag(np.sqrt(q[rest]))), cp.sum_squares(cp.multiply(np.sqrt(p), x[N]))]
    for j in range(N):
        for i in range(hp.system.n_modes):
            stage = cp.hstack([cp.multiply(np.sqrt(q[cols]), var[f"x_mode{i + 1}"][j]),
                               cp.multiply(np.sqrt(r), var[f"u_mode{i + 1}"][j])])
            terms.append(cp.quad_over_lin(stage, d[j, i]))
    return cp.sum(terms)


def search(nb: NodeBound, optimum: float, max_nodes: int, time_limit: float) -> dict:
    """The depth-first branch and bound of the module docstring with ``optimum`` (NaN: an
    infeasible state) as the incumbent from the start."""
    cut = optimum - REL * abs(optimum) if np.isfinite(optimum) else float("inf")
    t0 = time.perf_counter()
    out = {"nodes": 0, "capped": "", "leaves_below": 0, "best_leaf": float("inf"), "max_depth": 0}
    if nb.empty:
        out.update(root_bound=float("inf"), seconds=0.0)
        return out
    root = nb.bound(())
    out.update(nodes=1, root_bound=root)
    stack = [((), root)] if root < cut else []
    while stack:
        prefix, _ = stack.pop()
        k = len(prefix)
        kids = []
        for m in nb.allowed[k]:
            if out["nodes"] >= max_nodes:
                out["capped"] = "nodes"
            elif time.perf_counter() - t0 >= time_limit:
                out["capped"] = "time"
            if out["capped"]:
                break
            child = prefix + (m,)
            value = nb.bound(child)
            out["nodes"] += 1
            out["max_depth"] = max(out["max_depth"], k + 1)
            if value >= cut:
                continue
            if k + 1 == nb.N:
                out["leaves_below"] += 1
                out["best_leaf"] = min(out["best_leaf"], value)
            else:
                kids.append((value, child))
        if out["capped"]:
            break
        kids.sort(key=lambda t: -t[0])  # popped lowest bound first
        stack.extend((c, v) for v, c in kids)
    out["seconds"] = time.perf_counter() - t0
    return out


def run(args) -> None:
    stamp = _stamp()
    states = [None] if args.problem == "ball_and_paddle_flip" else args.states
    for state in states:
        problem, x0, u_prev = case(args.problem, args.horizon, state)
        ans = bnb_answer(problem, x0, u_prev)
        print(f"{args.problem} N={args.horizon} state={state}: bnb {ans['status']} cost {ans['optimum']:.10g} "
              f"nodes {ans['bnb_nodes']} {ans['bnb_ms']:.1f} ms", flush=True)
        for name in args.relaxations:
            nb = NodeBound(problem, FORMULATION[name], x0, u_prev, copy_terminal=name != "hull-sum",
                           perspective=name == "perspective")
            nb.clarabel_s, nb.statuses = 0.0, {}
            res = search(nb, ans["optimum"], args.max_nodes, args.time_limit)
            nodes = res["nodes"]
            clarabel_s, statuses = nb.clarabel_s, dict(nb.statuses)
            leaf = nb.bound(tuple(ans["modes"])) if ans["modes"] else float("nan")  # not counted
            row = dict(problem=args.problem, N=args.horizon, state="" if state is None else state, relaxation=name,
                       nodes=nodes, capped=res["capped"], seconds=res["seconds"],
                       ms_per_node=1e3 * res["seconds"] / nodes if nodes else "", root_bound=res["root_bound"],
                       optimum=ans["optimum"], bnb_nodes=ans["bnb_nodes"], bnb_ms=ans["bnb_ms"],
                       clarabel_ms_per_node=1e3 * clarabel_s / nodes if nodes else "", variables=nb.variables,
                       rows=nb.rows, leaves_below=res["leaves_below"],
                       best_leaf=res["best_leaf"] if np.isfinite(res["best_leaf"]) else "",
                       optimum_leaf=leaf, leaf_rel_diff=(leaf - ans["optimum"]) / abs(ans["optimum"])
                       if ans["modes"] else "", max_depth=res["max_depth"],
                       statuses=" ".join(f"{k}:{v}" for k, v in sorted(statuses.items())),
                       max_nodes=args.max_nodes, time_limit_s=args.time_limit, **stamp)
            _append(args.out / "nodes.csv", NODE_COLUMNS, row)
            print(f"  {name:4s} nodes {nodes:6d} {res['capped'] or 'done':5s} {res['seconds']:8.2f} s "
                  f"{row['ms_per_node'] or 0:.2f} ms/node (Clarabel {row['clarabel_ms_per_node'] or 0:.2f}) "
                  f"root {res['root_bound']:.6g} leaf {leaf:.10g} below {res['leaves_below']} {row['statuses']}",
                  flush=True)


# ---------------------------------------------------------------------------------------------
# 'bnb' == 'bigm': bnb's node QP rebuilt in CVXPY, against the bigm relaxation
# ---------------------------------------------------------------------------------------------
def bnb_node_qp(problem, modes, k: int, x0):
    """bnb's node QP at the prefix ``modes[:k]`` (1-based), as ``benchmarks/flip.py``'s
    ``bnb_relaxation`` but with the terminal row only where the problem has one: stages ``j < k``
    exact, later stages :func:`hybridmpc.relaxation.stage_relaxation` over every mode, input and
    state bounds, the cost (13). Returns (value, status, Clarabel seconds, "columns x rows" of
    Clarabel's ``A``); built anew on every call (its structure depends on the prefix)."""
    import cvxpy as cp

    from hybridmpc.relaxation import stage_relaxation

    N, nx, nu = problem.horizon, problem.nx, problem.nu
    sys_ = problem.system
    x, u = cp.Variable((N + 1, nx)), cp.Variable((N, nu))
    cons = [x[0] == np.asarray(x0, dtype=float)]
    rel = stage_relaxation(sys_, tuple(range(sys_.n_modes)))
    assert rel.kind == "agreeing-directions" and rel.g.size == 0, rel.kind
    for j in range(N):
        if j < k:
            mode = sys_.modes[int(modes[j]) - 1]
            cons += [x[j + 1] == mode.A @ x[j] + mode.Bm @ u[j] + mode.c, mode.Ex @ x[j] + mode.Eum @ u[j] <= mode.e]
        else:
            v = cp.Variable(rel.nv)
            cons += [x[j + 1] == rel.Ax @ x[j] + rel.Bu @ u[j] + rel.c + rel.Bv @ v, v == rel.S @ x[j + 1]]
        cons += [u[j] >= problem.u_lo, u[j] <= problem.u_hi, x[j + 1] >= problem.x_lo, x[j + 1] <= problem.x_hi]
    if problem.terminal is not None:
        cons.append(problem.terminal @ x[N] == 0)
    cost = sum(cp.quad_form(x[j], problem.Q) + cp.quad_form(u[j], problem.Rm) for j in range(N))
    prob = cp.Problem(cp.Minimize(cost + cp.quad_form(x[N], problem.P)), cons)
    prob.solve(solver="CLARABEL")
    value = float(prob.value) if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) else float("inf")
    rows, cols = prob.get_problem_data("CLARABEL")[0]["A"].shape
    return value, prob.status, float(prob.solver_stats.solve_time or 0.0), f"{cols}x{rows}"


def equal(args) -> None:
    rng = np.random.default_rng(0)
    stamp = _stamp()
    states = [None] if args.problem == "ball_and_paddle_flip" else args.states
    for state in states:
        problem, x0, u_prev = case(args.problem, args.horizon, state)
        assert u_prev is None or not np.isfinite(problem.rate).any(), "bnb_node_qp has no rate limit"
        ans = bnb_answer(problem, x0, u_prev)
        nb, hull = NodeBound(problem, "bigm", x0, u_prev), NodeBound(problem, "hull", x0, u_prev)
        N, nm = problem.horizon, problem.system.n_modes
        prefixes = [tuple(ans["modes"][:k]) for k in range(N + 1)] if ans["modes"] else []
        prefixes += [tuple(int(m) for m in rng.integers(1, nm + 1, size=int(rng.integers(1, N + 1))))
                     for _ in range(args.random)]
        for prefix in prefixes:
            s0, h0, t0 = nb.clarabel_s, hull.clarabel_s, time.perf_counter()
            a = nb.bound(prefix)
            t1 = time.perf_counter()
            h = hull.bound(prefix)
            t2 = time.perf_counter()
            b, b_status, b_s, b_size = bnb_node_qp(problem, list(prefix), len(prefix), x0)
            t3 = time.perf_counter()
            a_ms = 1e3 * (nb.clarabel_s - s0)
            both = np.isfinite(a) and np.isfinite(b)
            row = dict(problem=args.problem, N=N, state="" if state is None else state,
                       prefix="".join(map(str, prefix)), k=len(prefix), bigm=a,
                       bigm_status="infeasible" if a == float("inf") else "optimal", bnb_qp=b, bnb_qp_status=b_status,
                       rel_diff=(a - b) / max(abs(b), 1e-12) if both else ("" if a == b else "status differs"),
                       hull=h, bigm_clarabel_ms=a_ms, bnb_qp_clarabel_ms=1e3 * b_s,
                       hull_clarabel_ms=1e3 * (hull.clarabel_s - h0), bigm_wall_ms=1e3 * (t1 - t0),
                       hull_wall_ms=1e3 * (t2 - t1), bnb_qp_wall_ms=1e3 * (t3 - t2),  # with its CVXPY build
                       bigm_size=f"{nb.variables}x{nb.rows}", bnb_qp_size=b_size,
                       hull_size=f"{hull.variables}x{hull.rows}", **stamp)
            _append(args.out / "equal.csv", EQUAL_COLUMNS, row)
            print(f"state {state} prefix {row['prefix'] or '()':>10s} bigm {a:.10g} bnb_qp {b:.10g} hull {h:.10g} "
                  f"rel {row['rel_diff']} (Clarabel bigm {a_ms:.2f} ms, bnb_qp {1e3 * b_s:.2f} ms, "
                  f"hull {row['hull_clarabel_ms']:.2f} ms; bnb_qp built and solved {row['bnb_qp_wall_ms']:.1f} ms)",
                  flush=True)


def table(args) -> None:
    """The markdown table of ``nodes.csv``: one line per case, the last row of each relaxation."""
    import pandas as pd

    df = pd.read_csv(args.out / "nodes.csv", dtype={"state": str, "capped": str}, keep_default_na=False,
                     na_values={"optimum": ["nan"], "bnb_nodes": [""]})
    df = df.drop_duplicates(["problem", "N", "state", "relaxation"], keep="last")
    df["order"] = df["problem"].map({p: i for i, p in enumerate(PROBLEMS)})

    def g(v, fmt="{:.4g}"):
        return fmt.format(v) if isinstance(v, (int, float, np.number)) and np.isfinite(v) else str(v)

    print("| problem | N | state | optimum | bnb: nodes, ms | root bnb / hull | nodes bnb | nodes hull | hull / bnb "
          "| s bnb / hull | ms per node bnb / hull | perspective: root, nodes, ms per node |")
    print("|" + "---|" * 12)
    for _, c in df.sort_values(["order", "N", "state"]).groupby(["order", "N", "state"], sort=False):
        r = {row["relaxation"]: row for _, row in c.iterrows()}
        if not {"bnb", "hull"} <= set(r):
            continue
        b, h = r["bnb"], r["hull"]
        opt = "infeasible" if not np.isfinite(b["optimum"]) else g(b["optimum"], "{:.6g}")
        bnb = f"{int(b['bnb_nodes'])}, {b['bnb_ms']:.4g}" if np.isfinite(b["bnb_nodes"]) else f"-, {b['bnb_ms']:.4g}"

        def n(row):
            return f"{int(row['nodes'])}" + (f" (cap: {row['capped']})" if row["capped"] else "")

        def persp(row):
            return "-" if row is None else f"{g(row['root_bound'])}, {n(row)}, {row['ms_per_node']:.3g}"

        ratio = f"{h['nodes'] / b['nodes']:.2g}"  # a capped count is a lower bound on the search's
        ratio = {(True, False): "< " + ratio, (False, True): "> " + ratio, (True, True): "n/a"}.get(
            (bool(b["capped"]), bool(h["capped"])), ratio)
        print(f"| {b['problem']} | {b['N']} | {b['state'] or '-'} | {opt} | {bnb} | {g(b['root_bound'])} / "
              f"{g(h['root_bound'])} | {n(b)} | {n(h)} | {ratio} | {b['seconds']:.4g} / "
              f"{h['seconds']:.4g} | {b['ms_per_node']:.3g} / {h['ms_per_node']:.3g} | {persp(r.get('perspective'))} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("run", "equal", "table"))
    ap.add_argument("--problem", choices=PROBLEMS, default="ball_and_paddle")
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--states", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                    help="indices into sample_instances(5, problem=...) (not for the flip)")
    ap.add_argument("--relaxations", nargs="+", choices=tuple(FORMULATION), default=["hull", "bnb"],
                    help="'hull-sum': the hull without the terminal rows on each copy")
    ap.add_argument("--max-nodes", type=int, default=20000)
    ap.add_argument("--time-limit", type=float, default=300.0, help="seconds per search")
    ap.add_argument("--random", type=int, default=8, help="equal: random prefixes per state")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    {"run": run, "equal": equal, "table": table}[args.what](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
