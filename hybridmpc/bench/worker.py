"""Bench layer: what runs one task in a worker process (or a Dask worker, or in-process).

:func:`run_task` turns a :class:`~hybridmpc.bench.suites.Task` into its CSV row: it builds the
problem and what the method prepares (cached per worker), warms it up, times the solve (or the
closed loop), and records every failure of a method as a row status of :mod:`hybridmpc.status`,
never as an exception.

Timing
------
In each worker process every configuration (problem, method, solver, formulation, variant, horizon) is
built once (``build_time_s``: the problem and what :meth:`hybridmpc.methods.Method.prepare`
builds for it -- all condensed QPs for 'enumerate' up to its QP cap, the MLD model of the row's
formulation for 'miqp', the tree for 'bnb', the SVDs for 'svd') and solved once untimed
(``warmup_time_s``: lazily built caches, CVXPY's first compilation). ``solve_time_s`` is
``time.perf_counter`` around :meth:`HorizonProblem.solve` alone; ``method_time_s`` is the method's
own timer (:attr:`Solution.solve_time`). For 'miqp' rows the root relaxation of the row's
formulation (``root_value``, ``root_gap``: :func:`hybridmpc.methods.miqp.root_relaxation`) is
solved after the timed solve, untimed.

A closed loop's ``fallback_rate`` is 0 for a controller that has no fallback (``BnBController``,
the linear baseline: a failed solve ends the loop), and its steps report the search nodes of
their solutions (``nodes_median``, ...: 'bnb' and 'miqp') whether or not the controller does.

Closed loops start from the instance's ``u_{-1}`` (zero where the problem has no rate limit);
they settle (``settle_steps``) on the backlash plant's output ``y``, on ``max_i |x_i|`` for the
other problems, whose trajectory rows carry the state ``x`` and the inputs ``u`` but no ``y``,
``v``, ``z``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
import warnings
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from ..errors import HybridMPCError, InfeasibleError, ModelError, SolverError
from ..methods import REGISTRY
from ..status import COMPLETED, ERROR, FAILED, INFEASIBLE, NAMES, OPTIMAL, SKIPPED, SOLVER_ERROR, USER_LIMIT
from .suites import REPEAT_BUDGET_S, SETTLE_TOL, Task, make_problem

__all__ = ["run_task", "row_base", "init_worker", "set_quiet", "warm_loop"]

_MAX_PROBLEMS = 8
_STATE: dict[str, Any] = {"problems": OrderedDict(), "build": {}, "warm": {}, "prepare_failed": {}, "quiet": True}


def init_worker(quiet: bool = True) -> None:
    """Process-pool initializer: the parent handles Ctrl-C; solver chatter is silenced."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    set_quiet(quiet)


def set_quiet(quiet: bool) -> None:
    """Whether solves in this process silence native solver output (file descriptors 1 and 2)."""
    _STATE["quiet"] = bool(quiet)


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


def _problem(problem: str, variant: str, horizon: int) -> Any:
    key = (problem, variant, horizon)
    cache = _STATE["problems"]
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    t0 = time.perf_counter()
    built = make_problem(variant, horizon, problem)
    _STATE["build"][key + ("problem",)] = time.perf_counter() - t0
    cache[key] = built
    while len(cache) > _MAX_PROBLEMS:
        old, _ = cache.popitem(last=False)
        for k in [k for k in _STATE["build"] if k[:3] == old]:
            del _STATE["build"][k]
            _STATE["prepare_failed"].pop(k, None)
        for k in [k for k in _STATE["warm"] if k[1:4] == old]:
            del _STATE["warm"][k]
    return built


