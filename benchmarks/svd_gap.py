"""SVD method (issue #3): open-loop gap to the exact optimum (N = 5) and the closed loop vs RHOptC.

Run: python benchmarks/svd_gap.py 1000   (about 2 min; the README quotes this run)
"""
import time
import numpy as np
import hybridmpc as hm
from hybridmpc.examples import seron2005, SERON2005_X0, SERON2005_U_PREV
from hybridmpc.simulate import simulate
from hybridmpc.control import RecedingHorizonController
from hybridmpc.svd_control import SVDController

import sys
N, n = 5, int(sys.argv[1]) if len(sys.argv) > 1 else 200
p, pr = seron2005(N), seron2005(N, restricted=True)
rng = np.random.default_rng(2024)
gap, gap_r, gap_cheb, t_svd, t_enum = [], [], [], [], []
nfeas = n_notadm = 0
while nfeas < n:
    x0 = np.r_[rng.uniform(-.5, .5), rng.uniform(-2, 2, 2)]; up = rng.uniform(-.5, .5)
    try:
        e = p.solve(x0, up, solver="daqp")
    except hm.InfeasibleError:
        continue
    nfeas += 1
    try:
        s = p.solve(x0, up, method="svd")
    except hm.InfeasibleError:
        n_notadm += 1
        continue
    c = p.solve(x0, up, method="svd", interior="chebyshev")
    er = pr.solve(x0, up)           # RHOptC's solve: restricted 2^N, Clarabel
    gap.append((s.cost - e.cost) / e.cost)
    gap_cheb.append((c.cost - e.cost) / e.cost)
    gap_r.append((s.cost - er.cost) / er.cost)
    t_svd.append(s.solve_time); t_enum.append(er.solve_time)
q = lambda g: f"median {np.median(g):.4f}, mean {np.mean(g):.4f}, 90% {np.quantile(g, .9):.4f}, max {np.max(g):.4f}"
print(f"N = {N}: {nfeas} random states with a feasible exact problem, {n_notadm} not in Z_N")
print("  (V_svd - V_exact)/V_exact, 3^N exact     :", q(gap))
print("  (V_svd - V_restr)/V_restr, 2^N restricted:", q(gap_r))
print("  same, interior='chebyshev' (vs 3^N)      :", q(gap_cheb))
print(f"  median solve_time: svd {np.median(t_svd)*1e3:.1f} ms, enumerate 2^N {np.median(t_enum)*1e3:.1f} ms")

x0, up, steps = SERON2005_X0, SERON2005_U_PREV, 40
frames = {
    "svd": simulate(pr.system, SVDController(pr), x0, up, steps),
    "rhoptc": simulate(pr.system, RecedingHorizonController(pr, "enumerate"), x0, up, steps),
    "rhoptc-3^N": simulate(p.system, RecedingHorizonController(p, "enumerate"), x0, up, steps),
}
for name, f in frames.items():
    y = np.abs(f.y.to_numpy())
    settle = next(k for k in range(steps) if np.all(y[k:] <= 1e-2))
    extra = ""
    if "lyapunov" in f:  # the SVD Algorithm (the RH controllers have a fallback column too)
        L, sc = f.lyapunov.to_numpy(), f.stage_cost.to_numpy()
        extra = (f", fallback steps {int(f.fallback.sum())}/{steps}, "
                 f"min Lyapunov margin {np.min(L[:-1] - L[1:] - sc[:-1]):.2e}")
    print(f"{name:11s} closed-loop cost sum_k x'Qx+Ru^2 = {f.stage_cost.sum():.6f}, "
          f"|y|<=1e-2 from k = {settle}, max|y| k>=20 {y[20:].max():.2e}, "
          f"median solve_time {f.solve_time.median()*1e3:.1f} ms{extra}")
