"""Write the notebooks from their cell sources (run: python notebooks/_build.py).

The notebooks are executed by the test suite (pytest --nbmake notebooks/), so they cannot rot.
"""

from pathlib import Path

import nbformat as nbf

HERE = Path(__file__).parent


def notebook(name: str, cells: list[tuple[str, str]]) -> None:
    nb = nbf.v4.new_notebook()
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
                for kind, src in cells]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbf.write(nb, HERE / name)


TOUR = [
    ("md", """# hybridmpc: a tour of the library

This notebook models a PWA system that is *not* the backlash with the same API, solves its horizon
problem by MIQP (CVXPY + SCIP) and by enumeration of mode sequences, checks that they agree, looks
at the big-M constants the library computed, and runs a closed loop."""),
    ("code", """import numpy as np
import hybridmpc as hm
from hybridmpc.bounds import big_m
from hybridmpc.control import RecedingHorizonController
from hybridmpc.simulate import simulate
from hybridmpc.plotting import plot_outputs"""),
    ("md", """## A two-mode PWA system

Bemporad & Morari (1999), Example 4.1: `x+ = 0.8 R(±π/3) x + [0, 1] u`, the rotation turning one
way when `x1 ≥ 0` and the other way when `x1 ≤ 0`. Each mode is a `PWAMode(A, B, c, Ex, Eu, e)`:
affine dynamics `x+ = A x + B u + c` on the polyhedron `Ex x + Eu u ≤ e`."""),
    ("code", """def rot(a):
    return 0.8 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

B = np.array([0.0, 1.0])
modes = [
    hm.PWAMode(rot(np.pi / 3), B, np.zeros(2), [[-1.0, 0.0]], [0.0], [0.0], "x1 >= 0"),
    hm.PWAMode(rot(-np.pi / 3), B, np.zeros(2), [[1.0, 0.0]], [0.0], [0.0], "x1 <= 0"),
]
system = hm.PWASystem(modes)
problem = hm.HorizonProblem(system, horizon=4, Q=np.eye(2), R=0.1, rate_limit=1.0, input_bounds=(-1, 1))
problem"""),
    ("md", "## MIQP and enumeration agree"),
    ("code", """x0, u_prev = np.array([1.0, 0.5]), 0.0
by_enum = problem.solve(x0, u_prev, method="enumerate")
by_miqp = problem.solve(x0, u_prev, method="miqp")
for s in (by_enum, by_miqp):
    print(f"{s.method:9s} {s.solver:8s} cost={s.cost:.9f} modes={s.modes} inputs={np.round(s.inputs, 5)}")
print("relative difference:", abs(by_miqp.cost - by_enum.cost) / by_enum.cost)
print("QPs solved by enumeration:", by_enum.n_qp, "of", by_enum.n_sequences, "sequences")"""),
    ("md", """## The big-M constants

They are never silent constants: at each state the library bounds the inputs reachable within the
rate and magnitude limits and the states reached from them, and takes each constant from interval
bounds over those boxes. `BigM.to_frame()` lists them."""),
    ("code", """bm = big_m(problem, problem.theta(x0, u_prev))
frame = bm.to_frame()
frame.pivot_table(index=["mode", "kind"], columns="stage", values="M", aggfunc="max").round(3)"""),
    ("md", """For the backlash the bounds are much tighter: every backlash output lies in the band
`m(u − r) ≤ v ≤ m(u − l)`, and the plant is linear, so the state box follows by superposition."""),
    ("code", """paper = hm.examples.seron2005(5)
bmp = big_m(paper, paper.theta([0.0, 1.0, 1.0], 0.0))
bmp.to_frame().pivot_table(index=["mode", "kind"], columns="stage", values="M", aggfunc="max").round(3)"""),
    ("md", "## A closed loop of the two-mode system"),
    ("code", """frames = {}
for method in ("enumerate", "miqp"):
    ctrl = RecedingHorizonController(problem, method)
    frames[method] = simulate(system, ctrl, x0, u_prev, steps=15)
cost = {m: f.stage_cost.sum() for m, f in frames.items()}
print("closed-loop cost:", cost)
assert abs(cost["miqp"] - cost["enumerate"]) <= 1e-6 * cost["enumerate"]
frames["enumerate"][["k", "u", "x1", "x2", "stage_cost", "modes"]].head(8)"""),
    ("code", """import matplotlib.pyplot as plt
fig, ax = plt.subplots(figsize=(6, 3))
f = frames["enumerate"]
ax.plot(f.k, f.x1, ".-", label="x1"); ax.plot(f.k, f.x2, ".-", label="x2"); ax.step(f.k, f.u, where="post", label="u")
ax.axhline(0, color="0.7", lw=0.8); ax.legend(); ax.set_xlabel("step k");"""),
    ("md", """## An input saturation is a PWA system too

`hybridmpc.examples.saturated_input` puts `v = sat(u)` in front of the Section 4 plant: three
modes, the same machinery."""),
    ("code", """sat = hm.examples.saturated_input(horizon=4)
s1 = sat.solve([1.0, 1.0], 0.0, method="enumerate")
s2 = sat.solve([1.0, 1.0], 0.0, method="miqp")
print(s1.cost, s2.cost, s1.modes)"""),
    ("md", """## Tracking a piecewise-constant reference

`simulate(..., reference=...)` hands each step's controller the next N + 1 references (a preview);
`problem.solve(..., x_ref=..., u_ref=...)` takes a constant or a per-stage reference. Here the
Section 4 plant behind the backlash is steered between the equilibria `xi = (1, 1)` and
`xi = (-1, -1)` (backlash output `z = v = ±0.02`), without the terminal constraint `z_N = 0` of
(12), which would pin the backlash output to zero at the end of every horizon."""),
    ("code", """from hybridmpc.control import BnBController

tracking = hm.examples.seron2005(5, terminal=None)
reference = np.repeat([[0.02, 1.0, 1.0], [-0.02, -1.0, -1.0]], 30, axis=0)    # 60 steps
track = simulate(tracking.system, BnBController(tracking), [0.0, 0.0, 0.0], 0.0, 60, reference=reference)
same = simulate(tracking.system, RecedingHorizonController(tracking, "enumerate", solver="daqp"), [0.0] * 3, 0.0,
                60, reference=reference)
print("largest input difference bnb vs enumerate:", float(np.abs(track.u - same.u).max()))
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(track.k, track.xi1, ".-", label="xi1"); ax.step(track.k, track.r2, where="post", color="0.5", label="reference")
ax.step(track.k, track.u, where="post", label="u"); ax.legend(); ax.set_xlabel("step k");"""),
    ("md", """## Several inputs and state bounds

Modes take `B` of shape (nx, nu); bounds take vectors. The humanoid of `hybridmpc.examples`
(Lin et al.) pushes on two walls with either hand besides its ankle torque: three inputs, three
modes (sources and parameters in `docs/problems.md`)."""),
    ("code", """hum = hm.examples.problem("humanoid_walls", 3)
print(hum)
for m in ("enumerate", "bnb"):
    s = hum.solve([0.0, -0.15], method=m)
    print(f"{m:9s} cost={s.cost:.7f} modes={s.modes} inputs shape={s.inputs.shape}")"""),
    ("md", """## Soft state bounds after a disturbance

With hard bounds `|x| <= 0.5` a kick that throws the state out of them makes the horizon problem
infeasible; with `soft_weight` the bounds become an exact l1 penalty (zero slack whenever the hard
problem is feasible and the weight is large enough) and the loop carries on, the slack it used
recorded per step."""),
    ("code", """from hybridmpc.simulate import SimulationError

hard = hm.examples.bemporad_morari1999(3, state_bounds=(-0.5, 0.5))
kick = np.zeros((12, 2)); kick[2] = [0.0, 1.5]
try:
    simulate(hard.system, BnBController(hard), [0.4, 0.2], steps=12, disturbance=kick)
except SimulationError as exc:
    print("hard bounds:", str(exc)[:90], "...")
soft = hard.replace(soft_weight=20.0)
loop = simulate(soft.system, BnBController(soft), [0.4, 0.2], steps=12, disturbance=kick)
assert loop["slack"].iloc[3] > 0.1 and loop["slack"].iloc[:3].max() == 0.0
loop[["k", "x1", "x2", "u", "slack"]].round(4).head(7)"""),
    ("md", """## A persistent solver for repeated solves

`BnBSolver(problem)` validates, builds and compiles once; each call then runs one compiled
function (state in, re-simulated answer out) with the answers of `problem.solve(..., method="bnb")`.
The two are timed here on the same states, in this process (a shared machine: read the ratio)."""),
    ("code", """import time
from hybridmpc.bench.suites import sample_instances
from hybridmpc.methods.bnb import BnBSolver

p5 = hm.examples.seron2005(5)
fast = BnBSolver(p5)
states = [(i.x0, i.u_prev) for i in sample_instances(10)]
def median_time(call):
    times = []
    for x0, u in states * 5:
        t0 = time.perf_counter(); call(x0, u); times.append(time.perf_counter() - t0)
    return np.median(times)
for x0, u in states:
    assert abs(fast(x0, u).cost - p5.solve(x0, u, method="bnb").cost) <= 1e-9 * max(1.0, p5.solve(x0, u, method="bnb").cost)
t_fast, t_full = median_time(fast), median_time(lambda x0, u: p5.solve(x0, u, method="bnb"))
print(f"BnBSolver {1e6 * t_fast:.0f} us, problem.solve {1e6 * t_full:.0f} us per solve (median): {t_full / t_fast:.1f}x")"""),
]

