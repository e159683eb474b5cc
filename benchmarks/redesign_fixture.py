"""Record every method's cost on 200 random states of the paper example (N = 3..6, both variants).

Run once before the architecture redesign (issue 11); ``tests/test_recorded_costs.py`` checks
that the redesigned library returns the same costs to 1e-9 relative.

    python benchmarks/redesign_fixture.py tests/data/redesign_costs.csv
"""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd

import hybridmpc as hm
from hybridmpc.errors import HybridMPCError

METHODS = [("enumerate", None, {}), ("enumerate", "daqp", {}), ("bnb", None, {}),
           ("miqp", None, {}), ("svd", None, {})]


def states(n: int, seed: int = 11) -> list[tuple[list[float], float]]:
    """``n`` states ``(x0, u_prev)`` with ``z0`` in the band that ``u_prev`` allows."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        xi = rng.uniform(-2.0, 2.0, size=2)
        z0 = rng.uniform(-1.0, 1.0)
        u_prev = rng.uniform(z0 - 0.3, z0 + 0.3)
        out.append(([round(float(z0), 6), *map(lambda v: round(float(v), 6), xi)], round(float(u_prev), 6)))
    return out


def main(path: str) -> None:
    rows = []
    combos = [(N, v) for N in (3, 4, 5, 6) for v in ("exact", "restricted")]
    all_states = states(200)
    for i, (x0, u_prev) in enumerate(all_states):
        N, variant = combos[i % len(combos)]
        problem = hm.examples.seron2005(N, restricted=variant == "restricted")
        for method, solver, opts in METHODS:
            try:
                sol = problem.solve(x0, u_prev, method=method, solver=solver, **opts)
                cost, status = sol.cost, sol.status
            except HybridMPCError as exc:
                cost, status = np.nan, type(exc).__name__
            rows.append(dict(state=i, horizon=N, variant=variant, z0=x0[0], xi1=x0[1], xi2=x0[2],
                             u_prev=u_prev, method=method, solver=solver or "", options=repr(opts),
                             cost=cost, status=status))
    pd.DataFrame(rows).to_csv(path, index=False, float_format="%.17g")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tests/data/redesign_costs.csv")
