"""The benchmark harness on tiny cases: CSV schema, gaps, resume, local/process/Dask backends, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from hybridmpc.bench import (
    CLOSED_COLUMNS,
    EPS,
    OPEN_COLUMNS,
    TIMING_COLUMNS,
    CsvStore,
    default_spec,
    gap,
    run_benchmark,
    runner,
    sample_instances,
    worker,
)
from hybridmpc.cli import main
from hybridmpc.methods import EXACT_METHODS, METHODS
from hybridmpc.status import ROW_STATUSES

PAPER = ["seron2005"]  # the grids of these tests: the paper's problem (tests/test_bench_problems.py: the set)
REQUIRED = ["suite", "problem", "method", "solver", "variant", "horizon", "instance", "cost", "exact_cost", "gap",
            "solve_time_s", "build_time_s", "status", "n_qp", "nodes"]
SUITE_FILES = ("openloop", "closedloop", "scaling")


def _tiny_specs(closed: bool = True):
    methods = ["enumerate:daqp", "miqp"] + [m for m in ("bnb", "svd") if m in METHODS]
    specs = [default_spec("openloop", quick=True, horizons=[2, 3], instances=2, methods=methods,
                           problems=PAPER)]
    if closed:
        specs.append(default_spec("closedloop", quick=True, horizons=[2], instances=1, steps=4,
                                  methods=["enumerate:daqp", "linear"] + (["svd"] if "svd" in METHODS else []),
                                  problems=PAPER))
    return specs


def _frame(path) -> pd.DataFrame:
    df = pd.read_csv(path)
    if {"method", "nodes"} <= set(df.columns):
        # SCIP's iteration counts vary between processes, like timings
        df.loc[df["method"] == "miqp", "nodes"] = np.nan
    return df.drop(columns=[c for c in df.columns if c in TIMING_COLUMNS])


def _assert_same(dir_a, dir_b, names=("openloop", "closedloop", "references", "closedloop_trajectories")):
    for name in names:
        a, b = dir_a / f"{name}.csv", dir_b / f"{name}.csv"
        if not a.exists():
            assert not b.exists()
            continue
        # MIQP answers (SCIP) can differ in the 8th digit between processes; everything else is exact
        pd.testing.assert_frame_equal(_frame(a), _frame(b), check_exact=False, rtol=1e-7, obj=name)


@pytest.fixture(autouse=True)
def _one_commit(monkeypatch):
    """Runs into one directory must share a commit (report.check_provenance), and the shared tree's
    HEAD can move while these tests run: the runs of a test all record the same one."""
    from hybridmpc.bench import report

    monkeypatch.setattr(report, "_git", lambda: {"commit": "0000000000test", "dirty": False})


#: The quick run of the default tier: ``--quick`` (its three problems, every method and suite, the
#: plots) with one open-loop state instead of two and 4 closed-loop steps instead of 10 (measured CPU of
#: the fixture 31 s -> 22 s);
#: ``test_the_quick_grid_as_given`` runs ``--quick`` alone, in the slow tier.
QUICK = ["bench", "--quick", "--instances", "1", "--steps", "4"]


@pytest.fixture(scope="module")
def quick_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick")
    assert main(QUICK + ["--out", str(out), "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def tiny_reference(tmp_path_factory):
    """An uninterrupted serial run of the tiny suites."""
    out = tmp_path_factory.mktemp("tiny_ref")
    run_benchmark(out, _tiny_specs(), progress=False, report=False)
    return out


# ------------------------------------------------------------------------------------------------
# the quick run (also the CLI entry point)
# ------------------------------------------------------------------------------------------------
def test_quick_writes_every_table(quick_dir):
    _check_quick_tables(quick_dir)


def _check_quick_tables(quick_dir):
    for name in SUITE_FILES:
        df = pd.read_csv(quick_dir / f"{name}.csv")
        assert len(df) > 0
        assert set(REQUIRED) - {"n_qp", "nodes"} <= set(df.columns) if name == "closedloop" else \
            set(REQUIRED) <= set(df.columns)
        assert list(df.columns) == (CLOSED_COLUMNS if name == "closedloop" else OPEN_COLUMNS)
        assert set(df["status"]) <= set(ROW_STATUSES)  # the one status vocabulary
    ol = pd.read_csv(quick_dir / "openloop.csv")
    wanted = {"enumerate", "miqp"} | ({"svd"} if "svd" in METHODS else set())
    assert wanted <= set(ol["method"])
    assert set(ol["variant"]) == {"exact", "restricted"}
    for name in SUITE_FILES:  # --quick covers three problems of the set, in every suite
        assert len(set(pd.read_csv(quick_dir / f"{name}.csv")["problem"])) >= 3
    for name in ("summary.csv", "ratios.csv", "references.csv", "closedloop_trajectories.csv", "README.md",
                 "openloop_time.png", "scaling_time.png", "openloop_gap.png", "closedloop_outputs.png"):
        assert (quick_dir / name).stat().st_size > 0, name
    info = json.loads((quick_dir / "machine.json").read_text())
    for key in ("cpu", "cores_logical", "python", "packages", "solvers", "runs"):
        assert key in info
    assert "cvxpy" in info["packages"] and info["runs"]
    summary = pd.read_csv(quick_dir / "summary.csv")
    assert {"solve_time_median_s", "solve_time_p95_s", "gap_median", "gap_p95"} <= set(summary.columns)


def test_quick_gaps(quick_dir):
    _check_quick_gaps(quick_dir)


def _check_quick_gaps(quick_dir):
    for name in ("openloop", "scaling"):
        df = pd.read_csv(quick_dir / f"{name}.csv")
        ok = df[df["status"].isin(["optimal", "feasible"])]
        assert len(ok) == len(df[df["status"] != "skipped"]), df[~df["status"].isin(["optimal", "feasible"])]
        assert ok["gap"].notna().all()
        exact = ok[ok["method"].isin(EXACT_METHODS)]
        assert (exact["gap"].abs() <= 1e-6).all(), exact[["method", "variant", "horizon", "gap"]]
        if "svd" in METHODS:
            svd = ok[ok["method"] == "svd"]
            assert len(svd) and (svd["gap"] >= -1e-9).all()
        # the gap column is what the documented formula gives
        expect = (ok["cost"] - ok["exact_cost"]) / np.maximum(ok["exact_cost"].abs(), EPS)
        np.testing.assert_allclose(ok["gap"], expect, rtol=1e-12, atol=0)


def test_quick_closedloop(quick_dir):
    _check_quick_closedloop(quick_dir)


def _check_quick_closedloop(quick_dir):
    df = pd.read_csv(quick_dir / "closedloop.csv")
    assert (df["status"] == "completed").all(), df[["method", "status", "message"]]
    assert "linear" in set(df["controller"]) and "rhoptc" in set(df["controller"])
    rh = df[(df["controller"] == "rhoptc") & (df["variant"] == "exact")]
    assert (rh["gap"].abs() <= 1e-6).all()
    assert (df["steps_done"] == df["steps"]).all()
    if "svd" in METHODS:
        svd = df[df["method"] == "svd"]
        assert svd["fallback_rate"].between(0, 1).all()
    traj = pd.read_csv(quick_dir / "closedloop_trajectories.csv")
    assert len(traj) == int(df["steps"].sum())


@pytest.mark.slow
def test_the_quick_grid_as_given(tmp_path):
    """``hybridmpc bench --quick`` without overrides (the default tier runs :data:`QUICK`): the same
    checks on its grid, two open-loop states and 10 closed-loop steps."""
    assert main(["bench", "--quick", "--out", str(tmp_path), "--no-progress"]) == 0
    for check in (_check_quick_tables, _check_quick_gaps, _check_quick_closedloop, _check_step_split):
        check(tmp_path)
    assert set(pd.read_csv(tmp_path / "openloop.csv")["instance"]) == {0, 1}
    assert set(pd.read_csv(tmp_path / "closedloop.csv")["steps"]) == {10}


# ------------------------------------------------------------------------------------------------
# resume
# ------------------------------------------------------------------------------------------------
def test_resume_after_truncation_gives_the_uninterrupted_rows(tmp_path, tiny_reference):
    out = tmp_path / "run"
    run_benchmark(out, _tiny_specs(), progress=False, report=False)
    for name in ("openloop", "closedloop", "references", "closedloop_trajectories"):
        path = out / f"{name}.csv"
        raw = path.read_bytes()
        cut = int(len(raw) * 0.55)
        if raw[cut - 1:cut] == b"\n":
            cut -= 3
        path.write_bytes(raw[:cut])  # mid-way, ending in a torn partial line
        assert not path.read_bytes().endswith(b"\n")
    res = run_benchmark(out, _tiny_specs(), progress=False, report=False)
    assert res.resumed > 0 and res.ran > 0
    _assert_same(tiny_reference, out)
    for name in ("openloop", "closedloop"):
        text = (out / f"{name}.csv").read_text()
        assert text.endswith("\n")
        df = pd.read_csv(out / f"{name}.csv")
        key = [c for c in runner.KEY_COLUMNS[name]]
        assert not df.duplicated(key).any()
    # a third run finds everything done
    again = run_benchmark(out, _tiny_specs(), progress=False, report=False)
    assert again.ran == 0 and again.references == 0
    _assert_same(tiny_reference, out)


def test_resume_after_interrupt(tmp_path, tiny_reference, monkeypatch):
    out = tmp_path / "run"
    real = worker.run_task
    calls = {"n": 0}

    def flaky(task):
        calls["n"] += 1
        if calls["n"] == 15:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(worker, "run_task", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_benchmark(out, _tiny_specs(), progress=False, report=False)
    monkeypatch.setattr(worker, "run_task", real)
    partial = pd.read_csv(out / "openloop.csv")
    assert 0 < len(partial) < len(pd.read_csv(tiny_reference / "openloop.csv"))
    run_benchmark(out, _tiny_specs(), progress=False, report=False)
    _assert_same(tiny_reference, out)


def test_csvstore_repairs_a_damaged_file(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("a,b,c\n1,x,2\n2,y\n1,x,3\n3,z,4\n4,w,")  # short row, duplicate key, torn line
    store = CsvStore(path, ["a", "b", "c"], ["a", "b"])
    assert list(store.rows) == [("1", "x"), ("3", "z")]
    assert store.append({"a": 4, "b": "w", "c": 5.5})
    assert not store.append({"a": 1, "b": "x", "c": 9})
    store.close()
    assert path.read_text() == "a,b,c\n1,x,2\n3,z,4\n4,w,5.5\n"
    # a file whose very header is torn starts again
    path.write_text("a,b")
    store = CsvStore(path, ["a", "b", "c"], ["a"])
    store.close()
    assert path.read_text() == "a,b,c\n"


# ------------------------------------------------------------------------------------------------
# backends
# ------------------------------------------------------------------------------------------------
def test_jobs_give_the_same_rows(tmp_path, tiny_reference):
    res = run_benchmark(tmp_path, _tiny_specs(), jobs=2, progress=False, report=False)
    assert res.backend == "processes"
    _assert_same(tiny_reference, tmp_path)


def test_dask_gives_the_same_rows(tmp_path, tiny_reference):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) \
            as cluster:
        res = run_benchmark(tmp_path, _tiny_specs(), dask=cluster.scheduler_address, progress=False,
                            report=False)
    assert res.backend == "dask"
    _assert_same(tiny_reference, tmp_path)


# ------------------------------------------------------------------------------------------------
# suites
# ------------------------------------------------------------------------------------------------
def test_scaling_skips_and_time_limits(tmp_path):
    spec = default_spec("scaling", quick=True, horizons=[2, 3], instances=1, methods=["enumerate:daqp", "svd"],
                        time_limit=1e-7, sequence_cap=10, problems=PAPER)
    run_benchmark(tmp_path, [spec], progress=False, report=False)
    df = pd.read_csv(tmp_path / "scaling.csv")
    n2 = df[df["horizon"] == 2]
    assert (n2["status"] == "user_limit").all()  # every solve takes longer than 1e-7 s
    # both take a native time limit: nothing is found in 1e-7 s, so no cost is recorded
    assert set(n2["method"]) == {"enumerate", "svd"} and n2["cost"].isna().all()
    n3 = df[df["horizon"] == 3]
    assert (n3["status"] == "skipped").all()
    enum_exact = n3[(n3["method"] == "enumerate") & (n3["variant"] == "exact")]["message"].iloc[0]
    assert "27 mode sequences" in enum_exact and "cap 10" in enum_exact
    enum_restr = n3[(n3["method"] == "enumerate") & (n3["variant"] == "restricted")]["message"].iloc[0]
    assert "time limit at N = 2" in enum_restr


def test_legacy_time_limit_rows_read_as_user_limit(tmp_path):
    """Rows of runs from before the status vocabulary carry 'time_limit': read as 'user_limit'."""
    from hybridmpc.bench.report import load, summarize

    spec = [default_spec("scaling", quick=True, horizons=[2, 3], instances=1, variants=["exact"],
                         methods=["enumerate:daqp"], time_limit=1e-7, problems=PAPER)]
    run_benchmark(tmp_path, spec, progress=False, report=False)
    path = tmp_path / "scaling.csv"
    df = pd.read_csv(path)
    assert list(df["status"]) == ["user_limit", "skipped"]
    path.write_text(path.read_text().replace(",user_limit,", ",time_limit,"))  # an older run's file
    assert list(pd.read_csv(path)["status"]) == ["time_limit", "skipped"]
    old = pd.read_csv(path)
    assert list(load(tmp_path, "scaling")["status"]) == ["user_limit", "skipped"]
    assert summarize(old)["n_user_limit"].tolist() == [1, 0]
    again = run_benchmark(tmp_path, spec, progress=False, report=False)
    assert again.ran == 0 and again.resumed == 2
    assert list(pd.read_csv(path)["status"]) == ["user_limit", "skipped"]  # rewritten in the new name


def test_instances_are_deterministic_and_extend():
    a = sample_instances(4, seed=3)
    b = sample_instances(2, seed=3)
    assert a[:2] == b
    assert a[0].x0 == (0.0, 1.0, 1.0) and a[0].u_prev == 0.0
    assert sample_instances(4, seed=4)[1:] != a[1:]


def test_gap_definition():
    assert gap(2.0, 1.0) == pytest.approx(1.0)
    assert gap(1e-12, 0.0) == pytest.approx(1e-12 / EPS)
    assert math.isnan(gap(float("nan"), 1.0)) and math.isnan(gap(1.0, None))


def test_bad_arguments_are_reported():
    assert main(["bench", "--quick", "--out", "/nonexistent/never", "--methods", "nosuch"]) == 2


# ------------------------------------------------------------------------------------------------
# MIQP formulations: formulation, nodes, root_gap columns
# ------------------------------------------------------------------------------------------------
def test_formulation_columns(tmp_path):
    from hybridmpc.bench import OPEN_COLUMNS
    from hybridmpc.mld import FORMULATIONS

    out = tmp_path / "f"
    argv = ["bench", "--suite", "openloop", "--horizons", "2", "--instances", "1", "--variants", "exact",
            "--methods", "miqp:SCIP:bigm", "miqp:scip:hull", "bnb", "--out", str(out), "--no-progress",
            "--no-plots"]
    assert main(argv) == 0
    df = pd.read_csv(out / "openloop.csv")
    assert list(df.columns) == OPEN_COLUMNS
    assert {"formulation", "nodes", "root_value", "root_gap"} <= set(df.columns)
    mi = df[df["method"] == "miqp"]
    assert sorted(mi["formulation"]) == ["bigm", "hull"] and set(mi["solver"]) == {"SCIP"}
    assert (mi["nodes"] >= 1).all()  # SCIP's node count (the root counts)
    assert (mi["root_gap"] >= -1e-7).all() and (mi["root_gap"] < 1).all()
    np.testing.assert_allclose(mi["root_gap"], (mi["cost"] - mi["root_value"]) / mi["cost"].abs(), rtol=1e-9)
    # the hull relaxation is at least as tight as big-M
    by = mi.set_index("formulation")
    assert by.loc["hull", "root_value"] >= by.loc["bigm", "root_value"] - 1e-7
    other = df[df["method"] != "miqp"]
    assert other["formulation"].isna().all() and other["root_gap"].isna().all()
    summary = pd.read_csv(out / "summary.csv")
    assert {"formulation", "nodes_median", "root_gap_median"} <= set(summary.columns)
    assert set(summary[summary["method"] == "miqp"]["formulation"]) == {"bigm", "hull"}
    # the CLI documents every formulation; bad ones are reported
    for bad in (["bnb:daqp:hull"], ["miqp:SCIP:convex"]):
        assert main(argv[:-5] + bad + ["--out", str(tmp_path / "bad"), "--no-progress"]) == 2
    import argparse

    from hybridmpc.bench.cli import add_parser

    text = add_parser(argparse.ArgumentParser().add_subparsers()).format_help()
    assert all(f in text for f in FORMULATIONS)


def test_rows_without_formulation_resume_as_bigm(tmp_path):
    """A results file from before the formulation column: its miqp rows count as 'bigm' rows."""
    spec = [default_spec("openloop", quick=True, horizons=[2], instances=1, variants=["exact"],
                         methods=["miqp:SCIP:bigm", "bnb"], problems=PAPER)]
    run_benchmark(tmp_path, spec, progress=False, report=False)
    df = pd.read_csv(tmp_path / "openloop.csv")
    old = df.drop(columns=["formulation", "root_value", "root_gap"])
    old.to_csv(tmp_path / "openloop.csv", index=False)
    again = run_benchmark(tmp_path, spec, progress=False, report=False)
    assert again.ran == 0 and again.resumed == len(df)
    back = pd.read_csv(tmp_path / "openloop.csv")
    assert list(back[back["method"] == "miqp"]["formulation"]) == ["bigm"]
    # the old 'nodes' of miqp rows was SCIP's LP iteration count: dropped, not passed off as nodes
    assert back[back["method"] == "miqp"]["nodes"].isna().all()
    from hybridmpc.bench.report import summarize

    assert summarize(old)[lambda s: s["method"] == "miqp"]["nodes_median"].isna().all()


# ------------------------------------------------------------------------------------------------
# repeated timings and several suites in one process
# ------------------------------------------------------------------------------------------------
def test_repeat_times_fast_solves_several_times(tmp_path, monkeypatch):
    calls = []
    timed = worker._solve_once
    monkeypatch.setattr(worker, "_solve_once",
                        lambda p, task, msgs: (calls.append(task.method), timed(p, task, msgs))[1])
    spec = [default_spec("openloop", quick=True, horizons=[2], instances=2, variants=["exact"], methods=["bnb"],
                         repeat=3, problems=PAPER)]
    run_benchmark(tmp_path, spec, progress=False, report=False)
    assert calls.count("bnb") == 6  # sub-millisecond: every repeat, within the 0.05 s budget
    rows = pd.read_csv(tmp_path / "openloop.csv")
    assert (rows[rows["method"] == "bnb"]["solve_time_s"] > 0).all()
    with pytest.raises(Exception, match="repeat: expected a positive integer"):
        default_spec("openloop", repeat=0)


def test_cli_runs_several_suites_in_one_process():
    import argparse

    from hybridmpc.bench.cli import add_parser, specs_from_args

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["bench", "--suite", "openloop", "scaling", "--out", "x", "--repeat", "5"])
    specs = specs_from_args(args)
    assert [s.name for s in specs] == ["openloop", "scaling"] and {s.repeat for s in specs} == {5}
    every = specs_from_args(parser.parse_args(["bench", "--out", "x"]))
    assert [s.name for s in every] == ["openloop", "closedloop", "scaling"]


def test_bnb_engine_fallback_is_reported(tmp_path, monkeypatch):
    from hybridmpc.methods.bnb import kernel, solver
    from hybridmpc.status import SOLVER_ERROR

    real = kernel.search
    monkeypatch.setattr(kernel, "search", lambda *args: (SOLVER_ERROR,) + real(*args)[1:])
    monkeypatch.setattr(solver, "front_door", lambda *args: None)  # the full path, whose search fails
    spec = [default_spec("openloop", quick=True, horizons=[2], instances=2, variants=["exact"], methods=["bnb"],
                         problems=PAPER)]
    run_benchmark(tmp_path, spec, progress=False, report=False)
    rows = pd.read_csv(tmp_path / "openloop.csv")
    bnb = rows[rows["method"] == "bnb"]
    # one engine (issue 26): a search that fails numerically, also cold, is a reported solver error
    assert len(bnb) == 2 and (bnb["status"] == "solver_error").all()
    assert bnb["message"].str.contains("failed numerically", regex=False).all()


def test_svd_rows_carry_their_interior_rule(tmp_path):
    """The registry's variant option: 'svd' rows say which interior-point rule ran (svd:solver:rule)."""
    from hybridmpc.bench.store import legacy_row

    out = tmp_path / "s"
    argv = ["bench", "--suite", "openloop", "--horizons", "3", "--instances", "2", "--variants", "restricted",
            "--methods", "svd", "svd::tightened", "--out", str(out), "--no-progress", "--no-plots"]
    assert main(argv) == 0
    df = pd.read_csv(out / "openloop.csv")
    assert sorted(set(df["formulation"])) == ["analytic", "tightened"]
    assert (df["status"] == "feasible").all() and (df["gap"] >= -1e-9).all()
    assert main(argv[:-6] + ["bnb::tightened", "--out", str(tmp_path / "bad"), "--no-progress"]) == 2
    assert main(argv[:-6] + ["svd::centre", "--out", str(tmp_path / "bad2"), "--no-progress"]) == 2
    row = {"method": "svd", "formulation": ""}
    legacy_row(row, ["method", "formulation"])  # rows written before: the rule was always 'analytic'
    assert row["formulation"] == "analytic"


