"""Systems layer: a PWA system as the exact methods model it at its boundaries.

On a discontinuous PWA system (see Boundaries in :mod:`hybridmpc.systems`) a mode is followed
only strictly inside the boundaries it does not own. :func:`strict` returns the system whose
regions keep a margin off those boundaries (:class:`StrictSystem`): the problem the exact
methods solve when a closed-region answer sits on such a boundary
(:meth:`hybridmpc.HorizonProblem.strict_at`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from ._validate import as_scalar
from .errors import ModelWarning
from .systems import BOUNDARY_MARGIN, REGION_TOL, BacklashSystem, PWAMode, PWASystem

__all__ = ["StrictSystem", "strict", "overlaps", "gap", "check_regions"]


def strict(system: PWASystem, margin: float = BOUNDARY_MARGIN) -> PWASystem:
    """The system as the exact methods model it: each mode's jump rows (:attr:`PWASystem.jumps`)
    tightened by ``margin`` (a distance), the true dynamics (:class:`StrictSystem`); ``system``
    itself when it is continuous."""
    if system.continuous:
        return system
    return StrictSystem(system.true_system, margin)


class StrictSystem(PWASystem):
    """A PWA system as the exact methods model it: the true system's dynamics, each mode's region
    tightened by ``margin`` on its jump rows (see Boundaries in :mod:`hybridmpc.systems`).

    Row ``r`` of mode ``i`` that is a jump row becomes ``a'(x, u) <= b - delta_r`` with ``delta_r =
    max(margin |a|, 10 REGION_TOL (1 + |b|))``: a point of the tightened region lies at least
    ``margin`` from the boundary it does not own, and clear of the region tolerance of
    :meth:`PWASystem.mode_of`, so the true system follows mode ``i`` there. :meth:`step`,
    :meth:`rollout` and the subclass hooks (terminal weight and constraint, state and input boxes,
    hints) are the true system's.

    Parameters
    ----------
    true : PWASystem
        The true system.
    margin : float
        A distance (in the units of ``true``).
    deltas : sequence of arrays, optional
        The tightening of each mode's rows, given instead of computed (:meth:`scaled`).
    """

    def __init__(self, true: PWASystem, margin: float, deltas: Sequence[np.ndarray] | None = None) -> None:
        margin = as_scalar(margin, "boundary_margin", positive=True)
        if deltas is None:
            deltas = []
            for mode, jump in zip(true.modes, true.jumps):
                norms = np.linalg.norm(np.hstack([mode.Ex, mode.Eum]), axis=1)
                deltas.append(np.where(jump, np.maximum(margin * norms, 10 * REGION_TOL * (1.0 + np.abs(mode.e))),
                                       0.0))
        modes = [PWAMode(m.A, m.B, m.c, m.Ex, m.Eu, m.e - d, m.label) for m, d in zip(true.modes, deltas)]
        super().__init__(modes, true.state_names)
        self.true = true
        self.margin = margin
        self.deltas = tuple(deltas)

    @property
    def true_system(self) -> PWASystem:
        """The original system (its :meth:`step` is the truth)."""
        return self.true

    def mode_of(self, x, u, tol: float = REGION_TOL) -> int:
        return self.true.mode_of(x, u, tol)

    def step(self, x, u):
        return self.true.step(x, u)

    def rollout(self, x0, inputs):
        return self.true.rollout(x0, inputs)

    def scaled(self, unit: float) -> StrictSystem:
        """The same tightened regions in ``unit``: the true system's :meth:`scaled`, the tightening
        (and the margin) divided by ``unit``."""
        return StrictSystem(self.true.scaled(unit), self.margin / unit, [d / unit for d in self.deltas])

    def terminal_weight(self, Q):
        return self.true.terminal_weight(Q)

    def terminal_constraint(self):
        return self.true.terminal_constraint()

    def state_box(self, x0, u_lo, u_hi):
        return self.true.state_box(x0, u_lo, u_hi)

    def input_box(self, u_lo, u_hi, rate_limit):
        return self.true.input_box(u_lo, u_hi, rate_limit)

    def infeasibility_hint(self, x0, u_prev, horizon, rate_limit):
        return self.true.infeasibility_hint(x0, u_prev, horizon, rate_limit)

    def __repr__(self) -> str:
        return f"StrictSystem({self.true!r}, margin={self.margin:g})"


def overlaps(system: PWASystem, x_lo: np.ndarray, x_hi: np.ndarray, u_lo: np.ndarray,
             u_hi: np.ndarray) -> list[tuple[int, int, np.ndarray]]:
    """Pairs of modes ``(i, j)`` (1-based, ``j < i``) whose regions overlap in the interior within the
    state and input bounds and whose affine maps differ, each with a point ``z = [x; u]`` of the
    overlap: there the true system takes mode ``j`` (the first listed) but a method may plan mode
    ``i``. One LP per pair (HiGHS through SciPy): the largest ball inside both regions and the box.
    """
    from scipy.optimize import linprog

    out = []
    modes = system.modes
    box = np.concatenate([x_lo, u_lo]), np.concatenate([x_hi, u_hi])
    bounds = [(lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None) for lo, hi in zip(*box)]
    for i in range(len(modes)):
        for j in range(i):
            a, b = modes[i], modes[j]
            maps = [np.hstack([m.A, m.Bm, m.c[:, None]]) for m in (a, b)]
            if np.array_equal(maps[0], maps[1]):
                continue
            G = np.vstack([np.hstack([a.Ex, a.Eum]), np.hstack([b.Ex, b.Eum])])
            h = np.concatenate([a.e, b.e])
            n = np.linalg.norm(G, axis=1)
            keep = n > 0
            # max t <= 1 with G z + t |g| <= h and the ball's centre in the box
            cost = np.zeros(G.shape[1] + 1)
            cost[-1] = -1.0
            res = linprog(cost, A_ub=np.hstack([G[keep], n[keep, None]]), b_ub=h[keep],
                          bounds=bounds + [(None, 1.0)], method="highs")
            scale = 1.0 + max(float(np.max(np.abs(h), initial=0.0)),
                              float(np.max(np.abs(np.concatenate(box))[np.isfinite(np.concatenate(box))], initial=0.0)))
            if res.status == 0 and -res.fun > 1e3 * REGION_TOL * scale:
                out.append((i + 1, j + 1, res.x[:-1]))
    return out


def gap(system: PWASystem, x_lo: np.ndarray, x_hi: np.ndarray, u_lo: np.ndarray,
        u_hi: np.ndarray) -> np.ndarray | None:
    """A point ``z = [x; u]`` within the state and input bounds that lies in no mode's region, at a
    distance from every region (None when the regions cover the box, up to their shared boundaries).

    One MILP (HiGHS through :func:`scipy.optimize.milp`): the largest ``t <= 1`` such that for
    each mode some row ``g'z <= h`` is violated by at least ``t |g|`` (a binary per row picks it,
    big-M from the box). Checked only where a gap is a hole in the system rather than a
    constraint: regions that partition the *states* (no row involves an input; where rows do, as
    in contact models whose regions bound the forces, a gap excludes inputs on purpose), over a
    bounded box (where a row involves an unbounded state, the regions may bound the domain on
    purpose). Elsewhere None.
    """
    from scipy.optimize import Bounds, LinearConstraint, milp

    modes = system.modes
    if any(m.e.size == 0 for m in modes) or any(np.any(m.Eum != 0) for m in modes):
        return None  # a mode without rows covers everything; input-dependent regions constrain
    lo, hi = np.concatenate([x_lo, u_lo]), np.concatenate([x_hi, u_hi])
    rows = [np.hstack([m.Ex, m.Eum]) for m in modes]
    G, h = np.vstack(rows), np.concatenate([m.e for m in modes])
    used = np.any(G != 0, axis=0)
    if not np.all(np.isfinite(lo[used]) & np.isfinite(hi[used])):
        return None
    lo, hi = np.where(used, lo, 0.0), np.where(used, hi, 0.0)
    norm = np.linalg.norm(G, axis=1)
    n_z, n_r = lo.size, h.size
    # g'z - t |g| >= h - M (1 - b), i.e. -g'z + t |g| + M b <= M - h, with M = h - min_box(g'z) + |g|
    M = np.maximum(h - (np.minimum(G * lo, G * hi)).sum(axis=1) + norm, 0.0) + 1.0
    A_row = np.hstack([-G, norm[:, None], np.diag(M)])
    choose = np.zeros((len(modes), n_z + 1 + n_r))
    start = 0
    for k, r in enumerate(rows):
        choose[k, n_z + 1 + start:n_z + 1 + start + r.shape[0]] = 1.0
        start += r.shape[0]
    cost = np.zeros(n_z + 1 + n_r)
    cost[n_z] = -1.0
    res = milp(cost, constraints=[LinearConstraint(A_row, -np.inf, M - h), LinearConstraint(choose, 1.0, np.inf)],
               integrality=np.concatenate([np.zeros(n_z + 1), np.ones(n_r)]),
               bounds=Bounds(np.concatenate([lo, [0.0], np.zeros(n_r)]), np.concatenate([hi, [1.0], np.ones(n_r)])))
    scale = 1.0 + max(float(np.max(np.abs(h), initial=0.0)), float(np.max(np.abs(np.concatenate([lo, hi])))))
    if res.status == 0 and -res.fun > 1e3 * REGION_TOL * scale:
        return res.x[:n_z]
    return None


def check_regions(system: PWASystem, x_lo, x_hi, u_lo, u_hi) -> None:
    """Warn (:class:`ModelWarning`) of the first overlap of :func:`overlaps`, with its point (the
    methods may plan either mode there, the true system takes the first), and of a :func:`gap`
    (a point of the bounds in no region: an answer through it is a region violation).

    Checked once per system and bounds (the result is cached on the system); a system with one
    mode, a backlash (its regions (6) partition the plane) and a tightened system need no check.
    """
    if system.n_modes < 2 or isinstance(system, (StrictSystem, BacklashSystem)):
        return
    key = tuple(np.concatenate([x_lo, x_hi, u_lo, u_hi]).tolist())
    checked = system.__dict__.setdefault("_checked_bounds", set())
    if key in checked:
        return
    checked.add(key)
    nx = system.nx
    found = overlaps(system, x_lo, x_hi, u_lo, u_hi)
    if found:
        i, j, z = found[0]
        warnings.warn(
            f"system: the regions of modes {j} and {i} overlap around (x, u) = ({np.round(z[:nx], 9).tolist()}, "
            f"{np.round(z[nx:], 9).tolist()}) within the bounds, where their dynamics differ: the true system "
            f"takes mode {j} (the first listed) there, but a method may plan mode {i}; make the regions meet "
            f"only on their boundaries", ModelWarning, stacklevel=4)
    z = gap(system, x_lo, x_hi, u_lo, u_hi)
    if z is not None:
        warnings.warn(
            f"system: (x, u) = ({np.round(z[:nx], 9).tolist()}, {np.round(z[nx:], 9).tolist()}) lies within the "
            f"bounds but in no mode's region: the system has no dynamics there, so a plan through it violates "
            f"the regions; make the regions cover the bounds (or tighten the bounds to the domain)",
            ModelWarning, stacklevel=4)
