"""The peers suite on tiny cases: its rows, verdicts and timing columns, wrong and failing peer
answers as rows, the gurobipy skip, and the CLI (the code, not the speed)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hybridmpc.bench import default_spec, peers, run_benchmark
from hybridmpc.bench.store import PEER_COLUMNS
from hybridmpc.errors import ModelError


@pytest.fixture(autouse=True)
def _one_commit(monkeypatch):
    from hybridmpc.bench import report

    monkeypatch.setattr(report, "_git", lambda: {"commit": "0000000000test", "dirty": False})


@pytest.fixture(autouse=True)
def _fresh_peers(monkeypatch):
    """Each test builds its peers (the worker keeps them per process)."""
    monkeypatch.setattr(peers, "_CACHE", {})


def _spec(problems=("seron2005",), methods=("bnb", "enumerate:daqp", "daqp-bnb", "gurobipy"), horizons=(2,),
          **kw):
    return [default_spec("peers", horizons=list(horizons), instances=kw.pop("instances", 2), methods=list(methods),
                         problems=list(problems), **kw)]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from hybridmpc.bench import report

    out = tmp_path_factory.mktemp("peers")
    real = report._git
    report._git = lambda: {"commit": "0000000000test", "dirty": False}
    try:
        run_benchmark(out, _spec(("seron2005", "humanoid_walls")), progress=False, plots=False)
    finally:
        report._git = real
    return out


def test_rows_verdicts_and_timing_columns(tiny):
    df = pd.read_csv(tiny / "peers.csv")
    assert list(df.columns) == PEER_COLUMNS
    assert set(df["problem"]) == {"seron2005", "humanoid_walls"} and set(df["variant"]) == {"exact"}
    ran = df[df["status"] != "skipped"]
    gurobi = set() if peers.gurobi_unavailable() else {"gurobipy"}
    assert set(ran["method"]) == {"bnb", "enumerate", "daqp-bnb"} | gurobi
    assert (ran["status"] == "optimal").all() and (ran["verdict"] == "agrees").all(), ran
    assert (ran["gap"].abs() <= 1e-6).all()
    assert (ran["n_timed"] >= 1).all() and (ran["n_timed"] <= peers.REPEAT).all()
    assert (ran["solve_time_s"] <= ran["solve_time_p95_s"] + 1e-12).all()
    assert (ran["solve_time_p95_s"] <= ran["solve_time_max_s"] + 1e-12).all()
    daqp = ran[ran["method"] == "daqp-bnb"]
    assert (daqp["formulation"] == "bigm-condensed").all() and (daqp["nodes"] >= 1).all()
    assert daqp["modes"].notna().all() and (daqp["build_time_s"] > 0).all()
    summary = pd.read_csv(tiny / "summary.csv")
    assert {"solve_time_median_s", "solve_time_p95_s", "solve_time_max_s", "n_wrong"} <= set(summary.columns)
    assert (summary["n_wrong"] == 0).all()
    ratios = pd.read_csv(tiny / "ratios.csv")
    assert set(ratios["baseline"]) == {"bnb"} and set(ratios["suite"]) == {"peers"}


def test_gurobipy_rows_are_skipped_cleanly(tiny):
    df = pd.read_csv(tiny / "peers.csv")
    gur = df[df["method"] == "gurobipy"]
    assert len(gur) == 4 and set(gur["solver"]) == {"GUROBI"}
    if peers.gurobi_unavailable():
        assert (gur["status"] == "skipped").all() and gur["message"].str.startswith("skipped: gurobipy").all()
        assert gur["cost"].isna().all() and gur["solve_time_s"].isna().all()
    else:  # it runs: persistent model, exact answers, timed like the other peers
        assert (gur["status"] == "optimal").all() and (gur["verdict"] == "agrees").all(), gur
        assert (gur["formulation"] == "bigm").all() and gur["modes"].notna().all()
        assert (gur["n_timed"] >= 1).all() and (gur["build_time_s"] > 0).all() and (gur["nodes"] >= 0).all()


def test_gurobipy_without_licence_is_a_skip(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "gurobipy" else real(name, *a))
    assert "not installed" in peers.gurobi_unavailable()
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: object() if name == "gurobipy" else real(name, *a))

    def no_licence():
        raise RuntimeError("No Gurobi license found")

    monkeypatch.setattr(peers, "_gurobi_env", no_licence)
    reason = peers.gurobi_unavailable()
    assert reason.startswith("skipped: gurobipy has no usable licence") and "license" in reason
    from hybridmpc.bench import plan_suite

    tasks = plan_suite(_spec(methods=["gurobipy"])[0])[0]
    assert {t.kind for t in tasks} == {"skip"} and all(t.message == reason for t in tasks)


@pytest.mark.parametrize("fault", ["off the optimum", "infeasible", "raises"])
def test_a_wrong_or_failing_peer_answer_is_a_row(tmp_path, monkeypatch, fault):
    real = peers.DaqpBnB.solve

    def faulty(self, theta):
        status, v, info = real(self, theta)
        if fault == "raises":
            raise RuntimeError("the peer broke")
        if fault == "infeasible":
            return "infeasible", None, info
        v = v.copy()
        v[self.mld.inputs] += 0.05  # a feasible but not optimal input sequence
        return status, v, info

    monkeypatch.setattr(peers.DaqpBnB, "solve", faulty)
    run_benchmark(tmp_path, _spec(methods=["daqp-bnb"], instances=1), progress=False, report=False)
    row = pd.read_csv(tmp_path / "peers.csv").iloc[0]
    if fault == "raises":
        assert row["status"] == "error" and "the peer broke" in row["message"] and row["verdict"] == "no_answer"
    elif fault == "infeasible":
        assert row["status"] == "infeasible" and row["verdict"] == "wrong"
        assert row["message"].startswith("wrong: infeasible, the reference's cost is")
    else:
        assert row["status"] == "optimal" and row["verdict"] == "wrong"
        assert row["gap"] > 1e-6 or "violates the constraints" in row["message"]


def test_an_infeasible_instance_agrees(tmp_path):
    """Seed 1's first pendulum state is infeasible at N = 5 (tests/test_bench_problems.py)."""
    run_benchmark(tmp_path, _spec(("pendulum_wall",), methods=["daqp-bnb", "enumerate:daqp"], horizons=(5,),
                                  instances=1, seed=1), progress=False, report=False)
    df = pd.read_csv(tmp_path / "peers.csv")
    assert (df["status"] == "infeasible").all() and (df["verdict"] == "agrees").all(), df
    assert df["gap"].isna().all()


