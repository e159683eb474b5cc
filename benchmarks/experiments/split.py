"""Probing below fixed first stages: for each mode pair of stages 0..d-1 (allowed after probing), probe the rest."""

import itertools
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hull_nodes as H  # noqa: E402
import numpy as np  # noqa: E402
from probe import solve  # noqa: E402 (the relaxation re-solved with lo <= delta <= hi)

warnings.simplefilter("ignore")


N, d = int(sys.argv[1]), int(sys.argv[2])
problem, x0, u_prev = H.case("ball_and_paddle_flip", N, None)
nb = H.NodeBound(problem, "hull", x0, u_prev)
nm = nb.n_modes
n = 0


def probe(allowed, fixed):
    """probing rounds with 'fixed' stages forced; returns allowed or None (infeasible)."""
    global n
    allowed = allowed.copy()
    for j, m in fixed.items():
        allowed[j] = False
        allowed[j, m] = True
    while True:
        removed = 0
        for j in range(N):
            if j in fixed:
                continue
            for m in np.flatnonzero(allowed[j]):
                lo = np.zeros((N, nm))
                hi = allowed.astype(float)
                for jj, mm in fixed.items():
                    lo[jj, mm] = 1.0
                hi[j] = 0.0
                lo[j, m] = hi[j, m] = 1.0
                n += 1
                if solve(nb, lo, hi) == np.inf:
                    allowed[j, m] = False
                    removed += 1
            if not allowed[j].any():
                return None
        # also check the fixed combination itself
        lo = np.zeros((N, nm))
        hi = allowed.astype(float)
        for jj, mm in fixed.items():
            lo[jj, mm] = 1.0
        n += 1
        if solve(nb, lo, hi) == np.inf:
            return None
        if removed == 0:
            return allowed


t = time.perf_counter()
root = probe(np.ones((N, nm), bool), {})
print("root", None if root is None else root.sum(1).tolist(), n, f"{time.perf_counter() - t:.1f} s", flush=True)
open_ = []
if root is not None:
    for combo in itertools.product(*[np.flatnonzero(root[j]) for j in range(d)]):
        r = probe(root, dict(enumerate(combo)))
        if r is not None:
            open_.append((combo, r.sum(1).tolist()))
        print(
            combo, "infeasible" if r is None else r.sum(1).tolist(), n, f"{time.perf_counter() - t:.1f} s", flush=True
        )
print(f"N={N} d={d}: {len(open_)} open; {n} LPs, {time.perf_counter() - t:.1f} s")
