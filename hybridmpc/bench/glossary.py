"""Bench layer: what the files of an output folder are and what every column of its tables means.

The one glossary of the harness: :data:`TABLES` (table -> column -> one line with its unit),
:data:`FILES` and :data:`PLOTS` (what each file is). It is rendered three ways:

* ``hybridmpc bench --explain`` prints all of it (:func:`text`);
* every run writes ``README.md`` into its ``--out`` (:func:`write_readme`): the folder's files
  and the columns of the tables in it, in the order of their headers;
* ``benchmarks/README.md`` holds a copy of :func:`markdown` between the markers
  :data:`BEGIN` and :data:`END` (``python -m hybridmpc.bench.glossary benchmarks/README.md``
  rewrites it; a test checks it is current).

An empty field is a value too: each column says what it means where it can be empty ("empty:
not applicable to ...", "empty: none"). A column any table writes must have an entry here
(``tests/test_bench_glossary.py`` checks the tables of a tiny run of every suite).
"""

from __future__ import annotations

import json
import os
import re
import sys
import textwrap
from collections.abc import Iterable, Sequence
from pathlib import Path

from .peers import BUDGET_S, REPEAT
from .store import CLOSED_COLUMNS, KEY_COLUMNS, OPEN_COLUMNS, PEER_COLUMNS, REF_COLUMNS, TRAJ_COLUMNS
from .suites import AGREE_TOL, EPS, REPEAT_BUDGET_S, SEQUENCE_CAP, SETTLE_TOL

__all__ = ["TABLES", "FILES", "PLOTS", "KEYS", "meaning", "describe", "missing", "text", "markdown", "readme",
           "write_readme", "BEGIN", "END", "update"]

