"""The root relaxation of the convex hull on the flip at N = 8 .. 20, and its children at depth 1 (experiment)."""

import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hull_nodes as H  # noqa: E402 (benchmarks/ on the path)

warnings.simplefilter("ignore")

for N in (8, 10, 12, 15, 20):
    problem, x0, u_prev = H.case("ball_and_paddle_flip", N, None)
    t = time.perf_counter()
    nb = H.NodeBound(problem, "hull", x0, u_prev)
    tb = time.perf_counter() - t
    t = time.perf_counter()
    v = nb.bound(())
    ts = time.perf_counter() - t
    kids = []
    if np.isfinite(v):
        for m in nb.allowed[0]:
            kids.append(nb.bound((m,)))
    print(
        f"N={N}: root hull {v:.6g} (build {tb:.2f} s, solve {ts * 1e3:.0f} ms, vars {nb.variables} "
        f"rows {nb.rows}); depth-1 {np.round(kids, 4)}",
        flush=True,
    )
