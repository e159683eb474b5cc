"""Mistakes on the command line fail up front (exit code 2, one line on stderr, nothing created
before it); `--version` and `--help`; the bench refuses rows it cannot trust and prints how to finish
an interrupted run."""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest
from helpers import COMMIT

import hybridmpc as hm
from hybridmpc.cli import main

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
        ("--out is a file (bench)", ["bench", "--quick", "--out", "{file}"],
         r"--out .*: exists and is not a directory"),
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
                      r"GUROBI is not installed \(installed MIQP solvers: \[.*\]\); "
                      r"`pip install 'hybridmpc\[gurobi\]'`"))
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