REPRODUCTION = [
    ("md", """# Section 4 of Seron, Yoo & Goodwin (2005), end to end

Plant `A = [[1.7, -0.72], [1, 0]]`, `B = [1, 0]`, `y = [1, 0.2] xi`; backlash `m = 1`, `r = 0.3`,
`l = -0.3`; rate limit `Delta = 1`; `N = 5`, `Q = I`, `R = 0.01`.

**Initial state.** The paper does not give one. We use `xi_0 = [1, 1]`, `z_0 = v_{-1} = 0`,
`u_{-1} = 0` (`hybridmpc.examples.SERON2005_X0`), which gives a clear limit cycle for the
uncompensated loop. Change `X0` below to try another.

**Which RHOptC.** The paper's RHOptC solves its *restricted* problem: no dead-zone mode (allowed
since `Delta = 1 > r - l = 0.6`) and the last mode not the dead zone, so `u_{N-1}` is fixed by
(15): 2^N = 32 QPs. We run it as `rhoptc`, and the exact problem over all 3^N = 243 sequences as
`rhoptc-exact`."""),
    ("code", """import numpy as np
import pandas as pd
from IPython.display import Image, display
import hybridmpc as hm
from hybridmpc.reproduce import reproduce

X0, U_PREV = hm.examples.SERON2005_X0, hm.examples.SERON2005_U_PREV
result = reproduce("out/reproduce", horizon=5, steps=40, x0=X0, u_prev=U_PREV)
traj = result.trajectories
result.summary"""),
    ("md", "## Fig 3: linear MPC, no backlash in the loop"),
    ("code", 'display(Image("out/reproduce/fig3_linear_no_backlash.png"))'),
    ("md", """## Fig 4: the same controller with the backlash in the loop

The backlash turns the well-damped response into a sustained oscillation (a limit cycle)."""),
    ("code", 'display(Image("out/reproduce/fig4_linear_with_backlash.png"))'),
    ("md", "## Fig 5: RHOptC with backlash compensation"),
    ("code", 'display(Image("out/reproduce/fig5_rhoptc.png"))'),
    ("md", "## Fig 6: the SVD algorithm with backlash compensation"),
    ("code", 'display(Image("out/reproduce/fig6_svd.png"))'),
    ("md", "## Fig 7: the outputs side by side"),
    ("code", 'display(Image("out/reproduce/fig7_outputs.png"))'),
    ("md", """## What the figures show, against the paper's text

The cell below computes, from the trajectories, the quantities behind the paper's statements."""),
    ("code", """y = {name: f["y"].to_numpy() for name, f in traj.groupby("controller")}
cost = {name: f["stage_cost"].sum() for name, f in traj.groupby("controller")}
print(f"uncompensated loop, peak-to-peak y over steps 20-39: {np.ptp(y['linear-with-backlash'][20:]):.3f}")
print(f"RHOptC, max |y| from step 15: {np.max(np.abs(y['rhoptc'][15:])):.2e}")
print(f"closed-loop cost: linear without backlash {cost['linear-no-backlash']:.4f}, "
      f"RHOptC {cost['rhoptc']:.4f}, SVD {cost['svd']:.4f}, uncompensated {cost['linear-with-backlash']:.4f}")
print(f"SVD cost above RHOptC: {100 * (cost['svd'] / cost['rhoptc'] - 1):.2f} %")
settle = {n: int(np.argmax([np.all(np.abs(v[k:]) <= 1e-2) for k in range(len(v))])) for n, v in y.items()}
print("first step after which |y| <= 1e-2 for good:", settle)
assert np.ptp(y["linear-with-backlash"][20:]) >= 0.3
assert np.max(np.abs(y["rhoptc"][15:])) <= 1e-3"""),
    ("md", """* *"the presence of backlash introduces oscillations"* (Fig 4): the uncompensated loop keeps
  oscillating with a peak-to-peak amplitude printed above, while the same controller without
  backlash (Fig 3) converges.
* *"the optimal controller compensates the backlash oscillation effect while maintaining the
  performance close to that without backlash"* (Fig 5): RHOptC's closed-loop cost is within a
  fraction of a percent of the backlash-free loop's, and the oscillation is gone.
* *"the SVD strategy eliminates the oscillation and gives a slightly slower response than
  RHOptC"* (Fig 6): its cost is a little higher (percentage above) and it settles a step or so
  later.

## The SVD algorithm's Lyapunov function (Theorem 2)

The SVD controller records `lyapunov` (𝒱*(ζ_k)) and `fallback` (whether step (3), the shifted
previous sequence (25), was used). Theorem 2: 𝒱*(ζ_{k+1}) ≤ 𝒱*(ζ_k) − x_kᵀQx_k − R u_k²."""),
    ("code", """svd = traj[traj.controller == "svd"].reset_index(drop=True)
decrease = svd["lyapunov"].to_numpy()[:-1] - svd["lyapunov"].to_numpy()[1:]
margin = decrease - svd["stage_cost"].to_numpy()[:-1]
print("fallback steps:", int(svd["fallback"].sum()), "of", len(svd))
print("smallest margin V(k) - V(k+1) - stage_cost(k):", margin.min())
assert margin.min() >= -1e-9 * svd["lyapunov"].max()
svd[["k", "y", "u", "v", "lyapunov", "stage_cost", "fallback", "modes"]].head(10)"""),
    ("md", """## The interior point of step (1a): three rules, their gap and their time

Step (1a) needs a feasible interior point of (17) for each sequence. `interior=` chooses it:
`"analytic"` (the default) the analytic centre of (17), `"chebyshev"` its Chebyshev centre (one
LP per sequence), `"tightened"` the paper's rule of Section 4: the constraints made tighter by
`margin` (0.1) and the point of that more restrictive polytope nearest to the unconstrained
optimum (19). The cell solves 12 of the benchmark harness's states at N = 5 with each rule and
with `enumerate` over the same 2^N sequences (DAQP), timing the call `problem.solve` (median of 3)
in this process, and measures the open-loop gap to the exact 3^N optimum; then the closed loop of
the SVD Algorithm from `X0` for each rule (fallback: step (3), the shifted plan)."""),
    ("code", """import time
from hybridmpc.bench.suites import sample_instances
from hybridmpc.methods.svd import INTERIOR_RULES, svd_problem
from hybridmpc.simulate import simulate
from hybridmpc.svd_control import SVDController

p5 = hm.examples.seron2005(5)
same = svd_problem(p5)  # the restricted 2^N problem the SVD construction runs over
for rule in INTERIOR_RULES:
    hm.methods.prepare(p5, "svd", interior=rule)


def wall(call, n=3):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        out = call()
        times.append(time.perf_counter() - t0)
    return out, float(np.median(times))


rows = []
for inst in sample_instances(12, seed=0):
    x0, up = inst.x0, inst.u_prev
    opt = p5.solve(x0, up, method="bnb").cost
    _, t_enum = wall(lambda: same.solve(x0, up, solver="daqp"))
    for rule in INTERIOR_RULES:
        sol, t = wall(lambda: p5.solve(x0, up, method="svd", interior=rule))
        assert sol.cost >= opt * (1 - 1e-9)
        rows.append({"rule": rule, "gap": sol.cost / opt - 1, "ms": 1e3 * t, "enumerate_ms": 1e3 * t_enum})
per_rule = pd.DataFrame(rows).groupby("rule", sort=False).agg(
    gap_median=("gap", "median"), gap_mean=("gap", "mean"), gap_max=("gap", "max"), svd_ms=("ms", "median"),
    enumerate_ms=("enumerate_ms", "median"))
per_rule["faster_than_enumerate"] = per_rule.enumerate_ms / per_rule.svd_ms
for rule in INTERIOR_RULES:
    f = simulate(same.system, SVDController(same, interior=rule), X0, U_PREV, 40)
    L, sc = f.lyapunov.to_numpy(), f.stage_cost.to_numpy()
    assert np.min(L[:-1] - L[1:] - sc[:-1]) >= -1e-9 * L[0]  # Theorem 2 at every step
    per_rule.loc[rule, "closed_loop_cost"] = sc.sum()
    per_rule.loc[rule, "fallback_rate"] = f.fallback.mean()
per_rule.round(4)"""),
    ("md", """The committed run (`python benchmarks/svd_speed.py --horizons 5 8 12 --states 30 --out
benchmarks/svd`, 2026-12-16, 30 states, the table below; `speedup_vs_enumerate` is the call's wall
time against `enumerate` with DAQP over the same sequences): the paper's rule `tightened` is the
fastest (9.6× at N = 5, 12.5× at N = 8) with the lowest median gap but a long tail; `analytic`,
the default, has the smallest mean and worst-case gap; `chebyshev`, one LP per sequence, is slower
than enumerating. The same QPs solved *exactly* in the same kind of compiled loop (`exact
compiled`, not a library method) are faster than every rule: the speed comes from batching and
compiling, not from building a feasible instead of an optimal point (`docs/svd.md`)."""),
    ("code", """committed = pd.read_csv("../benchmarks/svd/summary.csv", comment="#")
committed[["horizon", "method", "rule", "states", "wall_ms_median", "speedup_vs_enumerate", "gap_median",
           "gap_mean", "gap_max"]].round(4)"""),
    ("md", """## The admissible set Z_N

Feasibility of the backlash problem depends on `z` and `u_{-1}` only (the plant state enters the
cost, not the constraints), so the slice over `(z_0, u_{-1})` shows Z_N: the SVD construction
exists where the rate limit can bring the backlash back to `z_N = 0` with an interior point."""),
    ("code", """import matplotlib.pyplot as plt
from hybridmpc.methods.svd import admissible_map

paper = hm.examples.seron2005(5, restricted=True)
zs = np.linspace(-6, 6, 25)
us = np.linspace(-6, 6, 25)
Z = admissible_map(paper, zs, us, axes=("z", "u_prev"), base_x0=[0.0, 1.0, 1.0])
fig, ax = plt.subplots(figsize=(4.5, 4))
ax.pcolormesh(zs, us, Z.T, shading="nearest", cmap="Greens")
ax.set_xlabel("z_0 = v_{-1}"); ax.set_ylabel("u_{-1}"); ax.set_title("Z_N (green: admissible), N = 5")
print(f"admissible fraction of the grid: {Z.mean():.2f}")"""),
    ("md", """## Robustness: a true backlash that differs from the model

The controller keeps the model `r = 0.3, l = -0.3`; the backlash in the loop is narrower, shifted
or wider. The table shows the closed-loop cost and the oscillation left over steps 20-39."""),
    ("code", """from hybridmpc.control import RecedingHorizonController
from hybridmpc.simulate import simulate

rows = []
for r, l in [(0.3, -0.3), (0.25, -0.25), (0.35, -0.25), (0.35, -0.35), (0.4, -0.4), (0.5, -0.5)]:
    f = simulate(paper.system, RecedingHorizonController(paper, "bnb"), X0, U_PREV, 40,
                 true_backlash=hm.Backlash(1.0, r, l))
    rows.append({"true r": r, "true l": l, "cost": f.stage_cost.sum(), "peak_to_peak_y(20-39)": np.ptp(f.y[20:]),
                 "mean_y(20-39)": f.y[20:].mean()})
mismatch = pd.DataFrame(rows)
mismatch"""),
    ("md", """Measured in this notebook (the table above, 2026-12-14): every mismatch leaves a residual
oscillation. A narrower true backlash (0.25/-0.25) leaves a peak-to-peak of about 0.05 and raises
the cost by about 10 %; a shifted one (0.35/-0.25) leaves an offset (mean y about -0.06); a wider
one grows with the error: 0.4/-0.4 leaves about 0.37 peak to peak (cost 5.1), 0.5/-0.5 about
0.76 (cost 8.4, close to the uncompensated loop's 9.19). The exact compensation relies on
knowing `r` and `l`: the case for an estimator of them in the loop."""),
]

