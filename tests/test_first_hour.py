"""A new user's first hour (issue 13): Ctrl-C, the first compilation of 'bnb', CLI mistakes, the
README's getting-started code. Each mistake asserts the exit code (or exception) and the message."""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import hybridmpc as hm
from hybridmpc.cli import main

ROOT = Path(__file__).resolve().parents[1]

#: The commit the bench records in these tests (the tree's HEAD can move while they run).
COMMIT = {"commit": "0000000000test", "dirty": False}

# A `hybridmpc` process whose n-th SCIP model (HMPC_SIGNAL_AT) writes HMPC_MARKER once built, just
# before SCIP starts, so that the test can send SIGINT while SCIP is solving; it records COMMIT as its commit.
SCIP_MARKER_HOOK = r'''
import os, pathlib, sys
import hybridmpc.bench.report
hybridmpc.bench.report._git = lambda: {"commit": "0000000000test", "dirty": False}
from hybridmpc.methods import _scip
_real, _calls = _scip._build, [0]
def _build(*args, **kwargs):
    built = _real(*args, **kwargs)
    _calls[0] += 1
    if _calls[0] == int(os.environ["HMPC_SIGNAL_AT"]):
        pathlib.Path(os.environ["HMPC_MARKER"]).write_text("SCIP is solving")
    return built
_scip._build = _build
from hybridmpc.cli import main
sys.exit(main(sys.argv[1:]))
'''


def _frame(path: Path) -> pd.DataFrame:
    from hybridmpc.bench import TIMING_COLUMNS

    df = pd.read_csv(path)
    if "nodes" in df:  # SCIP's node counts vary between processes, like timings
        df["nodes"] = np.nan
    return df.drop(columns=[c for c in df.columns if c in TIMING_COLUMNS])


# ------------------------------------------------------------------------------------------------
# Ctrl-C
# ------------------------------------------------------------------------------------------------
@pytest.fixture
def fixed_commit(monkeypatch):
    from hybridmpc.bench import report

    monkeypatch.setattr(report, "_git", lambda: dict(COMMIT))


