"""Task execution: timing, references and gaps, resumable CSV output, local and Dask backends.

How a run goes
--------------
For each suite, its waves (:func:`hybridmpc.bench.suites.plan_suite`) are run in order. In a
wave, tasks whose row is already in the suite's CSV are dropped (resume); scaling tasks of a
method that reached the time limit at a smaller horizon become 'skipped' rows; the exact
references the remaining tasks need and that ``references.csv`` does not hold yet are computed
first; then the tasks run, and each finished row is appended to the CSV and flushed at once.
When a suite has finished, its CSV is rewritten (atomically) in the canonical task order, so
that a run, a resumed run, a ``--jobs`` run and a Dask run give the same file up to the timing
columns (:data:`TIMING_COLUMNS`).

Timing
------
In each worker process every configuration (method, solver, variant, horizon) is built once
(``build_time_s``: the problem and the model it needs -- all condensed QPs for 'enumerate' when
there are at most :data:`~hybridmpc.bench.suites.SEQUENCE_CAP` sequences, the CVXPY/MLD model
for 'miqp') and solved once untimed (``warmup_time_s``: lazily built caches, CVXPY's first
compilation). ``solve_time_s`` is ``time.perf_counter`` around :meth:`HorizonProblem.solve`
alone; ``method_time_s`` is the method's own timer (:attr:`Solution.solve_time`). For 'miqp'
rows the root relaxation of the row's formulation (``root_value``, ``root_gap``:
:func:`hybridmpc.methods.miqp.root_relaxation`) is solved after the timed solve, untimed.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import signal
import sys
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from ..errors import HybridMPCError, InfeasibleError, ModelError, SolverError
from ..methods import METHODS, prepare
from ..methods.miqp import default_formulation
from .suites import (LEGACY_FORMULATION, EPS, REPEAT_BUDGET_S, SETTLE_TOL, SEQUENCE_CAP, SuiteSpec, Task, accepts_time_limit,
                     make_problem, plan_suite, reference_task)

__all__ = [
    "OPEN_COLUMNS", "CLOSED_COLUMNS", "REF_COLUMNS", "TRAJ_COLUMNS", "TIMING_COLUMNS", "KEY_COLUMNS",
    "CsvStore", "run_task", "run_benchmark", "BenchResult", "gap",
]

# ----------------------------------------------------------------------------------------------
# schema
# ----------------------------------------------------------------------------------------------
_BASE_KEY = ["suite", "method", "solver", "formulation", "variant", "horizon", "instance", "seed"]
#: Key columns of each output file: a row is finished when a row with its key is in the file.
KEY_COLUMNS = {
    "openloop": _BASE_KEY + ["time_limit_s"],
    "scaling": _BASE_KEY + ["time_limit_s"],
    "closedloop": _BASE_KEY + ["controller", "steps"],
    "references": ["kind", "variant", "horizon", "instance", "seed", "steps"],
    "trajectories": _BASE_KEY + ["controller", "steps", "k"],
}
#: Columns of ``openloop.csv`` and ``scaling.csv``.
OPEN_COLUMNS = KEY_COLUMNS["openloop"] + [
    "x0", "u_prev", "n_sequences", "status", "cost", "exact_cost", "gap", "reference", "solve_time_s",
    "method_time_s", "build_time_s", "warmup_time_s", "n_qp", "n_pruned", "nodes", "root_value", "root_gap", "u0",
    "modes", "violation", "message",
]
#: Columns of ``closedloop.csv``.
CLOSED_COLUMNS = KEY_COLUMNS["closedloop"] + [
    "x0", "u_prev", "status", "cost", "exact_cost", "gap", "reference", "settle_steps", "y_final",
    "solve_time_s", "step_time_p95_s", "step_time_max_s", "total_solve_time_s", "wall_time_s",
    "build_time_s", "warmup_time_s", "fallback_rate", "steps_done", "message",
]
#: Columns of ``references.csv`` (the exact cost of each instance, computed once).
REF_COLUMNS = KEY_COLUMNS["references"] + [
    "x0", "u_prev", "exact_cost", "reference", "status", "solve_time_s", "message",
]
#: Columns of ``closedloop_trajectories.csv`` (one row per step of each closed loop).
TRAJ_COLUMNS = KEY_COLUMNS["trajectories"] + ["y", "u", "v", "z", "stage_cost", "solve_time_s", "modes",
                                              "fallback"]
#: Columns that measure time (they differ between runs; everything else is reproducible).
TIMING_COLUMNS = frozenset({
    "solve_time_s", "method_time_s", "build_time_s", "warmup_time_s", "step_time_p95_s", "step_time_max_s",
    "total_solve_time_s", "wall_time_s",
})

_COLUMNS = {"openloop": OPEN_COLUMNS, "scaling": OPEN_COLUMNS, "closedloop": CLOSED_COLUMNS}


def _legacy_formulation(row: dict, header: Sequence[str]) -> None:
    """Rows written before the ``formulation`` column: every 'miqp' row then was 'bigm', and its
    ``nodes`` was CVXPY's ``num_iters`` (SCIP's LP iterations, not a node count): dropped."""
    if "formulation" not in header and row.get("method") == "miqp":
        row["formulation"] = LEGACY_FORMULATION
        if "nodes" in row:
            row["nodes"] = ""


def _fmt(v: Any) -> str:
    """The CSV text of a value (also used to build keys, so that keys match what was written)."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return "" if math.isnan(f) else repr(f)
    if isinstance(v, (tuple, list, np.ndarray)):
        return " ".join(_fmt(x) for x in v)
    return str(v).replace("\r", " ").replace("\n", " ")


