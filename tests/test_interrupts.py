"""Ctrl-C: a bench run, a controller loop and a SCIP solve stop on SIGINT (and a rerun finishes the
bench); SCIP leaves SIGINT to Python. Each asserts the exit code or the exception."""

from __future__ import annotations

import json
import os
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


# A `hybridmpc` process whose n-th SCIP model (HMPC_SIGNAL_AT) writes HMPC_MARKER once built, just
# before SCIP starts, so that the test can send SIGINT while SCIP is solving; it records helpers.COMMIT as its commit.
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


