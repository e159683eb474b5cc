"""The bench's output folder explains itself: the glossary covers every column, each folder gets a
README.md, ``hybridmpc bench --explain`` prints it, every empty field is one the glossary calls
empty, the legends sit outside the data, coinciding closed-loop traces stay apart."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hybridmpc.bench import default_spec, glossary, run_benchmark
from hybridmpc.bench.store import KEY_COLUMNS, REF_COLUMNS, SUITE_COLUMNS, TRAJ_COLUMNS
from hybridmpc.bench.suites import SETTLE_TOL
from hybridmpc.cli import main

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ("seron2005", "dead_zone")  # the backlash (y, v, z) and a problem without an output


def _recording(seen: list, save):
    """``plots._save`` that first draws the figure and keeps its name, the figure, and the window
    extents of its axes and legends in ``seen``."""
    def keep(plt, fig, path):
        fig.canvas.draw()
        seen.append((Path(path).name, fig, [ax.get_window_extent() for ax in fig.axes],
                     [lg.get_window_extent() for lg in fig.legends]))
        return save(plt, fig, path)

    return keep


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny run of every suite (N = 2, one state): every table the harness writes, and the
    figures of its plots (:func:`_recording`)."""
    from hybridmpc.bench import plots, report

    out = tmp_path_factory.mktemp("explained")
    real = report._git  # the shared tree's HEAD can move while this runs
    report._git = lambda: {"commit": "0000000000test", "dirty": False}
    seen, save = [], plots._save
    plots._save = _recording(seen, save)
    try:
        grid = dict(horizons=[2], instances=1, problems=PROBLEMS)
        specs = [default_spec("openloop", methods=["enumerate:daqp", "miqp:SCIP", "bnb", "svd"], **grid),
                 default_spec("closedloop", steps=3, methods=["enumerate:daqp", "miqp:SCIP", "bnb", "svd", "linear"],
                              **grid),
                 default_spec("scaling", methods=["bnb"], time_limit=5, **grid),
                 default_spec("peers", methods=["bnb", "daqp-bnb"], horizons=[2], instances=1, problems=PROBLEMS[:1])]
        run_benchmark(out, specs, progress=False, argv=["hybridmpc", "bench", "(tiny)"])
    finally:
        report._git = real
        plots._save = save
    return out, seen


@pytest.fixture(scope="module")
def tiny(tiny_run):
    return tiny_run[0]


def _tables(out: Path) -> dict[str, pd.DataFrame]:
    return {p.stem: pd.read_csv(p, dtype=str, keep_default_na=False) for p in sorted(out.glob("*.csv"))}


# ------------------------------------------------------------------------------------------------
# the glossary covers every column
# ------------------------------------------------------------------------------------------------
def test_every_column_of_every_table_has_an_entry(tiny):
    tables = _tables(tiny)
    assert set(tables) == set(glossary.TABLES)  # every table of the harness, and nothing else
    assert glossary.missing(tiny) == {}
    for name, df in tables.items():  # and no entry for a column no table writes
        assert set(df.columns) == set(glossary.TABLES[name]), name
        assert all(glossary.meaning(name, c) for c in df.columns)


def test_the_schema_is_covered_without_a_run():
    for suite, cols in SUITE_COLUMNS.items():
        assert set(cols) == set(glossary.TABLES[suite]), suite
        assert list(glossary.TABLES[suite]) == list(cols)  # in the file's order
    assert list(glossary.TABLES["references"]) == REF_COLUMNS
    assert list(glossary.TABLES["closedloop_trajectories"]) == TRAJ_COLUMNS
    assert glossary.KEYS["closedloop"] == tuple(KEY_COLUMNS["closedloop"])
    for table, keys in glossary.KEYS.items():
        assert set(keys) <= set(glossary.TABLES[table]), table


def test_describe_names_every_file_the_harness_writes(tiny):
    for p in tiny.iterdir():
        assert glossary.describe(p.name), p.name
    assert "`dead_zone`" in glossary.describe("closedloop_outputs_dead_zone.png")
    assert glossary.describe("notes.txt") is None


# ------------------------------------------------------------------------------------------------
# README.md in each output folder
# ------------------------------------------------------------------------------------------------
def test_each_output_folder_gets_a_readme(tiny):
    text = (tiny / "README.md").read_text()
    assert "`hybridmpc bench (tiny)`" in text and "completed" in text  # the run that made the folder
    files = re.findall(r"^\| `([^`]+)` \|", text.split("## Columns")[0], flags=re.M)
    assert sorted(files) == sorted(p.name for p in tiny.iterdir())
    columns = text.split("## Columns")[1]
    for name, df in _tables(tiny).items():
        heading = re.search(rf"^### .*`{name}\.csv`.*$", columns, flags=re.M)
        section = columns[heading.end():].split("\n### ")[0]
        for c in df.columns:
            assert re.search(rf"^\| (\*\*{c}\*\*|`{c}`) \| ", section, flags=re.M), (name, c)
    assert "**suite**" in columns and "| `fallback_rate` | fraction of the steps" in columns
    assert "(no entry" not in text