def gap(cost: float, exact_cost: float) -> float:
    """Relative optimality gap ``(cost - exact_cost) / max(|exact_cost|, EPS)`` (NaN if unknown)."""
    if cost is None or exact_cost is None:
        return float("nan")
    c, e = float(cost), float(exact_cost)
    if not (math.isfinite(c) and math.isfinite(e)):
        return float("nan")
    return (c - e) / max(abs(e), EPS)


def _to_float(s: str) -> float:
    try:
        return float(s)
    except (TypeError, ValueError):
        return float("nan")


# ----------------------------------------------------------------------------------------------
# resumable CSV
# ----------------------------------------------------------------------------------------------
class CsvStore:
    """An append-only CSV keyed by some columns, safe against interruption.

    On opening an existing file: a partial last line (a write cut short) is dropped, lines with
    the wrong number of fields and repeated keys are dropped (first kept), and a header with other
    columns is mapped onto ``columns`` by name; the file is rewritten atomically if anything
    changed. :meth:`append` writes one complete line and flushes it.

    Parameters
    ----------
    path : Path
    columns : list of str
    key_columns : list of str
        Subset of ``columns`` identifying a row.
    fill : callable, optional
        ``fill(row, header)`` completes a row read from a file whose header lacks some of
        ``columns`` (rows of an older schema), before its key is taken.
    """

    def __init__(self, path: Path, columns: Sequence[str], key_columns: Sequence[str],
                 fill: Callable[[dict, Sequence[str]], None] | None = None) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.key_columns = list(key_columns)
        self.fill = fill
        self.rows: "OrderedDict[tuple[str, ...], dict[str, str]]" = OrderedDict()
        self.dropped = 0
        self._load()
        self._fh = open(self.path, "a", newline="", encoding="utf-8")

    # keys -------------------------------------------------------------------------------------
    def key(self, row: dict) -> tuple[str, ...]:
        """The key of a row (Python values or CSV strings)."""
        return tuple(_fmt(row.get(c)) for c in self.key_columns)

    def __contains__(self, key: tuple[str, ...]) -> bool:
        return key in self.rows

    def __len__(self) -> int:
        return len(self.rows)

    # io ---------------------------------------------------------------------------------------
    def _line(self, values: Sequence[str]) -> str:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(values)
        return buf.getvalue()

    def _load(self) -> None:
        if not self.path.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rewrite()
            return
        raw = self.path.read_bytes()
        cut = raw.rfind(b"\n")
        complete = raw[:cut + 1] if cut >= 0 else b""
        changed = len(complete) != len(raw)
        self.dropped += int(changed)
        records = list(csv.reader(io.StringIO(complete.decode("utf-8", errors="replace"))))
        if not records:
            self._rewrite()
            return
        header, body = records[0], records[1:]
        if header != self.columns:
            changed = True
        for rec in body:
            if len(rec) != len(header):
                self.dropped += 1
                changed = True
                continue
            row = dict(zip(header, rec))
            row = {c: row.get(c, "") for c in self.columns}
            if self.fill is not None and header != self.columns:
                self.fill(row, header)
            k = self.key(row)
            if k in self.rows:
                self.dropped += 1
                changed = True
                continue
            self.rows[k] = row
        if changed:
            self._rewrite()

    def _rewrite(self, order: Iterable[tuple[str, ...]] | None = None) -> None:
        rows = list(self.rows.values()) if order is None else [self.rows[k] for k in order]
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            fh.write(self._line(self.columns))
            for row in rows:
                fh.write(self._line([row[c] for c in self.columns]))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)

    def append(self, row: dict) -> bool:
        """Append a row (False, and nothing written, when its key is already there)."""
        values = {c: _fmt(row.get(c)) for c in self.columns}
        k = self.key(values)
        if k in self.rows:
            return False
        self._fh.write(self._line([values[c] for c in self.columns]))
        self._fh.flush()
        self.rows[k] = values
        return True

    def finalize(self, order: Sequence[tuple[str, ...]], keep: Callable[[dict], bool] | None = None) -> None:
        """Rewrite the file with the rows of ``order`` first, in that order, then the others.

        Parameters
        ----------
        order : keys in canonical order (keys not in the file are ignored).
        keep : optional filter; rows for which it is False are removed.
        """
        if keep is not None:
            for k in [k for k, r in self.rows.items() if not keep(r)]:
                del self.rows[k]
        rank = {k: i for i, k in enumerate(order)}
        keys = sorted(self.rows, key=lambda k: (0, rank[k]) if k in rank else (1, 0))
        self._fh.close()
        self._rewrite(keys)
        self.rows = OrderedDict((k, self.rows[k]) for k in keys)
        self._fh = open(self.path, "a", newline="", encoding="utf-8")

    def close(self) -> None:
        """Flush to disk and close."""
        if not self._fh.closed:
            self._fh.flush()
            with contextlib.suppress(OSError):
                os.fsync(self._fh.fileno())
            self._fh.close()