def test_a_state_that_needs_larger_constants_rebuilds_the_model():
    from hybridmpc.bench.problems import make_problem
    from hybridmpc.bench.suites import Task
    from hybridmpc.bounds import big_m

    problem = make_problem("exact", 3)
    small, large = [0.0, 0.1, 0.1], [0.2, 3.0, -3.0]
    task = Task("peers", "peer", "daqp-bnb", "daqp", None, "exact", 3, 0, 0, tuple(small), (0.0,), repeat=2,
                formulation="bigm-condensed")
    first = peers.solve_peer(task, problem)
    entry = next(iter(peers._CACHE.values()))
    assert peers.covers(entry["peer"].mld.bigm, big_m(problem, problem.theta(small, 0.0)))
    assert not peers.covers(entry["peer"].mld.bigm, big_m(problem, problem.theta(large, 0.0)))
    second = peers.solve_peer(Task(**{**task.__dict__, "x0": tuple(large), "instance": 1}), problem)
    entry = next(iter(peers._CACHE.values()))
    assert peers.covers(entry["peer"].mld.bigm, big_m(problem, problem.theta(large, 0.0)))
    assert second["build_time_s"] > first["build_time_s"]  # the rebuild is counted, untimed
    for x0, fields in ((small, first), (large, second)):
        assert fields["cost"] == pytest.approx(problem.solve(x0, 0.0, method="enumerate", solver="daqp").cost,
                                               rel=1e-6)
        assert 1 <= len(fields["walls"]) <= 2


def test_peer_configurations_and_the_command_line():
    cfgs = peers.parse_peers(None)
    names = {c.method for c in cfgs}
    assert {"bnb", "enumerate", "miqp", "daqp-bnb", "gurobipy"} <= names and "svd" not in names
    assert [c.formulation for c in cfgs if c.method == "daqp-bnb"] == ["bigm-condensed"]
    with pytest.raises(ModelError, match="not a peer"):
        peers.parse_peers(["linear"])
    with pytest.raises(ModelError, match="unknown method 'daqp'"):
        peers.parse_peers(["daqp"])
    import argparse

    from hybridmpc.bench.cli import add_parser, specs_from_args

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    assert "peers" not in [s.name for s in specs_from_args(parser.parse_args(["bench", "--out", "x"]))]
    spec, = specs_from_args(parser.parse_args(["bench", "--suite", "peers", "--out", "x", "--time-limit", "3",
                                               "--problem", "dead_zone"]))
    assert spec.name == "peers" and spec.time_limit == 3.0 and spec.repeat == peers.REPEAT
    assert spec.variants == ("exact",) and spec.problems == ("dead_zone",) and spec.horizons == (5, 10)


