"""Bench layer: the PNG plots of a benchmark directory -- solve time against N, gaps, closed loops.

Every plot reads the CSVs the runner wrote (:func:`hybridmpc.bench.report.load`), so it can be
drawn again on its own (:func:`write_plots`). The legends sit outside the axes (below them), so
that no line is hidden under one; a configuration keeps its colour in every panel of a figure.
In the closed-loop plot, traces equal to 1e-6 are drawn once (the others named in the label),
and the traces that remain are told apart by their line style and width: drawn first is widest,
each one after it narrower and on top, so that lines that coincide over some steps all stay in
sight. The plots of the paper's problem keep their names (``openloop_time.png``), those of
another problem carry its name (``openloop_time_dead_zone.png``).
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..status import NAMES, USER_LIMIT
from .report import (
    OK_STATUSES,
    RAN_STATUSES,
    _by_problem,
    _configs,
    _current_statuses,
    _problem_names,
    _with_formulation,
    load,
)
from .suites import EPS, PAPER, SETTLE_TOL

__all__ = ["plot_time", "plot_gap", "plot_closedloop", "write_plots", "LINE_STYLES"]

#: Line styles cycled through (with decreasing widths) by the closed-loop plot's traces, and by the
#: time plots' configurations beyond the ten colours.
LINE_STYLES = ("-", "--", "-.", ":")
_WIDEST, _NARROWEST = 3.2, 1.0


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _label(method: str, solver: str, formulation: str = "") -> str:
    return f"{method} ({solver}" + (f", {formulation})" if formulation else ")")


def _legend_below(fig: Any, handles: Sequence[Any], labels: Sequence[str], ncol: int, fontsize: float = 8,
                  **kwargs: Any) -> None:
    """A figure legend under the axes (constrained layout keeps it off the data)."""
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=max(1, ncol), fontsize=fontsize, frameon=False,
                   **kwargs)


def _rows(n: int, ncol: int) -> int:
    return -(-n // max(1, ncol))


def _save(plt: Any, fig: Any, path: str | os.PathLike) -> Path:
    """Lay out (unless the figure has its own layout engine), write (PNG, 120 dpi) and close ``fig``."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def _sequences(df: pd.DataFrame, variant: str) -> str:
    """'3^N' (the modes per stage ^ N) of the variant of the frame's problem."""
    from .problems import n_sequences

    problems = set(df["problem"]) if "problem" in df else {PAPER}
    if variant == "restricted":
        return "2^N"
    if len(problems) != 1 or not set(problems) <= set(_problem_names()):
        return "all"
    return f"{n_sequences(problems.pop(), 'exact', 1)}^N"


