"""The front door against the persistent solver: ``problem.solve(x0, u_prev, method='bnb')`` vs ``BnBSolver``.

On the paper's problem (``examples.seron2005(N)``) at N = 5 and 10, over the same states
(``bench.problems.sample_instances``), in one process, the two calls alternated state by state
(each the fastest of ``--repeat`` calls), printing the medians and their ratio::

    python benchmarks/bnb_front_door.py [--states 100] [--repeat 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import hybridmpc as hm
from hybridmpc.bench.problems import sample_instances
from hybridmpc.methods.bnb import BnBSolver


def _fastest(call, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
    return best


def measure(N: int, states: int, repeat: int) -> tuple[float, float]:
    """Median seconds of the front door and of :class:`BnBSolver` at horizon ``N``."""
    problem = hm.examples.seron2005(N)
    solver = BnBSolver(problem)
    insts = sample_instances(states)
    for inst in insts[:3]:  # compiled code loaded, caches built
        problem.solve(inst.x0, inst.u_prev, method="bnb")
        solver(inst.x0, inst.u_prev)
    front, persistent = [], []
    for inst in insts:
        front.append(_fastest(lambda: problem.solve(inst.x0, inst.u_prev, method="bnb"), repeat))
        persistent.append(_fastest(lambda: solver(inst.x0, inst.u_prev), repeat))
    return float(np.median(front)), float(np.median(persistent))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--states", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    for N in (5, 10):
        f, p = measure(N, args.states, args.repeat)
        print(f"N = {N:2d}: problem.solve {1e3 * f:.4f} ms, BnBSolver {1e3 * p:.4f} ms, ratio {f / p:.2f}")


if __name__ == "__main__":
    main()
