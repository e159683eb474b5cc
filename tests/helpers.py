"""Shared test helpers (imported as ``from helpers import ...``; fixtures stay in conftest.py)."""

from __future__ import annotations

import numpy as np

import hybridmpc as hm


def random_states(problem, n: int, seed: int = 0, z_scale: float = 0.5, xi_scale: float = 2.0):
    """``n`` seeded random ``(x0, u_prev)`` pairs at which ``problem`` is feasible."""
    # the feasibility screen uses the fastest exact method; the tests then compare methods
    screen = "bnb"
    rng = np.random.default_rng(seed)
    nxi = problem.system.nx - 1
    out = []
    while len(out) < n:
        x0 = np.concatenate([[rng.uniform(-z_scale, z_scale)], rng.uniform(-xi_scale, xi_scale, nxi)])
        u_prev = rng.uniform(-z_scale, z_scale)
        try:
            problem.solve(x0, u_prev, method=screen)
        except hm.InfeasibleError:
            continue
        out.append((x0, u_prev))
    return out


#: The commit the bench records in tests that run it (fixture ``fixed_commit``; the tree's HEAD can
#: move while they run).
COMMIT = {"commit": "0000000000test", "dirty": False}
