"""Methods layer, method 'svd': the admissible set Z_N of Definition 1.

``zeta = [u_{-1}; x_0]`` is in Z_N when the SVD control sequence (21) exists, i.e. when some
mode sequence of the restricted set (last mode not the dead zone, (15)) has an interior point of
its constraints (17): (17) contains a ball of radius ``min_radius``, i.e. (17) tightened by
``min_radius`` is feasible (decided by the compiled projection of :mod:`.kernel`; the
Chebyshev-centre LP of :mod:`.geometry` decides it after a numerical failure). Z_N is where the
SVD Algorithm may start (Theorem 2, :class:`~hybridmpc.svd_control.SVDController`).

* :func:`is_admissible` -- one state, stopping at the first admissible sequence;
* :func:`admissible_map` -- Z_N over a 2-D grid of ``zeta``, for a plot.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..._validate import as_scalar, as_vector
from ...errors import ModelError
from ...problem import HorizonProblem
from .method import _interior, _min_margin, _resolve, _state, sequence_data
from .tables import svd_tables

__all__ = ["is_admissible", "admissible_map"]


def is_admissible(problem: HorizonProblem, x0, u_prev: float = 0.0, *, solver: str | None = None,
                  **options) -> bool:
    """Whether ``zeta = [u_prev; x0]`` is in the admissible set Z_N of Definition 1.

    ``zeta`` is admissible when the SVD construction (21) exists, i.e. when some sequence of
    the restricted set (:func:`~hybridmpc.methods.svd.svd_problem`) has an interior point of
    (17) (Chebyshev radius above ``min_radius``). Stops at the first such sequence.

    Parameters
    ----------
    problem : HorizonProblem
    x0 : (nx,) array_like
    u_prev : float
    solver, **options
        As for :func:`~hybridmpc.methods.svd.solve_svd` (``no_deadzone``, ``min_radius``;
        ``interior`` is accepted and does not change the answer).
    """
    if "time_limit" in options:
        raise ModelError("time_limit: not an option of is_admissible (it stops at the first admissible "
                         "sequence)")
    from .kernel import first_admissible

    work, solver, min_radius, _, _, _ = _resolve(problem, solver, options)
    theta = work.theta(x0, u_prev)
    data = sequence_data(work)
    # the interior rule does not change admissibility: only the tightened feasibility decides it
    failed = False
    for grp in svd_tables(work, data).groups:
        st = _state(grp, theta)
        found = first_admissible(np.flatnonzero(st["admitted"]), grp.n_rows, grp.L, grp.V, grp.norms, st["rhs"],
                                 st["ut"], _min_margin(min_radius))
        if found >= 0:
            return True
        failed = failed or found == -2
    if failed:  # numerical trouble somewhere: the LP decides
        return any(_interior(item, theta, min_radius, solver, "chebyshev") is not None for item in data)
    return False


def _axis(problem: HorizonProblem, axis) -> int:
    """Index of ``axis`` in ``zeta = [u_prev; x]``: 'u_prev', a state name, or a state index."""
    names = problem.system.state_names
    if isinstance(axis, str):
        if axis == "u_prev":
            return 0
        if axis in names:
            return 1 + names.index(axis)
        raise ModelError(f"axes: expected 'u_prev', one of the state names {list(names)} or a state index, "
                         f"got {axis!r}")
    is_int = isinstance(axis, (int, np.integer)) and not isinstance(axis, (bool, np.bool_))
    if not is_int or not 0 <= axis < len(names):
        raise ModelError(f"axes: expected a state index in 0..{len(names) - 1}, 'u_prev' or a state name, "
                         f"got {axis!r}")
    return 1 + int(axis)


def admissible_map(problem: HorizonProblem, grid_a: Sequence[float], grid_b: Sequence[float],
                   axes: tuple = ("u_prev", "z"), base_x0=None, u_prev: float = 0.0, *,
                   solver: str | None = None, **options) -> np.ndarray:
    """Z_N (Definition 1) over a 2-D slice of ``zeta = [u_prev; x]``, for a plot.

    Parameters
    ----------
    problem : HorizonProblem
    grid_a, grid_b : 1-D array_like
        Values of the first and second coordinate of the slice.
    axes : pair of (int | str)
        The two coordinates varied: a state index into ``x`` (0 = ``z`` for the backlash), a
        state name (``'z'``, ``'xi1'``, ...) or ``'u_prev'``. Default ``('u_prev', 'z')``: for
        the backlash, (17) involves only the inputs and ``z`` (rate limit (10), regions (6),
        terminal constraint (12)), so Z_N is a cylinder over ``xi`` and a slice in ``xi`` is
        all True or all False.
    base_x0 : (nx,) array_like, optional
        The other state components (default zeros).
    u_prev : float
        ``u_{-1}`` when it is not an axis.
    solver, **options
        As for :func:`is_admissible`.

    Returns
    -------
    (len(grid_a), len(grid_b)) bool array
        ``out[i, j]`` is whether the point with ``axes[0] = grid_a[i]``, ``axes[1] = grid_b[j]``
        is admissible (``matplotlib``: ``pcolormesh(grid_a, grid_b, out.T)``).

    Notes
    -----
    One :func:`is_admissible` per grid point: an admissible point usually stops at the first
    sequences, a non-admissible one tries every sequence (a 25 x 25 grid of the N = 5 example
    over ``(u_prev, z)`` takes about 0.03 s).
    """
    if len(axes) != 2:
        raise ModelError(f"axes: expected two coordinates, got {axes!r}")
    ia, ib = _axis(problem, axes[0]), _axis(problem, axes[1])
    if ia == ib:
        raise ModelError(f"axes: expected two different coordinates, got {axes!r}")
    nx = problem.system.nx
    base = np.zeros(nx) if base_x0 is None else as_vector(base_x0, "base_x0", nx)
    zeta = np.concatenate([[as_scalar(u_prev, "u_prev")], base])
    ga, gb = as_vector(grid_a, "grid_a"), as_vector(grid_b, "grid_b")
    out = np.zeros((ga.size, gb.size), dtype=bool)
    for i, a in enumerate(ga):
        for j, b in enumerate(gb):
            zeta[ia], zeta[ib] = a, b
            out[i, j] = is_admissible(problem, zeta[1:], zeta[0], solver=solver, **options)
    return out
