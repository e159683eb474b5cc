"""A first session's wait: the first ``problem.solve(..., method='bnb')`` plus the first
``BnBController`` call, from an empty numba cache, in fresh processes (issue #26).

Each run is a new interpreter with its own empty ``NUMBA_CACHE_DIR`` and ``PYTHONHASHSEED`` (the
run's index), timing with ``time.perf_counter`` the solve and the controller call on the paper's
problem (``examples.seron2005(5)`` from ``SERON2005_X0``); imports are timed apart. Prints one
line per run and the range and median of the solve plus the call (the figure
:data:`hybridmpc.methods.bnb.kernel.COMPILE_SECONDS` quotes)::

    python benchmarks/first_use.py [--runs 10]

Run it on an otherwise idle machine: the two cores are the point (a child process compiles the
search's callees while the parent compiles the search).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

#: One run: prints {"import": s, "solve": s, "controller": s}.
RUN = """
import json, time
t0 = time.perf_counter()
import hybridmpc as hm
from hybridmpc.control import BnBController
from hybridmpc.examples import SERON2005_U_PREV, SERON2005_X0
t1 = time.perf_counter()
problem = hm.examples.seron2005(5)
problem.solve(SERON2005_X0, SERON2005_U_PREV, method="bnb")
t2 = time.perf_counter()
BnBController(problem)(SERON2005_X0, SERON2005_U_PREV)
t3 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "solve": t2 - t1, "controller": t3 - t2}))
"""


def first_use(seed: int) -> dict:
    """One fresh process on an empty cache: its timings (seconds)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONHASHSEED=str(seed))
        res = subprocess.run([sys.executable, "-c", RUN], capture_output=True, text=True, env=env, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    args = ap.parse_args(argv)
    totals = []
    for seed in range(args.runs):
        t = first_use(seed)
        totals.append(t["solve"] + t["controller"])
        print(f"run {seed}: import {t['import']:.2f} s, first solve {t['solve']:.2f} s, "
              f"first controller call {t['controller']:.2f} s, both {totals[-1]:.2f} s", flush=True)
    print(f"solve + controller call: {min(totals):.1f}-{max(totals):.1f} s, median {statistics.median(totals):.1f} s, "
          f"{sum(t <= 20.0 for t in totals)} of {len(totals)} within 20 s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
