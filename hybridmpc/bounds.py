"""Big-M constants from reachable bounds (never a silent constant).

At a state ``theta = [u_{-1}; x_0]`` every feasible input lies in the box that the rate limit
(10), the magnitude bounds and (for the backlash) the terminal constraint (12) allow; the system
bounds the states reached from that box (:meth:`PWASystem.state_box`). Over those boxes,
interval arithmetic bounds each mode's region rows and the gap between the true successor and
each mode's affine successor: these are the big-M constants of the MLD model (:mod:`.mld`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .problem import HorizonProblem

__all__ = ["BigM", "input_box", "big_m"]


def input_box(problem: HorizonProblem, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box ``[u_lo, u_hi]`` holding every feasible ``u_0 ... u_{N-1}`` at ``theta``."""
    N, d = problem.horizon, problem.rate_limit
    steps = d * np.arange(1, N + 1)
    lo, hi = problem.input_bounds
    u_lo = np.maximum(theta[0] - steps, lo)
    u_hi = np.minimum(theta[0] + steps, hi)
    # the bounds also propagate backwards through the rate limit
    for j in range(N - 2, -1, -1):
        u_lo[j] = max(u_lo[j], u_lo[j + 1] - d)
        u_hi[j] = min(u_hi[j], u_hi[j + 1] + d)
    if problem.terminal is not None:
        u_lo, u_hi = problem.system.input_box(u_lo, u_hi, d)
    return u_lo, u_hi


def _interval(Mat: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, r = Mat @ (0.5 * (lo + hi)), np.abs(Mat) @ (0.5 * (hi - lo))
    return c - r, c + r


@dataclass(frozen=True)
class BigM:
    """Big-M constants at one state, per stage ``j`` and mode ``i`` (0-based).

    Attributes
    ----------
    u_lo, u_hi : (N,) input box; x_lo, x_hi : (N + 1, nx) state box.
    region : list over modes of (N, rows_i) arrays: upper bounds of ``Ex x_j + Eu u_j - e``.
    up, down : list over modes of (N, nx) arrays: bounds of ``x_{j+1} - f_i(x_j, u_j)`` from
        above and of ``f_i(x_j, u_j) - x_{j+1}``.
    """

    u_lo: np.ndarray
    u_hi: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray
    region: list[np.ndarray]
    up: list[np.ndarray]
    down: list[np.ndarray]

    @property
    def empty(self) -> bool:
        """Whether the input box is empty (the problem is then infeasible)."""
        return bool(np.any(self.u_lo > self.u_hi + 1e-12))

    def to_frame(self) -> pd.DataFrame:
        """One row per (stage, mode, kind, row): the constants for inspection."""
        recs = []
        for i, (reg, up, dn) in enumerate(zip(self.region, self.up, self.down)):
            for j in range(reg.shape[0]):
                recs += [dict(stage=j, mode=i + 1, kind="region", row=k, M=float(v)) for k, v in enumerate(reg[j])]
                recs += [dict(stage=j, mode=i + 1, kind="dynamics_up", row=k, M=float(v)) for k, v in enumerate(up[j])]
                recs += [dict(stage=j, mode=i + 1, kind="dynamics_down", row=k, M=float(v)) for k, v in enumerate(dn[j])]
        return pd.DataFrame.from_records(recs)


def big_m(problem: HorizonProblem, theta: np.ndarray) -> BigM:
    """Big-M constants valid at ``theta`` (see the module docstring)."""
    sys, N = problem.system, problem.horizon
    u_lo, u_hi = input_box(problem, theta)
    x_lo, x_hi = sys.state_box(theta[1:], u_lo, np.maximum(u_hi, u_lo))
    region, up, down = [], [], []
    for mode in sys.modes:
        reg = np.empty((N, mode.e.size))
        mu, md = np.empty((N, sys.nx)), np.empty((N, sys.nx))
        for j in range(N):
            zlo = np.concatenate([x_lo[j], [u_lo[j]]])
            zhi = np.concatenate([x_hi[j], [u_hi[j]]])
            _, g_hi = _interval(np.column_stack([mode.Ex, mode.Eu]), zlo, zhi)
            reg[j] = np.maximum(g_hi - mode.e, 0.0)
            f_lo, f_hi = _interval(np.column_stack([mode.A, mode.B]), zlo, zhi)
            mu[j] = np.maximum(x_hi[j + 1] - (f_lo + mode.c), 0.0)
            md[j] = np.maximum((f_hi + mode.c) - x_lo[j + 1], 0.0)
        region.append(reg)
        up.append(mu)
        down.append(md)
    return BigM(u_lo, u_hi, x_lo, x_hi, region, up, down)
