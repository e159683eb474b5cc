"""Bench layer: the ``hybridmpc bench`` command -- run suites into a directory of CSV tables, plots, machine.json.

Examples
--------
``hybridmpc bench --quick --out /tmp/q`` -- every suite on a small grid (well under a minute).
``hybridmpc bench --suite all --out benchmarks/results --jobs 2`` -- the full run.
``hybridmpc bench --suite scaling --out big --dask tcp://scheduler:8786`` -- on a Dask cluster.
``hybridmpc bench --suite openloop --methods miqp:SCIP:bigm miqp:SCIP:hull --variants exact --out f``
-- compare MIQP formulations (columns formulation, nodes, root_gap).
``hybridmpc bench --suite openloop --problem dead_zone pendulum_wall --out p`` -- other problems of
the set (``--problem all``: every one; default: the paper's seron2005, three problems with --quick).
``hybridmpc bench --suite peers --horizons 5 10 --out peers`` -- bnb against native models of
DAQP's branch and bound and gurobipy (when licensed) and CVXPY + each MIQP solver, every answer
checked against the exact reference (not part of --suite all).

A run stopped at any point (Ctrl-C, kill) keeps every finished row; the same command on the same
``--out`` finishes the rest (it prints that command). Rows of another machine or commit in
``--out`` are not mixed with this run's unless ``--resume`` is given: name a new directory to
regenerate a set of results. Every argument is checked before any work starts (exit code 2).

Every output folder gets a ``README.md``: what each file is and what every column of its tables
means (``hybridmpc bench --explain`` prints the whole glossary, ``--explain closedloop`` one table's).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

__all__ = ["add_parser", "run", "specs_from_args", "explain"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``bench`` subcommand to an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "bench", help="benchmark the methods (CSV tables, summary, plots, machine.json)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", nargs="+", choices=("openloop", "closedloop", "scaling", "peers", "all"),
                   default=["all"], help="suites to run, in one process (default: all = openloop, closedloop, "
                                         "scaling; peers runs only when named)")
    p.add_argument("--problem", "--problems", dest="problem", nargs="+", default=None, metavar="NAME",
                   help="problems of hybridmpc.examples.PROBLEMS to run (seron2005, bemporad_morari1999, "
                        "saturation, dead_zone, pendulum_wall, humanoid_walls, ball_and_paddle, coulomb_friction, "
                        "dc_motor_servo, two_mass_backlash), or 'all' (default: seron2005; with --quick seron2005 "
                        "bemporad_morari1999 dead_zone); or fixed-state benchmarks of "
                        "hybridmpc.examples.BENCHMARKS (ball_and_paddle_flip: its one initial state; not in 'all')")
    p.add_argument("--quick", action="store_true",
                   help="small deterministic grid of every selected suite (< 1 min on 2 cores)")
    p.add_argument("--out", default=None,
                   help="output directory; rerun on it to resume (required unless --explain); every run writes "
                        "README.md there: the folder's files and the columns of its tables")
    p.add_argument("--explain", nargs="*", default=None, metavar="TABLE",
                   help="print the glossary -- what each output file is and what every column of the tables means "
                        "-- and exit without running; TABLE ...: only those tables (openloop, scaling, peers, "
                        "closedloop, closedloop_trajectories, references, summary, ratios); with --out DIR: the "
                        "README.md of that existing folder")
    p.add_argument("--resume", action="store_true",
                   help="add rows to an --out that holds rows of another machine or commit (machine.json lists "
                        "every run); without it such an --out is refused")
    p.add_argument("--jobs", type=int, default=1, help="worker processes on this machine (default 1)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run the tasks on the Dask scheduler at ADDRESS (e.g. tcp://host:8786)")
    p.add_argument("--horizons", type=int, nargs="+", default=None,
                   help="horizons N (override every selected suite's grid)")
    p.add_argument("--methods", nargs="+", default=None,
                   help="methods as name or name:solver (e.g. enumerate:daqp miqp:SCIP svd bnb linear); miqp "
                        "also as miqp:solver:formulation with formulation bigm (default), bigm-lp or hull "
                        "(e.g. miqp:SCIP:hull; miqp::hull for every installed MIQP solver); "
                        "default: every registered method with each installed solver; peers suite: bnb, "
                        "enumerate, miqp[:solver] and the native peers daqp-bnb and gurobipy (default: all of them)")
    p.add_argument("--variants", nargs="+", choices=("exact", "restricted"), default=None,
                   help="problem variants (default: both; restricted, the paper's 2^N set, exists for "
                        "seron2005 only)")
    p.add_argument("--instances", type=int, default=None, help="initial states per configuration")
    p.add_argument("--time-limit", type=float, default=None,
                   help="per-solve time limit in seconds (scaling and peers suites; default 10, 5 with --quick "
                        "for scaling)")
    p.add_argument("--steps", type=int, default=None, help="closed-loop steps T (default 40, 10 with --quick)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled initial states (default 0)")
    p.add_argument("--sequence-cap", type=int, default=None,
                   help="skip enumeration-like methods above this many mode sequences (default 3^8)")
    p.add_argument("--repeat", type=int, default=None,
                   help="timed solves per open-loop instance, at most (median kept); repeats stop after "
                        "0.05 s on the instance, so only fast solves are repeated (default 1; peers: 20 "
                        "within 1 s, the row keeps their median, p95 and max)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="no PNG plots")
    p.add_argument("--verbose-solvers", action="store_true", help="let native solvers print")
    return p


def specs_from_args(args: argparse.Namespace) -> list:
    """The :class:`~hybridmpc.bench.suites.SuiteSpec` list a parsed command line asks for."""
    from .suites import SUITES, default_spec

    suites = [args.suite] if isinstance(args.suite, str) else list(args.suite)
    names = tuple(dict.fromkeys(n for s in suites for n in (SUITES if s == "all" else (s,))))
    out = []
    for name in names:
        out.append(default_spec(
            name, quick=args.quick, horizons=args.horizons, instances=args.instances, methods=args.methods,
            variants=args.variants, seed=args.seed, steps=args.steps,
            time_limit=args.time_limit if name in ("scaling", "peers") else None, sequence_cap=args.sequence_cap,
            repeat=args.repeat, problems=getattr(args, "problem", None)))
    return out


def _check_numbers(args: argparse.Namespace) -> None:
    """The numeric arguments, before any work (argparse checks only their types)."""
    from ..errors import ModelError

    def positive(flag: str, value, allow_none: bool = True) -> None:
        if value is None and allow_none:
            return
        if value is None or not value > 0:
            raise ModelError(f"{flag}: expected a positive number, got {value}")

    positive("--jobs", args.jobs, allow_none=False)
    positive("--instances", args.instances)
    positive("--steps", args.steps)
    positive("--time-limit", args.time_limit)
    positive("--sequence-cap", args.sequence_cap)
    positive("--repeat", args.repeat)
    if args.seed < 0:
        raise ModelError(f"--seed: expected a non-negative integer, got {args.seed}")
    for h in args.horizons or []:
        positive("--horizons", h)
    if args.dask is not None:
        import importlib.util

        if importlib.util.find_spec("distributed") is None:
            raise ModelError("--dask: Dask is not installed; `pip install 'hybridmpc[dask]'` provides it")


def explain(tables: Sequence[str] = (), out: str | None = None) -> int:
    """Print the glossary (``hybridmpc bench --explain``): every file and table, or only
    ``tables``; with ``out`` (an existing output folder) the README.md of that folder. 0; a
    :class:`~hybridmpc.ModelError` for an unknown table or a missing folder (exit code 2)."""
    from pathlib import Path

    from ..errors import ModelError
    from .glossary import TABLES, readme, text

    unknown = [t for t in tables if t.removesuffix(".csv") not in TABLES]
    if unknown:
        raise ModelError(f"--explain: unknown table(s) {unknown}; tables: {list(TABLES)}")
    if out is not None:
        if not Path(out).is_dir():
            raise ModelError(f"--explain --out {out}: not a folder (a finished or running bench writes one)")
        print(readme(out), end="")
        return 0
    print(text([t.removesuffix(".csv") for t in tables] or None), end="")
    return 0


def run(args: argparse.Namespace, argv: Sequence[str] | None = None) -> int:
    """Run ``hybridmpc bench``; 0 on success, 2 for a bad argument (checked before any work), 130
    when interrupted (the message gives the command that finishes the rest).

    ``argv``: the command line after the program name (default ``sys.argv[1:]``).
    """
    import shlex

    from .report import check_provenance
    from .runner import run_benchmark
    from .store import check_out

    argv = list(sys.argv[1:] if argv is None else argv)
    if getattr(args, "explain", None) is not None:
        return explain(args.explain, args.out)
    if args.out is None:
        from ..errors import ModelError

        raise ModelError("--out: required (the output directory), unless --explain")
    check_out(args.out)
    _check_numbers(args)
    specs = specs_from_args(args)  # methods and their solvers (installed ones), formulations, grids
    check_provenance(args.out, args.resume)
    t0 = time.perf_counter()
    try:
        res = run_benchmark(args.out, specs, jobs=args.jobs, dask=args.dask, progress=not args.no_progress,
                            quiet=not args.verbose_solvers, plots=not args.no_plots, argv=["hybridmpc", *argv],
                            resume=args.resume)
    except KeyboardInterrupt:
        print(f"\nhybridmpc bench: interrupted after {time.perf_counter() - t0:.1f} s; the finished rows are kept "
              f"in {args.out}; to finish the rest, run: {shlex.join(['hybridmpc', *argv])}", file=sys.stderr)
        return 130
    print(f"hybridmpc bench: {res.ran} rows run, {res.resumed} already done, {res.skipped} skipped, "
          f"{res.references} references ({res.backend}) in {res.wall_time:.1f} s")
    for name, path in res.files.items():
        print(f"  {name:20s} {path}")
    return 0
