"""Every method returns the costs recorded on the code of an earlier architecture (a regression fixture).

``tests/data/redesign_costs.csv`` was written by ``benchmarks/redesign_fixture.py`` on the code
before the redesign (commit 0da1f27): 200 random states of the paper example, N = 3 ... 6, the
exact and the restricted variant, each solved by every method. The default run checks the first
16 states (two per horizon and variant); ``-m slow`` checks all 200.

One deliberate change since: 'enumerate' with Clarabel polishes its winning sequence's QP with
DAQP (issue 12: Clarabel's tolerances left a cost 2e-6 above the optimum on a literature
problem), so its costs now match the fixture's DAQP enumeration to 1e-9 and are never above its
old Clarabel costs by more than 1e-9 (they were up to 1.4e-9 relative above the DAQP ones).
"""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pandas as pd
import pytest

import hybridmpc as hm

DATA = pd.read_csv(pathlib.Path(__file__).parent / "data" / "redesign_costs.csv", keep_default_na=False)
REL = 1e-9
QUICK = 16


def _check(state: int) -> None:
    rows = DATA[DATA.state == state]
    first = rows.iloc[0]
    problem = hm.examples.seron2005(int(first.horizon), restricted=first.variant == "restricted")
    x0, u_prev = [first.z0, first.xi1, first.xi2], first.u_prev
    for row in rows.itertuples():
        options = ast.literal_eval(row.options)
        if options.get("engine") == "python":  # removed (issue 26): its recorded costs checked on the one engine
            del options["engine"]
        label = f"state {state}, N = {row.horizon} {row.variant}, {row.method} {row.solver} {options}"
        try:
            sol = problem.solve(x0, u_prev, method=row.method, solver=row.solver or None, **options)
        except hm.HybridMPCError as exc:
            assert type(exc).__name__ == row.status, label
            continue
        assert sol.status == row.status, label
        cost = float(row.cost)
        if row.method == "enumerate" and not row.solver:
            assert sol.cost <= cost + REL * max(1.0, abs(cost)), label
            cost = float(rows[(rows.method == "enumerate") & (rows.solver == "daqp")].cost.iloc[0])
        assert abs(sol.cost - cost) <= REL * max(1.0, abs(cost)), f"{label}: {sol.cost!r} != {cost!r}"


def test_fixture_covers_every_method_and_variant():
    assert len(DATA.state.unique()) == 200
    assert set(DATA.method) == set(hm.METHODS)
    assert set(DATA.variant) == {"exact", "restricted"} and set(DATA.horizon) == {3, 4, 5, 6}
    assert np.isfinite(DATA.cost.astype(float)).all()


@pytest.mark.parametrize("state", range(QUICK))
def test_same_cost_as_recorded(state):
    _check(state)


@pytest.mark.slow
@pytest.mark.parametrize("state", range(QUICK, 200))
def test_same_cost_as_recorded_all_states(state):
    _check(state)
