"""The problem set in the benchmark harness (tiny cases): --problem, the problem column, legacy
files, the resume key, instances per problem, infeasible instances and exact agreement."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pandas as pd
import pytest

from hybridmpc.bench import KEY_COLUMNS, default_spec, run_benchmark, sample_instances
from hybridmpc.bench.problems import (
    DEFAULT_PROBLEMS,
    QUICK_PROBLEMS,
    is_backlash,
    make_problem,
    problem_names,
    sample_box,
    variants_of,
)
from hybridmpc.bench.runner import join_reference
from hybridmpc.cli import main
from hybridmpc.errors import InfeasibleError, ModelError
from hybridmpc.examples import PROBLEMS


@pytest.fixture(autouse=True)
def _one_commit(monkeypatch):
    """Runs into one directory share a commit (the shared tree's HEAD can move meanwhile)."""
    from hybridmpc.bench import report

    monkeypatch.setattr(report, "_git", lambda: {"commit": "0000000000test", "dirty": False})


def _args(*argv: str) -> argparse.Namespace:
    from hybridmpc.bench.cli import add_parser

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    return parser.parse_args(["bench", "--out", "x", *argv])


def _tiny(problems, methods=("enumerate:daqp", "bnb"), horizons=(2,), **kw):
    return [default_spec("openloop", horizons=list(horizons), instances=1, methods=list(methods),
                         problems=list(problems), **kw)]


@pytest.fixture(scope="module")
def two_problems(tmp_path_factory):
    out = tmp_path_factory.mktemp("two")
    run_benchmark(out, _tiny(["seron2005", "humanoid_walls"], variants=["exact"]), progress=False, report=True,
                  plots=False)
    return out


# ------------------------------------------------------------------------------------------------
# the command line
# ------------------------------------------------------------------------------------------------
def test_problem_arguments():
    from hybridmpc.bench.cli import specs_from_args

    assert [s.problems for s in specs_from_args(_args("--suite", "openloop"))] == [DEFAULT_PROBLEMS]
    assert DEFAULT_PROBLEMS == ("seron2005",)
    assert {s.problems for s in specs_from_args(_args("--quick"))} == {QUICK_PROBLEMS}
    assert len(QUICK_PROBLEMS) >= 3
    spec, = specs_from_args(_args("--suite", "openloop", "--problem", "dead_zone", "pendulum_wall", "dead_zone"))
    assert spec.problems == ("dead_zone", "pendulum_wall")
    spec, = specs_from_args(_args("--suite", "scaling", "--problems", "all"))
    assert spec.problems == tuple(PROBLEMS)
    with pytest.raises(ModelError, match="did you mean 'dead_zone'.*seron2005, bemporad_morari1999"):
        problem_names(["dead_zon"])


@pytest.mark.parametrize("argv, words", [
    (["--problem", "nosuch"], ["unknown problem 'nosuch'", "humanoid_walls", "'all'"]),
    (["--problem", "dead_zone", "--variants", "restricted"], ["dead_zone has only the variant 'exact'"]),
])
def test_bad_problem_arguments_exit_2(tmp_path, capsys, argv, words):
    out = tmp_path / "never"
    assert main(["bench", "--suite", "openloop", "--out", str(out), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
    assert not out.exists()  # checked before any work


# ------------------------------------------------------------------------------------------------
# instances and variants
# ------------------------------------------------------------------------------------------------
def test_instances_per_problem():
    paper = sample_instances(3, seed=0)
    assert paper[0].x0 == (0.0, 1.0, 1.0) and paper[0].u == (0.0,) and paper[0].u_prev == 0.0
    assert sample_instances(3, seed=0, problem="seron2005") == paper
    for name in PROBLEMS:
        p = make_problem("exact", 2, name)
        got = sample_instances(2, seed=5, problem=name)
        assert got == sample_instances(4, seed=5, problem=name)[:2]  # a larger run extends a smaller one
        lo, hi = sample_box(p, name)
        for inst in got:
            assert len(inst.x0) == p.nx and np.all(lo <= inst.x0) and np.all(inst.x0 <= hi)
            # u_{-1} only where a rate limit makes it part of the state
            assert len(inst.u) == (p.nu if p.has_rate_limit else 0)
            assert inst.u_prev is None if not p.has_rate_limit else isinstance(inst.u_prev, float)
            p.solve(inst.x0, inst.u_prev, method="enumerate", solver="daqp")  # feasible at N = 2
    assert variants_of("seron2005") == ("exact", "restricted") and variants_of("dead_zone") == ("exact",)


def test_the_discontinuous_problem_in_the_harness(tmp_path):
    """coulomb_friction (its dynamics jump at v = 0): sampled with u_{-1} (it has a rate limit), and
    bnb agrees with the enumerate/DAQP reference on every row."""
    run_benchmark(tmp_path, _tiny(["coulomb_friction"], horizons=(2, 4)), progress=False, report=False)
    df = pd.read_csv(tmp_path / "openloop.csv")
    assert set(df["problem"]) == {"coulomb_friction"} and len(df) == 4
    assert df["u_prev"].notna().all() and (df["n_sequences"] == 2 ** df["horizon"]).all()
    assert (df["status"] == "optimal").all() and (df["gap"].abs() <= 1e-9).all(), df[["method", "status", "gap"]]


@pytest.mark.parametrize("name, n_modes", [("dc_motor_servo", 3), ("two_mass_backlash", 3)])
def test_the_backlash_plants_in_the_harness(tmp_path, name, n_modes):
    """The servo (a backlash on an integrator: u_{-1} consistent with z_0, as the paper's sampler
    draws it) and the drive train (no rate limit, discontinuous): bnb agrees with the reference."""
    run_benchmark(tmp_path, _tiny([name], horizons=(2, 4)), progress=False, report=False)
    df = pd.read_csv(tmp_path / "openloop.csv")
    assert set(df["problem"]) == {name} and len(df) == 4
    assert (df["n_sequences"] == n_modes ** df["horizon"]).all()
    assert (df["status"] == "optimal").all() and (df["gap"].abs() <= 1e-9).all(), df[["method", "status", "gap"]]
    if name == "dc_motor_servo":
        assert df["u_prev"].notna().all()
        bl = make_problem("exact", 2, name).system.backlash
        for inst in sample_instances(5, seed=0, problem=name):  # z_0 = v_(-1) reachable from u_(-1)
            z0, (u,) = inst.x0[0], inst.u
            assert bl.slope * (u - bl.right) - 1e-6 <= z0 <= bl.slope * (u - bl.left) + 1e-6
    else:
        assert df["u_prev"].isna().all()
    assert not is_backlash(name)  # the SVD Algorithm's Lyapunov logic and the linear baseline need (14)


# ------------------------------------------------------------------------------------------------
# the problem column, legacy files, resume
# ------------------------------------------------------------------------------------------------
def test_two_problems_write_the_problem_column(two_problems):
    df = pd.read_csv(two_problems / "openloop.csv")
    assert list(df.columns[:3]) == ["suite", "problem", "method"]
    assert list(df["problem"]) == ["seron2005"] * 2 + ["humanoid_walls"] * 2
    hum = df[df["problem"] == "humanoid_walls"]
    assert hum["u_prev"].isna().all()  # no rate limit: no u_{-1}
    assert (hum["n_sequences"] == 9).all() and hum["u0"].str.split().str.len().eq(3).all()  # 3 inputs
    # exact methods agree on the non-paper problem (bnb against the enumerate/DAQP reference)
    assert (hum["status"] == "optimal").all() and (hum["gap"].abs() <= 1e-9).all()
    refs = pd.read_csv(two_problems / "references.csv")
    assert set(refs["problem"]) == {"seron2005", "humanoid_walls"}
    summary = pd.read_csv(two_problems / "summary.csv")
    assert set(summary["problem"]) == {"seron2005", "humanoid_walls"}
    ratios = (two_problems / "ratios.csv").read_text()
    assert ratios.strip(), f"ratios.csv is empty; summary.csv:\n{summary.to_string()}"
    assert set(pd.read_csv(two_problems / "ratios.csv")["problem"]) == {"seron2005", "humanoid_walls"}


def test_legacy_rows_without_the_problem_column(tmp_path):
    """A results file written before the column: its rows are the paper's, read and resumed as such."""
    from hybridmpc.bench.report import load, summarize

    spec = _tiny(["seron2005"], methods=["bnb"], variants=["exact"])
    run_benchmark(tmp_path, spec, progress=False, report=False)
    for name in ("openloop", "references"):
        df = pd.read_csv(tmp_path / f"{name}.csv")
        df.drop(columns=["problem"]).to_csv(tmp_path / f"{name}.csv", index=False)
    old = pd.read_csv(tmp_path / "openloop.csv")
    assert "problem" not in old
    assert list(load(tmp_path, "openloop")["problem"]) == ["seron2005"]
    assert list(summarize(old)["problem"]) == ["seron2005"]
    again = run_benchmark(tmp_path, spec, progress=False, report=False)
    assert again.ran == 0 and again.references == 0 and again.resumed == 1
    assert list(pd.read_csv(tmp_path / "openloop.csv")["problem"]) == ["seron2005"]  # rewritten with it


def test_resume_key_includes_the_problem(tmp_path):
    for name in ("openloop", "scaling", "closedloop", "references", "trajectories"):
        assert "problem" in KEY_COLUMNS[name]
    run_benchmark(tmp_path, _tiny(["seron2005"], methods=["bnb"], variants=["exact"]), progress=False, report=False)
    # the same instance index, horizon and method on another problem is another row
    res = run_benchmark(tmp_path, _tiny(["seron2005", "dead_zone"], methods=["bnb"], variants=["exact"]),
                        progress=False, report=False)
    assert res.resumed == 1 and res.ran == 1 and res.references == 1
    assert list(pd.read_csv(tmp_path / "openloop.csv")["problem"]) == ["seron2005", "dead_zone"]


# ------------------------------------------------------------------------------------------------
# infeasible instances
# ------------------------------------------------------------------------------------------------
def test_an_instance_infeasible_at_a_larger_horizon(tmp_path):
    """Seed 1's first pendulum state is feasible at N = 2 (sampled) but not at N = 5: rows, not a crash."""
    inst = sample_instances(1, seed=1, problem="pendulum_wall")[0]
    with pytest.raises(InfeasibleError):
        make_problem("exact", 5, "pendulum_wall").solve(inst.x0, method="enumerate", solver="daqp")
    spec = _tiny(["pendulum_wall"], methods=["enumerate", "enumerate:daqp", "bnb", "svd"], horizons=(2, 5), seed=1)
    run_benchmark(tmp_path, spec, progress=False, report=True, plots=False)
    df = pd.read_csv(tmp_path / "openloop.csv")
    at5 = df[df["horizon"] == 5]
    assert len(at5) == 4 and (at5["status"] == "infeasible").all(), at5[["method", "status", "message"]]
    assert at5["gap"].isna().all() and at5["exact_cost"].isna().all() and at5["cost"].isna().all()
    assert at5["message"].str.contains("no input sequence meets").all()
    at2 = df[(df["horizon"] == 2) & (df["method"] != "svd")]
    assert (at2["status"] == "optimal").all() and (at2["gap"].abs() <= 1e-6).all()
    refs = pd.read_csv(tmp_path / "references.csv")
    assert list(refs.sort_values("horizon")["status"]) == ["optimal", "infeasible"]
    summary = pd.read_csv(tmp_path / "summary.csv")
    assert (summary[summary["horizon"] == 5]["n_infeasible"] == 1).all()


def test_join_reference_marks_disagreements_about_feasibility():
    ref_opt = {"exact_cost": "2.0", "reference": "enumerate/daqp", "status": "optimal"}
    ref_inf = {"exact_cost": "", "reference": "enumerate/daqp", "status": "infeasible"}
    for row, ref, wrong in [({"status": "optimal", "cost": 2.1}, ref_opt, False),
                            ({"status": "infeasible", "cost": None}, ref_opt, True),
                            ({"status": "infeasible", "cost": None}, ref_inf, False),
                            ({"status": "optimal", "cost": 3.0}, ref_inf, True),
                            ({"status": "solver_error", "cost": None}, ref_opt, False)]:
        row = dict(row, suite="openloop", message="solver text")
        join_reference(row, ref)
        assert row["message"].startswith("wrong:") == wrong, (row, ref)
        assert row["message"].endswith("solver text")
    row = {"status": "optimal", "cost": 3.0, "suite": "openloop"}
    join_reference(row, ref_opt)
    assert row["gap"] == pytest.approx(0.5) and row["exact_cost"] == 2.0
    join_reference(row, ref_inf)
    assert math.isnan(row["gap"])