def _build(problem: Any, task: Task, messages: list[str], variant: str | None = None) -> float:
    """Build what the task's method needs once per worker; the seconds it took (cached thereafter).

    That is what :meth:`hybridmpc.methods.Method.prepare` builds, with the row's ``formulation``
    for a method that takes one ('miqp': the MLD model of that formulation; 'bigm-lp' also the
    hull model its LP bounds come from). ``variant``: the problem's (default the task's). A
    failure is not the row's: it goes to ``messages`` (every row of the configuration in this
    worker says so) and the solve builds what it needs itself, or fails with its own status.
    """
    where = (task.problem, variant or task.variant, task.horizon)
    total = _STATE["build"].get(where + ("problem",), 0.0)
    record = REGISTRY.get(task.method)
    if record is None:  # e.g. the linear baseline: a single QP, nothing to build
        return total
    key = where + (task.method, task.formulation)
    if key not in _STATE["build"]:
        t0 = time.perf_counter()
        takes = task.formulation and record.variant_option
        try:
            with _captured([]):
                record.prepare(problem, **({record.variant_option: task.formulation} if takes else {}))
        except Exception as exc:  # e.g. a numerical failure on a state-independent QP
            _STATE["prepare_failed"][key] = f"prepare: {type(exc).__name__}: {exc}"
        _STATE["build"][key] = time.perf_counter() - t0
    if key in _STATE["prepare_failed"]:
        messages.append(_STATE["prepare_failed"][key])
    return total + _STATE["build"][key]


def _solve_options(task: Task) -> dict:
    """The options of the task's solve: its time limit and formulation, where the method takes them."""
    record = REGISTRY.get(task.method)
    opts: dict[str, Any] = {}
    if record is None:
        return opts
    if task.time_limit is not None and record.time_limit:
        opts["time_limit"] = float(task.time_limit)
    if task.formulation and record.variant_option:
        opts[record.variant_option] = task.formulation
    return opts


def _root(problem: Any, task: Task, cost: float | None, messages: list[str]) -> dict:
    """``root_value`` and ``root_gap`` of a 'miqp' row: the relaxation of its formulation (untimed)."""
    from ..methods.miqp import default_formulation, root_gap, root_relaxation

    with _captured(messages):
        try:
            value = root_relaxation(problem, problem.theta(np.asarray(task.x0), task.u_prev),
                                    task.formulation or default_formulation(task.solver))
        except Exception as exc:  # a diagnostic: never fail the row for it
            messages.append(f"root relaxation: {type(exc).__name__}: {exc}")
            value = float("nan")
    return {"root_value": value, "root_gap": root_gap(cost, value)}


def row_base(task: Task) -> dict:
    """The configuration fields of a task's row (its key columns, ``x0`` and ``u_prev``)."""
    return {"suite": task.suite, "problem": task.problem, "method": task.method, "solver": task.solver,
            "formulation": task.formulation, "variant": task.variant,
            "horizon": task.horizon, "instance": task.instance, "seed": task.seed,
            "time_limit_s": task.time_limit, "controller": task.controller, "steps": task.steps,
            "x0": task.x0, "u_prev": task.u}


def _persistent(problem: Any, task: Task) -> Callable[..., Any] | None:
    """The peers suite's 'bnb' as a user after speed runs it: its persistent solver
    (:class:`hybridmpc.methods.bnb.BnBSolver`, built once per problem like the native peers' models);
    None for every other task (they go through ``problem.solve``)."""
    opts = _solve_options(task)
    if task.suite != "peers" or task.method != "bnb" or set(opts) - {"time_limit"}:
        return None
    key = ("bench:bnb-solver", opts.get("time_limit"))
    solver = problem.cache.get(key)
    if solver is None:
        from ..methods.bnb import BnBSolver

        solver = problem.cache[key] = BnBSolver(problem, **opts)
    return solver


def _solve_once(problem: Any, task: Task, messages: list[str]) -> tuple[dict, float]:
    """One timed solve: the row fields it determines and the perf_counter time."""
    opts = _solve_options(task)
    out: dict[str, Any] = {}
    persistent = _persistent(problem, task)
    with _captured(messages):
        t0 = time.perf_counter()
        try:
            if persistent is not None:
                sol = persistent(np.asarray(task.x0), task.u_prev)
            else:
                sol = problem.solve(np.asarray(task.x0), task.u_prev, method=task.method, solver=task.solver_arg,
                                    **opts)
            err = None
        except HybridMPCError as exc:
            sol, err = None, exc
        except Exception as exc:  # a bug in a method must not kill a long run: record it
            sol, err = None, exc
        wall = time.perf_counter() - t0
    if sol is not None:
        out.update(status=sol.status, cost=sol.cost, method_time_s=sol.solve_time, n_qp=sol.n_qp,
                   n_pruned=sol.n_pruned,
                   nodes=sol.extra.get("nodes"), u0=sol.first_input, violation=sol.violation,
                   modes="".join(str(int(m)) for m in sol.modes))
    elif isinstance(err, InfeasibleError):
        out.update(status=NAMES[INFEASIBLE])
        messages.insert(0, str(err))
    elif isinstance(err, SolverError):
        hit = task.time_limit is not None and wall >= 0.95 * task.time_limit
        out.update(status=NAMES[USER_LIMIT] if hit else NAMES[SOLVER_ERROR])
        messages.insert(0, str(err))
    else:
        out.update(status=NAMES[ERROR])
        messages.insert(0, f"{type(err).__name__}: {err}")
    if task.time_limit is not None and wall > task.time_limit and out["status"] != NAMES[INFEASIBLE]:
        out["status"] = NAMES[USER_LIMIT]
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