def test_closed_loop_rows_split_the_step_into_the_call_and_the_method(quick_dir):
    """A step's time is the wall time of the controller call; the method's share and (for bnb) the
    nodes per step sit beside it, per row and per step."""
    _check_step_split(quick_dir)


def _check_step_split(quick_dir):
    df = pd.read_csv(quick_dir / "closedloop.csv")
    bnb = df[(df["method"] == "bnb") & (df["status"] == "completed")]
    assert len(bnb)
    assert (bnb["method_time_median_s"] <= bnb["solve_time_s"] * (1 + 1e-9)).all()
    assert (bnb["nodes_max"] >= bnb["nodes_median"]).all() and (bnb["nodes_median"] >= 1).all()
    assert (bnb["step_time_p99_s"] <= bnb["step_time_max_s"]).all()
    traj = pd.read_csv(quick_dir / "closedloop_trajectories.csv")
    steps = traj[traj["method"] == "bnb"]
    assert (steps["method_time_s"] <= steps["solve_time_s"] * (1 + 1e-9)).all() and steps["nodes"].notna().all()


def test_tasks_run_state_by_state():
    """``run_order``: with repeated timed solves, within a problem and horizon the tasks run
    instance by instance, every method of a state back to back, stably; nothing is lost or
    repeated. Single timed solves keep the plan's order."""
    from hybridmpc.bench.suites import default_spec, plan_suite, run_order

    single = plan_suite(default_spec("openloop", quick=True, problems=("seron2005", "dead_zone")))[0]
    assert run_order(single) == single
    spec = default_spec("openloop", quick=True, problems=("seron2005", "dead_zone"), repeat=3)
    wave = plan_suite(spec)[0]
    order = run_order(wave)
    assert sorted(map(id, order)) == sorted(map(id, wave)) and len(order) == len(wave)
    groups = list(dict.fromkeys((t.problem, t.horizon) for t in wave))
    assert list(dict.fromkeys((t.problem, t.horizon) for t in order)) == groups
    for g in groups:
        ran = [t for t in order if (t.problem, t.horizon) == g]
        planned = [t for t in wave if (t.problem, t.horizon) == g]
        assert [t.instance for t in ran] == sorted(t.instance for t in ran)
        for i in {t.instance for t in ran}:  # the methods of one state in their planned order
            assert [t for t in ran if t.instance == i] == [t for t in planned if t.instance == i]
        first = [t for t in ran if t.instance == ran[0].instance]
        assert ran[:len(first)] == first and len({(t.method, t.solver) for t in first}) > 1


