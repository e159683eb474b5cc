"""Per-state answers of method 'bnb': cost, status, nodes and engine, for comparing a change against a baseline.

The states: the 200 of ``tests/data/redesign_costs.csv`` on the paper's problem
(``examples.seron2005(N)``) at N = 5 and 10, and the first ``--per-problem`` states of
``bench.problems.sample_instances`` on every problem of ``examples.PROBLEMS`` at its default
horizon. Usage::

    python benchmarks/bnb_baseline.py /tmp/bnb_baseline.csv           # record
    python benchmarks/bnb_baseline.py /tmp/bnb_after.csv --compare /tmp/bnb_baseline.csv

``--compare`` prints the rows whose cost differs by more than 1e-9 relative, whose status
differs, or whose node count changed.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np
import pandas as pd

import hybridmpc as hm
from hybridmpc.bench.problems import sample_instances

FIXTURE = pathlib.Path(__file__).resolve().parent.parent / "tests" / "data" / "redesign_costs.csv"


def _row(label, N, state, problem, x0, u_prev):
    try:
        sol = problem.solve(x0, u_prev, method="bnb")
    except hm.HybridMPCError as exc:
        return dict(problem=label, N=N, state=state, cost=np.nan, status=type(exc).__name__, nodes=-1, engine="")
    return dict(problem=label, N=N, state=state, cost=sol.cost, status=sol.status, nodes=sol.extra["nodes"],
                engine=sol.extra["engine"])


def rows(per_problem: int = 5):
    """Every row of the table (a generator of dicts)."""
    states = pd.read_csv(FIXTURE, keep_default_na=False).drop_duplicates("state").sort_values("state")
    for N in (5, 10):
        problem = hm.examples.seron2005(N)
        for s in states.itertuples():
            yield _row("seron2005", N, int(s.state), problem, [s.z0, s.xi1, s.xi2], s.u_prev)
    for name, factory in hm.examples.PROBLEMS.items():
        problem = factory()
        for i, inst in enumerate(sample_instances(per_problem, problem=name)):
            yield _row(f"set:{name}", problem.horizon, i, problem, inst.x0, inst.u_prev)


def compare(after: pd.DataFrame, before: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``after`` that differ from ``before`` (cost beyond 1e-9 relative, status, nodes)."""
    m = after.merge(before, on=["problem", "N", "state"], suffixes=("", "_before"))
    assert len(m) == len(before) == len(after), (len(m), len(before), len(after))
    tol = 1e-9 * np.maximum(1.0, m.cost_before.abs())
    bad_cost = ~((m.cost - m.cost_before).abs() <= tol) & ~(m.cost.isna() & m.cost_before.isna())
    return m[bad_cost | (m.status != m.status_before) | (m.nodes != m.nodes_before)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("--per-problem", type=int, default=5)
    ap.add_argument("--compare", default=None, help="a baseline CSV to compare against")
    args = ap.parse_args()
    table = pd.DataFrame(list(rows(args.per_problem)))
    table.to_csv(args.out, index=False, float_format="%.17g")
    print(f"{len(table)} rows -> {args.out}; engines: {table.engine.value_counts().to_dict()}")
    if args.compare:
        diff = compare(table, pd.read_csv(args.compare, keep_default_na=False))
        print(f"{len(diff)} rows differ" + ("" if diff.empty else ":\n" + diff.to_string()))


if __name__ == "__main__":
    main()
