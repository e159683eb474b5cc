"""Application layer (``hybridmpc reproduce``): the paper's Section 4 example end to end (Figs 3-7 and a summary table).

The paper does not state its initial state; the default here is ``xi_0 = [1, 1]``, ``z_0 = 0``,
``u_{-1} = 0``, which gives a clear limit cycle for the uncompensated loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import examples
from .control import LinearMPCController, RecedingHorizonController
from .errors import ModelError
from .plotting import plot_outputs, plot_response
from .simulate import simulate

__all__ = ["reproduce", "ReproduceResult", "CONTROLLERS", "summarize"]


def _svd_controller(horizon):
    from .svd_control import SVDController

    return SVDController(examples.seron2005(horizon, restricted=True), name="svd")


#: name -> (factory(horizon) -> controller, backlash in the loop?)
CONTROLLERS: dict[str, tuple[Callable, bool]] = {
    # MPC for the linear plant alone, no backlash in the loop (Fig 3)
    "linear-no-backlash": (lambda N: LinearMPCController.like(examples.seron2005(N), "linear-no-backlash"), False),
    # the same controller with the backlash in the loop (Fig 4)
    "linear-with-backlash": (lambda N: LinearMPCController.like(examples.seron2005(N), "linear-with-backlash"), True),
    # the paper's RHOptC: its restricted sequence set (2^N, last mode not the dead zone) (Fig 5).
    # Its QPs by DAQP (active set, as the benchmarks' reference loops): with Clarabel's setup per
    # QP the two RHOptC loops were 8 of the 9 s of a warm `hybridmpc reproduce` (cProfile, commit
    # 75ac41b), and Clarabel's tolerance picked a sequence 1.2e-10 above the optimum at k = 17.
    "rhoptc": (lambda N: RecedingHorizonController(examples.seron2005(N, restricted=True), "enumerate",
                                                   solver="daqp", name="rhoptc"), True),
    # the exact optimum over all 3^N sequences
    "rhoptc-exact": (lambda N: RecedingHorizonController(examples.seron2005(N), "enumerate", solver="daqp",
                                                         name="rhoptc-exact"), True),
    # the SVD algorithm of Section 3 (Fig 6)
    "svd": (_svd_controller, True),
}


@dataclass(frozen=True)
class ReproduceResult:
    """Trajectories (one frame, ``controller`` column), the summary table and the files written."""

    trajectories: pd.DataFrame
    summary: pd.DataFrame
    files: list[Path]


def summarize(trajectories: pd.DataFrame, settle_from: int = 15, tail: int = 20) -> pd.DataFrame:
    """Per controller: closed-loop cost, oscillation over the last ``tail`` steps, solve time.

    Columns: ``controller``, ``cost`` (sum of stage costs), ``peak_to_peak_y`` (over the last
    ``tail`` steps), ``max_abs_y_from_<settle_from>``, ``median_solve_ms``.
    """
    recs = []
    for name, f in trajectories.groupby("controller", sort=False):
        y = f["y"].to_numpy()
        recs.append({
            "controller": name,
            "cost": float(f["stage_cost"].sum()),
            "peak_to_peak_y": float(np.ptp(y[-tail:])),
            f"max_abs_y_from_{settle_from}": float(np.max(np.abs(y[settle_from:]))),
            "median_solve_ms": 1e3 * float(f["solve_time"].median()),
        })
    return pd.DataFrame(recs)


def _available(name: str) -> bool:
    if name != "svd":
        return True
    try:
        import hybridmpc.svd_control  # noqa: F401
    except ImportError:
        return False
    return True


def reproduce(out, horizon: int = 5, steps: int = 40, x0=None, u_prev: float | None = None,
              controllers=None, progress: bool = False) -> ReproduceResult:
    """Run the Section 4 example and write ``trajectories.csv``, ``summary.csv`` and the figures.

    Parameters
    ----------
    out : path
        Output directory (created if missing). Every argument is checked before anything is
        printed or created (:class:`ModelError`, naming it).
    horizon, steps : int
        N (paper: 5) and the closed-loop length (default 40).
    x0 : array_like, optional
        ``[z_0, xi_0]``; default ``[0, 1, 1]``.
    u_prev : float, optional
        ``u_{-1}``; default 0.
    controllers : list of str, optional
        Subset of :data:`CONTROLLERS`; default all that are available.
    progress : bool
        Print one line per controller.
    """
    from .bench.store import check_out, prepare_out

    # every argument is checked before anything is printed or created
    check_out(out)
    names = [n for n in CONTROLLERS if _available(n)] if controllers is None else list(controllers)
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise ModelError(f"controllers: unknown {unknown}; expected some of {list(CONTROLLERS)}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ModelError(f"steps: expected a positive integer, got {steps!r}")
    problem = examples.seron2005(horizon)  # checks the horizon
    x0 = examples.SERON2005_X0 if x0 is None else x0
    u_prev = examples.SERON2005_U_PREV if u_prev is None else u_prev
    nx = problem.system.nx
    if np.ndim(x0) == 1 and len(x0) != nx:
        raise ModelError(f"x0: expected {nx} numbers z0 xi0_1 ... xi0_{nx - 1} (z0 = v_(-1), the backlash output "
                         f"before the first step; xi0 the plant state), got {len(x0)}: {list(x0)}")
    theta = problem.theta(x0, u_prev)  # checks the state: x0 = [z0, xi0], u_prev = u_{-1}
    x0, u = problem.split_theta(theta)
    u_prev = float(u[0])
    system = problem.system
    out = prepare_out(out)
    frames = {}
    for name in names:
        factory, in_loop = CONTROLLERS[name]
        if progress:
            print(f"simulating {name} ...", flush=True)
        frames[name] = simulate(system, factory(horizon), x0, u_prev, steps, backlash_in_loop=in_loop)
    traj = pd.concat([f.assign(controller=n) for n, f in frames.items()], ignore_index=True)
    traj = traj[["controller"] + [c for c in traj.columns if c != "controller"]]
    summary = summarize(traj, settle_from=min(15, steps - 1), tail=min(20, steps))
    files = [out / "trajectories.csv", out / "summary.csv"]
    traj.to_csv(files[0], index=False)
    summary.to_csv(files[1], index=False)
    state = f"x0 = {np.round(x0, 6).tolist()}, u_prev = {u_prev:g}, N = {horizon}"
    figures = {
        "fig3_linear_no_backlash.png": ("linear-no-backlash", "Fig 3: linear MPC, no backlash in the loop", False),
        "fig4_linear_with_backlash.png": ("linear-with-backlash", "Fig 4: linear MPC, backlash in the loop", True),
        "fig5_rhoptc.png": ("rhoptc", "Fig 5: RHOptC with backlash compensation", True),
        "fig6_svd.png": ("svd", "Fig 6: SVD algorithm with backlash compensation", True),
    }
    for fname, (name, title, show_v) in figures.items():
        if name in frames:
            fig = plot_response(frames[name], f"{title}\n{state}", show_backlash=show_v)
            fig.savefig(out / fname, dpi=120)
            files.append(out / fname)
    compare = {n: frames[n] for n in ("linear-with-backlash", "rhoptc", "svd") if n in frames}
    if compare:
        fig = plot_outputs(compare, f"Fig 7: output under each controller\n{state}")
        fig.savefig(out / "fig7_outputs.png", dpi=120)
        files.append(out / "fig7_outputs.png")
    return ReproduceResult(traj, summary, files)