_GAP = f"(cost - exact_cost) / max(|exact_cost|, {EPS:g})"
_CONFIG = {
    "suite": "the suite that wrote the row: `openloop`, `closedloop`, `scaling` or `peers`",
    "problem": "the problem, a name of `hybridmpc.examples.PROBLEMS` (`seron2005`: the paper's backlash example; "
               "`docs/problems.md` has the others)",
    "method": "the method solving the horizon problems, a name of `hybridmpc.METHODS` (`enumerate`: one QP per mode "
              "sequence, the paper's RHOptC; `miqp`: the MLD model by an MIQP solver; `bnb`: exact branch and bound; "
              "`svd`: the paper's suboptimal SVD construction); `linear`: the closed-loop linear-MPC baseline; "
              "peers suite also the native peers `daqp-bnb` and `gurobipy`",
    "solver": "the QP or MIQP solver the method calls (`clarabel`, `daqp`, `SCIP`, `GUROBI`, ...; "
              "`hybridmpc-activeset`: the library's own active-set QP solver)",
    "formulation": "the method's variant option: the MLD formulation of `miqp` (`bigm`, `bigm-lp`, `hull`), the "
                   "interior-point rule of `svd` (`analytic`, `tightened`, `chebyshev`), the model of a native peer; "
                   "empty: the method has none",
    "variant": "the mode sequences the horizon problem allows: `exact` every one (modes^N, the true problem), "
               "`restricted` the paper's 2^N set (no dead zone at any stage; `seron2005` only), `none` the linear "
               "baseline's closed loop (the plant without its backlash)",
    "horizon": "the horizon N [stages]",
    "instance": "index of the initial state (0, 1, ...; for `seron2005` instance 0 is the paper's state "
                "x0 = [0, 1, 1]); the first k states do not depend on `--instances`",
    "seed": "seed of `numpy.random.default_rng` that drew the initial states (`--seed`)",
    "time_limit_s": "per-solve time limit [s] (`--time-limit`: scaling and peers suites); empty: no limit",
}
_STATE = {
    "x0": "the initial state, space separated (`z0 xi0_1 xi0_2` for `seron2005`: the backlash state, then the "
          "plant's)",
    "u_prev": "the input before the first step, u_{-1}, one value per input (space separated); empty: the problem "
              "has no rate limit, so u_{-1} does not matter",
}
_TIMES = {
    "build_time_s": "one-time building [s] of this configuration in its worker: the problem and what the method "
                    "prepares (condensed QPs, the MLD/CVXPY model, the tree, the SVDs)",
    "warmup_time_s": "the untimed warm-up solve [s] of this configuration in its worker (lazy caches, CVXPY's "
                     "first compilation)",
}
_OPEN = _CONFIG | _STATE | {
    "n_sequences": "mode sequences of the variant (3^N or 2^N for `seron2005`, modes^N for the others)",
    "status": "the outcome, a name of `hybridmpc.status`: `optimal`, `feasible` (a suboptimal method's answer), "
              "`user_limit` (stopped by the time limit; its answer kept, if any), `infeasible`, `solver_error`, "
              "`error` (see `message`), `skipped` (not run: `message` says why, e.g. over the "
              f"`--sequence-cap` of {SEQUENCE_CAP} sequences, or the time limit hit at a smaller N)",
    "cost": "V_N of (13) of the returned inputs, re-simulated through the true system (the problem's quadratic "
            "cost, no unit); empty: no answer",
    "exact_cost": "the exact optimum of the same problem, variant, horizon and state (`references.csv`); empty: the "
                  "state is infeasible at this horizon",
    "gap": f"relative gap to the exact optimum, {_GAP} (0: optimal; > 0: worse); empty: no cost or no "
           "exact cost",
    "reference": "`method/solver` that computed `exact_cost` (`enumerate/daqp` up to the sequence cap, `bnb` "
                 "beyond it)",
    "solve_time_s": "wall time [s] of the solve call alone (model built, after an untimed warm-up; "
                    "`time.perf_counter`); with `--repeat`, the median of the repeats (they stop once "
                    f"{REPEAT_BUDGET_S:g} s are spent on the instance)",
    "method_time_s": "the method's own timer [s] (`Solution.solve_time`), part of `solve_time_s`",
} | _TIMES | {
    "n_qp": "QPs solved",
    "n_pruned": "mode sequences discarded without solving their QP",
    "nodes": "search nodes: `bnb`'s branch-and-bound nodes; `miqp` the MIQP solver's node count "
             "(`hybridmpc.methods.miqp.node_count`: SCIP's `getNTotalNodes()` counts the root, 1 = solved at the "
             "root, restarts included; Gurobi's `NodeCount` does not, 0); empty: no search tree (`enumerate`, "
             "`svd`) or a solver that exposes no count (CPLEX, Xpress, MOSEK)",
    "root_value": "the optimum of the continuous relaxation of the row's MIQP formulation (`delta` in [0, 1], "
                  "solved untimed by Clarabel after the timed solve); empty: not applicable (methods other than "
                  "`miqp`)",
    "root_gap": "(cost - root_value) / max(|cost|, 1e-12), how far the relaxation is from the answer (0: tight); "
                "empty: not applicable (methods other than `miqp`)",
    "u0": "the answer's first input (space separated for several inputs); empty: no answer",
    "modes": "the answer's mode sequence, one 1-based mode number per stage; empty: no answer",
    "violation": "largest constraint violation of the re-simulated answer (rate limit, bounds, terminal set, "
                 "regions; in the problem's units): 0 for a feasible answer",
    "message": "errors, the skip reason, solver warnings; `wrong: ...` first when the row disagrees with its "
               "reference about feasibility; empty: nothing to say",
}
_PEERS = {c: v for c, v in _OPEN.items() if c not in ("root_value", "root_gap")} | {
    "verdict": f"the answer checked against the exact reference: `agrees` (|gap| <= {AGREE_TOL:g}, or both "
               "infeasible), `wrong` (a cost off the optimum, a violated constraint, a disagreement about "
               "feasibility: see `message`), `suboptimal` (above the optimum from a solve that does not claim it: "
               "status `user_limit` or `feasible`), `no_answer` (failed without a cost: see `status`), "
               "`unchecked` (no reference)",
    "solve_time_s": "median wall time [s] of the row's timed calls (state in, answer out; after one untimed "
                    "warm-up call)",
    "solve_time_p95_s": "95th percentile [s] of the row's timed calls",
    "solve_time_max_s": "the longest [s] of the row's timed calls",
    "n_timed": f"calls timed: up to {REPEAT} (`--repeat`) while the row's total stays under {BUDGET_S:g} s",
    "method_time_s": "the method's own timer [s] (`Solution.solve_time`), median over the timed calls; empty: not "
                     "applicable (native peers: their time is the call's)",
    "n_qp": "QPs solved; empty: not applicable (native peers)",
    "n_pruned": "mode sequences discarded without a QP; empty: not applicable (native peers)",
    "nodes": "search nodes: `bnb`'s; DAQP's (`info['nodes']`) or Gurobi's count for the native peers; `miqp` as "
             "in `openloop.csv`; empty: no search tree (`enumerate`)",
}
_SETTLE = "the settle signal (the backlash plant's output y for `seron2005`, max_i |x_i| on the other problems)"
_CLOSED_CONFIG = {c: v for c, v in _CONFIG.items() if c != "time_limit_s"} | {
    "controller": "the closed-loop controller: `rhoptc` receding-horizon control by an exact method "
                  "(`RecedingHorizonController`; `bnb` through `BnBController`, the shifted plan as incumbent), "
                  "`svd` the paper's SVD Algorithm (`SVDController`, with its Lyapunov fallback; backlash only), "
                  "`rh` `RecedingHorizonController` running a method that is not exact (`svd` on the other "
                  "problems), `linear` the linear-MPC baseline `LinearMPCController.like(problem)`",
    "steps": "T, the steps of the closed loop (`--steps`)",
}
_CLOSED = _CLOSED_CONFIG | _STATE | {
    "status": "the outcome: `completed`, `failed` (the controller raised at some step: see `message` and "
              "`steps_done`), `error`, `skipped` (not run: `message` says why)",
    "cost": "closed-loop cost sum_{k<T} (x_k'Q x_k + u_k'R u_k) (no unit); empty: the loop did not complete",
    "exact_cost": "the closed-loop cost of the exact RHOptC (variant `exact`, `enumerate`/DAQP) over the same T "
                  "steps from the same state (`references.csv`, kind `closed`)",
    "gap": f"{_GAP}; can be negative (receding horizon control is not optimal over T steps); empty: no cost",
    "reference": "the loop that computed `exact_cost` (`rhoptc:enumerate/daqp`)",
    "settle_steps": f"the first step k with |s_j| <= {SETTLE_TOL:g} for every j from k to T - 1, s being {_SETTLE} "
                    "[steps]; empty: not settled within the T steps (or the loop did not complete)",
    "y_final": f"{_SETTLE} at the last step",
    "solve_time_s": "median over the steps of the wall time [s] of the controller call (state in, input out: "
                    "`ControlStep.solve_time`)",
    "step_time_p95_s": "95th percentile [s] of the step times",
    "step_time_p99_s": "99th percentile [s] of the step times",
    "step_time_max_s": "the longest step [s]",
    "total_solve_time_s": "sum of the step times [s]",
    "wall_time_s": "wall time [s] of the whole simulation (controller calls and plant)",
    "method_time_median_s": "the method's share of a step [s] (`info['method_time']`: `Solution.solve_time`), "
                            "median over the steps",
    "method_time_p99_s": "the method's share of a step [s], 99th percentile",
    "method_time_max_s": "the method's share of a step [s], largest",
    "nodes_median": "search nodes per step (`bnb`'s branch-and-bound nodes, `miqp` the solver's count), median over "
                    "the steps; empty: no search tree (`enumerate`, `svd`, `linear`)",
    "nodes_p99": "search nodes per step, 99th percentile; empty: no search tree",
    "nodes_max": "search nodes per step, largest; empty: no search tree",
    "build_time_s": _TIMES["build_time_s"] + ", and the controller's own set-up (e.g. the SVDs of (18))",
    "warmup_time_s": "the untimed first controller call [s] of this configuration in its worker",
    "fallback_rate": "fraction of the steps (0 to 1) whose input is not the controller's fresh answer: the SVD "
                     "Algorithm's Lyapunov fallback (its step (3)), or `RecedingHorizonController`'s next move of its "
                     "last plan after a failed solve; 0 for `BnBController` and `linear`, which never fall back (a "
                     "failed solve ends the loop: status `failed`)",
    "steps_done": "steps simulated (T unless the loop failed)",
    "message": "errors, the skip reason, solver warnings; empty: nothing to say",
}
_TRAJ = _CLOSED_CONFIG | {
    "k": "the step, 0 ... T - 1",
    "y": "the backlash plant's output at step k; empty: not applicable (problems other than `seron2005` have no "
         "output: see `x`)",
    "u": "the input applied at step k (space separated for several inputs)",
    "v": "the backlash's output at step k, the linear plant's input; empty: not applicable (not `seron2005`)",
    "z": "the backlash state at step k (= v_{k-1}); empty: not applicable (not `seron2005`)",
    "x": "the state at step k, space separated (`z xi_1 xi_2` for `seron2005`)",
    "stage_cost": "x_k'Q x_k + u_k'R u_k (no unit)",
    "solve_time_s": "wall time [s] of this step's controller call",
    "method_time_s": "the method's share [s] of this step; empty: no solve at this step (a fallback move)",
    "nodes": "search nodes of this step (`bnb`, `miqp`); empty: no search tree (`enumerate`, `svd`, `linear`)",
    "modes": "the plan's mode sequence at step k, one 1-based mode number per stage; empty: `linear` (one mode)",
    "fallback": "True: this step's input is the controller's fallback, not a fresh answer (see `fallback_rate` of "
                "`closedloop.csv`)",
}
_REFS = {
    "kind": "`open`: the optimum of a horizon problem (openloop, scaling, peers); `closed`: the closed-loop cost of "
            "the exact RHOptC (closedloop)",
    "problem": _CONFIG["problem"], "variant": _CONFIG["variant"], "horizon": _CONFIG["horizon"],
    "instance": _CONFIG["instance"], "seed": _CONFIG["seed"],
    "steps": "T for `closed`; 0 for `open`",
} | _STATE | {
    "exact_cost": "the exact cost copied into every row of the instance as `exact_cost`; empty: infeasible (kind "
                  "`open`) or the loop did not complete",
    "reference": "`method/solver` that computed it (`rhoptc:` first for a closed loop)",
    "status": "the reference solve's status (`optimal`, `infeasible`, `completed`, ...)",
    "solve_time_s": "wall time [s] of the reference solve (the loop's median step time for `closed`)",
    "message": "errors and warnings of the reference solve; empty: none",
}
_GROUP = ("suite", "problem", "method", "solver", "formulation", "variant", "horizon", "controller")
_OF_RAN = "over the rows that ran (status ok or `user_limit`; closed loops: of the loops' per-step medians)"
_CLOSED_ONLY = "; empty: not applicable (open-loop suites)"
_SUMMARY = {c: (_CLOSED_CONFIG | _CONFIG)[c] for c in _GROUP[:-1]} | {
    "controller": "as in `closedloop.csv`; empty: not applicable (open-loop suites)",
    "n": "rows in the group",
    "n_ok": "rows with a valid answer (status `optimal`, `feasible` or `completed`)",
    "n_user_limit": "rows stopped by the time limit",
    "n_skipped": "rows not run (status `skipped`)",
    "n_infeasible": "rows whose state is infeasible",
    "n_failed": "rows with any other status (`solver_error`, `error`, `failed`)",
    "n_wrong": "rows whose `verdict` is `wrong`; empty: not applicable (suites other than `peers`)",
    "solve_time_median_s": f"median `solve_time_s` [s] {_OF_RAN}; empty: no row ran",
    "solve_time_p95_s": f"95th percentile of `solve_time_s` [s] {_OF_RAN}; empty: no row ran",
    "solve_time_max_s": "the largest `solve_time_s` [s] (peers: of any timed call); empty: no row ran",
    "gap_median": "median `gap` over the ok rows; empty: no ok row with a gap",
    "gap_p95": "95th percentile of `gap` over the ok rows; empty: none",
    "gap_max": "largest `gap` over the ok rows; empty: none",
    "gap_min": "smallest `gap` over the ok rows; empty: none",
    "build_time_median_s": "median `build_time_s` [s]",
    "nodes_median": "median of `nodes` over the ok rows (closed loops: of the loops' `nodes_median`); empty: no "
                    "search tree",
    "root_gap_median": "median `root_gap` over the ok rows; empty: not applicable (methods other than `miqp`, "
                       "closed loops)",
    "cost_median": "median closed-loop `cost` over the completed loops" + _CLOSED_ONLY,
    "settle_steps_median": "median `settle_steps` over the loops that settled [steps]; empty: none settled, or "
                           "not applicable (open-loop suites)",
    "step_time_p95_median_s": "median of the loops' `step_time_p95_s` [s]" + _CLOSED_ONLY,
    "step_time_max_s": "the longest step of any loop [s]" + _CLOSED_ONLY,
    "fallback_rate_mean": "mean `fallback_rate` of the loops (0 to 1)" + _CLOSED_ONLY,
    "step_time_p99_median_s": "median of the loops' `step_time_p99_s` [s]" + _CLOSED_ONLY,
    "method_time_median_s": "median of the loops' `method_time_median_s` [s]" + _CLOSED_ONLY,
    "nodes_max": "the largest `nodes_max` of any loop; empty: no search tree, or not applicable (open-loop suites)",
}
_RATIOS = {c: _SUMMARY[c] for c in ("suite", "problem", "variant", "horizon", "method", "solver", "formulation")} | {
    "solve_time_median_s": "the configuration's median solve time [s] (`summary.csv`)",
    "baseline": "the configuration the ratio is taken against, in the same suite, problem, variant and horizon: "
                "`enumerate/clarabel`, else `bnb/hybridmpc-activeset`; peers suite: `bnb`",
    "baseline_median_s": "the baseline's median solve time [s]",
    "ratio": "solve_time_median_s / baseline_median_s: how many times slower than the baseline (< 1: faster)",
    "speedup": "1 / ratio",
}


