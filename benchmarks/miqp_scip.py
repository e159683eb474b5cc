"""Method 'miqp' with its default solver (SCIP) on the problem set at N = 4 and the cart of
tests/test_miqp_scip.py (issue #25): wall time, nodes, status and the cost against 'enumerate'.

Run (about 1-3 min each; the CSVs of benchmarks/miqp_scip/ are these runs: ``after.csv`` with
SCIP's restarts off and its gap 1e-6 at feasibility tolerance 1e-7, 39 s on an idle
machine, the others before those changes, on a loaded one):
    python benchmarks/miqp_scip.py --states 10 --out benchmarks/miqp_scip/after.csv
and the same on the library as it was before (38bc00d: SCIP through CVXPY), from a copy of that
commit's package (about 6 min, many states run into the time limit):
    mkdir -p /tmp/before && git archive 38bc00d hybridmpc | tar -x -C /tmp/before
    PYTHONPATH=/tmp/before python benchmarks/miqp_scip.py --states 10 --out benchmarks/miqp_scip/before.csv
    python benchmarks/miqp_scip.py --compare benchmarks/miqp_scip/before.csv benchmarks/miqp_scip/after.csv
Each part of the fix undone in turn (``--ablate convex``, ``columns``, ``cost``:
benchmarks/miqp_scip/ablate_*.csv), and the cost divided by a multiple of the optimum instead of
its estimate (``--oracle-scale F``), are the measurements quoted in hybridmpc/methods/_scip.py and
miqp.py.

States: per problem the first ``--states`` of the harness's seeded states
(``hybridmpc.bench.problems.sample_instances(4 n, seed 7)``) at which the problem is feasible
at N = 4; for the cart, ``cart_states(problem, n, seed=1)`` of the test module. Each solve is
``problem.solve(x0, u_prev, method="miqp", time_limit=LIMIT)`` (default 10 s), SCIP's default
options, timed around the call (the first solve of each problem includes CVXPY's compilation
of the model, excluded by a warm-up solve at another state). ``dcost`` is the cost minus
enumeration's (relative to it), ``dobjective`` SCIP's own objective's (before the polish: how
exact SCIP's bounds are); ``status`` 'user_limit' is an answer the time limit cut short, and
``as_enumerate`` counts the states with enumeration's status (on a discontinuous system an
answer moved off a boundary can be 'feasible' for both).
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import sys
import time

import numpy as np
import pandas as pd

import hybridmpc as hm
from hybridmpc import examples as ex

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _test_module():
    spec = importlib.util.spec_from_file_location("test_miqp_scip", ROOT / "tests" / "test_miqp_scip.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def instances(name: str, n: int):
    """The problem at N = 4 and ``n + 1`` feasible ``(x0, u_prev)`` (the first is the warm-up)."""
    tm = _test_module()
    if name == "cart":
        problem = tm.cart(4)
        warm = tm.cart_states(problem, 1, seed=99)
        return problem, [(x0, None) for x0 in warm + tm.cart_states(problem, n, seed=1)]
    problem = ex.problem(name, 4)
    return problem, tm.set_states(name, problem, n + 1)


def run(names: list[str], n: int, limit: float, oracle: float | None = None) -> pd.DataFrame:
    rows = []
    for name in names:
        problem, states = instances(name, n)
        for k, (x0, u_prev) in enumerate(states):
            ref = problem.solve(x0, u_prev, method="enumerate")
            if oracle is not None:  # SCIP's cost divided by `oracle` times the optimum (in the working unit)
                from hybridmpc.methods import miqp

                theta = np.r_[np.zeros(problem.nu) if u_prev is None else np.ravel(u_prev), x0]
                V = ref.cost / problem.unit_for(theta) ** 2
                miqp._cost_estimate = lambda *args, V=V: oracle * V
            t = time.perf_counter()
            try:
                sol = problem.solve(x0, u_prev, method="miqp", time_limit=limit)
                status, cost, nodes = sol.status, sol.cost, sol.extra.get("nodes", np.nan)
                rescaled = sol.extra.get("rescaled", False)
                # SCIP's own objective (in the working unit, before the polish) against the optimum
                objective = sol.extra.get("objective", np.nan) * sol.extra.get("unit", 1.0) ** 2
            except hm.HybridMPCError as exc:
                status, cost, nodes, rescaled, objective = f"{type(exc).__name__}", np.nan, np.nan, False, np.nan
            wall = time.perf_counter() - t
            if k == 0:
                continue  # warm-up: compilation
            rows.append(dict(problem=name, state=k, x0=np.round(x0, 6).tolist(), u_prev=u_prev, status=status,
                             enumerate_status=ref.status, time_s=wall, nodes=nodes, rescaled=rescaled, cost=cost,
                             enumerate_cost=ref.cost,
                             dcost=(cost - ref.cost) / max(abs(ref.cost), 1e-12),
                             dobjective=(objective - ref.cost) / max(abs(ref.cost), 1e-12)))
            print(f"{name:20s} {k:2d} {status:10s} {wall:7.3f} s  nodes {nodes:8.0f}  dcost {rows[-1]['dcost']:.1e}",
                  flush=True)
    return pd.DataFrame(rows)


def summary(df: pd.DataFrame) -> pd.DataFrame:
    g = df.groupby("problem", sort=False)
    return pd.DataFrame({
        "states": g.size(),
        "optimal": g["status"].apply(lambda s: int((s == "optimal").sum())),
        "as_enumerate": g.apply(lambda d: int((d["status"] == d["enumerate_status"]).sum()), include_groups=False),
        "time_median_s": g["time_s"].median(), "time_max_s": g["time_s"].max(),
        "nodes_median": g["nodes"].median(), "nodes_max": g["nodes"].max(),
        "max_abs_dcost": g["dcost"].apply(lambda d: float(np.nanmax(np.abs(d))) if d.notna().any() else np.nan),
        "max_abs_dobjective": g["dobjective"].apply(lambda d: float(np.nanmax(np.abs(d))) if d.notna().any()
                                                    else np.nan) if "dobjective" in df else np.nan,
        "rescaled": g["rescaled"].sum() if "rescaled" in df else np.nan,
    })


def _ablate(parts: list[str]) -> None:
    from hybridmpc.methods import miqp
    from hybridmpc.mld import MLDModel

    params = miqp.MIQP_SOLVERS["SCIP"][0]["scip_params"]
    if "convex" in parts:
        params["nlhdlr/convex/detectsum"] = params["nlhdlr/convex/handletrivial"] = False
    if "columns" in parts:
        MLDModel.magnitudes = lambda self, bigm: {}
    if "cost" in parts:
        miqp._cost_estimate = lambda *args: 1.0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=5)
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--problems", nargs="*", default=None, help="names of PROBLEMS and 'cart' (default: all)")
    ap.add_argument("--out", default=None, help="CSV of every solve")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"), help="two CSVs: the table of both")
    ap.add_argument("--scip", nargs="*", default=[], metavar="PARAM=VALUE",
                    help="override SCIP parameters of miqp.MIQP_SOLVERS (a measurement, e.g. limits/gap=1e-8)")
    ap.add_argument("--ablate", nargs="*", default=[], choices=["convex", "columns", "cost"],
                    help="undo a part of the fix: SCIP's convex handler on the whole sum, the scaling of inputs "
                         "and states, the cost's division by its estimate")
    ap.add_argument("--oracle-scale", type=float, default=None,
                    help="divide the cost by this times the optimum instead of its estimate (a measurement)")
    args = ap.parse_args(argv)
    _ablate(args.ablate)
    if args.scip:
        from hybridmpc.methods import miqp

        params = miqp.MIQP_SOLVERS["SCIP"][0]["scip_params"]
        for item in args.scip:
            key, value = item.split("=", 1)
            params[key] = {"True": True, "False": False}[value] if value in ("True", "False") else float(value)
    pd.set_option("display.width", 200)
    if args.compare:
        before, after = (summary(pd.read_csv(f)) for f in args.compare)
        both = before.add_suffix("_before").join(after.add_suffix("_after"))
        columns = [
            "states_before", "as_enumerate_before", "as_enumerate_after", "time_median_s_before",
            "time_median_s_after", "time_max_s_before", "time_max_s_after", "nodes_median_before",
            "nodes_median_after", "nodes_max_before", "nodes_max_after", "max_abs_dcost_before",
            "max_abs_dcost_after"
        ]
        print(both[columns].to_string(float_format="%.3g"))
        return
    names = args.problems or [*ex.PROBLEMS, "cart"]
    df = run(names, args.states, args.time_limit, args.oracle_scale)
    if args.out:
        df.to_csv(args.out, index=False)
    print(summary(df).to_string(float_format="%.3g"))


if __name__ == "__main__":
    sys.exit(main())