def repeat_budget(task: Task) -> float:
    """Seconds after which the repeats of a timed solve stop (:data:`REPEAT_BUDGET_S`; the peers
    suite's :data:`~hybridmpc.bench.peers.BUDGET_S`)."""
    if task.suite == "peers":
        from .peers import BUDGET_S

        return BUDGET_S
    return REPEAT_BUDGET_S


def timing_fields(walls: list[float]) -> dict:
    """``solve_time_s`` (the median), ``solve_time_p95_s``, ``solve_time_max_s`` and ``n_timed`` of
    the wall times of a row's timed solves."""
    w = np.asarray(walls, dtype=float)
    return {"solve_time_s": float(np.median(w)), "solve_time_p95_s": float(np.percentile(w, 95)),
            "solve_time_max_s": float(w.max()), "n_timed": int(w.size)}


def _run_solve(task: Task) -> dict:
    problem = _problem(task.problem, task.variant, task.horizon)
    notes: list[str] = []
    build = _build(problem, task, notes)
    key = ("solve", task.problem, task.variant, task.horizon, task.method, task.solver_arg, task.formulation,
           task.time_limit)
    warm = _warm(key, lambda: _solve_once(problem, task, []))
    messages: list[str] = []
    fields, wall = _solve_once(problem, task, messages)
    messages += notes
    walls, method_times = [wall], [fields.get("method_time_s")]
    budget = repeat_budget(task)
    while len(walls) < task.repeat and sum(walls) < budget and fields.get("cost") is not None:
        again, w = _solve_once(problem, task, [])
        walls.append(w)
        method_times.append(again.get("method_time_s"))
    if len(walls) > 1 and None not in method_times:
        fields["method_time_s"] = float(np.median(method_times))
    if task.method == "miqp" and fields.get("cost") is not None and task.suite != "peers":
        fields.update(_root(problem, task, fields["cost"], messages))
    row = row_base(task) | {"n_sequences": problem.n_sequences, "build_time_s": build,
                            "warmup_time_s": warm} | timing_fields(walls) | fields
    row["message"] = "; ".join(messages)[:500]
    return row


def _run_peer(task: Task) -> dict:
    """The row of a native peer of the peers suite (:func:`hybridmpc.bench.peers.solve_peer`)."""
    from .peers import solve_peer

    problem = _problem(task.problem, task.variant, task.horizon)
    with _captured([]):
        fields = solve_peer(task, problem)
    walls = fields.pop("walls", None)
    return row_base(task) | {"n_sequences": problem.n_sequences} | (timing_fields(walls) if walls else {}) | fields


def _controller(task: Task, problem: Any) -> Any:
    from ..control import BnBController, LinearMPCController, RecedingHorizonController

    if task.controller == "linear":
        return LinearMPCController.like(problem)
    options = _solve_options(task)
    if task.method == "bnb" and not set(options) - {"time_limit"}:
        # what a control loop runs with 'bnb': the shifted plan as incumbent, the compiled step
        return BnBController(problem, name=task.controller or task.method, **options)
    if task.controller == "svd":
        from ..svd_control import SVDController

        return SVDController(problem, solver=task.solver_arg,
                             **({"interior": task.formulation} if task.formulation else {}))
    return _NodesOfSteps(RecedingHorizonController(problem, task.method, task.solver_arg,
                                                   name=task.controller or task.method, **options))


