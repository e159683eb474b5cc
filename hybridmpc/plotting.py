"""Simulate layer: figures, the paper's Figs 3-7 from simulation frames, and small helpers for other plots.

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot, so it works in
scripts, on headless machines and in notebooks alike.
"""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd
from matplotlib.figure import Figure

__all__ = ["plot_response", "plot_outputs", "plot_modes"]


def plot_response(frame: pd.DataFrame, title: str, *, show_backlash: bool = True) -> Figure:
    """Output (top) and input signals (bottom) of one closed loop, as in Figs 3-6.

    Parameters
    ----------
    frame : DataFrame from :func:`hybridmpc.simulate` (columns k, y, u, v).
    title : str
    show_backlash : bool
        Plot the backlash input ``u`` and output ``v`` (Figs 4-6); False plots ``u`` only (Fig 3).
    """
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax_y, ax_u = fig.subplots(2, 1, sharex=True)
    ax_y.plot(frame["k"], frame["y"], "k.-", lw=1)
    ax_y.axhline(0.0, color="0.7", lw=0.8)
    ax_y.set_ylabel("output y")
    ax_y.set_title(title)
    ax_u.step(frame["k"], frame["u"], where="post", label="backlash input u" if show_backlash else "input u")
    if show_backlash:
        ax_u.step(frame["k"], frame["v"], where="post", ls="--", label="backlash output v")
    ax_u.set_xlabel("step k")
    ax_u.set_ylabel("input")
    ax_u.legend(loc="upper right", fontsize="small")
    return fig


def plot_outputs(frames: Mapping[str, pd.DataFrame], title: str = "Output under each controller") -> Figure:
    """The outputs of several closed loops on one axis (Fig 7)."""
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.subplots()
    for label, frame in frames.items():
        ax.plot(frame["k"], frame["y"], ".-", lw=1, label=label)
    ax.axhline(0.0, color="0.7", lw=0.8)
    ax.set_xlabel("step k")
    ax.set_ylabel("output y")
    ax.set_title(title)
    ax.legend(fontsize="small")
    return fig


def plot_modes(frame: pd.DataFrame, title: str = "Planned mode sequences") -> Figure:
    """The first planned mode (region 1, 2, 3) and the backlash gap ``u - v`` over time."""
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax_m, ax_g = fig.subplots(2, 1, sharex=True)
    first = frame["modes"].astype(str).str[:1].replace("", "0").astype(int)
    ax_m.step(frame["k"], first, where="post")
    ax_m.set_yticks([1, 2, 3], ["1 down", "2 dead", "3 up"])
    ax_m.set_title(title)
    ax_g.step(frame["k"], frame["u"] - frame["v"], where="post")
    ax_g.set_ylabel("u - v")
    ax_g.set_xlabel("step k")
    return fig
