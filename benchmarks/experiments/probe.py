"""Probing on the hull relaxation: remove (stage, mode) whose fixing makes the hull infeasible; repeat."""

import sys
import time
import warnings
from pathlib import Path

import cvxpy as cp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hull_nodes as H  # noqa: E402 (benchmarks/ on the path)

warnings.simplefilter("ignore")


def solve(nb, lo, hi):
    nb.lo.value, nb.hi.value = lo, hi
    try:
        nb.prob.solve(solver="CLARABEL")
    except cp.error.SolverError:
        return -np.inf
    if nb.prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return np.inf
    return nb.prob.value if nb.prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) else -np.inf


def main() -> None:
    """Probe the flip at each horizon of argv[2:] on the relaxation argv[1] (hull, bigm)."""
    for N in [int(a) for a in sys.argv[2:]]:
        problem, x0, u_prev = H.case("ball_and_paddle_flip", N, None)
        nb = H.NodeBound(problem, sys.argv[1], x0, u_prev)
        allowed = np.zeros((N, nb.n_modes), bool)
        for j in range(N):
            for m in nb.allowed[j]:
                allowed[j, m - 1] = True
        t = time.perf_counter()
        n_lp = 0
        verdict = None
        for rnd in range(10):
            removed = 0
            for j in range(N):
                for m in range(nb.n_modes):
                    if not allowed[j, m]:
                        continue
                    lo = np.zeros((N, nb.n_modes))
                    hi = allowed.astype(float)
                    hi[j] = 0.0
                    lo[j, m] = hi[j, m] = 1.0
                    v = solve(nb, lo, hi)
                    n_lp += 1
                    if v == np.inf:
                        allowed[j, m] = False
                        removed += 1
                if not allowed[j].any():
                    verdict = f"infeasible: stage {j} has no mode left (round {rnd})"
                    break
            if verdict or removed == 0:
                break
        verdict = verdict or f"not proven; allowed per stage {allowed.sum(1).tolist()}"
        print(f"N={N} {sys.argv[1]}: {verdict}; {n_lp} relaxations, {time.perf_counter() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main()