def _ordered(entries: dict[str, str], columns: Sequence[str]) -> dict[str, str]:
    """``entries`` in the order of a file's ``columns`` (entries of no column last)."""
    return {c: entries[c] for c in columns if c in entries} | entries


#: The columns of each table (the CSV file's stem): column -> what it means, with its unit.
TABLES: dict[str, dict[str, str]] = {
    "openloop": _ordered(_OPEN, OPEN_COLUMNS), "scaling": _ordered(_OPEN, OPEN_COLUMNS),
    "peers": _ordered(_PEERS, PEER_COLUMNS), "closedloop": _ordered(_CLOSED, CLOSED_COLUMNS),
    "closedloop_trajectories": _ordered(_TRAJ, TRAJ_COLUMNS), "references": _ordered(_REFS, REF_COLUMNS),
    "summary": _SUMMARY, "ratios": _RATIOS,
}
#: Key columns of each table: a row of the row tables is done when a row with its key is in the
#: file; the groups of the summary tables.
KEYS: dict[str, tuple[str, ...]] = {
    "openloop": tuple(KEY_COLUMNS["openloop"]), "scaling": tuple(KEY_COLUMNS["scaling"]),
    "peers": tuple(KEY_COLUMNS["peers"]), "closedloop": tuple(KEY_COLUMNS["closedloop"]),
    "closedloop_trajectories": tuple(KEY_COLUMNS["trajectories"]), "references": tuple(KEY_COLUMNS["references"]),
    "summary": _GROUP, "ratios": ("suite", "problem", "variant", "horizon", "method", "solver", "formulation"),
}
#: What each file of an output folder is (the plots: :data:`PLOTS`).
FILES: dict[str, str] = {
    "README.md": "what the folder's files are and what the columns of its tables mean (written by every run; "
                 "`hybridmpc bench --explain` prints the whole glossary)",
    "machine.json": "the machine (CPU, cores, memory, OS, Python, package and solver versions, installed CVXPY "
                    "solvers), the git commit, the gap's eps, and `runs`: every run made into the folder, oldest "
                    "first (command line, `host`, `cpu`, `git` commit and `dirty`, `resume`, `status` `running`, "
                    "`completed`, `interrupted` or `failed` -- the file is written when a run starts and again when "
                    "it ends --, backend, wall time, row counts: `rows_ran` the rows it wrote); `mixed`: true when "
                    "the runs that wrote rows come from more than one machine or commit (only with `--resume`)",
    "openloop.csv": "one horizon solve per row: one method on one initial state of a problem, variant and horizon; "
                    "cost, gap to the exact optimum, solve time",
    "scaling.csv": "as `openloop.csv` under a per-solve time limit, over growing N until each method stops being "
                   "practical",
    "peers.csv": "one state solved repeatedly per row by `bnb` or a native peer (DAQP's branch and bound, gurobipy, "
                 "CVXPY + an MIQP solver): median, p95 and max time per call, the answer checked (`verdict`)",
    "closedloop.csv": "one closed loop of T steps per row: closed-loop cost, its gap to the exact RHOptC, settling, "
                      "step times, fallback rate",
    "closedloop_trajectories.csv": "one row per step of each closed loop of `closedloop.csv`",
    "references.csv": "the exact cost of each instance, computed once and copied into the rows as `exact_cost`",
    "summary.csv": "counts, medians and percentiles per suite x problem x method x solver x formulation x variant "
                   "x horizon (x controller)",
    "ratios.csv": "median solve time of each configuration against a baseline of the same run (quote these, not "
                  "absolute times, from a shared machine)",
}
#: What each plot is, by the stem of its name; another problem than `seron2005` appends `_<problem>`.
PLOTS: dict[str, str] = {
    "openloop_time": "open loop: median solve time against N, log axis, 5-95 % band, one panel per variant",
    "scaling_time": "scaling: median solve time against N, log axis, 5-95 % band, one panel per variant; hollow "
                    "marker: some instance hit the time limit",
    "peers_time": "peers: median time per call against N, log axis, 5-95 % band",
    "openloop_gap": "open loop: the gap of every ok row per method and variant (box and points, symmetric-log axis)",
    "closedloop_outputs": "closed loop from instance 0 at the smallest horizon: output y and input u of every "
                          "controller (other problems: max_i |x_i| and the first input); equal traces drawn once",
}


