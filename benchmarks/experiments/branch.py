"""Branching experiment: stage order vs most-ambiguous stage (bigm relaxation = bnb's bound)."""

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hull_nodes as H  # noqa: E402 (benchmarks/ on the path)


class NB(H.NodeBound):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.delta = [v for v in self.prob.variables() if v.name() == "delta"][0]

    def fixed(self, fix):
        """The bound with the stages of ``fix`` fixed, and the relaxed binaries where it is finite."""
        value = self.bound_fixed(fix)
        return value, (np.array(self.delta.value) if np.isfinite(value) else None)


def pick(rule, fix, delta, N, allowed):
    free = [j for j in range(N) if j not in fix]
    if rule == "order" or delta is None:
        return free[0]
    amb = [(1 - max(delta[j][m - 1] for m in allowed[j]), -j) for j in free]
    if rule == "ambiguous":
        a, mj = max(amb)
        return -mj if a > 1e-6 else free[0]
    if rule == "first-fractional":
        for j in free:
            if 1 - max(delta[j][m - 1] for m in allowed[j]) > 1e-6:
                return j
        return free[0]


def search(nb, optimum, rule, max_nodes=30000):
    cut = optimum - H.REL * abs(optimum) if np.isfinite(optimum) else np.inf
    v, d = nb.fixed({})
    nodes = 1
    stack = [({}, v, d)] if v < cut else []
    while stack and nodes < max_nodes:
        fix, _, d = stack.pop()
        j = pick(rule, fix, d, nb.N, nb.allowed)
        kids = []
        for m in nb.allowed[j]:
            c = dict(fix)
            c[j] = m
            v, dd = nb.fixed(c)
            nodes += 1
            if v >= cut or len(c) == nb.N:
                continue
            kids.append((v, c, dd))
        kids.sort(key=lambda t: -t[0])
        stack.extend((c, v, dd) for v, c, dd in kids)
    return nodes


name, N = sys.argv[1], int(sys.argv[2])
states = [int(s) for s in sys.argv[3].split(",")] if len(sys.argv) > 3 else [None]
for st in states:
    problem, x0, u_prev = H.case(name, N, st)
    ans = H.bnb_answer(problem, x0, u_prev)
    nb = NB(problem, "bigm", x0, u_prev)
    for rule in ("order", "ambiguous", "first-fractional"):
        t = time.perf_counter()
        n = search(nb, ans["optimum"], rule)
        print(
            f"{name} N={N} state={st} {rule:17s} nodes {n:6d} ({time.perf_counter() - t:.1f} s) bnb {ans['bnb_nodes']}",
            flush=True,
        )