# ----------------------------------------------------------------------------------------------
# worker side
# ----------------------------------------------------------------------------------------------
_MAX_PROBLEMS = 8
_STATE: dict[str, Any] = {"problems": OrderedDict(), "build": {}, "warm": {}, "quiet": True}


def _init_worker(quiet: bool = True) -> None:
    """Process-pool initializer: the parent handles Ctrl-C; solver chatter is silenced."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STATE["quiet"] = quiet


@contextlib.contextmanager
def _quiet_fds(enabled: bool) -> Iterator[None]:
    """Send file descriptors 1 and 2 to /dev/null (native solvers such as SCIP print there)."""
    if not enabled:
        yield
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = (os.dup(1), os.dup(2))
        null = os.open(os.devnull, os.O_WRONLY)
    except (OSError, ValueError, AttributeError):
        yield
        return
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


@contextlib.contextmanager
def _captured(messages: list[str]) -> Iterator[None]:
    """Silence native output and collect Python warnings into ``messages``."""
    with warnings.catch_warnings(record=True) as caught, _quiet_fds(_STATE["quiet"]):
        warnings.simplefilter("always")
        yield
    for w in caught:
        text = f"{w.category.__name__}: {w.message}"
        if text not in messages:
            messages.append(text)


def _problem(variant: str, horizon: int) -> Any:
    key = (variant, horizon)
    cache = _STATE["problems"]
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    t0 = time.perf_counter()
    problem = make_problem(variant, horizon)
    _STATE["build"][(variant, horizon, "problem")] = time.perf_counter() - t0
    cache[key] = problem
    while len(cache) > _MAX_PROBLEMS:
        old, _ = cache.popitem(last=False)
        for k in [k for k in _STATE["build"] if k[:2] == old]:
            del _STATE["build"][k]
        for k in [k for k in _STATE["warm"] if k[1:3] == old]:
            del _STATE["warm"][k]
    return problem


def _build(problem: Any, variant: str, horizon: int, method: str, formulation: str = "") -> float:
    """Build what ``method`` needs once per worker; the seconds it took (cached thereafter).

    For 'miqp' that is the MLD model of ``formulation`` ('bigm-lp' also builds the hull model
    its LP bounds come from).
    """
    total = _STATE["build"].get((variant, horizon, "problem"), 0.0)
    if method not in METHODS:  # e.g. the linear baseline: a single QP, nothing to build
        return total
    key = (variant, horizon, method, formulation)
    if key not in _STATE["build"]:
        t0 = time.perf_counter()
        if method == "miqp" and formulation:
            from ..methods.miqp import model

            model(problem.working, formulation)  # what the method solves (HorizonProblem.unit)
            if formulation == "bigm-lp":
                _ = model(problem.working, "hull").relaxation  # the LP bounds' polytope
        elif method != "enumerate" or problem.n_sequences <= SEQUENCE_CAP:
            prepare(problem, method)
        _STATE["build"][key] = time.perf_counter() - t0
    return total + _STATE["build"][key]


def _solve_options(task: Task) -> dict:
    opts: dict[str, Any] = {}
    if task.time_limit is not None and accepts_time_limit(task.method):
        opts["time_limit"] = float(task.time_limit)
    if task.formulation:
        opts["formulation"] = task.formulation
    return opts


def _root(problem: Any, task: Task, cost: float | None, messages: list[str]) -> dict:
    """``root_value`` and ``root_gap`` of a 'miqp' row: the relaxation of its formulation (untimed)."""
    from ..methods.miqp import root_gap, root_relaxation

    with _captured(messages):
        try:
            value = root_relaxation(problem, problem.theta(np.asarray(task.x0), task.u_prev),
                                    task.formulation or default_formulation(task.solver))
        except Exception as exc:  # a diagnostic: never fail the row for it
            messages.append(f"root relaxation: {type(exc).__name__}: {exc}")
            value = float("nan")
    return {"root_value": value, "root_gap": root_gap(cost, value)}


def _row_base(task: Task) -> dict:
    return {"suite": task.suite, "method": task.method, "solver": task.solver, "formulation": task.formulation,
            "variant": task.variant,
            "horizon": task.horizon, "instance": task.instance, "seed": task.seed,
            "time_limit_s": task.time_limit, "controller": task.controller, "steps": task.steps,
            "x0": task.x0, "u_prev": task.u_prev}


def _solve_once(problem: Any, task: Task, messages: list[str]) -> tuple[dict, float]:
    """One timed solve: the row fields it determines and the perf_counter time."""
    opts = _solve_options(task)
    out: dict[str, Any] = {}
    with _captured(messages):
        t0 = time.perf_counter()
        try:
            sol = problem.solve(np.asarray(task.x0), task.u_prev, method=task.method, solver=task.solver_arg,
                                **opts)
            err = None
        except HybridMPCError as exc:
            sol, err = None, exc
        except Exception as exc:  # a bug in a method must not kill a long run: record it
            sol, err = None, exc
        wall = time.perf_counter() - t0
    if sol is not None:
        out.update(status="time_limit" if sol.status == "user_limit" else sol.status, cost=sol.cost,
                   method_time_s=sol.solve_time, n_qp=sol.n_qp, n_pruned=sol.n_pruned,
                   nodes=sol.extra.get("nodes"), u0=sol.first_input, violation=sol.violation,
                   modes="".join(str(int(m)) for m in sol.modes))
        engine = sol.extra.get("engine", "")
        if engine.startswith("python ("):  # 'bnb' fell back from its compiled search: say so
            messages.append(f"engine: {engine}")
    elif isinstance(err, InfeasibleError):
        out.update(status="infeasible")
        messages.insert(0, str(err))
    elif isinstance(err, SolverError):
        hit = task.time_limit is not None and wall >= 0.95 * task.time_limit
        out.update(status="time_limit" if hit else "solver_error")
        messages.insert(0, str(err))
    else:
        out.update(status="error")
        messages.insert(0, f"{type(err).__name__}: {err}")
    if (task.time_limit is not None and wall > task.time_limit and out["status"] not in ("infeasible",)):
        out["status"] = "time_limit"
    return out, wall


def _warm(key: tuple, fn: Callable[[], Any]) -> float:
    """Run ``fn`` once per worker and ``key``; its time (the first one's, thereafter)."""
    if key not in _STATE["warm"]:
        t0 = time.perf_counter()
        with _captured([]):
            try:
                fn()
            except Exception:  # the timed run reports the failure
                pass
        _STATE["warm"][key] = time.perf_counter() - t0
    return _STATE["warm"][key]


def _run_solve(task: Task) -> dict:
    problem = _problem(task.variant, task.horizon)
    build = _build(problem, task.variant, task.horizon, task.method, task.formulation)
    key = ("solve", task.variant, task.horizon, task.method, task.solver_arg, task.formulation, task.time_limit)
    warm = _warm(key, lambda: problem.solve(np.asarray(task.x0), task.u_prev, method=task.method,
                                            solver=task.solver_arg, **_solve_options(task)))
    messages: list[str] = []
    fields, wall = _solve_once(problem, task, messages)
    walls, method_times = [wall], [fields.get("method_time_s")]
    while len(walls) < task.repeat and sum(walls) < REPEAT_BUDGET_S and fields.get("cost") is not None:
        again, w = _solve_once(problem, task, [])
        walls.append(w)
        method_times.append(again.get("method_time_s"))
    if len(walls) > 1:
        wall = float(np.median(walls))
        if None not in method_times:
            fields["method_time_s"] = float(np.median(method_times))
    if task.method == "miqp" and fields.get("cost") is not None:
        fields.update(_root(problem, task, fields["cost"], messages))
    row = _row_base(task) | {"n_sequences": problem.n_sequences, "solve_time_s": wall, "build_time_s": build,
                             "warmup_time_s": warm} | fields
    row["message"] = "; ".join(messages)[:500]
    return row


def _controller(task: Task, problem: Any) -> Any:
    from ..control import LinearMPCController, RecedingHorizonController

    if task.controller == "linear":
        return LinearMPCController.like(problem)
    if task.controller == "svd":
        from ..svd_control import SVDController

        return SVDController(problem, solver=task.solver_arg)
    return RecedingHorizonController(problem, task.method, task.solver_arg, name=task.controller or task.method,
                                     **_solve_options(task))


def _run_closedloop(task: Task) -> dict:
    from ..simulate import SimulationError, simulate

    variant = "exact" if task.variant == "none" else task.variant
    problem = _problem(variant, task.horizon)
    build = _build(problem, variant, task.horizon, task.method, task.formulation)
    messages: list[str] = []
    t0 = time.perf_counter()
    try:
        with _captured(messages):
            ctrl = _controller(task, problem)
    except Exception as exc:
        return _row_base(task) | {"status": "error", "message": f"{type(exc).__name__}: {exc}"[:500],
                                  "build_time_s": build}, []
    build += time.perf_counter() - t0  # the controller's own set-up (e.g. the SVDs of (18))

    def once():
        ctrl(np.asarray(task.x0), task.u_prev)

    key = ("closedloop", variant, task.horizon, task.method, task.solver_arg, task.formulation, task.controller)
    warm = _warm(key, once)
    ctrl.reset()
    status = "completed"
    with _captured(messages):
        t0 = time.perf_counter()
        try:
            frame = simulate(problem.system, ctrl, np.asarray(task.x0), task.u_prev, task.steps)
        except SimulationError as exc:
            frame, status = exc.frame, "failed"
            messages.insert(0, str(exc))
        except Exception as exc:
            import pandas as pd

            frame, status = pd.DataFrame(), "error"
            messages.insert(0, f"{type(exc).__name__}: {exc}")
        wall = time.perf_counter() - t0
    n = len(frame)
    row = _row_base(task) | {"status": status, "steps_done": n, "wall_time_s": wall, "build_time_s": build,
                             "warmup_time_s": warm}
    traj = []
    if n:
        y = frame["y"].to_numpy(dtype=float)
        st = frame["solve_time"].to_numpy(dtype=float)
        ok = np.abs(y) <= SETTLE_TOL
        settle = None
        if ok[-1]:
            bad = np.flatnonzero(~ok)
            settle = int(bad[-1] + 1) if bad.size else 0
        row.update(cost=float(frame["stage_cost"].sum()) if status == "completed" else None,
                   settle_steps=settle if status == "completed" else None, y_final=float(y[-1]),
                   solve_time_s=float(np.median(st)), step_time_p95_s=float(np.percentile(st, 95)),
                   step_time_max_s=float(st.max()), total_solve_time_s=float(st.sum()))
        if "fallback" in frame:
            row["fallback_rate"] = float(frame["fallback"].astype(float).mean())
        fb = frame["fallback"].tolist() if "fallback" in frame else [None] * n
        for i in range(n):
            traj.append(_row_base(task) | {
                "k": int(frame["k"].iloc[i]), "y": float(y[i]), "u": float(frame["u"].iloc[i]),
                "v": float(frame["v"].iloc[i]), "z": float(frame["z"].iloc[i]),
                "stage_cost": float(frame["stage_cost"].iloc[i]), "solve_time_s": float(st[i]),
                "modes": frame["modes"].iloc[i], "fallback": fb[i]})
    row["message"] = "; ".join(messages)[:500]
    return row, traj


def _ref_row(task: Task, row: dict) -> dict:
    kind = "closed" if task.kind == "ref-closedloop" else "open"
    ok = row.get("status") in ("optimal", "completed")
    return {"kind": kind, "variant": task.variant, "horizon": task.horizon, "instance": task.instance,
            "seed": task.seed, "steps": task.steps, "x0": task.x0, "u_prev": task.u_prev,
            "exact_cost": row.get("cost") if ok else None,
            "reference": f"{'rhoptc:' if kind == 'closed' else ''}{task.method}/{task.solver}",
            "status": row.get("status"), "solve_time_s": row.get("solve_time_s"), "message": row.get("message")}


def run_task(task: Task) -> dict:
    """Run one task (in whatever process or Dask worker) and return its result.

    Returns
    -------
    dict
        ``{"task": task, "row": {...}}``, plus ``"trajectory": [...]`` for closed loops and
        ``"ref": {...}`` for reference tasks. Failures of the method become a row status
        ('infeasible', 'solver_error', 'time_limit', 'error', 'failed'), never an exception.
    """
    if task.kind in ("solve", "ref-solve"):
        row, traj = _run_solve(task), []
    elif task.kind in ("closedloop", "ref-closedloop"):
        row, traj = _run_closedloop(task)
    elif task.kind == "skip":
        row, traj = _row_base(task) | {"status": "skipped", "message": task.message}, []
    else:
        raise ModelError(f"task.kind: unknown {task.kind!r}")
    out = {"task": task, "row": row}
    if traj:
        out["trajectory"] = traj
    if task.kind.startswith("ref-"):
        out["ref"] = _ref_row(task, row)
    return out


# ----------------------------------------------------------------------------------------------
# backends
# ----------------------------------------------------------------------------------------------
class _Serial:
    name = "serial"

    def __init__(self, quiet: bool) -> None:
        _STATE["quiet"] = quiet

    def imap(self, tasks: Sequence[Task], on_start: Callable[[Task], None]) -> Iterator[dict]:
        for t in tasks:
            on_start(t)
            yield _call_run_task(t)

    def close(self, cancel: bool = False) -> None:
        pass


def _call_run_task(task: Task) -> dict:
    return run_task(task)  # looked up at call time (tests may patch it)


class _Processes:
    name = "processes"

    def __init__(self, jobs: int, quiet: bool) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.ex = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                      initializer=_init_worker, initargs=(quiet,))

    def imap(self, tasks: Sequence[Task], on_start: Callable[[Task], None]) -> Iterator[dict]:
        from concurrent.futures import as_completed

        futures = [self.ex.submit(run_task, t) for t in tasks]
        for f in as_completed(futures):
            yield f.result()

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for p in list(getattr(self.ex, "_processes", {}).values()):  # only our own workers
                with contextlib.suppress(Exception):
                    p.terminate()
        self.ex.shutdown(wait=not cancel, cancel_futures=True)