def plot_time(df: pd.DataFrame, path: str | os.PathLike, title: str = "") -> Path:
    """Median solve time vs N on a log axis, one line per method/solver, one panel per variant.

    The band spans the 5th-95th percentiles; hollow markers: some instance hit the time limit.
    One legend for every panel, below them; a configuration has the same colour (and, past ten
    configurations, line style) in each panel.
    """
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    df = _current_statuses(df)
    variants = [v for v in ("exact", "restricted") if v in set(df["variant"])]
    ran = _with_formulation(df[df["status"].isin(RAN_STATUSES)])
    ran["solve_time_s"] = pd.to_numeric(ran["solve_time_s"], errors="coerce")
    configs = list(dict.fromkeys(ran.groupby(_configs(ran), sort=False).groups)) if len(ran) else []
    style = {cfg: (f"C{i % 10}", LINE_STYLES[(i // 10) % len(LINE_STYLES)]) for i, cfg in enumerate(configs)}
    panels = max(1, len(variants))
    ncol = min(3 if panels > 1 else 2, max(1, len(configs)))  # labels of up to ~40 characters side by side
    height = 3.9 + 0.22 * _rows(len(configs) + 1, ncol)
    fig, axes = plt.subplots(1, panels, figsize=(max(6.5, 5.5 * panels), height),
                             sharey=True, squeeze=False, layout="constrained")
    handles: dict[Any, Any] = {}
    limited = False
    for ax, variant in zip(axes[0], variants):
        d = ran[ran["variant"] == variant]
        for cfg, g in d.groupby(_configs(d), sort=False):
            color, ls = style[cfg]
            st = g.groupby("horizon")["solve_time_s"]
            med, lo, hi = st.median(), st.quantile(0.05), st.quantile(0.95)
            tl = g.groupby("horizon")["status"].apply(lambda x: (x == NAMES[USER_LIMIT]).any())
            line, = ax.plot(med.index, med.values, marker="o", color=color, ls=ls, label=_label(*cfg))
            handles.setdefault(cfg, line)
            ax.fill_between(med.index, lo.values, hi.values, color=color, alpha=0.15)
            if tl.any():
                limited = True
                ax.plot(med.index[tl.values], med.values[tl.values], "o", mfc="white", color=color)
        ax.set_yscale("log")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("horizon N")
        ax.set_title(f"{variant} ({_sequences(df, variant)} sequences)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("solve time per horizon problem [s]")
    order = [c for c in configs if c in handles]
    hs, labels = [handles[c] for c in order], [_label(*c) for c in order]
    if limited:
        hs.append(Line2D([], [], marker="o", mfc="white", color="0.3", ls=""))
        labels.append("hollow: some instance hit the time limit")
    _legend_below(fig, hs, labels, ncol)
    if title:
        fig.suptitle(title)
    return _save(plt, fig, path)


def plot_gap(df: pd.DataFrame, path: str | os.PathLike, title: str = "") -> Path:
    """Distribution of the relative gap per method/solver and variant (symmetric log axis); the
    variants' legend below the axes."""
    plt = _plt()
    ok = _with_formulation(df[df["status"].isin(OK_STATUSES)])
    ok["gap"] = pd.to_numeric(ok["gap"], errors="coerce")
    ok = ok.dropna(subset=["gap"])
    cols = _configs(ok)
    configs = list(dict.fromkeys(zip(*(ok[c] for c in cols))))
    variants = [v for v in ("exact", "restricted") if v in set(ok["variant"])]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(configs) + 2), 4.6), layout="constrained")
    width = 0.8 / max(1, len(variants))
    rng = np.random.default_rng(0)
    for j, variant in enumerate(variants):
        for i, cfg in enumerate(configs):
            sel = ok["variant"] == variant
            for c, v in zip(cols, cfg):
                sel &= ok[c] == v
            g = ok[sel]["gap"]
            if g.empty:
                continue
            x = i + (j - (len(variants) - 1) / 2) * width
            ax.boxplot([g.values], positions=[x], widths=width * 0.8, showfliers=False)
            ax.plot(x + rng.uniform(-width / 4, width / 4, len(g)), g.values, ".", alpha=0.5,
                    color=f"C{j}", label=f"variant {variant}" if i == 0 else None)
    ax.set_yscale("symlog", linthresh=1e-9)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xticks(range(len(configs)), [_label(*c) for c in configs], rotation=20, ha="right")
    ax.set_ylabel(f"gap = (cost - exact) / max(|exact|, {EPS:g})")
    _legend_below(fig, *ax.get_legend_handles_labels(), ncol=len(variants))
    ax.grid(True, axis="y", alpha=0.3)
    if title:
        ax.set_title(title)
    return _save(plt, fig, path)


def _traces(d: pd.DataFrame) -> list[tuple[np.ndarray, np.ndarray, list[tuple[str, str]], pd.DataFrame]]:
    """The distinct closed-loop traces of ``d``: ``(y, u, [(group, name), ...], rows)``, one per
    output and input that agree to 1e-6 (in every controller and variant: they are drawn once)."""
    out: list[tuple[np.ndarray, np.ndarray, list[tuple[str, str]], pd.DataFrame]] = []
    for (ctrl, variant), grp in d.groupby(["controller", "variant"], sort=False):
        group = f"{ctrl}" + ("" if variant == "none" else f" {variant}")
        for cfg, g in grp.groupby(_configs(grp), sort=False):
            y, u = g["y"].to_numpy(dtype=float), g["u"].to_numpy(dtype=float)
            name = "/".join(cfg[:2]) + (f":{cfg[2]}" if len(cfg) > 2 and cfg[2] else "")
            for ref_y, ref_u, names, _ in out:
                if (len(ref_y) == len(y) and np.allclose(ref_y, y, rtol=0, atol=1e-6)
                        and np.allclose(ref_u, u, rtol=0, atol=1e-6)):
                    names.append((group, name))
                    break
            else:
                out.append((y, u, [(group, name)], g))
    return out


def _trace_label(names: list[tuple[str, str]]) -> str:
    """'rhoptc exact (enumerate/daqp, bnb/...); svd exact (svd/...)'."""
    groups: dict[str, list[str]] = {}
    for group, name in names:
        groups.setdefault(group, []).append(name)
    return "; ".join(f"{g} ({', '.join(n)})" for g, n in groups.items())


def plot_closedloop(traj: pd.DataFrame, path: str | os.PathLike, instance: int = 0,
                    horizon: int | None = None, x0: str = "") -> Path | None:
    """Closed-loop output y and input u of every controller for one instance and horizon.

    Controllers whose outputs and inputs agree to 1e-6 (e.g. RHOptC by enumeration, MIQP and
    branch and bound) are drawn once, with the others named in the label. The traces that remain
    differ in colour, line style and width (the first widest, each later one narrower and on top),
    so that traces coinciding over some steps stay visible; the legend is below the axes.
    Problems other than the backlash have no output ``y``: ``max_i |x_i|`` (from the ``x``
    column) and the first input are drawn instead. One problem per call (the first one present).
    """
    plt = _plt()
    d = _with_formulation(_current_statuses(traj))
    d = d[(d["instance"] == instance) & (d["problem"] == d["problem"].iloc[0])] if len(d) else d
    if d.empty:
        return None
    horizon = int(d["horizon"].min()) if horizon is None else horizon
    d = d[d["horizon"] == horizon].copy()
    output = pd.to_numeric(d["y"], errors="coerce").notna().any()
    if not output:  # the state's largest entry, the first input
        d["y"] = [np.abs(np.array(str(x).split(), dtype=float)).max() for x in d["x"]]
        d["u"] = [float(str(u).split()[0]) for u in d["u"]]
    traces = _traces(d)
    n = len(traces)
    labels = [textwrap.fill(_trace_label(t[2]), 100, subsequent_indent="    ", break_on_hyphens=False)
              for t in traces]
    lines = sum(label.count("\n") + 1 for label in labels)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.0 + 0.17 * lines), sharex=True, layout="constrained")
    handles = []
    for i, (y, u, _names, g) in enumerate(traces):
        lw = _WIDEST - (_WIDEST - _NARROWEST) * i / max(1, n - 1) if n > 1 else 1.6
        kw = dict(drawstyle="steps-post", color=f"C{i % 10}", ls=LINE_STYLES[i % len(LINE_STYLES)], lw=lw,
                  zorder=2 + i, alpha=0.9)
        line, = ax1.plot(g["k"], y, **kw)
        ax2.plot(g["k"], u, **kw)
        handles.append(line)
    ax1.axhspan(-SETTLE_TOL, SETTLE_TOL, color="0.85", zorder=0)
    ax1.set_ylabel("output y" if output else "max_i |x_i|")
    ax2.set_ylabel("backlash input u" if output else "input u (first)")
    ax2.set_xlabel("step k")
    state = f" (x0 = [{x0}])" if x0 else ""
    problem = d["problem"].iloc[0]
    ax1.set_title(f"closed loop{'' if problem == PAPER else f', {problem}'}, N = {horizon}, instance {instance}{state}")
    _legend_below(fig, handles, labels, ncol=1, fontsize=7)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    return _save(plt, fig, path)


