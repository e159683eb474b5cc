"""The compiled control step against the full path of 'bnb' (issue 14), in one process.

Run: python benchmarks/control_step.py --out benchmarks/control_step     (about 1 min)
     python benchmarks/control_step.py --horizons 5 --states 5             (quick look)

Closed loop: for each horizon N, ``BnBController(seron2005(N))`` with the compiled step (the
default) and with ``compiled=False`` (every step through ``problem.solve``), from the same seeded
states (``hybridmpc.bench.suites.sample_instances``, the harness's) for ``--steps`` steps each,
the two controllers interleaved state by state (``--rounds`` rounds), after one warm-up call
each; as in the harness's closed loops, every loop starts after one untimed call at the origin
and a reset (``hybridmpc.bench.worker.warm_loop``). A step's time is the wall
time of the controller call (state in, input out); ``method_us`` is the method's own share
(``info['method_time']``: the compiled step's whole call, or 'bnb''s ``solve_time`` on the full
path). Open loop: ``BnBSolver(problem)(x0, u_prev)`` (the persistent solver, compiled step)
against ``problem.solve(x0, u_prev, method='bnb')`` at the same states, each timed ``--repeat``
times (the median kept).

The machine's own spread: ``probe`` times, as many times as the closed loops have steps, one
call whose work never changes -- the compiled solve of one fixed state (the same nodes and
iterations every time) and, outside the library, ``numpy.sum`` of 20 000 zeros. Their max over
median is what the machine adds to any step; a closed-loop max below the probe's max cannot be
measured here.

Both paths must give the same inputs (checked, 1e-9 relative) and the compiled one must stay on
its path (``info['path'] == 'compiled'``, counted). Writes ``steps.csv`` (one row per step),
``summary.csv`` (median, p99 and max per configuration, and the ratios) and ``machine.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import hybridmpc as hm
from hybridmpc.bench.suites import sample_instances
from hybridmpc.bench.worker import warm_loop
from hybridmpc.control import BnBController
from hybridmpc.methods.bnb import BnBSolver


def closed_loop(N: int, states: int, steps: int, rounds: int) -> pd.DataFrame:
    problem = hm.examples.seron2005(N)
    controllers = {"compiled": BnBController(problem), "full": BnBController(problem, compiled=False)}
    first = sample_instances(1)[0]
    for ctrl in controllers.values():  # a warm-up call each, as the harness's closed loops have
        ctrl(np.array(first.x0), first.u_prev)
    rows = []
    for rnd in range(rounds):
        for inst in sample_instances(states):
            plans = {}
            for name, ctrl in controllers.items():
                warm_loop(ctrl, problem)  # as the harness's loops: a call at the origin, then reset
                x, u, us = np.array(inst.x0), inst.u_prev, []
                for k in range(steps):
                    t0 = time.perf_counter()
                    st = ctrl(x, u)
                    wall = time.perf_counter() - t0
                    rows.append(dict(horizon=N, path=name, round=rnd, instance=inst.index, k=k, step_us=wall * 1e6,
                                     method_us=st.info["method_time"] * 1e6, nodes=st.info["nodes"],
                                     took=st.info["path"]))
                    us.append(st.u)
                    x, u = problem.system.step(x, st.u), st.u
                plans[name] = np.array(us)
            np.testing.assert_allclose(plans["compiled"], plans["full"], rtol=1e-9, atol=1e-12)
    return pd.DataFrame(rows)


def open_loop(N: int, states: int, repeat: int) -> pd.DataFrame:
    problem = hm.examples.seron2005(N)
    solver = BnBSolver(problem)
    rows = []
    for inst in sample_instances(states):
        times = {"compiled": [], "full": []}
        for _ in range(repeat):
            t0 = time.perf_counter()
            a = solver(inst.x0, inst.u_prev)
            times["compiled"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            b = problem.solve(inst.x0, inst.u_prev, method="bnb")
            times["full"].append(time.perf_counter() - t0)
            assert solver.last_path == "compiled" and abs(a.cost - b.cost) <= 1e-9 * max(1.0, abs(b.cost))
        for name, t in times.items():
            rows.append(dict(horizon=N, path=name, instance=inst.index, solve_us=float(np.median(t)) * 1e6))
    return pd.DataFrame(rows)


def probe(N: int, calls: int) -> pd.DataFrame:
    """``calls`` timings each of two fixed-work calls (see the module docstring)."""
    inst = sample_instances(1)[0]
    solver = BnBSolver(hm.examples.seron2005(N))
    x, u = np.array(inst.x0), inst.u_prev
    zeros = np.zeros(20000)
    work = {"same solve": lambda: solver(x, u), "numpy sum": lambda: np.sum(zeros)}
    for fn in work.values():
        fn()
    rows = []
    for name, fn in work.items():
        for _ in range(calls):
            t0 = time.perf_counter()
            fn()
            rows.append(dict(horizon=N, path=name, call_us=(time.perf_counter() - t0) * 1e6))
    return pd.DataFrame(rows)


def summarize(closed: pd.DataFrame, opened: pd.DataFrame, probed: pd.DataFrame) -> pd.DataFrame:
    out = []
    for (N, path), g in closed.groupby(["horizon", "path"]):
        s = g["step_us"]
        out.append(dict(horizon=N, kind="closed-loop step", path=path, median_us=s.median(),
                        p99_us=s.quantile(0.99), max_us=s.max(), method_median_us=g["method_us"].median(),
                        nodes_median=g["nodes"].median(), nodes_max=g["nodes"].max(),
                        on_compiled_path=float((g["took"] == "compiled").mean())))
    for (N, path), g in opened.groupby(["horizon", "path"]):
        s = g["solve_us"]
        out.append(dict(horizon=N, kind="open-loop solve", path=path, median_us=s.median(),
                        p99_us=s.quantile(0.99), max_us=s.max()))
    for (N, path), g in probed.groupby(["horizon", "path"]):
        s = g["call_us"]
        out.append(dict(horizon=N, kind="fixed-work probe", path=path, median_us=s.median(),
                        p99_us=s.quantile(0.99), max_us=s.max()))
    table = pd.DataFrame(out)
    for (_N, _kind), g in table[table["kind"] != "fixed-work probe"].groupby(["horizon", "kind"]):
        full = g.loc[g["path"] == "full", "median_us"].iloc[0]
        table.loc[g.index, "full_over_this"] = full / g["median_us"]
    return table


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    closed = pd.concat([closed_loop(N, args.states, args.steps, args.rounds) for N in args.horizons])
    opened = pd.concat([open_loop(N, args.states, args.repeat) for N in args.horizons])
    probed = pd.concat([probe(N, args.states * args.steps) for N in args.horizons])
    table = summarize(closed, opened, probed)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(table.round(2).to_string(index=False))
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        command = "python benchmarks/control_step.py " + " ".join(sys.argv[1:] if argv is None else argv)
        for name, frame in (("steps.csv", closed), ("summary.csv", table)):
            with open(out / name, "w") as fh:
                fh.write(f"# command: {command}\n")
                frame.to_csv(fh, index=False)
        from hybridmpc.bench.report import machine_info

        (out / "machine.json").write_text(json.dumps({"command": command, **machine_info()}, indent=2,
                                                     default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
