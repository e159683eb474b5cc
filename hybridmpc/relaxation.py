"""Formulations layer: convex relaxations of one stage of a PWA system, valid in every allowed mode.

A relaxed stage replaces the choice among the allowed modes (4)-(6) of a stage by one convex
model that every allowed transition satisfies, so that a QP over relaxed stages bounds the cost
(13) of every mode sequence it covers (the lower bounds of method 'bnb', ``docs/bnb.md``):

* for the backlash (3) the band ``m(u_j - r) <= v_j <= m(u_j - l)`` with ``z_{j+1} = v_j`` and
  the plant ``xi_{j+1} = A xi_j + B v_j`` kept exactly -- the convex hull of the graph of (3)
  over all ``z_j``, the tightest relaxation that forgets ``z_j``;
* for any other PWA system the directions ``K`` in which every allowed mode's successor agrees
  (``K x_{j+1} = K (A_i x_j + B_i u_j + c_i)`` for all ``i``) as equalities, the other state
  rows free;
* a stage with one allowed mode is that mode exactly.

Where the allowed modes of a backlash stage exclude the dead zone (the paper's restricted
problem), the band is still the hull, but every true transition lies on one of its two edges:
``s_j = u_j - v_j / m`` is ``r`` or ``l``, never between. :attr:`StageRelaxation.two_valued`
says so; the lifted cost of method 'bnb' adds ``mu_j (s_j - l)(r - s_j)``, zero on both edges and
positive inside the band (``hybridmpc.methods.bnb.tables``).

From the second stage on, a backlash stage also knows where its input can be relative to its
output: ``z_j = v_{j-1}`` lies in the band of ``u_{j-1}`` (every mode of (3) keeps it there) and
``|u_j - u_{j-1}| <= D`` (the rate limit (10), or the width of the input bounds). In the
coordinates ``(u_j - u_{j-1}, p_j = u_j - z_j / m, (v_j - z_j) / m)`` the allowed modes are then
bounded polytopes, and the facets of their convex hull (:func:`play_hull`) are cuts that the band
alone misses: the band tilted by the input's move, so a relaxed output can no longer rest in the
dead zone, or jump across it, while its input moves by the full rate. Every true transition
satisfies them; the first stage, whose ``z_0`` is data that need not lie in the band of
``u_{-1}``, keeps the band alone.

Relaxations depend only on the system, the set of allowed modes and ``D``; :func:`relaxation`
keeps them per problem in ``problem.cache``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .stages import agreeing_directions
from .systems import BacklashSystem, PWASystem

if TYPE_CHECKING:  # pragma: no cover
    from .problem import HorizonProblem

__all__ = ["StageRelaxation", "stage_relaxation", "relaxation", "play_hull"]

_CACHE_KEY = "bnb_relaxations"


@dataclass(frozen=True)
class StageRelaxation:
    """A convex outer model of one stage, valid in every allowed mode.

    ``x_{j+1} = Ax x_j + Bu u_j + Bv v_j + c`` (``Bu`` (nx, nu), ``Gu`` (k, nu)) with auxiliary
    variables ``v_j = S x_{j+1}`` (``nv`` of them) and ``Gx x_j + Gu u_j + Gp u_{j-1} + Gv v_j <= g``
    (``Gp`` (k, nu), zero unless the stage has a previous input, see :func:`play_hull`). Every true transition of an
    allowed mode is such a transition for some ``v_j``, and mode ``i`` is the relaxed transition
    with ``v_j = S (A_i x_j + B_i u_j + c_i)``.

    ``two_valued``: ``(du, dv, lo, hi)`` where the scalar ``s = du'u_j + dv'v_j`` is ``lo`` or ``hi``
    in every allowed mode and lies in ``[lo, hi]`` in the relaxation (a backlash stage without
    its dead zone: ``s = u - v/m``, ``{l, r}``); None otherwise.
    """

    nv: int
    Ax: np.ndarray
    Bu: np.ndarray
    Bv: np.ndarray
    c: np.ndarray
    Gx: np.ndarray
    Gu: np.ndarray
    Gv: np.ndarray
    g: np.ndarray
    S: np.ndarray
    kind: str
    two_valued: tuple[np.ndarray, np.ndarray, float, float] | None = None
    Gp: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.Gp is None:
            object.__setattr__(self, "Gp", np.zeros_like(self.Gu))


def _vertices(A: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """The vertices of the bounded 3-D polytope ``A x <= b`` (every triple of its planes)."""
    out = []
    for rows in itertools.combinations(range(len(b)), 3):
        M = A[list(rows)]
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        x = np.linalg.solve(M, b[list(rows)])
        if np.all(A @ x <= b + 1e-9 * (1.0 + np.abs(b))):
            out.append(x)
    return out


def play_hull(left: float, right: float, step: float, modes: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Facets ``F y <= f`` of the convex hull of a backlash stage's allowed modes.

    ``y = (du, p, e)`` with ``du = u_j - u_{j-1}``, ``p = u_j - z_j / m`` and ``e = (v_j - z_j) / m``;
    by (3) ``e`` is ``p - l`` in mode 1 (``p <= l``), 0 in mode 2 (``l <= p <= r``) and ``p - r``
    in mode 3 (``p >= r``), and on every true trajectory from the second stage on ``l <= p - du
    <= r`` (``z_j`` in the band of ``u_{j-1}``) and ``|du| <= step``. Each allowed mode is then a
    bounded polytope; the hull of their vertices (Qhull, ``scipy.spatial.ConvexHull``) gives the
    facets. Returned: the facets that couple ``e`` with ``du`` (rows normalized to ``max |F_r| =
    1``). The hull's other facets are the band of this stage and of the previous one, the rate
    limit, and chords of the dead zone in ``(p, e)`` alone, which the coupled facets leave little
    to add: on the paper's problem (20 harness states) the search expands 259 nodes at N = 5
    with the band alone, 225 with the chords, 195 with the coupled facets and 194 with both, for
    rows that every node pays for.

    For ``step >= r - l`` the coupled facets are the band shifted by ``du``:
    ``p - r - (r - l) du / step <= e <= p - l - (r - l) du / step``, i.e. ``v_j`` follows the
    left edge at ``u_j = u_{j-1} - step`` and the right one at ``u_{j-1} + step``.

    Parameters
    ----------
    left, right : float
        ``l < 0 < r`` of (3).
    step : float > 0
        The largest ``|u_j - u_{j-1}|``. A hull that is flat (no facets) gives no rows.
    modes : the allowed modes (0-based: 0, 1, 2 for the paper's 1, 2, 3)
    """
    from scipy.spatial import ConvexHull

    l, r, D = float(left), float(right), float(step)
    common = [([-1, 1, 0], r), ([1, -1, 0], -l), ([1, 0, 0], D), ([-1, 0, 0], D)]
    piece = {0: [([0, 1, 0], l), ([0, -1, 1], -l), ([0, 1, -1], l)],                       # e = p - l, p <= l
             1: [([0, 1, 0], r), ([0, -1, 0], -l), ([0, 0, 1], 0.0), ([0, 0, -1], 0.0)],   # e = 0
             2: [([0, -1, 0], -r), ([0, -1, 1], -r), ([0, 1, -1], r)]}                     # e = p - r, p >= r
    points = []
    for mode in modes:
        rows = common + piece[mode]
        points += _vertices(np.array([a for a, _ in rows], float), np.array([b for _, b in rows], float))
    points = np.unique(np.round(np.array(points).reshape(-1, 3), 12), axis=0)
    if len(points) < 4 or np.linalg.matrix_rank(points[1:] - points[0], tol=1e-9) < 3:
        return np.zeros((0, 3)), np.zeros(0)                # a flat hull (e.g. no allowed move)
    hull = ConvexHull(points)
    eq = hull.equations                                   # a y + c <= 0 on the hull
    scale = np.abs(eq[:, :3]).max(axis=1)
    F, f = eq[:, :3] / scale[:, None], -eq[:, 3] / scale
    keep = (np.abs(F[:, 0]) > 1e-9) & (np.abs(F[:, 2]) > 1e-9)
    out = []
    for row in np.column_stack([F, f])[keep]:
        if not any(np.allclose(row, known, atol=1e-9) for known in out):
            out.append(row)
    out = np.array(out).reshape(-1, 4)
    return out[:, :3], out[:, 3]


