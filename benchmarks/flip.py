"""The ball-and-paddle flip (issue #27): the MIQP peer, bnb's baseline, and the relaxation bounds
as stages are fixed (Marcucci & Tedrake, HSCC 2019, Section 7.2: Table 3 and Figure 6).

The problem is :func:`hybridmpc.examples.ball_and_paddle_flip` from
:data:`hybridmpc.examples.FLIP_X0` (the source's setup: x_N = 0, its weights and bounds), in one of
two models (:data:`MODELS`, ``--model``, a ``model`` column in every CSV but ``source.csv``):
'opposing' (the default, the library's: ceiling friction against the slip) or 'source' (the
source's ``ceiling_friction="source"``, whose ceiling regions overlap). ``source`` and the
comparisons with the source's answers (``bounds`` at N = 20) use the source's model.

Subcommands (each appends to or writes a CSV under ``--out``, default ``benchmarks/flip``)::

    python benchmarks/flip.py miqp --horizons 5 8 10 12 15 20 --formulations bigm bigm-lp hull --time-limit 150
    python benchmarks/flip.py bnb --horizons 5 8 10 12 15 20 --time-limit 90
    python benchmarks/flip.py source --pympc /work/.mirror/TobiaMarcucci+pympc/repo
    python benchmarks/flip.py bnb --horizons 20 --time-limit 90 --incumbent-from-source
    python benchmarks/flip.py bnb --probe --horizons 8 10 12 15 20 --time-limit 600
    python benchmarks/flip.py bnb --probe pairs --horizons 13 14 15 20 --time-limit 600
    python benchmarks/flip.py bnb --dive --horizons 20 --time-limit 600
    python benchmarks/flip.py bounds
    python benchmarks/flip.py bnb-rate --horizons 10 20 --max-nodes 20000
    python benchmarks/flip.py notebook

* ``miqp`` -- ``problem.solve(x0, method="miqp", formulation=F, time_limit=T)`` (SCIP) per horizon
  and formulation, one row each in ``miqp.csv``: status, cost, SCIP's proven dual bound and gap,
  nodes, wall time, the mode sequence and inputs, and the answer re-simulated through the true
  system (largest violation of the bounds, regions and terminal set; ``|x_N|``). SCIP's dual
  bound is not part of :class:`~hybridmpc.Solution`: it is read from the pyscipopt model that
  ``hybridmpc.methods._scip`` builds (its ``_build`` wrapped to keep a reference; private API),
  times the scale the cost was divided by.
* ``bnb`` -- the front door ``problem.solve(x0, method="bnb", time_limit=T)`` per horizon, rows
  in ``miqp.csv`` too (method 'bnb'); ``prepare`` (compilation, tables) is timed apart.
* ``source`` -- the source's own answers of the flip (Gurobi 8.0.0 and 8.1.0, 1 h each, every
  formulation and objective), stored in pympc at commit 4faf030 (2018-11-01) as
  ``examples/data_hscc/flip_benchmark.npy`` and ``flip_benchmark_gurobi_810.npy`` (the REP's
  ``paper_data/solves_flip_benchmark.npy`` is not in the repository; these are the files it
  was renamed from, read with ``git show`` from a bare clone, ``--pympc``). For the quadratic
  objective, each answer's mode sequence is solved again as *our* QP of that sequence (the
  condensed QP (16)-(17) by DAQP, ``hybridmpc.methods.miqp._sequence_qp``), its inputs
  re-simulated through the true system: ``source.csv``. The source's own inputs are re-simulated
  too (``source_inputs_violation``).
* ``bnb-rate`` -- bnb's time per node: the front door with ``max_nodes`` (``bnb_rate.csv``).
* ``notebook`` -- writes ``notebooks/04_ball_and_paddle_flip.ipynb`` (it only reads these CSVs)
  and executes it, so that it is committed with its outputs.
* ``bounds`` -- for each horizon with a (best) answer in ``miqp.csv`` or ``source.csv``: the root relaxation of
  'bigm', 'bigm-lp', 'hull' and of bnb's node QP, with the modes of the first k stages fixed to
  those of the answer, k = 0 .. N, divided by the answer's cost (``bounds.csv``). 'bigm',
  'bigm-lp', 'hull': the MLD model's relaxation (:attr:`hybridmpc.mld.MLDModel.relaxation`, the
  constants and boxes of :func:`hybridmpc.methods.miqp.constants` at x0) with ``delta[j, m_j] = 1``
  for j < k, solved by Clarabel -- the source's ``solve_relaxation`` (its binaries fixed in the
  same model). bnb: its node QP rebuilt in CVXPY from :func:`hybridmpc.relaxation.stage_relaxation`
  (the relaxed stages bnb's node QPs are made of: exact stages for the prefix, the agreeing
  directions elsewhere), with the input and state bounds and x_N = 0; at k = 0 it is checked
  against ``bnb``'s own ``extra['lower_bound']`` where bnb returns an answer (``tests/test_flip.py``).

Run on one core (``taskset -c 1``, ``OMP_NUM_THREADS=1``); every row records its command line.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import hybridmpc as hm
from hybridmpc import examples as ex

HERE = Path(__file__).resolve().parent
OUT = HERE / "flip"
FORMULATIONS = ("bigm", "bigm-lp", "hull")
#: Columns of ``miqp.csv``.
RUN_COLUMNS = ("model", "method", "formulation", "horizon", "time_limit_s", "status", "cost", "bound", "gap", "nodes",
               "wall_time_s", "prepare_time_s", "modes", "inputs", "resim_cost", "resim_violation",
               "resim_terminal", "message", "commit", "date", "command")
#: Columns of ``bounds.csv``.
SOURCE_COLUMNS = ("file", "gurobi", "objective", "formulation", "source_cost", "source_mip_gap", "source_time_s",
                  "source_nodes", "modes", "cost", "inputs", "planned_violation", "planned_terminal",
                  "followed_modes", "resim_cost", "resim_violation", "resim_terminal", "overlaps",
                  "source_inputs_violation", "commit", "date", "command")
#: The source's data files (pympc commit 4faf030, examples/data_hscc/) and their Gurobi versions.
SOURCE_COMMIT = "4faf030"
SOURCE_FILES = {"flip_benchmark.npy": "8.0.0", "flip_benchmark_gurobi_810.npy": "8.1.0"}
#: The source's names of the formulations (its build_mip_*.py).
SOURCE_FORMULATIONS = {"CH": "convex hull", "PF": "perspective", "BM": "big-M", "MLD": "MLD (Bemporad-Morari)"}
BOUND_COLUMNS = ("model", "horizon", "reference", "reference_status", "reference_cost", "relaxation", "k", "value", "ratio", "status",
                 "solve_time_s", "commit", "date", "command")


#: The models (``ball_and_paddle_flip(N, ceiling_friction=...)``): 'opposing' (the library's default,
#: friction against the slip) and 'source' (the source's sign; every comparison with its answers).
MODELS = ("opposing", "source")


def flip(horizon: int, model: str = "opposing") -> hm.HorizonProblem:
    """The flip at ``horizon`` with the ceiling friction ``model`` (:data:`MODELS`; the source's
    model's ModelWarning about its overlapping ceiling regions silenced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", hm.ModelWarning)
        return ex.ball_and_paddle_flip(horizon, ceiling_friction=model)


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def _stamp() -> dict:
    return {"commit": _commit(), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "command": "python benchmarks/flip.py " + " ".join(sys.argv[1:])}


def _append(path: Path, columns, row: dict) -> None:
    new = not path.exists()
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        if new:
            w.writeheader()
        w.writerow({c: row.get(c, "") for c in columns})


def resimulate(problem: hm.HorizonProblem, inputs: np.ndarray, x0=None) -> dict:
    """The inputs re-simulated from ``x0`` (default :data:`~hybridmpc.examples.FLIP_X0`) through the
    true system: cost, largest violation, ``max |x_N|``."""
    ev = problem.evaluate(ex.FLIP_X0 if x0 is None else x0, None, np.asarray(inputs, dtype=float))
    return {"resim_cost": ev.cost, "resim_violation": ev.violation,
            "resim_terminal": float(np.abs(ev.states[-1]).max())}


def planned(problem: hm.HorizonProblem, inputs: np.ndarray, modes, x0=None) -> dict:
    """The inputs rolled out through the planned ``modes`` (1-based) rather than the true system's:
    the violation of bounds, regions and x_N = 0 (``planned_violation``, ``planned_terminal``), the
    modes the true system follows from x0 (``followed_modes``), and the stages whose planned
    point lies inside another mode's region listed before it (``overlaps``, ``j:planned>first``:
    there the true system takes the first listed mode)."""
    x0 = ex.FLIP_X0 if x0 is None else np.asarray(x0, dtype=float)
    theta = problem.theta(x0, None)
    ev = problem.evaluate_theta(theta, inputs, modes=np.asarray(modes))
    system = problem.system
    followed = system.modes_followed(system.rollout_checked(x0, inputs)[0], inputs)
    overlaps = []
    for j, m in enumerate(modes):
        inside = [i + 1 for i, mode in enumerate(system.modes)
                  if np.all(mode.Ex @ ev.states[j] + mode.Eum @ inputs[j] <= mode.e + 1e-9)]
        if inside and inside[0] != int(m):
            overlaps.append(f"{j}:{int(m)}>{inside[0]}")
    return {"planned_violation": ev.violation, "planned_terminal": float(np.abs(ev.states[-1]).max()),
            "followed_modes": " ".join(str(int(v)) for v in followed), "overlaps": " ".join(overlaps)}


# ---------------------------------------------------------------------------------------------
# the MIQP peer and bnb
# ---------------------------------------------------------------------------------------------
class _CaptureSCIP:
    """Keep the pyscipopt models :func:`hybridmpc.methods._scip.solve` builds (and the scale of
    each), to read SCIP's dual bound and gap after the front door returns."""

    def __enter__(self):
        from hybridmpc.methods import _scip

        self.module, self.original, self.models = _scip, _scip._build, []

        def build(mld, bigm, scale, excluded=()):
            out = self.original(mld, bigm, scale, excluded)
            self.models.append((out[0], float(scale)))
            return out

        _scip._build = build
        return self

    def __exit__(self, *exc):
        self.module._build = self.original
        return False

    def primal(self) -> float | None:
        """SCIP's best objective (cost units) of the first solve; None without a solution."""
        if not self.models:
            return None
        m, scale = self.models[0]
        try:
            return float(m.getPrimalbound()) * scale if m.getNSols() > 0 else None
        except Exception:
            return None

    def first(self) -> dict:
        """Bound, gap and nodes of the first (main) solve; NaN without one."""
        if not self.models:
            return {}
        m, scale = self.models[0]
        out = {"nodes": float(m.getNTotalNodes())}
        try:
            out["bound"] = float(m.getDualbound()) * scale
            out["gap"] = float(m.getGap())
        except Exception:  # (a model that never reached the solving stage)
            pass
        return out


def _failure(exc: Exception) -> str:
    """The status of a front-door SolverError: 'rejected' where the answer planned a mode the true
    system does not follow (an overlap of regions or a boundary), else 'no_solution'."""
    return "rejected" if "true system gives to other modes" in str(exc) else "no_solution"


def run_miqp(horizon: int, formulation: str, time_limit: float, model: str = "opposing") -> dict:
    """One SCIP solve of the flip (front door, ``method='miqp'``), as a row of ``miqp.csv``."""
    problem = flip(horizon, model)
    row = {"model": model, "method": "miqp", "formulation": formulation, "horizon": horizon, "time_limit_s": time_limit}
    t0 = time.perf_counter()
    hm.methods.prepare(problem, "miqp", formulation=formulation)
    row["prepare_time_s"] = time.perf_counter() - t0
    with _CaptureSCIP() as cap:
        _solve_into(row, problem, "miqp", formulation=formulation, time_limit=time_limit)
        row.update(cap.first())
        if row["status"] != "optimal" and cap.primal() is not None:
            row["message"] = f"SCIP's best objective {cap.primal():.10g}; " + row.get("message", "")
    return row


def run_bnb(horizon: int, time_limit: float, incumbent=None, model: str = "opposing", probe: bool | str = False,
            dive: bool = False) -> dict:
    """One ``bnb`` solve of the flip through the front door, as a row of ``miqp.csv`` (with
    ``incumbent``, 1-based modes, passed as bnb's ``incumbent=`` option: formulation 'incumbent';
    with ``probe`` (True or 'pairs'), bnb's option ``probe``: formulation 'probe' or 'probe-pairs',
    its probing in the wall time; with ``dive``, bnb's ``incumbent='dive'``: formulation 'dive', and
    'dive+improve' where bnb's option ``improve`` (on by default with a dive) ran)."""
    problem = flip(horizon, model)
    probe_name = "probe-pairs" if probe == "pairs" else "probe"
    variant = "+".join(name for name, on in (("incumbent", incumbent is not None), (probe_name, probe),
                                             ("dive", dive)) if on)
    row = {"model": model, "method": "bnb", "formulation": variant, "horizon": horizon, "time_limit_s": time_limit}
    opts = {} if incumbent is None else {"incumbent": list(incumbent)}
    if probe:
        opts["probe"] = probe
    if dive:
        opts["incumbent"] = "dive"
    t0 = time.perf_counter()
    hm.methods.prepare(problem, "bnb")
    row["prepare_time_s"] = time.perf_counter() - t0
    sol = _solve_into(row, problem, "bnb", time_limit=time_limit, **opts)
    if sol is not None:
        row.update(nodes=sol.extra.get("nodes"), bound=sol.extra.get("lower_bound"))
        found = sol.extra.get("dive")
        if found is not None:
            row["message"] = (f"dive: {found.lps} LPs, {found.seconds:.1f} s, modes "
                              f"{None if found.sequence is None else [m + 1 for m in found.sequence]}; "
                              f"proven gap {sol.extra.get('gap'):.4g}; follow_qps {sol.extra.get('follow_qps')}")
        better = sol.extra.get("improve")
        if better is not None:  # (bnb's option improve: on by default with a dive)
            row["formulation"] += "+improve"
            row["message"] = (row.get("message", "") + f"; improve: {better.start:.6g} -> {better.value:.6g} in "
                              f"{better.seconds:.1f} s, {better.windows} windows, {better.sweeps} sweeps")
    return row


def _solve_into(row: dict, problem, method: str, **options):
    """Solve the flip from FLIP_X0 by ``method`` through the front door and record in ``row`` the
    status (or the error), the answer re-simulated and the wall time; returns the Solution or None."""
    t0 = time.perf_counter()
    sol = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = problem.solve(ex.FLIP_X0, method=method, **options)
    except hm.InfeasibleError as exc:
        row.update(status="infeasible", message=str(exc)[-300:])
    except hm.SolverError as exc:
        row.update(status=_failure(exc), message=str(exc)[:300])
    else:
        row.update(status=sol.status, cost=sol.cost, modes=" ".join(str(int(m)) for m in sol.modes),
                   inputs=json.dumps(np.asarray(sol.inputs).tolist()))
        row.update(resimulate(problem, sol.inputs))
    row["wall_time_s"] = time.perf_counter() - t0
    return sol


RATE_COLUMNS = ("model", "horizon", "max_nodes", "status", "wall_time_s", "time_per_node_s", "message", "commit", "date",
                "command", "probe", "probe_s", "modes_left")


def run_rate(horizon: int, max_nodes: int, model: str = "opposing", probe: bool | str = False) -> dict:
    """bnb's time per node on the flip: the front door with ``max_nodes`` (no time limit); a search
    that stops there without a feasible leaf raises a SolverError naming ``max_nodes``, and every
    one of the ``max_nodes`` nodes was popped, so ``wall / max_nodes`` is the time per node (with
    ``probe`` (True or 'pairs'), bnb's option ``probe``: its probing is timed apart, ``probe_s``, and
    not in the rate)."""
    problem = flip(horizon, model)
    hm.methods.prepare(problem, "bnb")
    row = {"model": model, "horizon": horizon, "max_nodes": max_nodes, "probe": probe}
    options = {"max_nodes": max_nodes}
    probe_s = 0.0
    if probe:
        from hybridmpc.probing import probe_modes

        theta = problem.theta(np.asarray(ex.FLIP_X0, dtype=float), None)
        probe_modes(problem, theta)  # (its LP built)
        t0 = time.perf_counter()
        probed = probe_modes(problem, theta, pairs=probe == "pairs")
        row["probe_s"] = probe_s = time.perf_counter() - t0
        row["modes_left"] = " ".join(str(int(k)) for k in probed.allowed.sum(axis=1))
        options["probe"] = probe
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = problem.solve(ex.FLIP_X0, method="bnb", **options)
        row.update(status=sol.status, message=f"nodes {sol.extra.get('nodes')}, cost {sol.cost}")
    except hm.InfeasibleError as exc:
        row.update(status="infeasible", message=str(exc)[-200:])
    except hm.SolverError as exc:
        row.update(status=_failure(exc), message=str(exc)[:200])
    row["wall_time_s"] = wall = time.perf_counter() - t0
    if "max_nodes" in str(row.get("message", "")):
        row["time_per_node_s"] = (wall - probe_s) / max_nodes
    return row


# ---------------------------------------------------------------------------------------------
# relaxations with the first k stages fixed
# ---------------------------------------------------------------------------------------------
#: The constants of the last (problem, formulation, state) of :func:`mld_relaxation` (the problem
#: is kept with them, so that its id is not reused).
_CONSTANTS: dict = {}


def mld_relaxation(problem: hm.HorizonProblem, formulation: str, modes, k: int, x0=None) -> tuple[float, str]:
    """The root relaxation of the MLD ``formulation`` at ``x0`` (default :data:`~hybridmpc.examples.FLIP_X0`)
    with ``delta[j, modes[j] - 1] = 1`` for ``j < k`` (1-based modes), solved by Clarabel: (value,
    CVXPY status). In the caller's units. ``'perspective'``: the 'hull' model with the perspective
    of the cost on each mode's copies (``benchmarks/hull_nodes.py``'s ``perspective_objective``)."""
    import cvxpy as cp

    from hybridmpc.methods.miqp import constants
    from hybridmpc.mld import model

    perspective = formulation == "perspective"
    formulation = "hull" if perspective else formulation
    theta = problem.theta(ex.FLIP_X0 if x0 is None else x0, None)
    unit = problem.unit_for(theta)
    working, th = problem.working_at(unit), theta / unit
    mld = model(working, formulation)
    key = (id(working), formulation, th.tobytes())
    if key not in _CONSTANTS:  # 'bigm-lp': 10 N LPs (at N = 20 minutes), once per state
        _CONSTANTS.clear()
        _CONSTANTS[key] = (working, constants(working, th, formulation))
    mld.set_state(th, _CONSTANTS[key][1])
    relaxed = mld.relaxation
    var = {v.name(): v for v in relaxed.variables()}
    fixed = [var["delta"][j, int(modes[j]) - 1] == 1 for j in range(k)]
    objective = relaxed.objective
    if perspective:
        if str(HERE) not in sys.path:
            sys.path.insert(0, str(HERE))
        from hull_nodes import perspective_objective  # (benchmarks/hull_nodes.py)

        objective = cp.Minimize(perspective_objective(mld, var))
    return _clarabel_value(cp.Problem(objective, relaxed.constraints + fixed), unit ** 2)


def _clarabel_value(prob, scale: float = 1.0) -> tuple[float, str]:
    """``prob`` solved by Clarabel: ``(value * scale, status)``, nan with the status (or the
    solver's error) when it has no optimum."""
    import cvxpy as cp

    try:
        prob.solve(solver="CLARABEL")
    except cp.error.SolverError as exc:
        return float("nan"), f"solver_error: {exc}"[:80]
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return float("nan"), prob.status
    return float(prob.value) * scale, prob.status


def bnb_relaxation(problem: hm.HorizonProblem, modes, k: int, x0=None) -> tuple[float, str]:
    """bnb's node bound at the prefix ``modes[:k]`` (1-based), rebuilt in CVXPY: stages ``j < k``
    exact (their mode's region and dynamics), stages ``j >= k`` relaxed over every mode
    (:func:`hybridmpc.relaxation.stage_relaxation`: the agreeing directions kept, the other rows
    free), input bounds, state bounds on x_1 .. x_N, the terminal equality (the flip's x_N = 0); the
    cost (13); from ``x0`` (default :data:`~hybridmpc.examples.FLIP_X0`). (value, status)."""
    import cvxpy as cp

    from hybridmpc.relaxation import stage_relaxation

    N, nx, nu = problem.horizon, problem.nx, problem.nu
    sys_ = problem.system
    x = cp.Variable((N + 1, nx))
    u = cp.Variable((N, nu))
    cons = [x[0] == (ex.FLIP_X0 if x0 is None else np.asarray(x0, dtype=float))]
    every = tuple(range(sys_.n_modes))
    for j in range(N):
        if j < k:  # an exact stage: its mode's dynamics and region
            mode = sys_.modes[int(modes[j]) - 1]
            cons += [x[j + 1] == mode.A @ x[j] + mode.Bm @ u[j] + mode.c, mode.Ex @ x[j] + mode.Eum @ u[j] <= mode.e]
        else:
            rel = stage_relaxation(sys_, every)
            assert rel.kind == "agreeing-directions" and rel.g.size == 0, rel.kind
            v = cp.Variable(rel.nv)
            cons += [x[j + 1] == rel.Ax @ x[j] + rel.Bu @ u[j] + rel.c + rel.Bv @ v, v == rel.S @ x[j + 1]]
        cons += [u[j] >= problem.u_lo, u[j] <= problem.u_hi, x[j + 1] >= problem.x_lo, x[j + 1] <= problem.x_hi]
    if problem.terminal is not None:
        cons.append(problem.terminal @ x[N] == 0)
    cost = sum(cp.quad_form(x[j], problem.Q) + cp.quad_form(u[j], problem.Rm) for j in range(N))
    cost = cost + cp.quad_form(x[N], problem.P)
    return _clarabel_value(cp.Problem(cp.Minimize(cost), cons))


def run_source(out: Path, pympc: Path) -> None:
    """``source.csv``: the source's quadratic-objective answers, re-solved as our QP of their sequence."""
    import io

    from hybridmpc.methods.miqp import _sequence_qp

    path = out / "source.csv"
    if path.exists():
        path.unlink()
    stamp = _stamp()
    problem = flip(ex.FLIP_HORIZON, "source")  # the source's answers: in the source's model
    theta = problem.theta(ex.FLIP_X0, None)
    for name, version in SOURCE_FILES.items():
        raw = subprocess.run(["git", f"--git-dir={pympc}", "show", f"{SOURCE_COMMIT}:examples/data_hscc/{name}"],
                             capture_output=True, check=True).stdout
        data = np.load(io.BytesIO(raw), allow_pickle=True, encoding="latin1").item()
        for form, s in data["two"].items():
            row = dict(file=f"pympc@{SOURCE_COMMIT}:examples/data_hscc/{name}", gurobi=version, objective="two",
                       formulation=form, source_cost=s["cost"], source_mip_gap=s["mip_gap"], source_time_s=s["time"],
                       source_nodes=s["nodes"], **stamp)
            if s["ms"] is not None:
                modes = np.asarray(s["ms"], dtype=int)  # 0-based, the order of pwa_dynamics.py's S_list
                row["modes"] = " ".join(str(m + 1) for m in modes)
                row["source_inputs_violation"] = problem.evaluate(ex.FLIP_X0, None, np.array(s["u"])).violation
                qp = _sequence_qp(problem, theta, modes)
                if qp is not None:
                    u = np.asarray(qp[0], dtype=float).reshape(problem.horizon, problem.nu)  # stage by stage
                    row.update(cost=qp[1], inputs=json.dumps(u.tolist()))
                    row.update(resimulate(problem, u))
                    row.update(planned(problem, u, modes + 1))
            _append(path, SOURCE_COLUMNS, row)
            print({k: row.get(k) for k in ("gurobi", "formulation", "source_cost", "source_mip_gap", "modes", "cost",
                                           "resim_violation", "resim_terminal")}, flush=True)


def source_incumbent(out: Path) -> list[int] | None:
    """The cheapest re-solved sequence of ``source.csv`` (1-based modes), None without one."""
    import pandas as pd

    path = out / "source.csv"
    if not path.exists():
        return None
    df = pd.read_csv(path)
    df = df[df["cost"].notna() & (df["planned_violation"] <= 1e-6)]
    if df.empty:
        return None
    return [int(m) for m in str(df.sort_values("cost").iloc[0]["modes"]).split()]


def best_answers(out: Path, model: str = "opposing") -> dict[int, dict]:
    """Per horizon, the cheapest answer of ``miqp.csv`` in ``model`` (a proven optimum first) and,
    for the source's model at its horizon, of ``source.csv`` (re-solved; ``status`` 'source')."""
    import pandas as pd

    frames = []
    if (out / "miqp.csv").exists():
        df = pd.read_csv(out / "miqp.csv")
        df = df[df["model"] == model]
        frames.append(df.assign(label=df["method"] + ":" + df["formulation"].fillna("")))
    if model == "source" and (out / "source.csv").exists():
        src = pd.read_csv(out / "source.csv")
        src = src[src["planned_violation"] <= 1e-6]  # an answer of the MICP (its planned modes)
        frames.append(src.assign(horizon=ex.FLIP_HORIZON, status="source",
                                 label="source:gurobi-" + src["gurobi"] + ":" + src["formulation"]))
    if not frames:
        return {}
    df = pd.concat(frames, ignore_index=True)
    df = df[df["cost"].notna() & df["modes"].notna()]
    out_ = {}
    for N, g in df.groupby("horizon"):
        g = g.assign(proven=g["status"] == "optimal").sort_values(["proven", "cost"], ascending=[False, True])
        out_[int(N)] = g.iloc[0].to_dict()
    return out_


def run_bounds(out: Path, horizons=None, relaxations=("bigm", "bigm-lp", "hull", "bnb"),
               model: str = "opposing") -> None:
    """``bounds.csv``: every relaxation, k = 0 .. N, over the best answer of each horizon in ``model``."""
    import pandas as pd

    best = best_answers(out, model)
    todo = {N: ref for N, ref in best.items() if not horizons or N in horizons}
    path = out / "bounds.csv"
    if path.exists():  # keep the rows of other horizons and relaxations
        old = pd.read_csv(path)
        old = old[~((old["model"] == model) & old["horizon"].isin(list(todo))
                    & old["relaxation"].isin(list(relaxations)))]
        path.unlink()
        for row in old.to_dict("records"):
            _append(path, BOUND_COLUMNS, row)
    stamp = _stamp()
    for N, ref in sorted(todo.items()):
        problem = flip(N, model)
        modes = [int(m) for m in str(ref["modes"]).split()]
        for name in relaxations:
            for k in range(N + 1):
                t0 = time.perf_counter()
                if name == "bnb":
                    value, status = bnb_relaxation(problem, modes, k)
                else:
                    value, status = mld_relaxation(problem, name, modes, k)
                row = dict(model=model, horizon=N, reference=ref["label"], reference_status=ref["status"],
                           reference_cost=ref["cost"], relaxation=name,
                           k=k, value=value, ratio=value / ref["cost"], status=status,
                           solve_time_s=time.perf_counter() - t0, **stamp)
                _append(path, BOUND_COLUMNS, row)
                print(f"N={N} {name:8s} k={k:2d} value={value:.6g} ratio={row['ratio']:.4f} {status}", flush=True)



# ---------------------------------------------------------------------------------------------
# the notebook (reads the committed CSVs; executed here so that it is committed with its outputs)
# ---------------------------------------------------------------------------------------------
NOTEBOOK = HERE.parent / "notebooks" / "04_ball_and_paddle_flip.ipynb"

CELLS = [
    ("md", """# The ball-and-paddle flip (issue #27)

Marcucci & Tedrake, "Mixed-integer formulations for optimal control of piecewise-affine systems",
HSCC 2019, Section 7.2: flip the ball on the paddle by pi, `x0 = [0, 0, pi, 0, ..., 0]`, N = 20,
terminal state `x_N = 0`, the quadratic objective (`hybridmpc.examples.ball_and_paddle_flip`; its
docstring cites the source's files). Two models (the `model` column): `opposing`, the library's
default, with the ceiling's sliding friction against the slip, and `source`
(`ceiling_friction="source"`), the source's, whose ceiling sliding modes push the contact point
along its slip so that modes 5-7 overlap. This notebook only **reads** the CSVs that
`benchmarks/flip.py` wrote into `benchmarks/flip/` (see `benchmarks/flip/README.md` for the
commands and columns); nothing here solves an MIQP.

* `source.csv`: the source's own Gurobi answers (pympc commit 4faf030), their mode sequences
  solved again as our QP of the sequence;
* `miqp.csv`: `miqp` (SCIP) with each MLD formulation and `bnb` through the front door, with time limits;
* `bounds.csv`: the root relaxation of each formulation with the modes of the first k stages fixed
  to those of the best answer, over its cost (the source's Figure 6)."""),
    ("code", """import json, pathlib, warnings
import numpy as np
import pandas as pd
import matplotlib.pyplot as plt
import hybridmpc as hm

warnings.simplefilter("ignore", hm.ModelWarning)  # the source model's overlapping ceiling regions (below)
DATA = pathlib.Path("../benchmarks/flip")
source = pd.read_csv(DATA / "source.csv")
runs = pd.read_csv(DATA / "miqp.csv")
bounds = pd.read_csv(DATA / "bounds.csv")
rate = pd.read_csv(DATA / "bnb_rate.csv")
pd.set_option("display.width", 200)"""),
    ("md", """## The source's answers in the source's model

Each row is one of the source's 1-hour Gurobi runs (quadratic objective). `cost` is our QP of its
mode sequence: the Gurobi 8.1.0 convex-hull answer is reproduced to 1e-10, the 8.0.0 one (proven
to a gap of 6e-6) to 3e-6, so the model is the source's. `planned_violation` is the answer rolled
out through its own modes (bounds, regions, x_N = 0); `overlaps` lists the stages where that point
also lies in a region listed *before* the planned mode (`stage:planned>first`), where the library's
true system (the first mode listed) takes another mode and the re-simulation leaves the plan."""),
    ("code", """cols = ["gurobi", "formulation", "source_cost", "source_mip_gap", "source_time_s", "cost", "planned_violation",
        "resim_violation", "overlaps"]
source[cols]"""),
    ("md", """## The MIQP peer and `bnb` as it is today

One row per solve and model (SCIP with each formulation, `bnb` through the front door; `bound` is SCIP's proven
dual bound, or bnb's root bound when it returns an answer; `wall_time_s` includes everything but the
model's construction, `prepare_time_s`)."""),
    ("code", """cols = ["model", "method", "formulation", "horizon", "time_limit_s", "status", "cost", "bound", "nodes",
        "wall_time_s", "prepare_time_s"]
runs.sort_values(["model", "horizon", "method", "formulation"], na_position="first")[cols]"""),
    ("md", """`bnb`'s time per node: searches stopped at `max_nodes` without a feasible leaf (`probe`: bnb's
option `probe`, its probing timed apart in `probe_s`, the modes it left per stage in `modes_left`)."""),
    ("code", """rate[["model", "horizon", "max_nodes", "probe", "probe_s", "modes_left", "status", "wall_time_s",
      "time_per_node_s"]]"""),
    ("md", """## Relaxation bounds as stages are fixed (the source's Figure 6)

The relaxation's value with the modes of stages 0 .. k-1 fixed to those of the reference answer,
divided by the reference's cost, at N = 20: in the source's model the reference is one of the
source's answers; in the library's model (`opposing`) it is `bnb`'s answer with `incumbent='dive'`
(cost 80.09, `user_limit`: not proven optimal, so the ratios are those against an upper bound on
the optimum). 'bnb' is its node QP (relaxed stages keep only the directions in which all modes
agree), rebuilt from `hybridmpc.relaxation` and checked against bnb's own root bound in
`tests/test_flip.py`; 'perspective' is 'hull' with the perspective of the cost on each mode's
copies (`benchmarks/hull_nodes.py`, `perspective_objective`), the tightest of the source's
formulations."""),
    ("code", """styles = {"bigm": ("b", "-"), "bigm-lp": ("c", "--"), "hull": ("r", "-."), "bnb": ("g", ":"),
          "perspective": ("m", "-")}
cases = sorted(bounds.groupby(["model", "horizon"]).groups)
fig, axes = plt.subplots(1, len(cases), figsize=(6.5 * len(cases), 4), squeeze=False)
for ax, (model, N) in zip(axes[0], cases):
    g = bounds[(bounds["model"] == model) & (bounds["horizon"] == N)]
    for name, rows in g.groupby("relaxation"):
        c, ls = styles.get(name, ("k", "-"))
        ax.plot(rows["k"], rows["ratio"], color=c, linestyle=ls, linewidth=2.5, label=name)
    ref = g.iloc[0]
    ax.set(xlim=(0, N), ylim=(0, 1.05), xlabel="stages fixed k", ylabel="relaxation / reference cost",
           title=f"{model}, N = {N}: {ref['reference']} ({ref['reference_cost']:.6g})")
    ax.set_xticks(range(0, N + 1, 2))
    ax.grid(True)
    ax.legend(loc="upper left")
plt.show()
bounds.pivot_table(index="k", columns=["model", "horizon", "relaxation"], values="ratio").round(4)"""),
    ("md", """## The reference answer, checked

The reference at N = 20 rolled out through its planned modes in the source's model meets the
bounds and x_N = 0 (the source's MICP admits it); the true system, which takes the first listed
mode where regions overlap, follows other modes."""),
    ("code", """ref = bounds[(bounds["model"] == "source") & (bounds["horizon"] == bounds["horizon"].max())].iloc[0]
N = int(ref["horizon"])
_, gurobi, form = ref["reference"].split(":") if ref["reference"].startswith("source:") else (None, None, None)
row = source[(("gurobi-" + source["gurobi"]) == gurobi) & (source["formulation"] == form)]
problem = hm.examples.ball_and_paddle_flip(N, ceiling_friction="source") if len(row) else None
if problem is not None:
    r = row.iloc[0]
    u = np.array(json.loads(r["inputs"]))
    modes = np.array([int(m) for m in r["modes"].split()])
    theta = problem.theta(hm.examples.FLIP_X0, None)
    plan = problem.evaluate_theta(theta, u, modes=modes)
    true = problem.evaluate(hm.examples.FLIP_X0, None, u)
    print("reference     :", ref["reference"])
    print("planned modes :", "".join(map(str, modes)))
    print("followed modes:", r["followed_modes"].replace(" ", ""))
    print(f"planned: cost {plan.cost:.9g}, violation {plan.violation:.2g}, |x_N| {np.abs(plan.states[-1]).max():.2g}")
    print(f"true system: violation {true.violation:.3g}")
    fig, ax = plt.subplots(1, 2, figsize=(12, 3.5))
    t = np.arange(N + 1)
    ax[0].plot(t, plan.states[:, 2], label="ball angle tb (planned)")
    ax[0].plot(t, true.states[:, 2], "--", label="ball angle tb (true system)")
    ax[1].plot(t, plan.states[:, 1], label="ball height yb")
    ax[1].plot(t, plan.states[:, 4], label="paddle height yf")
    for a in ax:
        a.set_xlabel("stage")
        a.grid(True)
        a.legend()
    plt.show()"""),
]


CELLS.append(("md", """## What the committed numbers say

* **The library's model (`opposing`, friction against the slip) has no overlapping regions; its
  first answer is at N = 20**: `bnb` with `incumbent='dive'` (a dive on the hull LP, then the
  search) returns a feasible flip of cost 91.18 (re-simulated, `user_limit` after 300 s), 90.17
  since a stopped search follows the true system's modes (`follow_modes`), 80.09 since bnb improves
  the dive's sequence by windows of stages searched exactly (`improve`, the `dive+improve` row); at
  every shorter horizon tried the flip is infeasible. `bnb` and 'hull' both prove the flip infeasible at
  N = 5, 8 and 10 (bnb in 7 s, 0.7 s, 105 s; hull in 0.2 s, 2.6 s, 9.4 s), 'bigm' at N = 5 and 8;
  'hull' also at N = 12 (37 s). `bnb` alone finds nothing at N = 12 or 20 in 120 s; with
  `probe=True` (one HiGHS LP per stage and mode on the hull) it proves N = 8, 10 and 12 infeasible
  in 0.4-1.6 s, and with `probe='pairs'` (pairs of them, their conflicts cut) N = 13, 14 and 15 in
  33, 98 and 78 s; SCIP on 'hull' proves N = 15 in 185 s. At N = 20 nothing is decided: `bnb`
  with pairs finds nothing in 600 s, SCIP on 'hull' nothing in 2400 s (bound 8.05).
* **In the source's model (`source`) the MIQP peer (SCIP, one core, 200 s per solve) finds no
  answer at N = 15 or 20** with any formulation. It proves the flip infeasible at N = 5 and 8
  with every formulation, and at N = 10 and 12 with 'hull' only (in 4 s and 13 s; 'bigm' and
  'bigm-lp' do not finish); `bnb` proves N = 5 and 8 infeasible (under 1 s) but finds nothing at
  N = 10-20 within 90 s. 'bigm-lp' spends its whole budget at N = 20 on its LP bounds (454 s
  against a limit of 200 s) before SCIP starts.
* **The root bound is about 7 % of the source's answer at N = 20** for every relaxation: 'bigm'
  and bnb's node QP give the same values at every k, 'hull' is at most a few per cent of the
  optimum above them. The bound stays below 10 % until the mode of stage 3 (the ball's first
  touch of the ceiling, mode 6) is fixed, jumps to 38 % there, creeps to 45 % by k = 13, and
  jumps again when stage 13 (the second ceiling contact) is fixed: as long as a contact stage is
  free, every relaxation here lets the ball's state move freely at almost no cost.
* **In the library's model the bound is as far from the answer at N = 20**: against `bnb`'s
  answer (80.09) the root bound is 3.4 % ('bigm', bnb's node QP and 'hull') and 6.6 %
  ('perspective'); with half the stages fixed 20-30 %, with 19 fixed 68-85 %. The bound jumps
  where the ceiling contacts are fixed (k = 6 and 15) and over the last stages, and creeps
  between: a search must fix most of the stages before any relaxation here prunes, which is what
  bounds `bnb` at N = 20 (748 676 nodes in 300 s, about 0.3 ms each after the probing, the dive
  and `improve`, proven gap 0.91).
* **The reference is an answer of the source's MICP, not of its true system**: its plan meets
  every constraint when rolled out through its own modes, but at stage 3 it plans mode 6
  (sliding on the ceiling) where mode 5's region holds too, and the true system takes mode 5 (at
  stages 13 and 14 it plans modes 6 and 7 where modes 1 and 5 hold). In the source's ceiling
  sliding modes the friction acts along the slip, so modes 5-7 overlap; every one of the
  source's answers plans mode 6 inside mode 5's region, and the library's model, where the
  friction opposes the slip, has none of them."""))


def write_notebook(execute: bool = True) -> Path:
    """Write :data:`NOTEBOOK` from :data:`CELLS` and execute it (its outputs committed with it)."""
    import nbformat as nbf

    nb = nbf.v4.new_notebook()
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in CELLS]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    if execute:
        from nbclient import NotebookClient

        NotebookClient(nb, timeout=120, kernel_name="python3",
                       resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    nbf.write(nb, NOTEBOOK)
    return NOTEBOOK


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("miqp", "bnb", "bounds", "source", "notebook", "bnb-rate"))
    ap.add_argument("--max-nodes", type=int, default=20000, help="bnb-rate: nodes per search")
    ap.add_argument("--pympc", type=Path, default=Path("/work/.mirror/TobiaMarcucci+pympc/repo"),
                    help="a bare clone of TobiaMarcucci/pympc (source)")
    ap.add_argument("--incumbent-from-source", action="store_true",
                    help="bnb: pass the cheapest re-solved sequence of source.csv as incumbent (N = 20 only)")
    ap.add_argument("--probe", nargs="?", const=True, default=False,
                    help="bnb, bnb-rate: its option probe=True (bnb: formulation 'probe'); '--probe pairs': "
                         "probe='pairs' (formulation 'probe-pairs')")
    ap.add_argument("--dive", action="store_true",
                    help="bnb: its option incumbent='dive' (formulation 'dive')")
    ap.add_argument("--horizons", type=int, nargs="+", default=None)
    ap.add_argument("--formulations", nargs="+", default=list(FORMULATIONS), choices=FORMULATIONS)
    ap.add_argument("--time-limit", type=float, default=150.0)
    ap.add_argument("--relaxations", nargs="+", default=["bigm", "bigm-lp", "hull", "bnb"],
                    choices=["bigm", "bigm-lp", "hull", "bnb", "perspective"], help="bounds: the relaxations to compute")
    ap.add_argument("--model", choices=MODELS, default="opposing",
                    help="the ceiling friction of ball_and_paddle_flip (miqp, bnb, bnb-rate, bounds; 'source' "
                         "always uses the source's): 'opposing' (the default) or 'source'")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.dive and args.incumbent_from_source:
        ap.error("--dive and --incumbent-from-source both give bnb's incumbent: choose one")
    if args.probe not in (False, True, "pairs"):
        ap.error(f"--probe: expected no value or 'pairs', got {args.probe!r}")
    horizons = args.horizons or [5, 8, 10, 12, 15, 20]
    if args.what == "bounds":
        run_bounds(args.out, args.horizons, tuple(args.relaxations), args.model)
        return 0
    if args.what == "source":
        run_source(args.out, args.pympc)
        return 0
    if args.what == "notebook":
        print(write_notebook())
        return 0
    if args.what == "bnb-rate":
        for N in horizons:
            row = run_rate(N, args.max_nodes, args.model, args.probe) | _stamp()
            _append(args.out / "bnb_rate.csv", RATE_COLUMNS, row)
            print(row, flush=True)
        return 0
    incumbent = source_incumbent(args.out) if args.incumbent_from_source else None
    if args.incumbent_from_source and incumbent is None:
        ap.error("--incumbent-from-source: no re-solved sequence in source.csv (run 'source' first)")
    stamp = _stamp()
    for N in horizons:
        for form in (args.formulations if args.what == "miqp" else [""]):
            if args.what == "miqp":
                row = run_miqp(N, form, args.time_limit, args.model)
            else:
                row = run_bnb(N, args.time_limit, incumbent if N == ex.FLIP_HORIZON else None, args.model,
                              args.probe, args.dive)
            row.update(stamp)
            _append(args.out / "miqp.csv", RUN_COLUMNS, row)
            print({k: row.get(k) for k in ("model", "method", "formulation", "horizon", "status", "cost", "bound", "gap",
                                           "nodes", "wall_time_s", "resim_violation", "resim_terminal")},
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
