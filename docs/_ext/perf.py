"""Tables and plots of the Performance page, computed from the committed CSVs under ``benchmarks/``.

Every function reads the files of one benchmark directory and returns a :class:`pandas.DataFrame`
(times formatted with their unit) or draws a matplotlib figure; ``docs/performance.md`` calls them
in code cells that the documentation build executes, so the page shows what the files hold.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"

LABELS = {
    ("bnb", "hybridmpc-activeset"): "bnb",
    ("enumerate", "daqp"): "enumerate (DAQP)",
    ("enumerate", "clarabel"): "enumerate (Clarabel)",
    ("miqp", "SCIP"): "miqp, CVXPY + SCIP",
    ("miqp", "GUROBI"): "miqp, CVXPY + Gurobi",
    ("svd", "hybridmpc-activeset"): "svd",
    ("gurobipy", "GUROBI"): "persistent gurobipy",
    ("daqp-bnb", "daqp"): "DAQP's branch and bound",
    ("linear", "clarabel"): "linear MPC (no compensation)",
}


def summary(name: str) -> pd.DataFrame:
    """``benchmarks/<name>/summary.csv``."""
    return pd.read_csv(BENCH / name / "summary.csv", comment="#")


def _label(row) -> str:
    label = LABELS.get((row["method"], row["solver"]), f"{row['method']} ({row['solver']})")
    formulation = row.get("formulation")
    return label if not isinstance(formulation, str) or formulation in ("", "bigm") else f"{label}, {formulation}"


def duration(seconds: float) -> str:
    """A duration with 3 significant digits in s, ms or µs; '' for a missing value."""
    if pd.isna(seconds):
        return ""
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6)):
        if abs(seconds) >= scale or unit == "µs":
            return f"{seconds / scale:.3g} {unit}"
    return ""


def median_times(name: str, suite: str, *, variant: str = "exact", problem: str = "seron2005",
                 horizons: list[int] | None = None, column: str = "solve_time_median_s") -> pd.DataFrame:
    """Median solve time per method (rows) and horizon (columns) of one suite of a run; rows whose
    instances did not all give an answer say how many did (``n_ok of n``)."""
    s = summary(name)
    s = s[(s["suite"] == suite) & (s["variant"] == variant) & (s["problem"] == problem)]
    if horizons is not None:
        s = s[s["horizon"].isin(horizons)]
    s = s.assign(method_=s.apply(_label, axis=1))

    def cell(row) -> str:
        text = duration(row[column])
        if row.get("n_skipped", 0) == row["n"]:
            return "skipped (above the sequence cap)" if suite != "scaling" else "skipped"
        if row["n_ok"] < row["n"]:
            text = f"{text} ({row['n_ok']} of {row['n']} answered)" if text else f"none of {row['n']} answered"
        return text

    return _by_horizon(s.assign(cell=s.apply(cell, axis=1)))


def _by_horizon(s: pd.DataFrame) -> pd.DataFrame:
    """The ``cell`` column as a table: a row per method, a column per horizon ("N = ...")."""
    table = s.pivot_table(index="method_", columns="horizon", values="cell", aggfunc="first", sort=False)
    table.columns = [f"N = {h}" for h in table.columns]
    table.index.name = None
    return table.fillna("–")


def ratios(name: str, suite: str, *, variant: str = "exact", problem: str = "seron2005",
           horizons: list[int] | None = None) -> pd.DataFrame:
    """``ratios.csv``: each configuration's median time over the baseline's (bnb), per horizon."""
    r = pd.read_csv(BENCH / name / "ratios.csv")
    r = r[(r["suite"] == suite) & (r["variant"] == variant) & (r["problem"] == problem)]
    if horizons is not None:
        r = r[r["horizon"].isin(horizons)]
    r = r.assign(method_=r.apply(_label, axis=1), cell=r["ratio"].map(lambda v: "–" if pd.isna(v) else f"{v:.3g}×"))
    table = r.pivot_table(index="method_", columns="horizon", values="cell", aggfunc="first", sort=False)
    table.columns = [f"N = {h}" for h in table.columns]
    table.index.name = None
    return table.fillna("–")


def gaps(name: str, suite: str = "openloop") -> pd.DataFrame:
    """Largest |gap| to the exact reference and the smallest gap, per method, over the rows that answered."""
    rows = pd.read_csv(BENCH / name / f"{suite}.csv", comment="#")
    ok = rows[rows["status"].isin(["optimal", "feasible"]) & rows["gap"].notna()]
    ok = ok.assign(method_=ok.apply(_label, axis=1))
    out = ok.groupby(["method_", "variant"], sort=False)["gap"].agg(
        rows="size", max_abs_gap=lambda g: g.abs().max(), min_gap="min", median_gap="median")
    out.index.names = [None, "variant"]
    return out.map(lambda v: f"{v:.2g}" if isinstance(v, float) else v)


def closed_loop(name: str = "results") -> pd.DataFrame:
    """The closed-loop suite: cost and step times per controller (medians over the loops)."""
    s = summary(name)
    c = s[s["suite"] == "closedloop"].copy()
    c = c.assign(controller_=c.apply(_label, axis=1))
    out = pd.DataFrame({
        "variant": c["variant"],
        "closed-loop cost (median)": c["cost_median"].map(lambda v: f"{v:.5g}"),
        "step time (median of loop medians)": c["solve_time_median_s"].map(duration),
        "p99 (median)": c["step_time_p99_median_s"].map(duration),
        "max": c["step_time_max_s"].map(duration),
        "method's share (median)": c["method_time_median_s"].map(duration),
        "fallback rate": c["fallback_rate_mean"].map(lambda v: "" if pd.isna(v) else f"{v:.0%}"),
    })
    out.index = c["controller_"].values
    return out


def problem_set(name: str = "problem_set", suite: str = "scaling", column: str = "solve_time_median_s") -> pd.DataFrame:
    """Median time per problem (rows) and method × horizon (columns)."""
    s = summary(name)
    s = s[(s["suite"] == suite) & (s["variant"] == "exact")]
    s = s.assign(method_=s.apply(_label, axis=1))

    def cell(row) -> str:
        text = duration(row[column])
        if row.get("n_skipped", 0) == row["n"]:
            return "skipped"
        answered = row["n_ok"] + row.get("n_infeasible", 0)
        if answered < row["n"]:
            text = f"{text} ({row['n'] - answered} of {row['n']} unanswered)" if text else "no answer"
        return text

    s = s.assign(cell=s.apply(cell, axis=1))
    table = s.pivot_table(index="problem", columns=["method_", "horizon"], values="cell", aggfunc="first", sort=False)
    table.columns = [f"{m}, N = {h}" for m, h in table.columns]
    table.index.name = None
    return table.fillna("–")


def peers(name: str = "peers", problem: str = "seron2005") -> pd.DataFrame:
    """Median (p95, max) time per call of bnb and each native peer, per horizon."""
    s = summary(name)
    s = s[s["problem"] == problem]
    s = s.assign(method_=s.apply(_label, axis=1))

    def cell(row) -> str:
        if row.get("n_skipped", 0) == row["n"]:
            return "skipped"
        if pd.isna(row["solve_time_median_s"]):
            return "no answer"
        text = (f"{duration(row['solve_time_median_s'])} ({duration(row['solve_time_p95_s'])}, "
                f"{duration(row['solve_time_max_s'])})")
        bad = row["n"] - row["n_ok"] - row.get("n_infeasible", 0)
        wrong = row.get("n_wrong", 0)
        if wrong:
            text += f"; {int(wrong)} of {row['n']} wrong"
        elif bad:
            text += f"; {int(bad)} of {row['n']} without an answer"
        return text

    return _by_horizon(s.assign(cell=s.apply(cell, axis=1)))


def peer_ratios(name: str = "peers_set") -> pd.DataFrame:
    """Per problem: bnb's median and each peer's median over it (``ratios.csv`` of the peers suite)."""
    r = pd.read_csv(BENCH / name / "ratios.csv")
    r = r.assign(method_=r.apply(_label, axis=1))
    base = r[r["method"] == "bnb"].set_index(["problem", "horizon"])["solve_time_median_s"]
    r = r.assign(cell=[duration(v) if m == "bnb" else "–" if pd.isna(x) else f"{x:.3g}×"
                       for m, v, x in zip(r["method"], r["solve_time_median_s"], r["ratio"])])
    table = r.pivot_table(index="problem", columns=["method_", "horizon"], values="cell", aggfunc="first", sort=False)
    table.columns = [f"{m}, N = {h}" for m, h in table.columns]
    table.index.name = None
    del base
    return table.fillna("–")


def table(name: str, file: str = "summary.csv", columns: list[str] | None = None) -> pd.DataFrame:
    """A committed CSV as it is (``#`` lines are its provenance comments)."""
    frame = pd.read_csv(BENCH / name / file, comment="#")
    return frame[columns] if columns else frame


def comments(name: str, file: str) -> list[str]:
    """The ``#`` provenance lines at the top of a committed CSV (its command, machine, date)."""
    lines = []
    for line in (BENCH / name / file).read_text().splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("# "))
    return lines


