"""Bench layer: summaries of a benchmark directory -- summary and ratio tables, machine.json, the report.

Everything here reads the CSVs the runner wrote, so it can be re-run on its own
(:func:`hybridmpc.bench.runner.write_report`: these tables, the plots of
:mod:`hybridmpc.bench.plots` and the folder's ``README.md`` of :mod:`hybridmpc.bench.glossary`)
and from the notebooks. Rows of earlier runs
are read in the current schema and status vocabulary (:func:`load`: ``time_limit`` is
``user_limit``; files without the ``problem`` column hold rows of the paper's ``seron2005``).
Tables are by problem.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..status import COMPLETED, FEASIBLE, INFEASIBLE, NAMES, OPTIMAL, SKIPPED, USER_LIMIT
from .store import LEGACY_STATUSES
from .suites import EPS, LEGACY_PROBLEM, SETTLE_TOL

__all__ = ["load", "summarize", "ratios", "machine_info", "OK_STATUSES", "RAN_STATUSES", "BASELINE",
           "ROW_FILES", "source", "read_runs", "has_rows", "check_provenance", "write_machine", "PEERS_BASELINE"]

#: Statuses of rows that produced a valid answer.
OK_STATUSES = (NAMES[OPTIMAL], NAMES[FEASIBLE], NAMES[COMPLETED])
#: Statuses of rows that ran: a valid answer, or stopped by the time limit.
RAN_STATUSES = OK_STATUSES + (NAMES[USER_LIMIT],)
#: The configurations time ratios are taken against, the first present in a group: the paper's
#: RHOptC by enumeration (Clarabel), else the branch and bound (runs without enumeration).
BASELINE = (("enumerate", "clarabel"), ("bnb", "hybridmpc-activeset"))
#: The baseline of the peers suite: hybridmpc's branch and bound (whatever its solver label).
PEERS_BASELINE = (("bnb", None),)
#: The suites whose CSVs the summary, ratio tables and plots read.
REPORTED_SUITES = ("openloop", "closedloop", "scaling", "peers")
_PACKAGES = ("hybridmpc", "numpy", "scipy", "pandas", "cvxpy", "clarabel", "daqp", "pyscipopt", "highspy", "numba",
             "gurobipy", "cplex", "xpress", "mosek", "matplotlib", "tqdm", "dask", "distributed", "control")


def load(out: str | os.PathLike, suite: str) -> pd.DataFrame | None:
    """The CSV of a suite (or 'references', 'closedloop_trajectories') as a DataFrame, None if absent.

    Legacy statuses (:data:`~hybridmpc.bench.store.LEGACY_STATUSES`: ``time_limit``) are read as
    their current name (``user_limit``), and a file without the ``problem`` column as rows of
    :data:`~hybridmpc.bench.problems.LEGACY_PROBLEM`.
    """
    path = Path(out) / f"{suite}.csv"
    if not path.exists():
        return None
    df = pd.read_csv(path, keep_default_na=True, dtype={"solver": str, "method": str, "variant": str,
                                                         "status": str, "modes": str, "message": str,
                                                         "formulation": str, "problem": str, "x": str,
                                                         "verdict": str})
    return _current_statuses(df)


def _current_statuses(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` in the current schema and vocabulary: legacy statuses (``time_limit``) under their
    current name, and a ``problem`` column (:data:`LEGACY_PROBLEM` where the file had none);
    unchanged when there is nothing to change."""
    stale = "status" in df and df["status"].isin(list(LEGACY_STATUSES)).any()
    if not stale and "problem" in df:
        return df
    df = df.copy()
    if stale:
        df["status"] = df["status"].replace(LEGACY_STATUSES)
    if "problem" not in df:
        df.insert(1 if "suite" in df else 0, "problem", LEGACY_PROBLEM)
    return df


def _q(p: float):
    def f(s: pd.Series) -> float:
        s = pd.to_numeric(s, errors="coerce").dropna()
        return float(np.percentile(s, p)) if len(s) else float("nan")

    f.__name__ = f"p{p:g}"
    return f


def _configs(df: pd.DataFrame) -> list[str]:
    """The columns naming a configuration: method, solver and, in newer files, formulation."""
    return ["method", "solver"] + (["formulation"] if "formulation" in df else [])


