"""SVD construction per interior rule against enumerating the same QPs (issue 15), in one process.

Run: python benchmarks/svd_speed.py --out benchmarks/svd          (about 4 min on the shared 2-core machine)
     python benchmarks/svd_speed.py --states 10 --horizons 5 8     (quick look)

For each horizon N the problem is the paper's (``seron2005(N)``); method 'svd' restricts it to the
paper's 2^N sequences (``problem.restricted()``, u_{N-1} by (15)) and ``enumerate`` with DAQP
solves the QPs of exactly those sequences (the same restricted problem object). On the same seeded
states (``hybridmpc.bench.suites.sample_instances``, the harness's states; those outside Z_N are
dropped and counted) every method is timed as the wall time of ``problem.solve`` (state in, answer
out: validation, the method, the re-simulation of the answer), per state ``--repeat`` rounds in
which every method is called once in turn (a call slower than 0.05 s only in the first round),
the median of the rounds kept; the table shows the median over
the states and the ratio of the medians (``speedup_vs_enumerate``), and the same for the
method's own time ``Solution.solve_time`` (``method_ms_median``, ``method_speedup``: the loop over
the sequences, without the validation of the state and the re-simulation of the answer that
every call pays). Everything is prepared (condensed QPs, SVDs, tables, compiled code) before
timing.

Methods timed:

* ``svd:<rule>`` for ``interior`` in analytic, tightened, chebyshev (chebyshev on at most
  ``--cheb-states`` states at N >= 12: one LP per sequence);
* ``enumerate:daqp`` -- RHOptC over the same sequences, one DAQP call per QP (the reference);
* ``exact:compiled`` -- not a library method: the same sequences' QPs solved exactly by the
  library's compiled Goldfarb-Idnani solver in one numba loop, with the same lower bound and early
  exit as 'svd' (this script, :func:`exact_compiled`): what enumeration costs when it is batched
  and compiled like the SVD construction.

Gap: ``(V^SVD - V^OPT) / V^OPT`` against the exact 3^N optimum (``bnb``), and against the
restricted 2^N optimum (``enumerate``). Closed loop (``--closed``): the SVD Algorithm
(``SVDController``) for each rule from the paper's initial state and random states, N = 5,
40 steps: fallback rate (step (3)), worst Lyapunov margin ``V(k) - V(k+1) - stage(k)`` (Theorem 2),
closed-loop cost against RHOptC (``bnb`` on the restricted problem).

Writes ``speed.csv`` (one row per state, horizon, method), ``summary.csv`` (the table printed)
and ``closedloop.csv`` into ``--out`` (each CSV starts with ``# command: ...``).
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import hybridmpc as hm
from hybridmpc.bench.suites import sample_instances
from hybridmpc.methods import prepare
from hybridmpc.methods._common import finish
from hybridmpc.methods.svd import sequence_data, svd_problem, svd_tables

RULES = ("analytic", "tightened", "chebyshev")
BUDGET_S = 0.05


# ---------------------------------------------------------------------------------------------
# exact QPs in a compiled loop (reference only, not a library method)
# ---------------------------------------------------------------------------------------------
def _kernel():
    from numba import njit

    from hybridmpc.backends.activeset import solve_qp
    from hybridmpc.methods.svd.kernel import state_terms
    from hybridmpc.status import OPTIMAL

    @njit(cache=True)
    def run(theta, idx, n_rows, L, LV, J, W, ginv, V, S, VtF, Vta, Y, y, c, n0, J0, W0, ne, E0, e0, H, HJ0):
        ns, mm, k = L.shape
        rhs = np.zeros((ns, mm))
        g = np.zeros((ns, k))
        ut = np.zeros((ns, k))
        b = np.zeros(ns)
        bound = np.zeros(ns)
        adm = np.zeros(ns, dtype=np.bool_)
        state_terms(theta, n_rows, J, W, VtF, Vta, S, LV, ginv, Y, y, c, n0, J0, W0, ne, E0, e0,
                    rhs, g, ut, b, bound, adm)
        cand = np.flatnonzero(adm)
        order = cand[np.argsort(bound[cand], kind="mergesort")]
        rows = np.arange(mm)
        tol = np.empty(mm)
        f = np.empty(k)
        w = np.empty(k)
        best_w = np.zeros(k)
        best_v = np.inf
        best_s = -1
        n_qp = 0
        for s in order:
            if bound[s] - 1e-10 * (1.0 + abs(bound[s])) > best_v:
                break
            n_qp += 1
            for q in range(k):
                t = 0.0
                for j in range(k):
                    t += V[s, q, j] * g[s, j]
                f[q] = t
            for i in range(mm):
                tol[i] = 1e-9 * (1.0 + abs(rhs[s, i]))
            st, v, _ = solve_qp(H[s], HJ0[s], f, L[s], rhs[s], tol, rows[:n_rows[s]], 0, w)
            if st == OPTIMAL and v + b[s] < best_v:
                best_v = v + b[s]
                best_s = s
                best_w[:] = w
        return best_s, best_v, best_w, n_qp

    return run


def exact_compiled(work, x0, u_prev, run, extra):
    """The restricted problem's optimum by the compiled loop: a Solution through the library's finish."""
    theta = work.theta(x0, u_prev)
    t0 = time.perf_counter()
    g = extra["group"]
    s, v, w, n_qp = run(theta, g.idx, g.n_rows, g.L, g.LV, g.J, g.W, g.ginv, g.V, g.S, g.VtF, g.Vta, g.Y, g.y, g.c,
                  g.n0, g.J0, g.W0, g.ne, g.E0, g.e0, extra["H"], extra["HJ0"])
    if s < 0:
        raise hm.InfeasibleError("no feasible sequence")
    qp = extra["data"][int(g.idx[s])].qp
    return finish(work, theta, qp.inputs(w, theta), qp.sequence, method="exact-compiled", solver="activeset",
                  status="optimal", solve_time=time.perf_counter() - t0, n_sequences=len(extra["data"]), n_qp=n_qp)


def exact_setup(work):
    from hybridmpc.backends.activeset import factor

    data = sequence_data(work)
    tabs = svd_tables(work, data)
    assert len(tabs.groups) == 1
    g = tabs.groups[0]
    H = np.ascontiguousarray(np.stack([(d.V * d.S) @ d.V.T for d in data]))
    HJ0 = np.ascontiguousarray(np.stack([factor(h) for h in H]))
    return {"group": g, "data": data, "H": H, "HJ0": HJ0}


# ---------------------------------------------------------------------------------------------
def _timed_round_robin(calls: dict, rounds: int) -> dict:
    """Time every call ``rounds`` times, round robin (a load spike of the shared machine then hits
    every method alike); a call slower than ``BUDGET_S`` is timed once. Returns
    ``{name: (last answer, median wall seconds, median Solution.solve_time)}``."""
    times = {name: [] for name in calls}
    inner = {name: [] for name in calls}
    out = {}
    for r in range(rounds):
        for name, call in calls.items():
            if r and times[name][0] > BUDGET_S:
                continue
            t0 = time.perf_counter()
            out[name] = call()
            times[name].append(time.perf_counter() - t0)
            inner[name].append(out[name].solve_time)
    return {name: (out[name], float(np.median(times[name])), float(np.median(inner[name]))) for name in calls}


def open_loop(horizons, n_states, repeat, cheb_states, seed) -> pd.DataFrame:
    run = _kernel()
    rows = []
    for N in horizons:
        p = hm.examples.seron2005(N)
        work = svd_problem(p)  # the restricted 2^N problem, shared by every method below
        for rule in RULES:
            prepare(p, "svd", interior=rule)
        prepare(work, "enumerate")
        prepare(p, "bnb")
        ex = exact_setup(work)
        states = sample_instances(n_states, seed=seed)
        # warm up every path once (compiled code loaded, caches built)
        x0, up = states[0].x0, states[0].u_prev
        for rule in RULES:
            p.solve(x0, up, method="svd", interior=rule)
        work.solve(x0, up, solver="daqp")
        exact_compiled(work, x0, up, run, ex)
        t_start = time.perf_counter()
        for i, inst in enumerate(states):
            x0, up = inst.x0, inst.u_prev
            opt = p.solve(x0, up, method="bnb")
            base = dict(horizon=N, state=inst.index, z0=x0[0], xi1=x0[1], xi2=x0[2], u_prev=up,
                        exact_cost=opt.cost, n_sequences=work.n_sequences)
            try:
                p.solve(x0, up, method="svd")
            except hm.InfeasibleError:
                rows.append({**base, "method": "svd", "rule": "", "status": "not_admissible"})
                continue
            calls = {f"svd:{r}": (lambda r=r: p.solve(x0, up, method="svd", interior=r)) for r in RULES
                     if r != "chebyshev" or N < 12 or i < cheb_states}
            calls["enumerate:daqp"] = lambda: work.solve(x0, up, solver="daqp")
            calls["exact:compiled"] = lambda: exact_compiled(work, x0, up, run, ex)
            timed = _timed_round_robin(calls, repeat)
            restricted_opt = timed["enumerate:daqp"][0].cost
            for name, (sol, t, t_in) in timed.items():
                rows.append({**base, "method": name.split(":")[0], "rule": name.split(":")[1], "status": sol.status,
                             "cost": sol.cost, "wall_s": t, "solve_time_s": t_in, "n_qp": sol.n_qp,
                             "n_bounded": sol.extra.get("n_bounded", np.nan),
                             "n_not_admissible": sol.extra.get("n_not_admissible", np.nan),
                             "n_fallback": sol.extra.get("n_fallback", np.nan), "solver": sol.solver})
            for r in rows[-len(calls):]:
                r["restricted_cost"] = restricted_opt
        print(f"N = {N}: {len(states)} states in {time.perf_counter() - t_start:.1f} s", file=sys.stderr)
    df = pd.DataFrame(rows)
    ok = df.status.isin(["feasible", "optimal"])
    df.loc[ok, "gap"] = (df.cost - df.exact_cost) / df.exact_cost
    df.loc[ok, "gap_restricted"] = (df.cost - df.restricted_cost) / df.restricted_cost
    return df


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    out = []
    for N, d in df.groupby("horizon"):
        d = d[d.status.isin(["feasible", "optimal"])]
        ref = d[d.method == "enumerate"].set_index("state").wall_s
        ref_m = d[d.method == "enumerate"].set_index("state").solve_time_s
        for (method, rule), e in d.groupby(["method", "rule"], sort=False):
            per = ref.loc[e.state].to_numpy() / e.wall_s.to_numpy()
            out.append(dict(
                horizon=N, method=method, rule=rule, states=len(e), wall_ms_median=1e3 * e.wall_s.median(),
                enumerate_ms_median=1e3 * ref.loc[e.state].median(),
                speedup_vs_enumerate=ref.loc[e.state].median() / e.wall_s.median(),
                speedup_per_state_median=float(np.median(per)),
                method_ms_median=1e3 * e.solve_time_s.median(),
                method_speedup=ref_m.loc[e.state].median() / e.solve_time_s.median(),
                gap_median=e.gap.median(), gap_mean=e.gap.mean(), gap_p90=e.gap.quantile(0.9), gap_max=e.gap.max(),
                gap_min=e.gap.min(), gap_restricted_median=e.gap_restricted.median(),
                evaluated_median=e.n_qp.median(), fallbacks=e.n_fallback.sum(),
                not_admissible_states=int((df[(df.horizon == N)].status == "not_admissible").sum())))
    return pd.DataFrame(out)


def closed_loop(n_states, seed, steps=40, N=5) -> pd.DataFrame:
    from hybridmpc.control import RecedingHorizonController
    from hybridmpc.simulate import simulate
    from hybridmpc.svd_control import SVDController

    p = hm.examples.seron2005(N, restricted=True)
    starts = [(hm.examples.SERON2005_X0, hm.examples.SERON2005_U_PREV)]
    starts += [(np.asarray(s.x0), s.u_prev) for s in sample_instances(n_states + 1, seed=seed)[1:]]
    rows = []
    for k, (x0, up) in enumerate(starts):
        ref = simulate(p.system, RecedingHorizonController(p, "bnb"), x0, up, steps)
        for rule in RULES:
            try:
                f = simulate(p.system, SVDController(p, interior=rule), x0, up, steps)
            except hm.InfeasibleError:
                rows.append(dict(start=k, rule=rule, status="not_admissible"))
                continue
            L, sc = f.lyapunov.to_numpy(), f.stage_cost.to_numpy()
            rows.append(dict(start=k, rule=rule, status="completed", steps=steps,
                             fallback_rate=float(f.fallback.mean()), fallback_after_0=float(f.fallback[1:].mean()),
                             lyapunov_margin_min=float(np.min(L[:-1] - L[1:] - sc[:-1])),
                             lyapunov_margin_rel=float(np.min(L[:-1] - L[1:] - sc[:-1]) / L[0]),
                             cost=float(sc.sum()), rhoptc_cost=float(ref.stage_cost.sum()),
                             gap=float(sc.sum() / ref.stage_cost.sum() - 1),
                             step_ms_median=1e3 * float(f.solve_time.median())))
    return pd.DataFrame(rows)


def _write(df: pd.DataFrame, path: Path, command: str) -> None:
    with open(path, "w") as fh:
        fh.write(f"# command: {command}\n# machine: {platform.node()} {platform.processor() or platform.machine()}, "
                 f"python {platform.python_version()}, {time.strftime('%Y-%m-%d')}\n")
        df.to_csv(fh, index=False, float_format="%.6g")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 8, 12])
    ap.add_argument("--states", type=int, default=30)
    ap.add_argument("--cheb-states", type=int, default=5, help="states for interior='chebyshev' at N >= 12")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--closed", type=int, default=4, help="random closed-loop starts besides the paper's")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    command = "python benchmarks/svd_speed.py " + " ".join(argv if argv is not None else sys.argv[1:])
    df = open_loop(args.horizons, args.states, args.repeat, args.cheb_states, args.seed)
    summary = summarize(df)
    pd.set_option("display.width", 200)
    cols = ["horizon", "method", "rule", "states", "wall_ms_median", "enumerate_ms_median", "speedup_vs_enumerate",
            "method_ms_median", "method_speedup", "gap_median", "gap_mean", "gap_p90", "gap_max", "evaluated_median"]
    print(summary[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    closed = closed_loop(args.closed, args.seed) if args.closed >= 0 else pd.DataFrame()
    if len(closed):
        agg = closed[closed.status == "completed"].groupby("rule", sort=False).agg(
            starts=("start", "size"), fallback_rate=("fallback_rate", "mean"),
            lyapunov_margin_min=("lyapunov_margin_min", "min"), gap_median=("gap", "median"),
            gap_max=("gap", "max"), step_ms=("step_ms_median", "median"))
        print("\nclosed loop, N = 5, 40 steps (gap: closed-loop cost vs RHOptC on the restricted problem)")
        print(agg.to_string(float_format=lambda v: f"{v:.4g}"))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        _write(df, args.out / "speed.csv", command)
        _write(summary, args.out / "summary.csv", command)
        if len(closed):
            _write(closed, args.out / "closedloop.csv", command)


if __name__ == "__main__":
    main()