BENCHMARKS = [
    ("md", """# Benchmarks: MIQP, enumerated QPs, branch and bound and SVD

This notebook reads the harness's CSV tables (`hybridmpc bench`, see `benchmarks/README.md`) and
draws the comparison: optimality gap, solve time against the horizon, closed-loop cost. It reads
the committed full run in `benchmarks/results/`; when that folder is missing it runs
`hybridmpc bench --quick` into a temporary folder instead, so the notebook always executes.

Times are from one shared 2-core machine: compare **ratios within one run**, not absolute
times across runs (`machine.json` says where the run was made)."""),
    ("code", """import json, pathlib, tempfile
import numpy as np
import pandas as pd
import matplotlib.pyplot as plt
from hybridmpc.cli import main as hybridmpc

results = pathlib.Path("../benchmarks/results")
if not (results / "summary.csv").exists():
    results = pathlib.Path(tempfile.mkdtemp()) / "quick"
    assert hybridmpc(["bench", "--quick", "--out", str(results), "--no-progress"]) == 0
print("reading", results)
machine = json.loads((results / "machine.json").read_text())
{k: machine[k] for k in list(machine)[:6]}"""),
    ("code", """openloop = pd.read_csv(results / "openloop.csv")
summary = pd.read_csv(results / "summary.csv")
ok = openloop[openloop.status.isin(["optimal", "feasible"])]
ok.groupby(["method", "solver", "variant"]).agg(rows=("gap", "size"), gap_min=("gap", "min"),
                                                gap_median=("gap", "median"), gap_max=("gap", "max"))"""),
    ("md", """## Exactness

Every exact method's gap to the reference optimum must be within 1e-6; the SVD method's gaps are
never negative (it is feasible, so it cannot beat the optimum)."""),
    ("code", """import hybridmpc as hm
exact = ok[ok.method.isin(hm.EXACT_METHODS)]
svd = ok[ok.method == "svd"]
print(f"exact methods: max |gap| = {exact.gap.abs().max():.2e} over {len(exact)} solves")
if len(svd):
    print(f"svd: min gap = {svd.gap.min():.2e}, median gap = {svd.gap.median():.3%}, max gap = {svd.gap.max():.3%}")
assert exact.gap.abs().max() <= 1e-6
assert svd.empty or svd.gap.min() >= -1e-9"""),
    ("code", """fig, ax = plt.subplots(figsize=(6, 3.5))
for (method, variant), g in svd.groupby(["method", "variant"]):
    med = g.groupby("horizon").gap.median()
    ax.plot(med.index, 100 * med.values, "o-", label=f"{method} ({variant}) median")
    p95 = g.groupby("horizon").gap.quantile(0.95)
    ax.plot(p95.index, 100 * p95.values, "x--", label=f"{method} ({variant}) p95")
ax.set_xlabel("horizon N"); ax.set_ylabel("open-loop gap to the optimum [%]"); ax.legend(fontsize="small");"""),
    ("md", "## Solve time against the horizon"),
    ("code", """scaling = pd.read_csv(results / "scaling.csv")
fig, ax = plt.subplots(figsize=(6.5, 4))
for (method, solver, variant), g in scaling[scaling.status.isin(["optimal", "feasible"])].groupby(["method", "solver", "variant"]):
    med = g.groupby("horizon").solve_time_s.median()
    ax.semilogy(med.index, med.values, "o-" if variant == "exact" else "s--", label=f"{method}/{solver} ({variant})")
ax.set_xlabel("horizon N"); ax.set_ylabel("median solve time per step [s]")
ax.legend(fontsize="x-small", ncol=2); ax.grid(True, which="both", alpha=0.3);"""),
    ("code", """ratios = pd.read_csv(results / "ratios.csv")
table = ratios[(ratios.suite == "openloop")].pivot_table(index=["method", "solver"], columns=["variant", "horizon"],
                                                          values="solve_time_median_s")
(1e3 * table).round(3)"""),
    ("md", "## Closed loop"),
    ("code", """closed = pd.read_csv(results / "closedloop.csv")
closed.groupby(["controller", "method", "solver", "variant"]).agg(
    cost=("cost", "median"), gap=("gap", "median"), settle=("settle_steps", "median"),
    step_ms=("solve_time_s", lambda s: 1e3 * s.median()), fallback=("fallback_rate", "mean")).round(5)"""),
    ("md", """## Conclusions (from the committed run in `benchmarks/results/`, 2026-12-17, commit e539119)

Regenerated by `python benchmarks/regenerate.py --only results` on commit e8b1935 (this directory's
command: `hybridmpc bench --suite all --repeat 5`, 480 s, SCIP and Gurobi installed).

* **Exactness holds.** Over 700 exact open-loop solves (N = 2…8, both variants) the largest |gap|
  is 2.4e-13 (enumeration with Clarabel; `bnb` 1.8e-13); MIQP with Gurobi and with SCIP is within
  1.2e-15. The SVD method is never below the optimum (min gap −1.2e-15, rounding).
* **SVD trades little in closed loop, more in open loop.** Its open-loop gap has median 1.5 %
  but a long tail (max 105 %); in closed loop (5 states × 40 steps, N = 5) its median cost 4.4648
  is 0.45 % above the exact RHOptC (4.4448) and *below* the paper's restricted RHOptC (4.4745),
  while it takes the Lyapunov fallback at 92 % of the steps.
* **Compiled, it is faster than enumeration, not than branch and bound.** The SVD construction
  takes 0.19 ms at N = 5 and 1.12 ms at N = 8 in the `scaling` suite (enumeration with DAQP 7.9 ms
  and 238 ms), while the exact `bnb` takes 0.15 ms and 0.15 ms (the `openloop` table above:
  0.165 / 1.09 ms, 7.4 / 236 ms and 0.097 / 0.141 ms).
* **Branch and bound is the fast exact method.** `bnb` solves N = 5 in 0.15 ms (`scaling`;
  about 3300× faster than MIQP+SCIP's 0.49 s and 190× faster than MIQP+Gurobi's 28 ms in the same
  run) and stays under 1 ms up to N = 20 on the exact problem (0.72 ms), where enumeration stops
  being practical beyond N = 8. In closed loop its median step (the wall time of the controller call) is 0.023 ms.
* **The linear controller that ignores the backlash** is 111 % above the exact RHOptC in closed
  loop (median gap; median cost 12.30)."""),
]

if __name__ == "__main__":
    notebook("02_benchmarks.ipynb", BENCHMARKS)
    notebook("01_paper_reproduction.ipynb", REPRODUCTION)
    notebook("03_library_tour.ipynb", TOUR)
