"""Regenerate every benchmark directory behind README "## Performance", one run after the other.

Run: python benchmarks/regenerate.py                      (all runs, about 22 min on 2 shared cores)
     python benchmarks/regenerate.py --only peers control_step
     python benchmarks/regenerate.py --dry-run            (print the commands, run nothing)

Each run writes into a fresh temporary directory, which replaces ``benchmarks/<name>/`` only
when the run completed (exit code 0, and for the harness ``machine.json`` saying ``completed``),
after the last run (so that every run sees the same work tree: ``machine.json`` records
``dirty``); a failed or interrupted run leaves the committed directory as it was and its partial
output in the temporary directory (the same command on it finishes the rest). Every directory
gets the ``machine.json`` its command writes. Run it on a clean work tree. The times are those
of the runs of commit 3e39b8c (22.3 min in all) with a warm numba cache (a cold one adds about 30 s
to each).

| name | command (``--out DIR --no-progress`` added) | about | feeds in README "## Performance" |
| --- | --- | --- | --- |
| results | ``hybridmpc bench --suite all --repeat 5`` | 7.9 min | the full comparison: open loop, closed loop (step median/p99/max), scaling to N = 20, restricted N = 16 |
| fast_exact | ``hybridmpc bench --suite openloop scaling --horizons 5 10 15 --methods bnb miqp:SCIP miqp:GUROBI:bigm enumerate:daqp --variants exact --instances 15 --time-limit 30 --repeat 5`` | 1.9 min (10.0 min on 2026-12-24: SCIP at N = 15, median 13.5 s a solve) | fast exact control: bnb against CVXPY + Gurobi / SCIP and DAQP enumeration |
| peers | ``hybridmpc bench --suite peers --horizons 5 10`` | 3.2 min | native peers on the paper's problem (gurobipy, DAQP's branch and bound), max/median at N = 10 |
| peers_set | ``hybridmpc bench --suite peers --problem all --horizons 5 10 --instances 5`` | 7.7 min | native peers on the problem set |
| problem_set | ``hybridmpc bench --suite scaling --problem all --horizons 3 5 8 --instances 5 --methods enumerate:daqp bnb miqp:SCIP --time-limit 10`` | 1.5 min | the problem-set table |
| long_horizon | ``hybridmpc bench --suite openloop --horizons 30 --methods bnb --variants exact --instances 20 --repeat 5`` | 5 s | exact N = 30 |
| control_step | ``python benchmarks/control_step.py`` | 5 s | the compiled control step against the full path, and the fixed-work probe (the machine's own max) |

Gurobi: when ``gurobipy`` does not import, the ``miqp:GUROBI...`` method specs are dropped (with
a note); the runs that discover their solvers (results, peers, peers_set) then have no CVXPY +
Gurobi rows and ``skipped`` gurobipy rows.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_exe = Path(sys.executable).with_name("hybridmpc")
BENCH = [str(_exe) if _exe.exists() else "hybridmpc", "bench"]

RUNS: dict[str, list[str]] = {
    "results": BENCH + ["--suite", "all", "--repeat", "5"],
    "fast_exact": BENCH + ["--suite", "openloop", "scaling", "--horizons", "5", "10", "15", "--methods", "bnb",
                           "miqp:SCIP", "miqp:GUROBI:bigm", "enumerate:daqp", "--variants", "exact",
                           "--instances", "15", "--time-limit", "30", "--repeat", "5"],
    "peers": BENCH + ["--suite", "peers", "--horizons", "5", "10"],
    "peers_set": BENCH + ["--suite", "peers", "--problem", "all", "--horizons", "5", "10", "--instances", "5"],
    "problem_set": BENCH + ["--suite", "scaling", "--problem", "all", "--horizons", "3", "5", "8", "--instances",
                            "5", "--methods", "enumerate:daqp", "bnb", "miqp:SCIP", "--time-limit", "10"],
    "long_horizon": BENCH + ["--suite", "openloop", "--horizons", "30", "--methods", "bnb", "--variants", "exact",
                             "--instances", "20", "--repeat", "5"],
    "control_step": [sys.executable, "benchmarks/control_step.py"],
}


def have_gurobi() -> bool:
    try:
        import gurobipy  # noqa: F401
    except Exception:
        return False
    return True


def command(name: str, out: str, gurobi: bool) -> list[str]:
    """The run's command into ``out``; without gurobipy its Gurobi method specs dropped (with a note)."""
    cmd = list(RUNS[name])
    if not gurobi:
        dropped = [t for t in cmd if "GUROBI" in t.upper()]
        if dropped:
            cmd = [t for t in cmd if t not in dropped]
            print(f"note: gurobipy does not import: {name} runs without {' '.join(dropped)}")
        elif cmd[:2] == BENCH:
            print(f"note: gurobipy does not import: {name} has no Gurobi rows (or 'skipped' gurobipy rows)")
    cmd += ["--out", out]
    if cmd[:2] == BENCH:
        cmd.append("--no-progress")
    return cmd