def meaning(table: str, column: str) -> str | None:
    """What ``column`` of ``table`` (a CSV file's stem, e.g. 'openloop') means; None without an entry."""
    return TABLES.get(table, {}).get(column)


def describe(name: str) -> str | None:
    """What the file ``name`` of an output folder is; None for a file the harness does not write."""
    if name in FILES:
        return FILES[name]
    stem, ext = os.path.splitext(name)
    if ext == ".png":
        for prefix in sorted(PLOTS, key=len, reverse=True):
            if stem == prefix:
                return f"`seron2005` -- {PLOTS[prefix]}"
            if stem.startswith(prefix + "_"):
                return f"`{stem[len(prefix) + 1:]}` -- {PLOTS[prefix]}"
    return None


def _header(path: Path) -> list[str]:
    with open(path, newline="", encoding="utf-8") as fh:
        first = fh.readline().strip()
    return [c for c in first.split(",") if c]


def _tables_of(out: Path) -> dict[str, list[str]]:
    """The tables of ``out`` (in :data:`TABLES`' order, then any other CSV) with their headers."""
    found = {p.stem: _header(p) for p in sorted(out.glob("*.csv"))}
    return {t: found[t] for t in [*[t for t in TABLES if t in found], *[t for t in found if t not in TABLES]]}


