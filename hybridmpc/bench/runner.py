"""Bench layer: the driver -- :func:`run_benchmark` schedules the suites' tasks, resumes, and joins references.

How a run goes
--------------
For each suite, its waves (:func:`hybridmpc.bench.suites.plan_suite`) are run in order. In a
wave, tasks whose row is already in the suite's CSV are dropped (resume); scaling tasks of a
method that reached the time limit (status 'user_limit') at a smaller horizon become 'skipped'
rows; the exact references the remaining tasks need and that ``references.csv`` does not hold
yet are computed first; then the tasks run -- where they repeat their timed solve, state by
state, every method of an instance back to back (:func:`~hybridmpc.bench.suites.run_order`: a
slow window of the shared machine then falls on every method of the same states, not on one
method's rows) -- by :mod:`hybridmpc.bench.worker`, on a backend of
:mod:`hybridmpc.bench.backends`, and each finished row gets its reference's ``exact_cost`` and
:func:`gap` and is appended to the CSV (:mod:`hybridmpc.bench.store`) and flushed at once. When
a suite has finished, its CSV is rewritten (atomically) in the canonical task order, so that a
run, a resumed run, a ``--jobs`` run and a Dask run give the same file up to the timing columns
(:data:`TIMING_COLUMNS`).

The result files' schema, :class:`CsvStore` and :func:`run_task` are re-exported here.
"""

from __future__ import annotations

import contextlib
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..examples import PROBLEMS
from ..status import FEASIBLE, INFEASIBLE, NAMES, SKIPPED, USER_LIMIT
from . import worker
from .backends import backend as _make_backend
from .store import (
    CLOSED_COLUMNS,
    KEY_COLUMNS,
    OPEN_COLUMNS,
    REF_COLUMNS,
    SUITE_COLUMNS,
    TIMING_COLUMNS,
    TRAJ_COLUMNS,
    CsvStore,
    check_out,
    fmt,
    legacy_row,
    prepare_out,
    to_float,
)
from .suites import AGREE_TOL, EPS, PAPER, SuiteSpec, Task, plan_suite, reference_task, run_order
from .worker import row_base, run_task

__all__ = [
    "OPEN_COLUMNS", "CLOSED_COLUMNS", "REF_COLUMNS", "TRAJ_COLUMNS", "TIMING_COLUMNS", "KEY_COLUMNS",
    "CsvStore", "run_task", "run_benchmark", "write_report", "BenchResult", "gap", "join_reference", "AGREE_TOL",
    "VERDICTS",
]


def gap(cost: float, exact_cost: float) -> float:
    """Relative optimality gap ``(cost - exact_cost) / max(|exact_cost|, EPS)`` (NaN if unknown)."""
    if cost is None or exact_cost is None:
        return float("nan")
    c, e = float(cost), float(exact_cost)
    if not (math.isfinite(c) and math.isfinite(e)):
        return float("nan")
    return (c - e) / max(abs(e), EPS)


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
           if r["problem"] == task.problem and r["method"] == task.method and r["solver"] == task.solver
           and r["formulation"] == fmt(task.formulation) and r["variant"] == task.variant
           and r["seed"] == fmt(task.seed) and r["time_limit_s"] == fmt(task.time_limit)
           and r["status"] == NAMES[USER_LIMIT] and int(r["horizon"]) < task.horizon]
    if not hit:
        return task
    tl = f"{task.time_limit:g} s " if task.time_limit is not None else ""
    form = f":{task.formulation}" if task.formulation else ""
    where = task.variant if task.problem == PAPER else f"{task.problem}, {task.variant}"
    return replace(task, kind="skip", message=f"skipped: {task.method}/{task.solver}{form} reached the {tl}time "
                                              f"limit at N = {min(hit)} ({where})")


def _ref_key(refs: CsvStore, ref: Task) -> tuple[str, ...]:
    kind = "closed" if ref.kind == "ref-closedloop" else "open"
    return refs.key({"kind": kind, "problem": ref.problem, "variant": ref.variant, "horizon": ref.horizon,
                     "instance": ref.instance, "seed": ref.seed, "steps": ref.steps})


#: ``verdict`` of a peers row: its answer checked against the exact reference.
VERDICTS = ("agrees", "wrong", "suboptimal", "no_answer", "unchecked")