def test_dense_mld_is_the_library_model():
    """The matrices reproduce the MLD: DAQP's answer is the optimum, and the right-hand sides are affine."""
    from hybridmpc.bench.problems import make_problem
    from hybridmpc.bounds import big_m

    problem = make_problem("exact", 3, "dead_zone")
    theta = problem.theta([1.0, -0.5], 0.2)
    mld = peers.dense_mld(problem, big_m(problem, theta))
    assert mld.binary.size == 9 and mld.inputs.size == 3 and mld.Bt.shape[1] == problem.nu + problem.nx
    status, v, _ = peers.DaqpBnB(mld).solve(theta)
    inputs, modes = mld.answer(v)
    best = problem.solve([1.0, -0.5], 0.2, method="enumerate", solver="daqp")
    assert status == "optimal" and problem.evaluate([1.0, -0.5], 0.2, inputs).cost == pytest.approx(best.cost, 1e-7)
    assert mld.A @ v == pytest.approx(mld.b0 + mld.Bt @ theta, abs=1e-7)
    assert np.all(mld.F @ v <= mld.g0 + mld.Gt @ theta + 1e-7)


def test_join_reference_verdicts():
    from hybridmpc.bench.runner import VERDICTS, join_reference

    ref_opt = {"exact_cost": "2.0", "reference": "enumerate/daqp", "status": "optimal"}
    ref_inf = {"exact_cost": "", "reference": "enumerate/daqp", "status": "infeasible"}
    cases = [({"status": "optimal", "cost": 2.0 * (1 + 1e-9)}, ref_opt, "agrees"),
             ({"status": "optimal", "cost": 2.1}, ref_opt, "wrong"),
             ({"status": "user_limit", "cost": 2.1}, ref_opt, "suboptimal"),
             ({"status": "user_limit", "cost": 2.0}, ref_opt, "agrees"),
             ({"status": "feasible", "cost": 2.1}, ref_opt, "suboptimal"),
             ({"status": "infeasible", "cost": None}, ref_opt, "wrong"),
             ({"status": "infeasible", "cost": None}, ref_inf, "agrees"),
             ({"status": "optimal", "cost": 3.0}, ref_inf, "wrong"),
             ({"status": "solver_error", "cost": None}, ref_opt, "no_answer"),
             ({"status": "optimal", "cost": 2.0, "verdict": "wrong"}, ref_opt, "wrong"),  # brought by the row
             ({"status": "optimal", "cost": 2.0}, {}, "unchecked")]
    for row, ref, verdict in cases:
        row = dict(row, suite="peers")
        join_reference(row, ref)
        assert row["verdict"] == verdict and verdict in VERDICTS, (row, ref)


def test_bnb_runs_as_its_persistent_solver(tmp_path, monkeypatch):
    """Against persistent native models, 'bnb' is timed as a user after speed runs it: through its
    persistent solver (BnBSolver), with the answers of problem.solve."""
    from hybridmpc.methods.bnb import solver as bnb_solver

    calls = []
    real = bnb_solver.BnBSolver.__call__

    def counted(self, *args, **kw):
        calls.append(self.problem.horizon)
        return real(self, *args, **kw)

    monkeypatch.setattr(bnb_solver.BnBSolver, "__call__", counted)
    run_benchmark(tmp_path / "p", _spec(methods=("bnb", "enumerate:daqp"), instances=1), progress=False, plots=False)
    df = pd.read_csv(tmp_path / "p" / "peers.csv")
    bnb = df[df["method"] == "bnb"]
    assert len(bnb) == 1 and bnb["verdict"].iloc[0] == "agrees" and len(calls) >= 2  # warm-up + timed calls


def _gurobi():
    """gurobipy with a usable licence (the test skips otherwise)."""
    gp = pytest.importorskip("gurobipy")
    if peers.gurobi_unavailable():
        pytest.skip(peers.gurobi_unavailable())
    return gp