def missing(out: str | os.PathLike) -> dict[str, list[str]]:
    """The columns of the CSV files in ``out`` that have no glossary entry, by file name (empty: none)."""
    gaps = {f"{t}.csv": [c for c in cols if meaning(t, c) is None] for t, cols in _tables_of(Path(out)).items()}
    return {f: cols for f, cols in gaps.items() if cols}


def _groups(tables: dict[str, Sequence[str]]) -> list[tuple[list[str], list[str]]]:
    """Tables with the same columns and meanings, together: ``([table, ...], columns)``."""
    out: list[tuple[list[str], list[str]]] = []
    for t, cols in tables.items():
        for names, c in out:
            if list(c) == list(cols) and all(meaning(names[0], x) == meaning(t, x) for x in cols):
                names.append(t)
                break
        else:
            out.append(([t], list(cols)))
    return out


def _all_tables(tables: Iterable[str] | None) -> dict[str, list[str]]:
    return {t: list(TABLES[t]) for t in (TABLES if tables is None else tables)}


_EMPTY = ("An empty field is a value: each column says what it means where it can be empty; a row that did not run "
          "or failed (status `skipped`, `error`, `solver_error`, ...) leaves its measurements empty.")


def _cell(s: str) -> str:
    return s.replace("|", "\\|")


