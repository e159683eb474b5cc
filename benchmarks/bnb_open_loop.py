"""Open-loop 'bnb' solve times on the paper's problem, for comparing commits of the search.

Run: python benchmarks/bnb_open_loop.py          (about 30 s after compilation)

For N = 10 and 20: ``BnBSolver(seron2005(N))`` (the persistent solver, compiled step, no
previous plan) at the 20 harness states (``hybridmpc.bench.suites.sample_instances``), each
timed 5 times, the fastest kept; prints the median and max over the states and the node counts.
Then the restricted problem at N = 16 through ``problem.solve`` at 5 states (one solve each).
Run it on two commits (e.g. two ``git worktree`` checkouts with ``PYTHONPATH`` and a fresh
``NUMBA_CACHE_DIR`` each) to compare them; the machine is shared, so compare runs made back to
back.
"""
from __future__ import annotations

import time

import numpy as np

import hybridmpc as hm
from hybridmpc.bench.suites import sample_instances
from hybridmpc.methods.bnb import BnBSolver


def main() -> None:
    for N in (10, 20):
        problem = hm.examples.seron2005(N)
        solver = BnBSolver(problem)
        times, nodes = [], []
        for inst in sample_instances(20):
            solver(inst.x0, inst.u_prev)
            best = np.inf
            for _ in range(5):
                t0 = time.perf_counter()
                sol = solver(inst.x0, inst.u_prev)
                best = min(best, time.perf_counter() - t0)
            times.append(best * 1e3)
            nodes.append(sol.extra["nodes"])
        times = np.array(times)
        print(f"N = {N}: median {np.median(times):.3f} ms, max {times.max():.3f} ms; "
              f"nodes median {int(np.median(nodes))}, max {max(nodes)}")
    problem = hm.examples.seron2005(16, restricted=True)
    times = []
    for inst in sample_instances(5):
        t0 = time.perf_counter()
        problem.solve(inst.x0, inst.u_prev, method="bnb")
        times.append(time.perf_counter() - t0)
    print(f"restricted N = 16: median {np.median(times) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