def stage_relaxation(system: PWASystem, modes: Sequence[int], step: float | None = None) -> StageRelaxation:
    """The relaxation of one stage whose allowed modes (0-based) are ``modes``.

    ``step``: for a backlash stage after the first, the largest ``|u_j - u_{j-1}|`` (None or
    infinite: unknown, the band alone); its cuts are :func:`play_hull`'s.

    * One allowed mode: that mode exactly (its dynamics and region), ``nv = 0``.
    * :class:`~hybridmpc.BacklashSystem`: the band ``m(u - r) <= v <= m(u - l)`` with
      ``z+ = v`` and ``xi+ = A xi + B v`` (``nv = 1``); every mode of (3) satisfies it. Without
      the dead zone among ``modes`` every transition is on an edge of the band (``two_valued``).
    * Any other PWA system: the directions ``K`` in which every allowed mode's successor agrees
      (``K x+ = K (A_i x + B_i u + c_i)`` for all ``i``) are kept as equalities, the remaining
      state rows ``s`` are free variables ``v = x+_s``; no inequality (``nv = len(s)``).
    """
    nx = system.nx
    modes = tuple(modes)
    if len(modes) == 1:
        m = system.modes[modes[0]]
        return StageRelaxation(0, m.A, m.Bm, np.zeros((nx, 0)), m.c, m.Ex, m.Eum, np.zeros((m.e.size, 0)),
                               m.e, np.zeros((0, nx)), "exact")
    if isinstance(system, BacklashSystem):
        bl, plant = system.backlash, system.plant
        mm, r, l = bl.slope, bl.right, bl.left
        Ax = np.zeros((nx, nx))
        Ax[1:, 1:] = plant.A
        Bv = np.concatenate([[1.0], plant.B])[:, None]
        Gx = np.zeros((2, nx))
        Gu, Gp, Gv = np.array([[-mm], [mm]]), np.zeros((2, 1)), np.array([[1.0], [-1.0]])
        g = np.array([-mm * l, mm * r])
        if step is not None and np.isfinite(step):
            # F (du, p, e) <= f with du = u - u_prev, p = u - z/m, e = (v - z)/m
            F, f = play_hull(l, r, step, modes)
            cx = np.zeros((len(f), nx))
            cx[:, 0] = -(F[:, 1] + F[:, 2]) / mm
            Gx, Gu, Gp = np.vstack([Gx, cx]), np.vstack([Gu, F[:, :1] + F[:, 1:2]]), np.vstack([Gp, -F[:, :1]])
            Gv, g = np.vstack([Gv, F[:, 2:] / mm]), np.concatenate([g, f])
        edges = None
        if BacklashSystem.DEADZONE - 1 not in modes:   # right (v = m(u - r)) or left (v = m(u - l)) only
            edges = (np.ones(1), np.array([-1.0 / mm]), float(l), float(r))
        return StageRelaxation(1, Ax, np.zeros((nx, 1)), Bv, np.zeros(nx), Gx, Gu, Gv, g, np.eye(nx)[:1], "band",
                               edges, Gp)
    K, switched = agreeing_directions([system.modes[i] for i in modes])
    # x+ = Tinv [K (A x + B u + c); v] with T = [K; E_s]
    Tinv = np.linalg.inv(np.vstack([K, np.eye(nx)[switched]]))
    nk, nv = K.shape[0], len(switched)
    m0 = system.modes[modes[0]]
    Ax = Tinv[:, :nk] @ K @ m0.A
    Bu = Tinv[:, :nk] @ K @ m0.Bm
    c = Tinv[:, :nk] @ K @ m0.c
    Bv = Tinv[:, nk:]
    return StageRelaxation(nv, Ax, Bu, Bv, c, np.zeros((0, nx)), np.zeros((0, system.nu)), np.zeros((0, nv)),
                           np.zeros(0),
                           np.eye(nx)[switched], "agreeing-directions")


def relaxation(problem: HorizonProblem, stage: int) -> StageRelaxation:
    """The relaxation of ``stage`` of ``problem`` over its allowed modes (cached in ``problem.cache``)."""
    cache = problem.cache.setdefault(_CACHE_KEY, {})
    modes = problem.allowed_modes(stage)
    step = None
    if stage > 0 and isinstance(problem.system, BacklashSystem) and len(modes) > 1:
        step = float(min(problem.rate.min(), (problem.u_hi - problem.u_lo).min()))
        step = step if np.isfinite(step) and step > 0 else None
    rel = cache.get((modes, step))
    if rel is None:
        rel = cache[modes, step] = stage_relaxation(problem.system, modes, step)
    return rel
