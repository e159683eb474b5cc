"""Forward-backward reachability boxes for the flip: does box propagation prove infeasibility?"""

import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hull_nodes as H  # noqa: E402 (benchmarks/ on the path)

warnings.simplefilter("ignore")


def lp_box(mode, xlo, xhi, ulo, uhi, ylo, yhi, which):
    """Box of x (which='pre') or y = f(x, u) (which='post') over {(x, u) in the region, x in [xlo, xhi],
    u in U, y in [ylo, yhi]}."""
    A, B, c = mode.A, mode.Bm, mode.c
    nx, nu = B.shape
    Aub = np.vstack([np.hstack([A, B]), -np.hstack([A, B]), np.hstack([mode.Ex, mode.Eum])])
    bub = np.concatenate([yhi - c, c - ylo, mode.e])
    bnds = list(zip(np.r_[xlo, ulo], np.r_[xhi, uhi]))
    lo, hi = np.full(nx, np.inf), np.full(nx, -np.inf)
    n = 0
    for i in range(nx):
        for sgn in (1, -1):
            cost = np.zeros(nx + nu)
            if which == "pre":
                cost[i] = sgn
                off = 0.0
            else:
                cost[:nx] = sgn * A[i]
                cost[nx:] = sgn * B[i]
                off = c[i]
            r = linprog(cost, A_ub=Aub, b_ub=bub, bounds=bnds, method="highs")
            n += 1
            if r.status == 2:
                return None, n
            v = sgn * r.fun + off if r.status == 0 else -sgn * np.inf
            if sgn == 1:
                lo[i] = v
            else:
                hi[i] = v
    return (lo, hi), n


def propagate(problem, x0, rounds=4):
    N = problem.horizon
    s = problem.system
    xlo, xhi = np.asarray(problem.hard_x_lo, float), np.asarray(problem.hard_x_hi, float)
    ulo, uhi = np.asarray(problem.u_lo, float), np.asarray(problem.u_hi, float)
    box = [(xlo.copy(), xhi.copy()) for _ in range(N + 1)]
    box[0] = (x0.copy(), x0.copy())
    box[N] = (np.zeros_like(xlo), np.zeros_like(xhi))  # x_N = 0
    n_lp = 0
    for rnd in range(rounds):
        changed = 0.0
        for direction in ("fwd", "bwd"):
            js = range(N) if direction == "fwd" else range(N - 1, -1, -1)
            for j in js:
                lo_acc, hi_acc = None, None
                for mode in s.modes:
                    res, n = lp_box(mode, *box[j], ulo, uhi, *box[j + 1], "post" if direction == "fwd" else "pre")
                    n_lp += n
                    if res is None:
                        continue
                    lo_acc = res[0] if lo_acc is None else np.minimum(lo_acc, res[0])
                    hi_acc = res[1] if hi_acc is None else np.maximum(hi_acc, res[1])
                if lo_acc is None:
                    return f"empty at stage {j} ({direction}, round {rnd})", n_lp
                k = j + 1 if direction == "fwd" else j
                nlo, nhi = np.maximum(box[k][0], lo_acc), np.minimum(box[k][1], hi_acc)
                if np.any(nlo > nhi + 1e-9):
                    return f"empty box at stage {k} ({direction}, round {rnd})", n_lp
                changed = max(changed, float(np.max((box[k][1] - box[k][0]) - (nhi - nlo))))
                box[k] = (nlo, np.maximum(nhi, nlo))
        if changed < 1e-9:
            return f"fixpoint after {rnd + 1} rounds (feasible boxes)", n_lp
    return f"boxes after {rounds} rounds, not empty", n_lp


for N in [int(a) for a in sys.argv[1:]]:
    problem, x0, _ = H.case("ball_and_paddle_flip", N, None)
    t = time.perf_counter()
    verdict, n = propagate(problem, np.asarray(x0, float))
    print(f"N={N}: {verdict}; {n} LPs, {time.perf_counter() - t:.2f} s", flush=True)