def write_plots(out: str | os.PathLike, frames: dict[str, pd.DataFrame]) -> dict[str, Path]:
    """The PNG plots of ``out``, one set per problem (the paper's under the names of
    single-problem runs); ``frames``: the suites' rows by suite name (:func:`~hybridmpc.bench.report.load`)."""
    out = Path(out)
    files: dict[str, Path] = {}

    def name(stem: str, problem: str) -> tuple[str, Path]:
        key = stem if problem == PAPER else f"{stem}_{problem}"
        return key, out / f"{key}.png"

    for suite in ("openloop", "scaling", "peers"):
        for problem, df in _by_problem(frames[suite]) if suite in frames else []:
            key, path = name(f"{suite}_time", problem)
            files[key] = plot_time(df, path, title=f"{suite}, {problem}: median solve time (5-95 % band)")
    for problem, df in _by_problem(frames["openloop"]) if "openloop" in frames else []:
        key, path = name("openloop_gap", problem)
        files[key] = plot_gap(df, path, title=f"open loop, {problem}: relative gap to the exact optimum")
    traj = load(out, "closedloop_trajectories")
    if traj is not None and len(traj):
        closed = frames.get("closedloop")
        for problem, d in _by_problem(traj):
            x0 = ""
            if closed is not None:
                hit = closed[(closed["instance"] == 0) & (closed["problem"] == problem)]["x0"]
                x0 = ", ".join(str(hit.iloc[0]).split()) if len(hit) else ""
            key, path = name("closedloop_outputs", problem)
            p = plot_closedloop(d, path, x0=x0)
            if p is not None:
                files[key] = p
    return files
