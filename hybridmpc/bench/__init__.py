"""Benchmark harness: MIQP vs enumeration vs SVD (and any later method) on gap and solve time.

Library use::

    from hybridmpc.bench import default_spec, run_benchmark
    run_benchmark("out", [default_spec("openloop", quick=True)])

Command line: ``hybridmpc bench --suite all --out DIR`` (see :mod:`hybridmpc.bench.cli` and
``benchmarks/README.md`` for the suites, the CSV columns and the gap's epsilon).
"""

from .runner import (CLOSED_COLUMNS, KEY_COLUMNS, OPEN_COLUMNS, REF_COLUMNS, TIMING_COLUMNS, TRAJ_COLUMNS,
                     BenchResult, CsvStore, gap, run_benchmark, run_task)
from .suites import (EPS, SETTLE_TOL, SEQUENCE_CAP, SUITES, VARIANTS, Instance, MethodConfig, SuiteSpec, Task,
                     available_methods, default_spec, plan_suite, sample_instances)

__all__ = [
    "run_benchmark", "run_task", "BenchResult", "CsvStore", "gap", "default_spec", "plan_suite",
    "sample_instances", "available_methods", "SuiteSpec", "Task", "MethodConfig", "Instance",
    "EPS", "SETTLE_TOL", "SEQUENCE_CAP", "SUITES", "VARIANTS", "OPEN_COLUMNS", "CLOSED_COLUMNS",
    "REF_COLUMNS", "TRAJ_COLUMNS", "TIMING_COLUMNS", "KEY_COLUMNS",
]
