"""The perspective of the cost on the convex hull's copies as a node bound (experiment, issue #27).

The hull relaxation of ``hybridmpc.mld`` ('hull') charges the cost (13) on the aggregated ``x_j``,
``u_j``; the perspective formulation of Marcucci & Tedrake (2019) charges each mode's copy the
perspective of the stage cost (``hull_nodes.perspective_objective``): a valid, tighter bound, an
SOCP per node. For each ``ball_and_paddle`` state of the harness: bnb's
answer (front door), then along its optimal modes the bound with stages ``0 .. k-1`` fixed, over
the optimum, for bnb's node QP (rebuilt, ``benchmarks/flip.py``), the hull and its perspective;
``--search`` also runs ``hull_nodes.search`` (the optimum as incumbent) with the perspective bound.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/experiments/perspective.py 10 0 1 2 3 4
    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/experiments/perspective.py 10 2 4 --search
"""

import argparse
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import flip as F  # noqa: E402 (benchmarks/ on the path)
import hull_nodes as H  # noqa: E402

warnings.simplefilter("ignore")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("horizon", type=int)
    ap.add_argument("states", type=int, nargs="+")
    ap.add_argument("--search", action="store_true")
    ap.add_argument("--max-nodes", type=int, default=5000)
    ap.add_argument("--time-limit", type=float, default=600.0)
    a = ap.parse_args()
    for s in a.states:
        problem, x0, u_prev = H.case("ball_and_paddle", a.horizon, s)
        ans = H.bnb_answer(problem, x0, u_prev)
        opt, modes = ans["optimum"], ans["modes"]
        hull = H.NodeBound(problem, "hull", x0, u_prev)
        persp = H.NodeBound(problem, "hull", x0, u_prev, perspective=True)
        print(f"state {s}: optimum {opt:.6g}, bnb {ans['bnb_nodes']} nodes, {ans['bnb_ms']:.1f} ms", flush=True)
        if modes is None:
            print(f"  root: hull {hull.bound(()):.4f}, perspective {persp.bound(()):.4f}")
            continue
        rows = []
        for k in range(a.horizon + 1):
            b = F.bnb_relaxation(problem, modes, k, x0)[0]
            t = time.perf_counter()
            ph = persp.bound(modes[:k])
            rows.append((k, b / opt, hull.bound(modes[:k]) / opt, ph / opt, time.perf_counter() - t))
        print("  k   bnb/opt  hull/opt  persp/opt  (persp s)")
        for k, b, h, ph, t in rows:
            print(f"  {k:2d}  {b:7.3f}  {h:8.3f}  {ph:9.3f}  ({t:.3f})")
        if a.search:
            out = H.search(persp, opt, a.max_nodes, a.time_limit)
            print(f"  perspective search: {out}", flush=True)


if __name__ == "__main__":
    main()