def markdown(tables: dict[str, Sequence[str]] | None = None, level: int = 3, files: bool = False) -> str:
    """The column glossary as Markdown tables, one per table (tables with the same columns share
    one). ``tables``: table -> its columns in file order (default: every table, canonical order);
    ``files``: first a table of every file an output folder can hold (:data:`FILES`, :data:`PLOTS`)."""
    tables = _all_tables(None) if tables is None else tables
    lines = []
    if files:
        lines += [f"{'#' * level} Files", "", "| file | what it is |", "| --- | --- |"]
        lines += [f"| `{n}` | {_cell(d)} |" for n, d in FILES.items()]
        lines += [f"| `{p}.png`, `{p}_<problem>.png` | {_cell(d)} (no suffix: `seron2005`) |" for p, d in PLOTS.items()]
        lines += ["", f"{'#' * level} Columns", ""]
        level += 1
    lines += [f"All tables are tidy CSV: one row per measurement, comma separated. {_EMPTY} **Bold**: the key "
              "columns (a row whose key is in the file is done; the groups of `summary.csv` and `ratios.csv`)."]
    for names, cols in _groups(tables):
        lines += ["", f"{'#' * level} " + ", ".join(f"`{n}.csv`" for n in names), "",
                  "| column | meaning |", "| --- | --- |"]
        for c in cols:
            name = f"**{c}**" if c in KEYS.get(names[0], ()) else f"`{c}`"
            lines.append(f"| {name} | {_cell(meaning(names[0], c) or '(no entry in the glossary)')} |")
    return "\n".join(lines) + "\n"