def join_reference(row: dict, ref: dict) -> None:
    """Give ``row`` its reference's ``exact_cost``, ``reference`` and :func:`gap`, in place.

    An instance may be infeasible (at the larger horizons of the problems without a terminal
    constraint): its reference then has status 'infeasible' and no cost, and the gap is NaN. A
    row that disagrees with its reference about feasibility (a cost where the reference finds
    none, or 'infeasible' where it has a cost) says so first in ``message`` ('wrong: ...').

    Rows of the peers suite also get ``verdict`` (:data:`VERDICTS`): 'agrees' (within
    :data:`AGREE_TOL`, or both infeasible), 'wrong' (a cost off the optimum, a disagreement about
    feasibility, or a 'wrong' the row brought: an answer that violates the constraints),
    'suboptimal' (a cost above the optimum from a solve that does not claim the optimum: status
    'user_limit' or 'feasible'),
    'no_answer' (a failure without a cost) or 'unchecked' (no reference).
    """
    row["exact_cost"] = to_float(ref.get("exact_cost", ""))
    row["reference"] = ref.get("reference", "")
    row["gap"] = gap(row.get("cost"), row["exact_cost"])
    status = row.get("status")
    has_cost = row.get("cost") is not None and math.isfinite(to_float(fmt(row.get("cost"))))
    note, verdict = "", "unchecked"
    if ref.get("status") == NAMES[INFEASIBLE]:
        if status == NAMES[INFEASIBLE]:
            verdict = "agrees"
        elif has_cost:
            note = f"wrong: a cost where the reference ({row['reference']}) finds the problem infeasible"
            verdict = "wrong"
        elif status != NAMES[SKIPPED]:
            verdict = "no_answer"
    elif math.isfinite(row["exact_cost"]):
        if has_cost:
            verdict = "agrees" if abs(row["gap"]) <= AGREE_TOL else \
                "suboptimal" if status in (NAMES[USER_LIMIT], NAMES[FEASIBLE]) and row["gap"] > 0 else "wrong"
        elif status == NAMES[INFEASIBLE]:
            note, verdict = f"wrong: infeasible, the reference's cost is {row['exact_cost']!r}", "wrong"
        elif status != NAMES[SKIPPED]:
            verdict = "no_answer"
    if note:
        row["message"] = "; ".join(m for m in (note, row.get("message") or "") if m)[:500]
    if row.get("suite") == "peers":
        row["verdict"] = "wrong" if row.get("verdict") == "wrong" else verdict