class _Dask:
    name = "dask"

    def __init__(self, address: Any) -> None:
        from distributed import Client

        if isinstance(address, Client):
            self.client, self.own = address, False
        else:
            self.client, self.own = Client(address, set_as_default=False), True
        self.futures: list = []

    def imap(self, tasks: Sequence[Task], on_start: Callable[[Task], None]) -> Iterator[dict]:
        from distributed import as_completed

        self.futures = [self.client.submit(run_task, t, pure=False) for t in tasks]
        for f in as_completed(self.futures, loop=self.client.loop):
            yield f.result()
        self.futures = []

    def close(self, cancel: bool = False) -> None:
        if cancel and self.futures:
            with contextlib.suppress(Exception):
                self.client.cancel(self.futures)
        if self.own:
            self.client.close()


def _backend(jobs: int, dask: Any, quiet: bool):
    if dask is not None:
        return _Dask(dask)
    if jobs is None or jobs <= 1:
        return _Serial(quiet)
    return _Processes(int(jobs), quiet)


# ----------------------------------------------------------------------------------------------
# driver
# ----------------------------------------------------------------------------------------------
@dataclass
class BenchResult:
    """What :func:`run_benchmark` did.

    Attributes
    ----------
    out : the output directory.
    files : CSV files written, by name ('openloop', 'closedloop', 'scaling', 'references', ...).
    ran, resumed, skipped, references : rows computed now, rows found done, 'skipped' rows
        written now, reference solves done now.
    wall_time : seconds.
    backend : 'serial', 'processes' or 'dask'.
    """

    out: Path
    files: dict[str, Path] = field(default_factory=dict)
    ran: int = 0
    resumed: int = 0
    skipped: int = 0
    references: int = 0
    wall_time: float = 0.0
    backend: str = "serial"