def _wrap(text_: str, indent: int, width: int = 100) -> str:
    return textwrap.fill(text_, width=width, initial_indent=" " * indent, subsequent_indent=" " * indent,
                         break_on_hyphens=False)[indent:]


def text(tables: Iterable[str] | None = None) -> str:
    """The glossary as plain text (``hybridmpc bench --explain``): the files and every table's
    columns, or only the columns of ``tables`` (``*``: key column)."""
    cols = _all_tables(tables)
    out = []
    if tables is None:
        w = max(len(n) for n in (*FILES, *(p + "[_problem].png" for p in PLOTS))) + 2
        out += ["hybridmpc bench: the files of an output folder (--out) and the columns of its tables. Every run",
                "writes the same, for the folder's own files and tables, into the folder as README.md.", "",
                "Files"]
        out += [f"  {n:<{w}}{_wrap(d, w + 2)}" for n, d in FILES.items()]
        out += [f"  {p + '[_problem].png':<{w}}{_wrap(d, w + 2)}" for p, d in PLOTS.items()]
        out.append("")
    out.append(textwrap.fill("Columns (* key column: a row whose key is in the file is done; summary and ratios: "
                             f"the group). {_EMPTY}", width=100, break_on_hyphens=False))
    for names, cs in _groups(cols):
        out += ["", ", ".join(f"{n}.csv" for n in names)]
        cw = max(len(c) for c in cs) + 3
        for c in cs:
            mark = "*" if c in KEYS.get(names[0], ()) else ""
            out.append(f"  {c + mark:<{cw}}{_wrap(meaning(names[0], c) or '(no entry)', cw + 2)}")
    return "\n".join(out) + "\n"


