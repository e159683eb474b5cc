"""All-pairs probing on the hull at N (after single probing): does any (j, m) lose every partner at some stage?"""

import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import hull_nodes as H  # noqa: E402
import numpy as np  # noqa: E402
from probe import solve  # noqa: E402 (the relaxation re-solved with lo <= delta <= hi)

warnings.simplefilter("ignore")


N = int(sys.argv[1])
problem, x0, u_prev = H.case("ball_and_paddle_flip", N, None)
nb = H.NodeBound(problem, "hull", x0, u_prev)
nm = nb.n_modes
allowed = np.ones((N, nm), bool)
t = time.perf_counter()
n = 0


def feas(fix):
    global n
    lo = np.zeros((N, nm))
    hi = allowed.astype(float)
    for j, m in fix:
        hi[j] = 0.0
        lo[j, m] = hi[j, m] = 1.0
    n += 1
    return solve(nb, lo, hi) < np.inf


# singles
changed = True
while changed:
    changed = False
    for j in range(N):
        for m in np.flatnonzero(allowed[j]):
            if not feas([(j, m)]):
                allowed[j, m] = False
                changed = True
print("singles", allowed.sum(1).tolist(), n, f"{time.perf_counter() - t:.0f} s", flush=True)
ok = {}
for j in range(N):
    for m in np.flatnonzero(allowed[j]):
        for j2 in range(j + 1, N):
            for m2 in np.flatnonzero(allowed[j2]):
                ok[(j, m, j2, m2)] = feas([(j, m), (j2, m2)])
    print(
        f"stage {j} done, {n} LPs, {sum(not v for v in ok.values())} pairs excluded, {time.perf_counter() - t:.0f} s",
        flush=True,
    )
lost = []
for j in range(N):
    for m in np.flatnonzero(allowed[j]):
        for j2 in range(N):
            if j2 == j:
                continue
            partners = [ok[(j, m, j2, m2)] if j < j2 else ok[(j2, m2, j, m)] for m2 in np.flatnonzero(allowed[j2])]
            if not any(partners):
                lost.append((j, m, j2))
                break
print(
    f"N={N}: {len(lost)} (stage, mode) lose every partner at some stage: {lost[:20]}; {n} LPs, "
    f"{time.perf_counter() - t:.0f} s"
)