def test_an_interrupted_run_leaves_a_readme_too(tmp_path, monkeypatch):
    from hybridmpc.bench import report, worker

    monkeypatch.setattr(report, "_git", lambda: {"commit": "0000000000test", "dirty": False})
    real, calls = worker.run_task, []

    def stop(task):
        calls.append(task)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(worker, "run_task", stop)
    spec = default_spec("openloop", horizons=[2], instances=2, methods=["bnb"], variants=["exact"],
                        problems=("seron2005",))
    with pytest.raises(KeyboardInterrupt):
        run_benchmark(tmp_path, [spec], progress=False)
    text = (tmp_path / "README.md").read_text()
    assert "interrupted" in text and "`openloop.csv`" in text and "**instance**" in text


# ------------------------------------------------------------------------------------------------
# hybridmpc bench --explain
# ------------------------------------------------------------------------------------------------
def test_explain_prints_the_glossary_and_runs_nothing(tmp_path, capsys, monkeypatch):
    from hybridmpc.bench import runner

    monkeypatch.setattr(runner, "run_benchmark", lambda *a, **k: pytest.fail("--explain ran the bench"))
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "--explain"]) == 0
    out = capsys.readouterr().out
    for table, cols in glossary.TABLES.items():
        assert f"{table}.csv" in out
        for c in cols:
            assert re.search(rf"^  {re.escape(c)}\*? ", out, flags=re.M), (table, c)
    assert "machine.json" in out and "closedloop_outputs[_problem].png" in out
    assert list(tmp_path.iterdir()) == []  # nothing written

    assert main(["bench", "--explain", "closedloop", "ratios.csv"]) == 0
    out = capsys.readouterr().out
    assert "closedloop.csv" in out and "ratios.csv" in out and "openloop.csv" not in out
    assert main(["bench", "--explain", "nope"]) == 2
    assert "unknown table" in capsys.readouterr().err
    assert main(["bench", "--explain", "--out", str(tmp_path / "absent")]) == 2
    assert main(["bench", "--no-progress"]) == 2  # without --explain, --out is required
    assert "--out" in capsys.readouterr().err


def test_explain_out_prints_the_folders_readme(tiny, capsys):
    assert main(["bench", "--explain", "--out", str(tiny)]) == 0
    assert capsys.readouterr().out == glossary.readme(tiny)


def test_benchmarks_readme_holds_the_current_glossary(tmp_path):
    body = (ROOT / "benchmarks" / "README.md").read_text()
    copy = tmp_path / "README.md"
    copy.write_text(body)
    assert not glossary.update(copy), "stale: run python -m hybridmpc.bench.glossary benchmarks/README.md"
    assert glossary.BEGIN in body and glossary.END in body


# ------------------------------------------------------------------------------------------------
# no NaN where a number is meant
# ------------------------------------------------------------------------------------------------
_NO_TREE = ("enumerate", "svd", "linear")
_CLOSED_ONLY = ("cost_median", "settle_steps_median", "step_time_p95_median_s", "step_time_max_s",
                "fallback_rate_mean", "step_time_p99_median_s", "method_time_median_s", "nodes_max")


def _may_be_empty(table: str, df: pd.DataFrame, tables: dict[str, pd.DataFrame]) -> dict[str, pd.Series]:
    """Where each column may be empty, as the glossary says ('empty: ...'); every other empty
    field of a tiny run is a missing number."""
    m, every = df.get("method"), pd.Series(True, index=df.index)
    if table in ("openloop", "scaling"):
        return {"formulation": ~m.isin(["miqp", "svd"]), "time_limit_s": df["suite"] == "openloop",
                "nodes": m.isin(["enumerate", "svd"]), "root_value": m != "miqp", "root_gap": m != "miqp",
                "message": every}
    if table == "peers":
        native = m == "daqp-bnb"
        return {"formulation": m == "bnb", "time_limit_s": every, "method_time_s": native, "n_qp": native,
                "n_pruned": native, "message": every}
    if table == "closedloop":
        unsettled = pd.to_numeric(df["y_final"]).abs() > SETTLE_TOL
        return {"formulation": m.isin(["enumerate", "bnb", "linear"]), "nodes_median": m.isin(_NO_TREE),
                "nodes_p99": m.isin(_NO_TREE), "nodes_max": m.isin(_NO_TREE), "settle_steps": unsettled,
                "message": every}
    if table == "closedloop_trajectories":
        other = df["problem"] != "seron2005"
        return {"formulation": m.isin(["enumerate", "bnb", "linear"]), "y": other, "v": other, "z": other,
                "nodes": m.isin(_NO_TREE), "modes": df["controller"] == "linear",
                "method_time_s": df["fallback"] == "True"}
    if table == "references":
        return {"exact_cost": df["status"] == "infeasible", "message": every}
    if table == "summary":
        closed, peers = df["suite"] == "closedloop", df["suite"] == "peers"
        loops = tables["closedloop"]
        key = ["problem", "method", "solver", "variant", "horizon", "controller"]
        settled = {tuple(r) for r in loops.loc[loops["settle_steps"] != "", key].itertuples(index=False)}
        out = {c: ~closed for c in _CLOSED_ONLY}
        out["settle_steps_median"] = pd.Series([tuple(r) not in settled for r in df[key].itertuples(index=False)],
                                               index=df.index)
        out.update(controller=~closed, n_wrong=~peers, formulation=~m.isin(["miqp", "svd", "daqp-bnb"]),
                   nodes_median=m.isin(_NO_TREE), root_gap_median=(m != "miqp") | closed,
                   nodes_max=~closed | m.isin(_NO_TREE))
        return out
    if table == "ratios":
        return {"formulation": ~m.isin(["miqp", "svd", "daqp-bnb"])}
    raise AssertionError(table)