def _runs(out: Path) -> list[str]:
    try:
        runs = json.loads((out / "machine.json").read_text()).get("runs", [])
    except (OSError, ValueError):
        return []
    lines = []
    for r in runs if isinstance(runs, list) else []:
        if isinstance(r, dict):
            argv = " ".join(str(a) for a in r.get("argv") or []) or "(run_benchmark)"
            commit = ((r.get("git") or {}).get("commit") or "unknown")[:10]
            lines.append(f"* `{argv}` -- {r.get('status', '?')}, {r.get('rows_ran', 0)} rows, commit {commit}")
    return lines


def readme(out: str | os.PathLike) -> str:
    """The ``README.md`` of the output folder ``out``: its runs, its files, the columns of its tables."""
    out = Path(out)
    here = {p.name for p in out.iterdir() if p.is_file() and not p.name.endswith(".tmp")} | {"README.md"}
    names = [n for n in FILES if n in here] + sorted(here - set(FILES))
    lines = ["# Benchmark output", "",
             "Written by `hybridmpc bench` at the end of each run into this folder (the glossary is "
             "`hybridmpc/bench/glossary.py`; `hybridmpc bench --explain` prints all of it). `machine.json` has the "
             "machine; `benchmarks/README.md` explains the suites, the exact reference and the gap."]
    runs = _runs(out)
    if runs:
        lines += ["", "## Runs", "", *runs]
    lines += ["", "## Files", "", "| file | what it is |", "| --- | --- |"]
    lines += [f"| `{n}` | {_cell(describe(n) or 'not written by the harness')} |" for n in names]
    tables = _tables_of(out)
    if tables:
        lines += ["", "## Columns", "", markdown(tables).rstrip("\n")]
    return "\n".join(lines) + "\n"


def write_readme(out: str | os.PathLike) -> Path:
    """Write :func:`readme` into ``out/README.md`` (atomically); its path."""
    path = Path(out) / "README.md"
    tmp = path.with_name("README.md.tmp")
    tmp.write_text(readme(out), encoding="utf-8")
    os.replace(tmp, path)
    return path


#: The markers around the generated copy of :func:`markdown` in ``benchmarks/README.md``.
BEGIN = "<!-- glossary: generated by `python -m hybridmpc.bench.glossary benchmarks/README.md`; do not edit -->"
END = "<!-- glossary: end -->"


def update(path: str | os.PathLike, level: int = 3) -> bool:
    """Rewrite the glossary between :data:`BEGIN` and :data:`END` in the Markdown file ``path``;
    whether it changed. A :class:`ValueError` when the markers are missing."""
    p = Path(path)
    body = p.read_text(encoding="utf-8")
    pattern = re.compile(re.escape(BEGIN) + r"\n.*?" + re.escape(END), re.S)
    if not pattern.search(body):
        raise ValueError(f"{path}: no {BEGIN!r} ... {END!r} block")
    new = pattern.sub(lambda _: f"{BEGIN}\n\n{markdown(level=level, files=True)}\n{END}", body)
    if new != body:
        p.write_text(new, encoding="utf-8")
    return new != body


if __name__ == "__main__":  # pragma: no cover
    if len(sys.argv) > 1:
        for f in sys.argv[1:]:
            print(f"{f}: {'updated' if update(f) else 'current'}")
    else:
        print(text(), end="")