def test_sigint_during_a_scip_solve_stops_the_bench_and_the_rerun_finishes_it(tmp_path, fixed_commit):
    out, marker = tmp_path / "run", tmp_path / "marker"
    args = ["bench", "--suite", "openloop", "--methods", "miqp:SCIP", "--horizons", "5", "--instances", "2",
            "--variants", "exact", "--no-plots", "--no-progress", "--verbose-solvers", "--out", str(out)]
    env = dict(os.environ, HMPC_SIGNAL_AT="3", HMPC_MARKER=str(marker))  # 1: warm-up, 2, 3: instances 0, 1
    # the child starts as from a terminal, SIGINT at its default: pytest started in the background by
    # a non-interactive shell (`(python -m pytest &)`) runs with SIGINT ignored, which a child inherits
    proc = subprocess.Popen([sys.executable, "-c", SCIP_MARKER_HOOK, *args], env=env, cwd=tmp_path, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while not marker.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    assert marker.exists(), proc.communicate()
    time.sleep(0.15)  # SCIP is in its solve (about 0.5 s at N = 5)
    sent = time.time()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert time.time() - sent < 3.0
    assert proc.returncode == 130, stderr
    assert "pressed CTRL-C" in stdout  # SCIP caught it: the interrupt came back from SCIP as KeyboardInterrupt
    command = "hybridmpc " + " ".join(args)
    assert f"to finish the rest, run: {command}" in stderr
    rows = pd.read_csv(out / "openloop.csv")
    assert list(rows["instance"]) == [0] and set(rows["status"]) == {"optimal"}  # no row of the interrupted one
    assert json.loads((out / "machine.json").read_text())["runs"][-1]["status"] == "interrupted"
    assert main(args) == 0  # the printed command, in this process
    rows = pd.read_csv(out / "openloop.csv")
    assert not set(rows["status"]) & {"failed", "error", "solver_error"}
    reference = tmp_path / "uninterrupted"
    assert main([*args[:-1], str(reference)]) == 0
    for name in ("openloop", "references"):
        pd.testing.assert_frame_equal(_frame(out / f"{name}.csv"), _frame(reference / f"{name}.csv"),
                                      check_exact=False, rtol=1e-7, obj=name)


def test_a_controller_loop_stops_on_ctrl_c_instead_of_falling_back(monkeypatch):
    from hybridmpc.control import RecedingHorizonController
    from hybridmpc.methods import enumerate as enum
    from hybridmpc.simulate import simulate

    real, calls = enum.solve_enumerate, {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise hm.SolverError("a solver failure: the controller falls back")
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(enum, "solve_enumerate", flaky)
    problem = hm.examples.seron2005(3)
    ctrl = RecedingHorizonController(problem, "enumerate")
    with pytest.raises(KeyboardInterrupt):
        simulate(problem.system, ctrl, [0.0, 1.0, 1.0], 0.0, steps=10)
    assert calls["n"] == 4  # stopped at the interrupted step, no fallback move for it


def test_scip_interrupt_status_becomes_keyboard_interrupt(monkeypatch):
    """SCIP's status 'userinterrupt' (it caught Ctrl-C, ``misc/catchctrlc``) is raised as
    KeyboardInterrupt, not returned as an answer."""
    from hybridmpc.methods import _scip

    class Interrupted:
        def setParams(self, params):
            pass

        def optimize(self):
            pass

        def getStatus(self):
            return "userinterrupt"

        def getNTotalNodes(self):
            return 1

    monkeypatch.setattr(_scip, "_build", lambda *args: (Interrupted(), None, None, None, None))
    with pytest.raises(KeyboardInterrupt, match="SCIP was interrupted"):
        _scip.solve(None, None, scale=1.0, params={})


def test_scip_leaves_sigint_alone_under_another_handler(monkeypatch):
    from hybridmpc.methods._miqp_solvers import scip_interrupt_params

    monkeypatch.setattr(signal, "getsignal", lambda sig: signal.default_int_handler)  # an interactive session
    assert scip_interrupt_params()["scip_params"]["misc/catchctrlc"] is True
    monkeypatch.setattr(signal, "getsignal", lambda sig: signal.SIG_IGN)  # e.g. a benchmark worker
    assert scip_interrupt_params()["scip_params"]["misc/catchctrlc"] is False


# ------------------------------------------------------------------------------------------------
# first compilation of 'bnb'
# ------------------------------------------------------------------------------------------------
def test_first_compilation_notice_fires_once_and_only_for_a_compilation():
    from numba import njit

    from hybridmpc._compile import watch_compilation

    calls = []

    @njit(cache=False)
    def twice(x):
        return x + 1

    with watch_compilation(lambda: calls.append(1)):
        twice(1)
        twice(1.5)  # a second compilation: no second notice
    assert calls == [1]
    with watch_compilation(lambda: calls.append(2)):
        twice(2)  # already compiled: no notice
    assert calls == [1]


def test_first_compilation_notice_text(caplog, monkeypatch):
    from hybridmpc import _compile
    from hybridmpc.methods.bnb import kernel

    monkeypatch.setattr(_compile, "_ANNOUNCED", set())  # once per process: this one may have announced already
    with caplog.at_level(logging.WARNING, logger="hybridmpc.methods.bnb"):
        for _ in range(2):  # the second call is silent
            _compile.announce(kernel.COMPILING, kernel.COMPILE_SECONDS, kernel.cache_dir, "hybridmpc.methods.bnb")
    (record,) = caplog.records
    assert re.fullmatch(r"hybridmpc: compiling the branch and bound's search \(about \d+ s on 2 idle cores, once; "
                        r"cached in .+; `hybridmpc prepare` compiles every compiled method ahead\)",
                        record.getMessage())


def _bnb_script() -> str:
    """Prints the engine, and the wall and CPU seconds of a first 'bnb' solve."""
    return ("import time, hybridmpc as hm; t, c = time.time(), time.process_time(); "
            "s = hm.examples.seron2005(5).solve([0, 1, 1], 0, method='bnb'); "
            "print(s.extra['engine'], round(time.time() - t, 1), round(time.process_time() - c, 1))")


def test_a_cached_compilation_loads_without_a_notice():
    hm.examples.seron2005(3).solve([0.0, 1.0, 1.0], 0.0, method="bnb")  # compiles or loads it into the cache here
    res = subprocess.run([sys.executable, "-c", _bnb_script()], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "compiling" not in res.stderr and res.stdout.startswith("compiled")


# (from an empty cache, and ``hybridmpc prepare``: tests/test_prepare.py)


# ------------------------------------------------------------------------------------------------
# CLI mistakes: exit code 2, one line on stderr, nothing printed or created before it
# ------------------------------------------------------------------------------------------------
TINY = ["--suite", "openloop", "--methods", "enumerate:daqp", "--horizons", "2", "--instances", "1",
        "--variants", "exact", "--no-plots", "--no-progress"]


def _mistakes():
    from hybridmpc.methods.miqp import installed_miqp_solvers

    cases = [
        ("solver typo", ["bench", "--quick", "--methods", "miqp:SCPI", "--out", "{out}"],
         r"methods: 'miqp:SCPI': unknown MIQP solver 'SCPI' \(did you mean 'SCIP'\?\); installed: \[.*'SCIP'.*\]"),
        ("QP solver typo", ["bench", "--quick", "--methods", "enumerate:daq", "--out", "{out}"],
         r"unknown solver 'daq' of method 'enumerate' \(did you mean 'daqp'\?\)"),
        ("method typo", ["bench", "--quick", "--methods", "bbn", "--out", "{out}"],
         r"unknown method 'bbn' \(did you mean 'bnb'\?\)"),
        ("--out is a file (bench)", ["bench", "--quick", "--out", "{file}"], r"--out .*: exists and is not a directory"),
        ("--out under a file (bench)", ["bench", "--quick", "--out", "{file}/sub"], r"cannot create it, .* is a file"),
        ("--out is a file (reproduce)", ["reproduce", "--out", "{file}"], r"--out .*: exists and is not a directory"),
        ("--out under a file (reproduce)", ["reproduce", "--out", "{file}/a/b"], r"cannot create it, .* is a file"),
        ("x0 too short", ["reproduce", "--x0", "1", "1", "--out", "{out}"], r"x0: expected 3 numbers z0 xi0_1"),
        ("unknown controller", ["reproduce", "--controllers", "rhoptcc", "--out", "{out}"],
         r"controllers: unknown \['rhoptcc'\]"),
        ("steps 0", ["reproduce", "--steps", "0", "--out", "{out}"], r"steps: expected a positive integer"),
        ("horizon 0", ["reproduce", "--horizon", "0", "--out", "{out}"], r"horizon: expected a positive integer"),
        ("jobs 0", ["bench", "--quick", "--jobs", "0", "--out", "{out}"], r"--jobs: expected a positive number"),
        ("negative seed", ["bench", "--quick", "--seed", "-1", "--out", "{out}"], r"--seed: expected a non-negative"),
        ("time limit 0", ["bench", "--quick", "--time-limit", "0", "--out", "{out}"],
         r"--time-limit: expected a positive number"),
    ]
    if "GUROBI" not in installed_miqp_solvers():
        cases.append(("uninstalled solver", ["bench", "--quick", "--methods", "miqp:GUROBI", "--out", "{out}"],
                      r"GUROBI is not installed \(installed MIQP solvers: \[.*\]\); `pip install 'hybridmpc\[gurobi\]'`"))
    return cases


@pytest.mark.parametrize("argv, match", [c[1:] for c in _mistakes()], ids=[c[0] for c in _mistakes()])
def test_cli_mistakes_fail_up_front(tmp_path, capsys, argv, match):
    (tmp_path / "file").write_text("not a directory")
    out = tmp_path / "out"
    argv = [a.format(out=out, file=tmp_path / "file") for a in argv]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # no progress before the error
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hybridmpc {argv[0]}: error: "), captured.err
    assert re.search(match, lines[0]), lines[0]
    assert not out.exists() and not (tmp_path / "file" / "sub").exists()


def test_version_and_help_print_and_exit(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"hybridmpc {hm.__version__}"
    with pytest.raises(SystemExit) as info:
        main(["bench", "--help"])
    assert info.value.code == 0 and "--resume" in capsys.readouterr().out


def test_bench_refuses_rows_of_another_commit_without_resume(tmp_path, capsys, fixed_commit):
    out = tmp_path / "results"
    assert main(["bench", *TINY, "--out", str(out)]) == 0
    assert main(["bench", *TINY, "--out", str(out)]) == 0  # same machine and commit: resumed
    path = out / "machine.json"
    info = json.loads(path.read_text())
    assert [r["status"] for r in info["runs"]] == ["completed", "completed"] and info["mixed"] is False
    for run in info["runs"]:
        run["git"] = {"commit": "0123456789abcdef", "dirty": False}  # as if made at another commit
    path.write_text(json.dumps(info))
    capsys.readouterr()
    assert main(["bench", *TINY, "--instances", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert re.fullmatch(r"hybridmpc bench: error: --out .*: holds rows of another run \(commit 0123456789 on .*\); "
                        r"add --resume to add this run's rows to them, or name a new directory to regenerate them",
                        err), err
    assert len(pd.read_csv(out / "openloop.csv")) == 1  # untouched
    assert main(["bench", *TINY, "--instances", "2", "--out", str(out), "--resume"]) == 0
    info = json.loads(path.read_text())
    assert info["mixed"] is True and len(info["runs"]) == 3 and info["runs"][-1]["resume"] is True
    assert info["runs"][-1]["git"] == COMMIT and info["runs"][-1]["rows_ran"] == 1


def test_bench_refuses_rows_without_machine_json(tmp_path, fixed_commit):
    out = tmp_path / "results"
    assert main(["bench", *TINY, "--out", str(out)]) == 0
    (out / "machine.json").unlink()
    with pytest.raises(hm.ModelError, match="holds benchmark rows but no machine.json"):
        from hybridmpc.bench import default_spec, run_benchmark

        run_benchmark(out, [default_spec("openloop", horizons=[2], instances=1, methods=["enumerate:daqp"],
                                         variants=["exact"])], progress=False, report=False)


def test_interrupted_bench_prints_the_command_that_finishes_it(tmp_path, capsys, monkeypatch):
    from hybridmpc.bench import worker

    def interrupted(task):
        raise KeyboardInterrupt

    monkeypatch.setattr(worker, "run_task", interrupted)
    argv = ["bench", *TINY, "--out", str(tmp_path / "it's here")]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert err.strip().endswith(f"to finish the rest, run: hybridmpc bench {' '.join(TINY)} --out "
                                f"'{tmp_path}/it'\"'\"'s here'")  # quoted for the shell


# ------------------------------------------------------------------------------------------------
# the README's getting-started section runs as written
# ------------------------------------------------------------------------------------------------
def _getting_started_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Getting started", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_readme_getting_started_runs_as_written(capsys):
    blocks = _getting_started_blocks()
    assert blocks
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "README.md (Getting started)", "exec"), namespace)
    assert capsys.readouterr().out.strip()


def test_a_numba_cache_from_other_sources_is_purged(tmp_path):
    """numba does not invalidate a cached caller when a callee in another file changes:
    ``purge_stale_cache`` drops the cache files when the stamped sources differ (or are unknown)."""
    from types import SimpleNamespace

    from hybridmpc._compile import STAMP_NAME, purge_stale_cache

    pkg = tmp_path / "hybridmpc" / "methods" / "pkg"
    pkg.mkdir(parents=True)
    (tmp_path / "hybridmpc" / "status.py").write_text("OPTIMAL = 0\n")
    (pkg / "kernel.py").write_text("def f(): pass\n")
    (pkg / "step.py").write_text("def g(): pass\n")
    cache = tmp_path / "cache"
    cache.mkdir()
    dispatcher = SimpleNamespace(_cache=SimpleNamespace(_cache_path=str(cache)))

    def files():
        return sorted(p.name for p in cache.iterdir() if p.suffix in (".nbi", ".nbc"))

    for name in ("step.g-1.py311.nbi", "step.g-1.py311.1.nbc"):
        (cache / name).write_text("x")
    assert purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == []  # no stamp: unknown
    assert (cache / STAMP_NAME).exists()
    (cache / "step.g-1.py311.nbi").write_text("x")
    assert not purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == ["step.g-1.py311.nbi"]
    (pkg / "kernel.py").write_text("def f(): return 1\n")  # a callee changed, the caller did not
    assert purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == []
    (cache / "step.g-1.py311.nbi").write_text("x")
    (tmp_path / "hybridmpc" / "status.py").write_text("OPTIMAL = 1\n")
    assert purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == []
    # the library's own kernels stamp their cache directories when imported
    from hybridmpc.methods.bnb import kernel

    assert (Path(kernel.cache_dir()) / STAMP_NAME).exists()