def test_every_empty_field_is_one_the_glossary_calls_empty(tiny):
    tables = _tables(tiny)
    for table in ("openloop", "scaling", "peers", "closedloop"):
        assert set(tables[table]["status"]) <= {"optimal", "feasible", "completed"}, table  # every row ran
    for table, df in tables.items():
        allowed = _may_be_empty(table, df, tables)
        for c in df.columns:
            empty = df[c] == ""
            bad = empty & ~allowed.get(c, pd.Series(False, index=df.index))
            assert not bad.any(), (table, c, df.loc[bad, [k for k in ("method", "controller", "problem") if k in df]])
        for c in allowed:  # and the glossary says when each of them may be empty
            assert "empty" in glossary.meaning(table, c), (table, c)


def test_fallback_rate_is_a_number_for_every_controller(tiny):
    closed = pd.read_csv(tiny / "closedloop.csv")
    assert closed["fallback_rate"].notna().all()
    never = closed[closed["controller"].eq("linear") | closed["method"].eq("bnb")]
    assert len(never) and (never["fallback_rate"] == 0).all()  # they have no fallback
    traj = pd.read_csv(tiny / "closedloop_trajectories.csv")
    assert traj["fallback"].notna().all()
    summary = pd.read_csv(tiny / "summary.csv")
    assert summary[summary["suite"] == "closedloop"]["fallback_rate_mean"].notna().all()
    miqp = closed[closed["method"] == "miqp"]  # its solver's node counts, per step, as for bnb
    assert len(miqp) and (miqp["nodes_median"] >= 0).all() and (miqp["nodes_max"] >= miqp["nodes_median"]).all()


# ------------------------------------------------------------------------------------------------
# plots: legends outside the data, coinciding traces apart
# ------------------------------------------------------------------------------------------------
@pytest.fixture
def figures(monkeypatch):
    from hybridmpc.bench import plots

    seen = []
    monkeypatch.setattr(plots, "_save", _recording(seen, plots._save))
    return seen


def test_legends_sit_outside_the_axes(tiny_run):
    """Every plot of the tiny run (its figures as they were saved; drawing them all again took 4.6 s)."""
    tiny, figures = tiny_run
    assert {n for n, *_ in figures} >= {"openloop_time.png", "scaling_time.png", "peers_time.png", "openloop_gap.png",
                                        "closedloop_outputs.png", "closedloop_outputs_dead_zone.png"}
    assert sorted(n for n, *_ in figures) == sorted(p.name for p in tiny.glob("*.png"))  # every plot written
    for name, fig, axes, legends in figures:
        assert len(legends) == 1 and all(ax.get_legend() is None for ax in fig.axes), name
        for box in axes:
            assert not box.overlaps(legends[0]), name
        page, legend = fig.bbox, legends[0]  # and on the page, not cut off at its edge
        assert page.x0 <= legend.x0 and legend.x1 <= page.x1 and page.y0 <= legend.y0, name


def test_coinciding_closed_loop_traces_stay_apart(figures, tmp_path):
    """Two controllers whose traces agree over most steps: both drawn, the first wider and under
    the second, in another line style."""
    from hybridmpc.bench import plots

    k = np.arange(6)
    rows = []
    for method, y in (("enumerate", [1.0, 0.5, 0.2, 0.0, 0.0, 0.0]), ("miqp", [1.0, 0.5, 0.2, 0.0, 0.0, 0.0]),
                      ("svd", [1.0, 0.5, 0.25, 0.0, 0.0, 0.0])):
        for i in k:
            rows.append({"problem": "seron2005", "method": method, "solver": "daqp", "formulation": "",
                         "controller": "rhoptc" if method != "svd" else "svd", "variant": "exact", "horizon": 3,
                         "instance": 0, "k": i, "y": y[i], "u": -y[i], "x": "0 0 0", "status": "completed"})
    plots.plot_closedloop(pd.DataFrame(rows), tmp_path / "c.png")
    _, fig, _, _ = figures[-1]
    lines = [ln for ln in fig.axes[0].get_lines() if len(ln.get_xdata()) == len(k)]
    assert len(lines) == 2  # enumerate and miqp agree: drawn once, both named
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "enumerate/daqp, miqp/daqp" in labels[0] and "svd" in labels[1]
    first, second = lines
    assert first.get_linewidth() > second.get_linewidth() and first.get_zorder() < second.get_zorder()
    assert first.get_linestyle() != second.get_linestyle() and first.get_color() != second.get_color()