def _with_formulation(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with its ``formulation`` column as text ('' for methods without one); unchanged if absent."""
    if "formulation" not in df:
        return df
    df = df.copy()
    df["formulation"] = df["formulation"].astype(object).fillna("").astype(str)
    return df


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """Median and p95 by suite x problem x method x solver (x formulation) x variant x horizon (x controller).

    Columns: ``n`` rows, ``n_ok`` (status optimal/feasible/completed), ``n_user_limit``,
    ``n_skipped``, ``n_infeasible``, ``n_failed`` (any other status); ``solve_time_median_s``,
    ``solve_time_p95_s`` and ``solve_time_max_s`` over rows that ran (ok or user_limit; per-step
    medians for closed loops, per-row medians for open loops); ``gap_median``, ``gap_p95``,
    ``gap_max``, ``gap_min`` over ok rows; peers rows also ``n_wrong`` (``verdict`` 'wrong'), and
    their ``solve_time_max_s`` is the largest of any timed solve;
    ``build_time_median_s``; open loops with the newer columns also ``nodes_median`` and
    ``root_gap_median`` over ok rows (NaN for methods that report none); closed loops also
    ``cost_median``, ``settle_steps_median``, ``step_time_p95_median_s``, ``step_time_max_s``,
    ``fallback_rate_mean`` and (newer runs) ``step_time_p99_median_s``, ``method_time_median_s``,
    ``nodes_median``, ``nodes_max``. Files without a ``formulation`` column (older runs) are grouped
    without it, and their 'miqp' ``nodes`` (then CVXPY's ``num_iters``, SCIP's LP iterations)
    are not summarised; their legacy status ``time_limit`` counts as ``user_limit``.
    """
    if "formulation" not in df and "nodes" in df:
        df = df.copy()
        df.loc[df["method"] == "miqp", "nodes"] = np.nan
    df = _with_formulation(_current_statuses(df))
    keys = ["suite", "problem"] + _configs(df) + ["variant", "horizon"]
    if "controller" in df and df["controller"].notna().any():
        keys.insert(keys.index("variant"), "controller")
    rows = []
    for k, g in df.groupby(keys, sort=False, dropna=False):
        ok = g[g["status"].isin(OK_STATUSES)]
        ran = g[g["status"].isin(RAN_STATUSES)]
        t = pd.to_numeric(ran["solve_time_s"], errors="coerce")
        gp = pd.to_numeric(ok["gap"], errors="coerce").dropna()
        r = dict(zip(keys, k if isinstance(k, tuple) else (k,)))
        r.update(n=len(g), n_ok=len(ok), n_user_limit=int((g["status"] == NAMES[USER_LIMIT]).sum()),
                 n_skipped=int((g["status"] == NAMES[SKIPPED]).sum()),
                 n_infeasible=int((g["status"] == NAMES[INFEASIBLE]).sum()))
        r["n_failed"] = r["n"] - r["n_ok"] - r["n_user_limit"] - r["n_skipped"] - r["n_infeasible"]
        if "verdict" in g:
            r["n_wrong"] = int((g["verdict"] == "wrong").sum())
        tmax = pd.to_numeric(ran["solve_time_max_s"], errors="coerce") if "solve_time_max_s" in ran else t
        r.update(solve_time_median_s=float(t.median()) if t.notna().any() else np.nan,
                 solve_time_p95_s=_q(95)(t), solve_time_max_s=float(tmax.max()) if tmax.notna().any() else np.nan,
                 gap_median=float(gp.median()) if len(gp) else np.nan, gap_p95=_q(95)(gp),
                 gap_max=float(gp.max()) if len(gp) else np.nan, gap_min=float(gp.min()) if len(gp) else np.nan,
                 build_time_median_s=float(pd.to_numeric(g["build_time_s"], errors="coerce").median()))
        for col in ("nodes", "root_gap"):
            if col in g and "settle_steps" not in g:
                v = pd.to_numeric(ok[col], errors="coerce").dropna()
                r[f"{col}_median"] = float(v.median()) if len(v) else np.nan
        if "settle_steps" in g:
            r.update(cost_median=float(pd.to_numeric(ok["cost"], errors="coerce").median()),
                     settle_steps_median=float(pd.to_numeric(ok["settle_steps"], errors="coerce").median()),
                     step_time_p95_median_s=float(pd.to_numeric(ok["step_time_p95_s"], errors="coerce").median()),
                     step_time_max_s=float(pd.to_numeric(ok["step_time_max_s"], errors="coerce").max()),
                     fallback_rate_mean=float(pd.to_numeric(ok["fallback_rate"], errors="coerce").mean()))
            for col, how in (("step_time_p99_s", "median"), ("method_time_median_s", "median"),
                             ("nodes_median", "median"), ("nodes_max", "max")):
                if col in ok:  # newer runs: the method's share of a step, nodes per step
                    v = pd.to_numeric(ok[col], errors="coerce").dropna()
                    name = "step_time_p99_median_s" if col == "step_time_p99_s" else col
                    r[name] = float(getattr(v, how)()) if len(v) else np.nan
        rows.append(r)
    return pd.DataFrame(rows)


_RATIO_COLUMNS = ("suite", "problem", "variant", "horizon", "method", "solver", "solve_time_median_s", "baseline",
                  "baseline_median_s", "ratio", "speedup")


def ratios(summary: pd.DataFrame, baseline: Sequence[tuple[str, str]] = BASELINE) -> pd.DataFrame:
    """Median solve time of every configuration relative to a baseline in the same run.

    One row per (suite, problem, variant, horizon, method, solver[, formulation]) of the open-loop
    suites and the peers suite (baseline :data:`PEERS_BASELINE`, so ``ratio`` is how many times
    slower than ``bnb`` a peer is) where a baseline ran (the first of ``baseline``,
    ``(method, solver)`` pairs, with a finite time; named in the ``baseline`` column): ``ratio`` =
    median time / baseline median time (below 1 is faster) and its inverse ``speedup``. Absolute
    times drift on a shared machine; these ratios do much less.
    """
    if isinstance(baseline[0], str):
        baseline = (baseline,)
    s = _with_formulation(_current_statuses(summary[summary["suite"].isin(["openloop", "scaling", "peers"])]))
    out = []
    for (suite, problem, variant, N), g in s.groupby(["suite", "problem", "variant", "horizon"], sort=False):
        for method, solver in PEERS_BASELINE if suite == "peers" else baseline:
            sel = g["method"] == method
            base = g[sel if solver is None else sel & (g["solver"] == solver)]["solve_time_median_s"]
            if not base.empty and np.isfinite(base.iloc[0]) and base.iloc[0] > 0:
                break
        else:
            continue
        b, name = float(base.iloc[0]), method if solver is None else f"{method}/{solver}"
        for _, r in g.iterrows():
            t = r["solve_time_median_s"]
            row = {"suite": suite, "problem": problem, "variant": variant, "horizon": N, "method": r["method"],
                   "solver": r["solver"]}
            if "formulation" in r:
                row["formulation"] = r["formulation"]
            out.append(row | {"solve_time_median_s": t, "baseline": name, "baseline_median_s": b,
                              "ratio": t / b, "speedup": b / t if t and t > 0 else np.nan})
    # no baseline ran: the table is empty but keeps its header (a reader of the CSV gets the columns)
    return pd.DataFrame(out, columns=None if out else list(_RATIO_COLUMNS))


# ----------------------------------------------------------------------------------------------
# machine.json
# ----------------------------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 1024 ** 2, 2)
    except (OSError, ValueError):
        pass
    return None


def _git() -> dict[str, Any]:
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {}
    if head.returncode != 0:
        return {}
    return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


def machine_info() -> dict[str, Any]:
    """CPU, cores, memory, OS, Python, package and solver versions of this machine."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    packages = {}
    for name in _PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    solvers: dict[str, Any] = {}
    try:
        import cvxpy as cp

        solvers["cvxpy_installed"] = sorted(cp.installed_solvers())
    except Exception:  # pragma: no cover
        pass
    try:
        from ..methods.miqp import installed_miqp_solvers

        solvers["miqp"] = installed_miqp_solvers()
    except Exception:  # pragma: no cover
        pass
    try:
        import pyscipopt

        solvers["scip"] = str(pyscipopt.Model().version())
    except Exception:
        pass
    try:
        from ..methods import EXACT_METHODS, METHODS

        solvers["methods"] = list(METHODS)
        solvers["exact_methods"] = list(EXACT_METHODS)
    except Exception:  # pragma: no cover
        pass
    return {
        "cpu": _cpu_model(), "machine": platform.machine(), "cores_logical": os.cpu_count(),
        "cores_available": affinity, "memory_gb": _memory_gb(), "os": platform.platform(),
        "python": sys.version.split()[0], "python_implementation": platform.python_implementation(),
        "packages": packages, "solvers": solvers, "git": _git(),
        "eps_gap": EPS, "settle_tol": SETTLE_TOL,
    }


# ----------------------------------------------------------------------------------------------
# machine.json: the machine and the runs behind the rows
# ----------------------------------------------------------------------------------------------
#: The files whose rows machine.json accounts for.
ROW_FILES = ("openloop.csv", "closedloop.csv", "scaling.csv", "peers.csv", "references.csv",
             "closedloop_trajectories.csv")


def source() -> dict[str, Any]:
    """What rows may be mixed across only with ``--resume``: this machine (host, CPU) and commit."""
    return {"host": platform.node(), "cpu": _cpu_model(), "commit": _git().get("commit")}


def _source_of(run: dict) -> dict[str, Any]:
    return {"host": run.get("host"), "cpu": run.get("cpu"), "commit": (run.get("git") or {}).get("commit")}


def _describe(src: dict[str, Any]) -> str:
    commit = (src.get("commit") or "unknown")[:10]
    return f"commit {commit} on {src.get('host') or 'an unknown host'} ({src.get('cpu') or 'unknown CPU'})"


def read_runs(out: str | os.PathLike) -> list[dict[str, Any]]:
    """The runs recorded in ``out/machine.json`` (oldest first; [] without one).

    Runs recorded before each run carried its commit take the file's (it was written by the last
    run, which for such directories was the only one).
    """
    path = Path(out) / "machine.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    runs = [r for r in info.get("runs", []) if isinstance(r, dict)]
    for r in runs:
        r.setdefault("git", info.get("git") or {})
        r.setdefault("host", None)
        r.setdefault("cpu", info.get("cpu"))
    return runs


def has_rows(out: str | os.PathLike) -> bool:
    """Whether any result file in ``out`` holds a row (beyond its header)."""
    for name in ROW_FILES:
        try:
            with open(Path(out) / name, "rb") as fh:
                fh.readline()
                if fh.readline().strip():
                    return True
        except OSError:
            continue
    return False


def check_provenance(out: str | os.PathLike, resume: bool = False) -> list[dict[str, Any]]:
    """The runs already in ``out``; a :class:`ModelError` when its rows come from another machine
    or commit (or from an unrecorded run) and ``resume`` is False.

    Rows of this machine and commit (an interrupted or a smaller run) are always resumed; mixing
    in rows of another source takes ``resume`` (``--resume``), and ``machine.json`` then lists
    every run with its source, and ``mixed`` is true.
    """
    from ..errors import ModelError

    runs = read_runs(out)
    if resume or not has_rows(out):
        return runs
    here = source()
    if not runs:
        raise ModelError(f"--out {out}: holds benchmark rows but no machine.json saying where they were made; "
                         f"add --resume to add this run's rows to them, or name a new directory to regenerate them")
    other = [r for r in runs if _source_of(r) != here]
    if other:
        raise ModelError(f"--out {out}: holds rows of another run ({_describe(_source_of(other[-1]))}; this is "
                         f"{_describe(here)}); add --resume to add this run's rows to them, or name a new "
                         f"directory to regenerate them")
    return runs


def write_machine(out: str | os.PathLike, info: dict[str, Any], runs: list[dict[str, Any]]) -> Path:
    """Write ``out/machine.json``: ``info`` (:func:`machine_info`, this run's machine) with ``runs``
    (every run into ``out``: its command line, host, CPU, commit, status and row counts) and
    ``mixed`` (whether the runs that wrote rows come from more than one machine or commit)."""
    path = Path(out) / "machine.json"
    wrote = [r for r in runs if any(r.get(k, 1) for k in ("rows_ran", "rows_skipped", "references_computed"))]
    sources = {json.dumps(_source_of(r), sort_keys=True) for r in wrote}
    body = dict(info) | {"written": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "mixed": len(sources) > 1, "runs": runs}
    tmp = path.with_name("machine.json.tmp")
    tmp.write_text(json.dumps(body, indent=2, default=str))
    os.replace(tmp, path)
    return path


def _problem_names() -> tuple[str, ...]:
    from ..examples import PROBLEMS

    return tuple(PROBLEMS)


def _by_problem(df: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """``(problem, rows)`` of a frame, in the catalogue's order."""
    df = _current_statuses(df)
    order = {p: i for i, p in enumerate(_problem_names())}
    names = sorted(set(df["problem"]), key=lambda p: (order.get(p, len(order)), p))
    return [(p, df[df["problem"] == p]) for p in names]