def provenance() -> pd.DataFrame:
    """One row per committed benchmark directory with a ``machine.json``: the command of its last
    completed run, its wall time and the commit it ran on."""
    rows = []
    for path in sorted(BENCH.glob("*/machine.json")):
        meta = json.loads(path.read_text())
        runs = [r for r in meta.get("runs", []) if r.get("status") == "completed"] or meta.get("runs", [])
        run = runs[-1] if runs else {}
        argv = run.get("argv") or []
        if not argv:  # a script's run: its command is the first comment of its tables
            for csv in sorted(path.parent.glob("*.csv")):
                argv = [line.split(":", 1)[1].strip() for line in comments(path.parent.name, csv.name)
                        if line.startswith("command:")][:1]
                if argv:
                    break
        solvers = meta.get("packages", {})
        rows.append({
            "directory": f"benchmarks/{path.parent.name}/",
            "command": " ".join(["hybridmpc" if a.endswith("hybridmpc") else a for a in argv]) if argv else "",
            "wall time": duration(run.get("wall_time_s", float("nan"))),
            "commit": (meta.get("git") or {}).get("commit", "")[:7],
            "cores": meta.get("cores_available", ""),
            "packages": ", ".join(f"{k} {v}" for k, v in solvers.items()
                                  if k in ("gurobipy", "daqp", "pyscipopt", "clarabel", "numba")),
        })
    return pd.DataFrame(rows).set_index("directory")


def plot_times(name: str, suite: str, *, variant: str = "exact", problem: str = "seron2005", ax=None):
    """Median solve time against N per method (log axis), with the 95th percentile as a band."""
    import matplotlib.pyplot as plt

    s = summary(name)
    s = s[(s["suite"] == suite) & (s["variant"] == variant) & (s["problem"] == problem)
          & s["solve_time_median_s"].notna()]
    s = s.assign(method_=s.apply(_label, axis=1))
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4))
    for label, g in s.groupby("method_", sort=False):
        g = g.sort_values("horizon")
        (line,) = ax.plot(g["horizon"], g["solve_time_median_s"], marker="o", label=label)
        ax.fill_between(g["horizon"], g["solve_time_median_s"], g["solve_time_p95_s"], color=line.get_color(),
                        alpha=0.15, linewidth=0)
    ax.set_yscale("log")
    ax.set_xlabel("horizon N")
    ax.set_ylabel("solve time per call [s]")
    ax.set_title(f"{problem}, {variant} problem: median (band: up to the 95th percentile)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return ax
