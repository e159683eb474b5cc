"""Bench layer: the benchmark harness -- every registered method on gap and solve time.

Modules: :mod:`.suites` (what is measured, as tasks), :mod:`.problems` (the problem set:
variants, sampled instances), :mod:`.configs` (methods and solvers from ``--methods``),
:mod:`.peers` (native models of other tools, the ``peers`` suite), :mod:`.worker` (one task in a worker),
:mod:`.backends` (serial, process pool, Dask), :mod:`.store` (the CSV files, resumable),
:mod:`.runner` (:func:`run_benchmark`: scheduling and resume), :mod:`.report` (tables,
machine.json), :mod:`.plots` (the figures), :mod:`.glossary` (what every file and column means:
the output folder's ``README.md``, ``hybridmpc bench --explain``), :mod:`.cli` (``hybridmpc bench``).
Row statuses are the names of :mod:`hybridmpc.status`.

Library use::

    from hybridmpc.bench import default_spec, run_benchmark
    run_benchmark("out", [default_spec("openloop", quick=True)])

Command line: ``hybridmpc bench --suite all --out DIR`` (see :mod:`hybridmpc.bench.cli` and
``benchmarks/README.md`` for the suites, the CSV columns and the gap's epsilon).
"""

from .runner import (CLOSED_COLUMNS, KEY_COLUMNS, OPEN_COLUMNS, REF_COLUMNS, TIMING_COLUMNS, TRAJ_COLUMNS,
                     BenchResult, CsvStore, gap, run_benchmark, run_task)
from .suites import (EPS, EXTRA_SUITES, SETTLE_TOL, SEQUENCE_CAP, SUITES, VARIANTS, Instance, MethodConfig, SuiteSpec,
                     Task, available_methods, default_spec, plan_suite, sample_instances)

__all__ = [
    "run_benchmark", "run_task", "BenchResult", "CsvStore", "gap", "default_spec", "plan_suite",
    "sample_instances", "available_methods", "SuiteSpec", "Task", "MethodConfig", "Instance",
    "EPS", "SETTLE_TOL", "SEQUENCE_CAP", "SUITES", "EXTRA_SUITES", "VARIANTS", "OPEN_COLUMNS", "CLOSED_COLUMNS",
    "REF_COLUMNS", "TRAJ_COLUMNS", "TIMING_COLUMNS", "KEY_COLUMNS",
]