class _NodesOfSteps:
    """A controller whose steps also report their solution's search nodes (``info['nodes']``:
    ``Solution.extra['nodes']``, e.g. the MIQP solver's count) where the controller itself does not;
    every other attribute is the controller's. The step's time is the controller's own
    (``ControlStep.solve_time``), so this adds nothing to it."""

    def __init__(self, controller: Any) -> None:
        self._controller = controller

    def __getattr__(self, name: str) -> Any:
        if name == "_controller":  # (not set yet: a copy being built)
            raise AttributeError(name)
        return getattr(self._controller, name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        step = self._controller(*args, **kwargs)
        sol = step.solution
        if sol is not None and "nodes" not in step.info and sol.extra.get("nodes") is not None:
            step.info["nodes"] = sol.extra["nodes"]
        return step


def _settle_signal(frame: Any, system: Any) -> np.ndarray:
    """What must settle in a closed loop: the backlash plant's output ``y``, else ``max_i |x_i|``."""
    if "y" in frame:
        return frame["y"].to_numpy(dtype=float)
    return np.abs(frame[list(system.state_names)].to_numpy(dtype=float)).max(axis=1)


def _trajectory(task: Task, frame: Any, system: Any, signal: np.ndarray) -> list[dict]:
    """One row per step: the backlash's ``y, u, v, z`` (other problems: ``u``, one entry per
    input), the state ``x`` and the stage cost, step time, plan and fallback flag."""
    n = len(frame)
    backlash = "y" in frame
    inputs = frame[["u"] if "u" in frame else [f"u{j + 1}" for j in range(system.nu)]].to_numpy(dtype=float)
    states = (frame[["z"] + [f"xi{i + 1}" for i in range(system.nx - 1)]] if backlash
              else frame[list(system.state_names)]).to_numpy(dtype=float)
    st = frame["solve_time"].to_numpy(dtype=float)
    fb = frame["fallback"].tolist() if "fallback" in frame else [None] * n
    mt = frame["method_time"].tolist() if "method_time" in frame else [None] * n
    nodes = frame["nodes"].tolist() if "nodes" in frame else [None] * n
    out = []
    for i in range(n):
        row = row_base(task) | {
            "k": int(frame["k"].iloc[i]), "u": float(inputs[i, 0]) if inputs.shape[1] == 1 else tuple(inputs[i]),
            "x": tuple(states[i]), "stage_cost": float(frame["stage_cost"].iloc[i]), "solve_time_s": float(st[i]),
            "method_time_s": mt[i], "nodes": nodes[i], "modes": frame["modes"].iloc[i], "fallback": fb[i]}
        if backlash:
            row |= {"y": float(signal[i]), "v": float(frame["v"].iloc[i]), "z": float(frame["z"].iloc[i])}
        out.append(row)
    return out


def _numeric(column: Any) -> np.ndarray:
    """A frame column as floats (missing entries NaN)."""
    import pandas as pd

    return pd.to_numeric(column, errors="coerce").to_numpy(dtype=float)


def warm_loop(ctrl: Any, problem: Any) -> None:
    """One untimed call of a loop's controller at the nominal state, then ``ctrl.reset()``.

    Every closed loop builds its controller afresh (new arrays) after the harness's own work (the
    previous loop's tables, other controllers), so its first timed step would pay for cold memory
    -- not what a controller running at its sampling rate sees. The call is made at the origin
    (``x = 0``, ``u_{-1} = 0``), not at the loop's first state, so the first timed step still
    searches from scratch on a path the call did not take; ``reset`` forgets the call's plan. A
    failing call (a state outside the problem's reach) is ignored: the loop reports its own.
    """
    u0 = 0.0 if problem.nu == 1 else np.zeros(problem.nu)
    with _captured([]):
        try:
            ctrl(np.zeros(problem.nx), u0)
        except Exception:
            pass
    ctrl.reset()


def _run_closedloop(task: Task) -> dict:
    from ..simulate import SimulationError, simulate

    variant = "exact" if task.variant == "none" else task.variant
    problem = _problem(task.problem, variant, task.horizon)
    messages: list[str] = []
    build = _build(problem, task, messages, variant)
    t0 = time.perf_counter()
    try:
        with _captured(messages):
            ctrl = _controller(task, problem)
    except Exception as exc:
        return row_base(task) | {"status": NAMES[ERROR], "message": f"{type(exc).__name__}: {exc}"[:500],
                                 "build_time_s": build}, []
    build += time.perf_counter() - t0  # the controller's own set-up (e.g. the SVDs of (18))
    # simulate needs u_{-1} even where no rate limit makes it matter
    u_prev = task.u_prev if task.u else (0.0 if problem.nu == 1 else np.zeros(problem.nu))

    def once():
        ctrl(np.asarray(task.x0), u_prev)

    key = ("closedloop", task.problem, variant, task.horizon, task.method, task.solver_arg, task.formulation,
           task.controller)
    warm = _warm(key, once)
    warm_loop(ctrl, problem)
    status = NAMES[COMPLETED]
    with _captured(messages):
        t0 = time.perf_counter()
        try:
            frame = simulate(problem.system, ctrl, np.asarray(task.x0), u_prev, task.steps)
        except SimulationError as exc:
            frame, status = exc.frame, NAMES[FAILED]
            messages.insert(0, str(exc))
        except Exception as exc:
            import pandas as pd

            frame, status = pd.DataFrame(), NAMES[ERROR]
            messages.insert(0, f"{type(exc).__name__}: {exc}")
        wall = time.perf_counter() - t0
    n = len(frame)
    row = row_base(task) | {"status": status, "steps_done": n, "wall_time_s": wall, "build_time_s": build,
                            "warmup_time_s": warm}
    traj = []
    if n:
        y = _settle_signal(frame, problem.system)
        st = frame["solve_time"].to_numpy(dtype=float)
        ok = np.abs(y) <= SETTLE_TOL
        settle = None
        if ok[-1]:
            bad = np.flatnonzero(~ok)
            settle = int(bad[-1] + 1) if bad.size else 0
        row.update(cost=float(frame["stage_cost"].sum()) if status == NAMES[COMPLETED] else None,
                   settle_steps=settle if status == NAMES[COMPLETED] else None, y_final=float(y[-1]),
                   solve_time_s=float(np.median(st)), step_time_p95_s=float(np.percentile(st, 95)),
                   step_time_p99_s=float(np.percentile(st, 99)), step_time_max_s=float(st.max()),
                   total_solve_time_s=float(st.sum()))
        # the method's share of the step (the controller's info['method_time']) and the nodes per step
        for col, unit in (("method_time", "_s"), ("nodes", "")):
            v = _numeric(frame[col]) if col in frame else np.zeros(0)
            v = v[np.isfinite(v)]
            if v.size:
                row.update({f"{col}_median{unit}": float(np.median(v)), f"{col}_p99{unit}": float(np.percentile(v, 99)),
                            f"{col}_max{unit}": float(v.max())})
        if "fallback" not in frame:  # a controller without a fallback (BnBController, linear) never takes one
            frame = frame.assign(fallback=False)
        row["fallback_rate"] = float(frame["fallback"].astype(float).mean())
        traj = _trajectory(task, frame, problem.system, y)
    row["message"] = "; ".join(messages)[:500]
    return row, traj


def _ref_row(task: Task, row: dict) -> dict:
    kind = "closed" if task.kind == "ref-closedloop" else "open"
    ok = row.get("status") in (NAMES[OPTIMAL], NAMES[COMPLETED])
    return {"kind": kind, "problem": task.problem, "variant": task.variant, "horizon": task.horizon,
            "instance": task.instance, "seed": task.seed, "steps": task.steps, "x0": task.x0, "u_prev": task.u,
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
        ('infeasible', 'solver_error', 'user_limit', 'error', 'failed'), never an exception.
    """
    if task.kind in ("solve", "ref-solve"):
        row, traj = _run_solve(task), []
    elif task.kind in ("closedloop", "ref-closedloop"):
        row, traj = _run_closedloop(task)
    elif task.kind == "peer":
        row, traj = _run_peer(task), []
    elif task.kind == "skip":
        row, traj = row_base(task) | {"status": NAMES[SKIPPED], "message": task.message}, []
    else:
        raise ModelError(f"task.kind: unknown {task.kind!r}")
    out = {"task": task, "row": row}
    if traj:
        out["trajectory"] = traj
    if task.kind.startswith("ref-"):
        out["ref"] = _ref_row(task, row)
    return out