def run_benchmark(out: str | os.PathLike, specs: Sequence[SuiteSpec], *, jobs: int = 1, dask: Any = None,
                  progress: bool = True, quiet: bool = True, report: bool = True, plots: bool = True,
                  argv: Sequence[str] | None = None, resume: bool = False) -> BenchResult:
    """Run suites into ``out``, resuming whatever an earlier run there finished.

    Rows already in ``out`` are resumed when they were made on this machine at this commit
    (:func:`hybridmpc.bench.report.check_provenance`); rows of another machine or commit are
    joined only with ``resume``. ``machine.json`` is written when the run starts and again when
    it ends (completed, interrupted or failed), listing every run into ``out`` with its source.

    Parameters
    ----------
    out : path
        Output directory (created). Holds ``<suite>.csv``, ``references.csv``,
        ``closedloop_trajectories.csv``, ``machine.json``, ``README.md`` (the folder's files and
        the glossary of its columns: :func:`hybridmpc.bench.glossary.write_readme`, written also
        when the run is interrupted) and, with ``report``, ``summary.csv``, ``ratios.csv`` and PNG
        plots.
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
        Write the summary tables / the PNG plots at the end.
    argv : sequence of str, optional
        The command line, recorded in machine.json.
    resume : bool
        Add rows to those of another machine or commit in ``out`` (``--resume``).

    Returns
    -------
    BenchResult

    Raises
    ------
    ModelError
        Before anything is written: ``out`` is not a writable directory, holds rows of another
        machine or commit (without ``resume``), or the Dask scheduler cannot be reached.
    KeyboardInterrupt
        After flushing every finished row (no row of the interrupted task is written): rerun the
        same call to finish the rest.
    """
    from tqdm.auto import tqdm

    from .glossary import write_readme
    from .report import check_provenance, machine_info, write_machine

    out = check_out(out)
    runs = check_provenance(out, resume)
    plans = [(spec, plan_suite(spec)) for spec in specs]
    total = sum(len(w) for _, waves in plans for w in waves)
    backend = _make_backend(jobs, dask, quiet)
    try:
        prepare_out(out)
    except BaseException:
        backend.close(cancel=True)
        raise
    t_start = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    result = BenchResult(out=out)
    result.backend = backend.name
    info = machine_info()
    run = {"started": started, "finished": None, "status": "running", "argv": list(argv or []), "resume": resume,
           "host": platform.node(), "cpu": info["cpu"], "git": info["git"], "backend": result.backend,
           "jobs": jobs, "suites": [s.name for s in specs]}
    result.files["machine"] = write_machine(out, info, runs + [run])
    refs = CsvStore(out / "references.csv", REF_COLUMNS, KEY_COLUMNS["references"], fill=legacy_row)
    result.files["references"] = refs.path
    stores: list[CsvStore] = [refs]
    bar = tqdm(total=total, disable=not progress, unit="row", dynamic_ncols=True, file=sys.stderr)
    interrupted = False

    def on_start(task: Task) -> None:
        bar.set_description_str(("ref " if task.kind.startswith("ref-") else "") + task.config, refresh=True)

    try:
        for spec, waves in plans:
            store = CsvStore(out / f"{spec.name}.csv", SUITE_COLUMNS[spec.name], KEY_COLUMNS[spec.name],
                             fill=legacy_row)
            stores.append(store)
            result.files[spec.name] = store.path
            traj = None
            if spec.name == "closedloop":
                traj = CsvStore(out / "closedloop_trajectories.csv", TRAJ_COLUMNS, KEY_COLUMNS["trajectories"],
                                fill=legacy_row)
                stores.append(traj)
                result.files["trajectories"] = traj.path
            order = [store.key(row_base(t)) for w in waves for t in w]
            for wave in waves:
                pending, done = [], []
                for t in wave:
                    row = store.rows.get(store.key(row_base(t)))
                    if row is not None:
                        result.resumed += 1
                        bar.update(1)
                        if row["status"] != NAMES[SKIPPED]:
                            done.append(t)
                    else:
                        pending.append(_scaling_stop(t, store) if spec.name == "scaling" else t)
                for t in [t for t in pending if t.kind == "skip"]:
                    store.append(worker.run_task(t)["row"])  # (looked up at call time: tests patch it)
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
                for res in backend.imap(run_order(work), on_start):
                    task, row = res["task"], res["row"]
                    join_reference(row, refs.rows.get(_ref_key(refs, reference_task(task)), {}))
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
        rank = {p: i for i, p in enumerate(PROBLEMS)}
        refs.finalize(sorted(refs.rows, key=lambda k: (k[0], rank.get(k[1], len(rank)), k[1], int(k[3]), k[2],
                                                       int(k[5]), int(k[4]), int(k[6]))))
        run["status"] = "completed"
    except KeyboardInterrupt:
        interrupted = True
        run["status"] = "interrupted"
        raise
    except BaseException:
        run["status"] = "failed"
        raise
    finally:
        bar.close()
        backend.close(cancel=interrupted)
        for s in stores:
            s.close()
        result.wall_time = time.perf_counter() - t_start
        run.update(finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"), wall_time_s=result.wall_time,
                   rows_ran=result.ran, rows_resumed=result.resumed, rows_skipped=result.skipped,
                   references_computed=result.references)
        write_machine(out, info, runs + [run])
        with contextlib.suppress(OSError):  # the folder explains itself, an interrupted one too
            result.files["readme"] = write_readme(out)
    if report:

        result.files.update(write_report(out, plots=plots))
    return result


def write_report(out: str | os.PathLike, *, plots: bool = True) -> dict[str, Path]:
    """Write ``summary.csv``, ``ratios.csv`` (:mod:`hybridmpc.bench.report`), the PNG plots
    (:func:`hybridmpc.bench.plots.write_plots`) and ``README.md`` (the folder's files and the glossary
    of its columns: :func:`hybridmpc.bench.glossary.write_readme`) into ``out`` from the CSVs there
    (``machine.json`` is :func:`hybridmpc.bench.report.write_machine`'s)."""
    import pandas as pd

    from . import report
    from .glossary import write_readme

    out = Path(out)
    files: dict[str, Path] = {}
    frames = {s: report.load(out, s) for s in report.REPORTED_SUITES}
    frames = {s: f for s, f in frames.items() if f is not None and len(f)}
    if frames:
        summary = pd.concat([report.summarize(f) for f in frames.values()], ignore_index=True)
        summary.to_csv(out / "summary.csv", index=False)
        files["summary"] = out / "summary.csv"
        report.ratios(summary).to_csv(out / "ratios.csv", index=False)
        files["ratios"] = out / "ratios.csv"
    if plots:
        from .plots import write_plots

        files.update(write_plots(out, frames))
    files["readme"] = write_readme(out)
    return files
