"""SVD method (issues #3, #15): open-loop gap to the exact optimum (N = 5) per interior rule; closed loop vs RHOptC.

Run: python benchmarks/svd_gap.py 1000   (about 1 min; the README and docs/svd.md quote this run)

States: z0 ~ U[-0.5, 0.5], xi0 ~ U[-2, 2]^2, u_prev ~ U[-0.5, 0.5] (seed 2024), kept when the
exact 3^N problem is feasible. ``benchmarks/svd_speed.py`` measures speed (against enumerating
the same QPs) and gap at N = 5, 8, 12 on the harness's states.
"""
import sys

import numpy as np

import hybridmpc as hm
from hybridmpc.control import RecedingHorizonController
from hybridmpc.examples import SERON2005_U_PREV, SERON2005_X0, seron2005
from hybridmpc.simulate import simulate
from hybridmpc.svd_control import SVDController

RULES = ("analytic", "tightened", "chebyshev")
N, n = 5, int(sys.argv[1]) if len(sys.argv) > 1 else 200
p, pr = seron2005(N), seron2005(N, restricted=True)
rng = np.random.default_rng(2024)
gap = {r: [] for r in RULES}
gap_r = {r: [] for r in RULES}
nfeas = n_notadm = 0
while nfeas < n:
    x0 = np.r_[rng.uniform(-.5, .5), rng.uniform(-2, 2, 2)]
    up = rng.uniform(-.5, .5)
    try:
        e = p.solve(x0, up, method="bnb")
    except hm.InfeasibleError:
        continue
    nfeas += 1
    try:
        sols = {r: p.solve(x0, up, method="svd", interior=r) for r in RULES}
    except hm.InfeasibleError:
        n_notadm += 1
        continue
    er = pr.solve(x0, up, method="bnb")  # the paper's RHOptC optimum (restricted 2^N)
    for r, s in sols.items():
        gap[r].append((s.cost - e.cost) / e.cost)
        gap_r[r].append((s.cost - er.cost) / er.cost)


def q(g):
    return f"median {np.median(g):.4f}, mean {np.mean(g):.4f}, 90% {np.quantile(g, .9):.4f}, max {np.max(g):.4f}"


print(f"N = {N}: {nfeas} random states with a feasible exact problem, {n_notadm} not in Z_N")
for r in RULES:
    print(f"  interior={r!r:12s} (V_svd - V_exact)/V_exact, 3^N exact     : {q(gap[r])}")
    print(f"  {'':21s} (V_svd - V_restr)/V_restr, 2^N restricted: {q(gap_r[r])}")

x0, up, steps = SERON2005_X0, SERON2005_U_PREV, 40
frames = {f"svd:{r}": simulate(pr.system, SVDController(pr, interior=r), x0, up, steps) for r in RULES}
frames["rhoptc"] = simulate(pr.system, RecedingHorizonController(pr, "enumerate"), x0, up, steps)
frames["rhoptc-3^N"] = simulate(p.system, RecedingHorizonController(p, "enumerate"), x0, up, steps)
for name, f in frames.items():
    y = np.abs(f.y.to_numpy())
    settle = next(k for k in range(steps) if np.all(y[k:] <= 1e-2))
    extra = ""
    if "lyapunov" in f:  # the SVD Algorithm (the RH controllers have a fallback column too)
        L, sc = f.lyapunov.to_numpy(), f.stage_cost.to_numpy()
        extra = (f", fallback steps {int(f.fallback.sum())}/{steps}, "
                 f"min Lyapunov margin {np.min(L[:-1] - L[1:] - sc[:-1]):.2e}")
    print(f"{name:15s} closed-loop cost sum_k x'Qx+Ru^2 = {f.stage_cost.sum():.6f}, "
          f"|y|<=1e-2 from k = {settle}, max|y| k>=20 {y[20:].max():.2e}{extra}")