def shown(cmd: list[str]) -> str:
    """The command as a reader would type it (``hybridmpc``, ``python``: no interpreter paths)."""
    return " ".join({BENCH[0]: "hybridmpc", sys.executable: "python"}.get(t, t) for t in cmd)


def dirty() -> bool:
    """Whether tracked files differ from the commit (what machine.json's 'dirty' records)."""
    res = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                         capture_output=True, text=True)
    return bool(res.stdout.strip())


def completed(out: Path) -> bool:
    try:
        machine = json.loads((out / "machine.json").read_text())
    except (OSError, ValueError):
        return False
    runs = machine.get("runs")
    return runs is None or runs[-1].get("status", "completed") == "completed"  # control_step has no runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", choices=list(RUNS), metavar="NAME", help=f"runs among {', '.join(RUNS)}")
    ap.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = ap.parse_args(argv)
    names = args.only or list(RUNS)
    gurobi = have_gurobi()
    if args.dry_run:
        for name in names:
            print(f"{name}: {shown(command(name, 'DIR', gurobi))}  -> benchmarks/{name}/")
        return 0
    if dirty():
        print("note: the work tree has uncommitted changes to tracked files: every machine.json records dirty")
    summary, done = [], []
    for name in names:
        out = Path(tempfile.mkdtemp(prefix=f"regenerate_{name}_")) / name
        cmd = command(name, str(out), gurobi)
        print(f"\n=== {name}: {shown(cmd)}", flush=True)
        t0 = time.perf_counter()
        try:
            rc = subprocess.run(cmd, cwd=ROOT).returncode
        except KeyboardInterrupt:
            rc = "interrupted"
        wall = time.perf_counter() - t0
        ok = rc == 0 and completed(out)
        if ok:
            done.append((name, out))
            verdict = f"benchmarks/{name}/ replaced"
        else:
            verdict = f"FAILED (exit {rc}); benchmarks/{name}/ kept, partial output in {out}"
        print(f"=== {name}: {wall / 60:.1f} min, {'completed' if ok else verdict}", flush=True)
        summary.append((name, wall, ok, verdict))
        if rc == "interrupted":
            break
    # replaced at the end, so that no run sees the others' new files (machine.json's 'dirty')
    for name, out in done:
        target = ROOT / "benchmarks" / name
        shutil.rmtree(target, ignore_errors=True)
        shutil.move(str(out), str(target))
        shutil.rmtree(out.parent, ignore_errors=True)
    print("\nsummary:")
    for name, wall, _ok, verdict in summary:
        print(f"  {name:<13} {wall / 60:6.1f} min  {verdict}")
    print(f"  {'total':<13} {sum(s[1] for s in summary) / 60:6.1f} min")
    return 0 if all(s[2] for s in summary) else 1

if __name__ == "__main__":
    sys.exit(main())
