"""Backward-reachable boxes of the terminal set as node-bound cuts (experiment)."""

import sys
import time
from pathlib import Path

import cvxpy as cp
import numpy as np
from scipy.optimize import linprog

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hull_nodes as H  # noqa: E402 (benchmarks/ on the path)


def backward_boxes(working, N):
    sysm = working.system
    nx = working.x_lo.shape[0]
    xlo, xhi = np.asarray(working.x_lo, float), np.asarray(working.x_hi, float)
    ulo, uhi = np.asarray(working.u_lo, float), np.asarray(working.u_hi, float)
    T = working.terminal
    boxes = [None] * (N + 1)
    # B_N: the terminal set within the bounds, as a box (T = I: {0})
    if T is not None and np.allclose(T, np.eye(nx)):
        boxes[N] = (np.zeros(nx), np.zeros(nx))
    else:
        boxes[N] = (xlo.copy(), xhi.copy())
    n_lp = 0
    for j in range(N - 1, -1, -1):
        blo, bhi = boxes[j + 1]
        lo, hi = np.full(nx, np.inf), np.full(nx, -np.inf)
        for mode in sysm.modes:
            A, B, c = mode.A, mode.Bm, mode.c
            nu = B.shape[1]
            # z = (x, u); A x + B u + c in [blo, bhi]; Ex x + Eu u <= e
            Aub = np.vstack([np.hstack([A, B]), -np.hstack([A, B]), np.hstack([mode.Ex, mode.Eum])])
            bub = np.concatenate([bhi - c, c - blo, mode.e])
            bnds = list(zip(np.r_[xlo, ulo], np.r_[xhi, uhi]))
            bnds = [(None if not np.isfinite(a) else a, None if not np.isfinite(b) else b) for a, b in bnds]
            for i in range(nx):
                for sgn in (1, -1):
                    cost = np.zeros(nx + nu)
                    cost[i] = sgn
                    r = linprog(cost, A_ub=Aub, b_ub=bub, bounds=bnds, method="highs")
                    n_lp += 1
                    if r.status == 2:
                        break  # mode infeasible
                    if r.status != 0:
                        v = -np.inf if sgn == 1 else np.inf
                    else:
                        v = r.fun * sgn
                    if sgn == 1:
                        lo[i] = min(lo[i], v)
                    else:
                        hi[i] = max(hi[i], v)
                else:
                    continue
                break
        boxes[j] = (np.maximum(lo, xlo), np.minimum(hi, xhi))
    return boxes, n_lp


class NB(H.NodeBound):
    def __init__(self, problem, formulation, x0, u_prev=None, boxes=True):
        super().__init__(problem, formulation, x0, u_prev)
        theta = problem.theta(x0, u_prev)
        working = problem.working_at(problem.unit_for(theta))
        t = time.perf_counter()
        self.boxes, n_lp = backward_boxes(working, self.N)
        print(f"boxes: {n_lp} LPs in {time.perf_counter() - t:.2f} s")
        for j in (0, 1, self.N // 2, self.N - 1):
            print(f"  B_{j}: width {np.round(self.boxes[j][1] - self.boxes[j][0], 3)}")
        if boxes:
            var = {v.name(): v for v in self.prob.variables()}
            x = var["x"]
            extra = []
            for j in range(1, self.N + 1):
                lo, hi = self.boxes[j]
                if np.any(lo > hi + 1e-9):
                    print(f"  empty box at stage {j}")
                fl, fh = np.isfinite(lo), np.isfinite(hi)
                extra += [x[j][fl] >= lo[fl] - 1e-7, x[j][fh] <= hi[fh] + 1e-7]
            self.prob = cp.Problem(self.prob.objective, self.prob.constraints + extra)


name, N = sys.argv[1], int(sys.argv[2])
formulation = sys.argv[3] if len(sys.argv) > 3 else "bigm"
problem, x0, u_prev = H.case(name, N, None)
nb = NB(problem, formulation, x0, u_prev)
t = time.perf_counter()
res = H.search(nb, float("nan"), 20000, 600)
print(
    f"{name} N={N} {formulation}+boxes: nodes {res['nodes']} capped '{res['capped']}' root {res['root_bound']} "
    f"{time.perf_counter() - t:.1f} s",
    flush=True,
)