def _scaling_stop(task: Task, store: CsvStore) -> Task:
    """The task, or a 'skip' task when its method reached the time limit at a smaller horizon."""
    if task.kind == "skip":
        return task
    hit = [int(r["horizon"]) for r in store.rows.values()
           if r["method"] == task.method and r["solver"] == task.solver
           and r["formulation"] == _fmt(task.formulation) and r["variant"] == task.variant
           and r["seed"] == _fmt(task.seed) and r["time_limit_s"] == _fmt(task.time_limit)
           and r["status"] == "time_limit" and int(r["horizon"]) < task.horizon]
    if not hit:
        return task
    from dataclasses import replace

    tl = f"{task.time_limit:g} s " if task.time_limit is not None else ""
    form = f":{task.formulation}" if task.formulation else ""
    return replace(task, kind="skip", message=f"skipped: {task.method}/{task.solver}{form} reached the {tl}time "
                                              f"limit at N = {min(hit)} ({task.variant})")


def _ref_key(refs: CsvStore, ref: Task) -> tuple[str, ...]:
    kind = "closed" if ref.kind == "ref-closedloop" else "open"
    return refs.key({"kind": kind, "variant": ref.variant, "horizon": ref.horizon, "instance": ref.instance,
                     "seed": ref.seed, "steps": ref.steps})


