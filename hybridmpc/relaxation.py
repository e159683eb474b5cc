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

Relaxations depend only on the system and the set of allowed modes; :func:`relaxation` keeps them
per problem in ``problem.cache``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .stages import agreeing_directions
from .systems import BacklashSystem, PWASystem

if TYPE_CHECKING:  # pragma: no cover
    from .problem import HorizonProblem

__all__ = ["StageRelaxation", "stage_relaxation", "relaxation"]

_CACHE_KEY = "bnb_relaxations"


@dataclass(frozen=True)
class StageRelaxation:
    """A convex outer model of one stage, valid in every allowed mode.

    ``x_{j+1} = Ax x_j + Bu u_j + Bv v_j + c`` (``Bu`` (nx, nu), ``Gu`` (k, nu)) with auxiliary variables ``v_j = S x_{j+1}``
    (``nv`` of them) and ``Gx x_j + Gu u_j + Gv v_j <= g``. Every true transition of an allowed
    mode is such a transition for some ``v_j``, and mode ``i`` is the relaxed transition with
    ``v_j = S (A_i x_j + B_i u_j + c_i)``.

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


def stage_relaxation(system: PWASystem, modes: Sequence[int]) -> StageRelaxation:
    """The relaxation of one stage whose allowed modes (0-based) are ``modes``.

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
        return StageRelaxation(0, m.A, m.Bm, m.c, np.zeros((nx, 0)), m.Ex, m.Eum, np.zeros((m.e.size, 0)),
                               m.e, np.zeros((0, nx)), "exact")
    if isinstance(system, BacklashSystem):
        bl, plant = system.backlash, system.plant
        mm, r, l = bl.slope, bl.right, bl.left
        Ax = np.zeros((nx, nx))
        Ax[1:, 1:] = plant.A
        Bv = np.concatenate([[1.0], plant.B])[:, None]
        Gx = np.zeros((2, nx))
        edges = None
        if BacklashSystem.DEADZONE - 1 not in modes:   # right (v = m(u - r)) or left (v = m(u - l)) only
            edges = (np.ones(1), np.array([-1.0 / mm]), float(l), float(r))
        return StageRelaxation(1, Ax, np.zeros((nx, 1)), Bv, np.zeros(nx), Gx, np.array([[-mm], [mm]]),
                               np.array([[1.0], [-1.0]]), np.array([-mm * l, mm * r]), np.eye(nx)[:1], "band",
                               edges)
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


def relaxation(problem: "HorizonProblem", stage: int) -> StageRelaxation:
    """The relaxation of ``stage`` of ``problem`` over its allowed modes (cached in ``problem.cache``)."""
    cache = problem.cache.setdefault(_CACHE_KEY, {})
    modes = problem.allowed_modes(stage)
    rel = cache.get(modes)
    if rel is None:
        rel = cache[modes] = stage_relaxation(problem.system, modes)
    return rel