@pytest.mark.parametrize("name", ["seron2005", "dead_zone"])
def test_gurobipy_is_a_persistent_model_with_exact_answers(name):
    """Built once (Threads=1, tight tolerances); a solve only updates the right-hand sides, and the
    answers, re-simulated, are the exact optimum (enumeration)."""
    _gurobi()
    from hybridmpc.bench.problems import make_problem, sample_instances
    from hybridmpc.bounds import big_m

    problem = make_problem("exact", 3, name)
    instances = sample_instances(4, 0, name)
    thetas = [problem.theta(np.asarray(i.x0), i.u_prev) for i in instances]
    bigm = big_m(problem, thetas[0])
    for theta in thetas[1:]:
        bigm = peers.union(bigm, big_m(problem, theta))
    peer = peers.GurobiMLD(peers.dense_mld(problem, bigm))
    model, size = peer.model, (peer.model.NumVars, peer.model.NumConstrs, peer.model.NumQNZs)
    assert model.Params.Threads == 1 and model.Params.MIPGap == pytest.approx(1e-9)
    for inst, theta in zip(instances, thetas):
        status, v, info = peer.solve(theta)
        assert peer.model is model and (model.NumVars, model.NumConstrs, model.NumQNZs) == size
        assert np.asarray(peer.eq.RHS) == pytest.approx(peer.mld.b0 + peer.mld.Bt @ theta)
        try:
            best = problem.solve(np.asarray(inst.x0), inst.u_prev, method="enumerate", solver="daqp")
        except Exception:  # an infeasible state
            assert status == "infeasible" and v is None
            continue
        inputs, modes = peer.mld.answer(v)
        ev = problem.evaluate(np.asarray(inst.x0), inst.u_prev, inputs)
        assert status == "optimal" and info["flag"] == 2
        assert ev.cost == pytest.approx(best.cost, rel=1e-7)
        assert ev.violation <= problem.feasibility_tol(np.asarray(inst.x0), theta[:problem.nu])


def _size_limited(gp) -> bool:
    """Whether the licence is the size-limited one (a model of 2001 variables is refused)."""
    m = gp.Model(env=peers._gurobi_env())
    m.addMVar(2001)
    try:
        m.optimize()
    except gp.GurobiError as exc:
        return exc.errno == 10010
    finally:
        m.dispose()
    return False


def test_gurobipy_over_the_size_limited_licence_is_a_skipped_row(tmp_path, monkeypatch):
    """A model over the bundled licence's limit (Gurobi refuses it at the first optimize, not at
    build) is a 'skipped' row with Gurobi's message, not an error or a crash."""
    gp = _gurobi()
    limited = _size_limited(gp)
    real = peers.dense_mld

    def padded(problem, bigm, extra=2100):  # the same MLD with unused free variables appended
        m = real(problem, bigm)
        n = m.P.shape[0]
        P = np.zeros((n + extra, n + extra))
        P[:n, :n] = m.P
        return peers.DenseMLD(P=P, q=np.concatenate([m.q, np.zeros(extra)]),
                              A=np.hstack([m.A, np.zeros((m.A.shape[0], extra))]), b0=m.b0, Bt=m.Bt,
                              F=np.hstack([m.F, np.zeros((m.F.shape[0], extra))]), g0=m.g0, Gt=m.Gt,
                              binary=m.binary, inputs=m.inputs, shape_u=m.shape_u, shape_delta=m.shape_delta,
                              bigm=m.bigm)

    monkeypatch.setattr(peers, "dense_mld", padded)
    run_benchmark(tmp_path, _spec(methods=["gurobipy", "enumerate:daqp"], instances=2), progress=False,
                  report=False)
    df = pd.read_csv(tmp_path / "peers.csv")
    gur = df[df["method"] == "gurobipy"]
    assert len(gur) == 2
    if limited:
        assert (gur["status"] == "skipped").all(), gur
        assert gur["message"].str.startswith("skipped: gurobipy: Model too large for size-limited license").all()
        assert gur["cost"].isna().all() and gur["solve_time_s"].isna().all()
        assert (gur["verdict"] != "wrong").all()
    else:  # an unrestricted licence solves it
        assert (gur["status"] == "optimal").all() and (gur["verdict"] == "agrees").all(), gur


def test_licence_limit_messages():
    class SizeLimit(Exception):
        errno = 10010

    assert peers.licence_limit("gurobipy", SizeLimit("Model too large for size-limited license")).startswith(
        "skipped: gurobipy: Model too large")
    assert peers.licence_limit("gurobipy", RuntimeError("No Gurobi license found"))
    assert peers.licence_limit("gurobipy", RuntimeError("numerical trouble")) == ""
    assert peers.licence_limit("daqp-bnb", SizeLimit("license")) == ""