def run_benchmark(out: str | os.PathLike, specs: Sequence[SuiteSpec], *, jobs: int = 1, dask: Any = None,
                  progress: bool = True, quiet: bool = True, report: bool = True, plots: bool = True,
                  argv: Sequence[str] | None = None) -> BenchResult:
    """Run suites into ``out``, resuming whatever an earlier run there finished.

    Parameters
    ----------
    out : path
        Output directory (created). Holds ``<suite>.csv``, ``references.csv``,
        ``closedloop_trajectories.csv`` and, with ``report``, ``summary.csv``, ``ratios.csv``,
        ``machine.json`` and PNG plots.
    specs : sequence of SuiteSpec
        See :func:`hybridmpc.bench.suites.default_spec`.
    jobs : int
        Worker processes (1: in this process).
    dask : str or distributed.Client, optional
        Address of a Dask scheduler (or a client) to run the tasks on instead.
    progress : bool
        Show a tqdm progress bar on stderr with the current configuration.
    quiet : bool
        Silence native solver output during solves.
    report, plots : bool
        Write the summary tables and machine.json / the PNG plots at the end.
    argv : sequence of str, optional
        The command line, recorded in machine.json.

    Returns
    -------
    BenchResult

    Raises
    ------
    KeyboardInterrupt
        After flushing every finished row: rerun the same call to finish the rest.
    """
    from tqdm.auto import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    result = BenchResult(out=out)
    plans = [(spec, plan_suite(spec)) for spec in specs]
    total = sum(len(w) for _, waves in plans for w in waves)
    backend = _backend(jobs, dask, quiet)
    result.backend = backend.name
    refs = CsvStore(out / "references.csv", REF_COLUMNS, KEY_COLUMNS["references"])
    result.files["references"] = refs.path
    stores: list[CsvStore] = [refs]
    bar = tqdm(total=total, disable=not progress, unit="row", dynamic_ncols=True, file=sys.stderr)
    interrupted = False

    def on_start(task: Task) -> None:
        bar.set_description_str(("ref " if task.kind.startswith("ref-") else "") + task.config, refresh=True)

    try:
        for spec, waves in plans:
            store = CsvStore(out / f"{spec.name}.csv", _COLUMNS[spec.name], KEY_COLUMNS[spec.name],
                             fill=_legacy_formulation)
            stores.append(store)
            result.files[spec.name] = store.path
            traj = None
            if spec.name == "closedloop":
                traj = CsvStore(out / "closedloop_trajectories.csv", TRAJ_COLUMNS, KEY_COLUMNS["trajectories"],
                                fill=_legacy_formulation)
                stores.append(traj)
                result.files["trajectories"] = traj.path
            order = [store.key(_row_base(t)) for w in waves for t in w]
            for wave in waves:
                pending, done = [], []
                for t in wave:
                    row = store.rows.get(store.key(_row_base(t)))
                    if row is not None:
                        result.resumed += 1
                        bar.update(1)
                        if row["status"] != "skipped":
                            done.append(t)
                    else:
                        pending.append(_scaling_stop(t, store) if spec.name == "scaling" else t)
                for t in [t for t in pending if t.kind == "skip"]:
                    store.append(run_task(t)["row"])
                    result.skipped += 1
                    bar.update(1)
                work = [t for t in pending if t.kind != "skip"]
                needed: dict[tuple[str, ...], Task] = {}
                for t in work + done:  # (references of done rows: only missing if the file was damaged)
                    ref = reference_task(t)
                    k = _ref_key(refs, ref)
                    if k not in refs and k not in needed:
                        needed[k] = ref
                if needed:
                    bar.total += len(needed)
                    bar.refresh()
                    for res in backend.imap(list(needed.values()), on_start):
                        refs.append(res["ref"])
                        result.references += 1
                        bar.update(1)
                for res in backend.imap(work, on_start):
                    task, row = res["task"], res["row"]
                    ref = refs.rows.get(_ref_key(refs, reference_task(task)), {})
                    row["exact_cost"] = _to_float(ref.get("exact_cost", ""))
                    row["reference"] = ref.get("reference", "")
                    row["gap"] = gap(row.get("cost"), row["exact_cost"])
                    if traj is not None:
                        for r in res.get("trajectory", []):
                            traj.append(r)
                    store.append(row)
                    result.ran += 1
                    if backend.name != "serial":
                        bar.set_description_str(task.config, refresh=False)
                    bar.update(1)
            store.finalize(order)
            if traj is not None:
                done = set(store.rows)
                rank = {k: i for i, k in enumerate(order)}
                traj.finalize(sorted(traj.rows, key=lambda k: (rank.get(k[:-1], len(rank)), int(k[-1]))),
                              keep=lambda r: store.key(r) in done)
        refs.finalize(sorted(refs.rows, key=lambda k: (k[0], int(k[2]), k[1], int(k[4]), int(k[3]), int(k[5]))))
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        bar.close()
        backend.close(cancel=interrupted)
        for s in stores:
            s.close()
        result.wall_time = time.perf_counter() - t_start
    if report:
        from .report import write_report

        result.files.update(write_report(out, plots=plots, run_info={
            "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": list(argv or []),
            "backend": result.backend, "jobs": jobs, "wall_time_s": result.wall_time, "rows_ran": result.ran,
            "rows_resumed": result.resumed, "rows_skipped": result.skipped,
            "references_computed": result.references,
            "suites": [s.name for s in specs]}))
    return result