def test_every_closed_loop_starts_after_a_call_at_the_origin(monkeypatch):
    """``warm_loop``: before each closed loop its controller is called once, untimed, at the origin
    (not the loop's own first state) and reset; a failing call is ignored."""
    from hybridmpc import examples
    from hybridmpc.bench import worker
    from hybridmpc.bench.suites import plan_suite

    calls = []

    class Recorder:
        def __init__(self, fail=False):
            self.fail = fail

        def __call__(self, x, u_prev):
            calls.append(("call", np.asarray(x).tolist(), u_prev))
            if self.fail:
                raise RuntimeError("outside the problem's reach")

        def reset(self):
            calls.append(("reset",))

    for fail in (False, True):
        calls.clear()
        worker.warm_loop(Recorder(fail), examples.seron2005(3))
        assert calls == [("call", [0.0, 0.0, 0.0], 0.0), ("reset",)]

    seen = []
    real = worker.warm_loop
    monkeypatch.setattr(worker, "warm_loop",
                        lambda ctrl, problem: (seen.append(type(ctrl).__name__), real(ctrl, problem)))
    spec = default_spec("closedloop", quick=True, horizons=[2], instances=2, steps=3, methods=["bnb"],
                        variants=["exact"], problems=("seron2005",))
    tasks = [t for wave in plan_suite(spec) for t in wave if t.kind == "closedloop"]
    assert len(tasks) == 2
    for task in tasks:
        out = worker.run_task(task)
        assert out["row"]["status"] == "completed" and len(out["trajectory"]) == 3
        assert np.allclose(out["trajectory"][0]["x"], task.x0) and np.any(task.x0)   # its own first state
    assert seen == ["BnBController", "BnBController"]


def test_control_step_script_on_a_tiny_case(tmp_path):
    """``benchmarks/control_step.py`` on N = 2, two states: both paths give the same inputs (the
    script checks), the compiled controller stays compiled, and the summary holds the closed-loop,
    open-loop and fixed-work probe rows with ordered statistics."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "control_step.py"
    spec = importlib.util.spec_from_file_location("control_step_script", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main(["--horizons", "2", "--states", "2", "--steps", "3", "--rounds", "1", "--repeat", "2",
                        "--out", str(tmp_path)]) == 0
    summary = pd.read_csv(tmp_path / "summary.csv", comment="#")
    assert set(summary["kind"]) == {"closed-loop step", "open-loop solve", "fixed-work probe"}
    assert set(summary.loc[summary["kind"] == "fixed-work probe", "path"]) == {"same solve", "numpy sum"}
    assert (summary["median_us"] <= summary["max_us"]).all() and (summary["median_us"] > 0).all()
    closed = summary[summary["kind"] == "closed-loop step"].set_index("path")
    assert closed.loc["compiled", "on_compiled_path"] == 1.0 and closed.loc["full", "on_compiled_path"] == 0.0
    steps = pd.read_csv(tmp_path / "steps.csv", comment="#")
    assert len(steps) == 2 * 2 * 3 and (steps["method_us"] <= steps["step_us"] * (1 + 1e-9)).all()
    command = json.loads((tmp_path / "machine.json").read_text())["command"]
    assert command.startswith("python benchmarks/control_step.py")


def test_a_failed_solver_probe_is_not_remembered(monkeypatch):
    """The bnb label came out 'default' for every later row of a process after one probe had run
    while a test made the search fail (CI, session 12): a failure must not be cached."""
    from hybridmpc.bench import configs
    from hybridmpc.errors import SolverError

    class Failing:
        def solve(self, *args, **kwargs):
            raise SolverError("patched to fail")

    configs._PROBED.pop(("bnb", None), None)
    with monkeypatch.context() as m:
        m.setattr(configs.examples, "seron2005", lambda N: Failing())
        assert configs._probe_solver("bnb", None) == "default"
    assert configs._probe_solver("bnb", None) == "hybridmpc-activeset"


def test_ratios_without_a_baseline_keep_their_header():
    from hybridmpc.bench.report import ratios

    summary = pd.DataFrame({"suite": ["openloop"], "problem": ["seron2005"], "variant": ["exact"], "horizon": [2],
                            "method": ["enumerate"], "solver": ["daqp"], "solve_time_median_s": [1e-3],
                            "status": ["optimal"]})
    table = ratios(summary)
    assert table.empty and list(table.columns[:6]) == ["suite", "problem", "variant", "horizon", "method", "solver"]
    assert "ratio" in table and "speedup" in table
