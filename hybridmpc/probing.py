"""Formulations layer: probing -- the modes that the convex hull proves impossible at a state.

A mode ``i`` at stage ``j`` is impossible from ``theta = [u_{-1}; x_0]`` when the continuous
relaxation of the MLD model (:mod:`hybridmpc.mld`) with ``delta[j, i] = 1`` has no feasible
point: no trajectory that meets the constraints (7)-(14) takes mode ``i`` at stage ``j``. Probing
fixes each allowed (stage, mode) in turn, excludes the ones whose relaxation is infeasible, and
repeats with the exclusions in place until a round excludes nothing -- the probing of
mixed-integer presolve (Savelsbergh, "Preprocessing and probing techniques for mixed integer
programming problems", ORSA J. Computing 6(4), 1994), on the convex-hull formulation, whose
relaxation at a fixed mode is the tightest convex one (Marcucci & Tedrake, HSCC 2019). A stage
left with no mode proves the state infeasible.

Method 'bnb' takes it as its option ``probe`` (:func:`hybridmpc.methods.bnb.solve_bnb`): its node
bounds relax the later stages far more loosely on general PWA systems (``docs/bnb.md``,
"Relaxation"), so on the ball-and-paddle flip it proves infeasibility only deep in the tree,
where one LP per (stage, mode) proves it at the root. Each probe is a feasibility LP solved by
HiGHS (a simplex: an infeasible verdict is an exact certificate up to its tolerances, not an
interior-point's inaccurate one); a probe that HiGHS does not decide excludes nothing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .problem import HorizonProblem

__all__ = ["Probed", "probe_modes", "PROBE_SOLVER"]

#: The LP solver of the probes (through CVXPY; ``highspy`` is a dependency). Measured on the flip
#: from FLIP_X0 (one core, 2026-12-24): HiGHS alone proves N = 8, 10, 12 infeasible in 0.75, 1.7
#: and 4.0 s and probes N = 15 in 10.4 s; Clarabel screening each probe with HiGHS confirming its
#: infeasible verdicts took 1.5, 3.1, 5.2 and 5.9 s (an infeasible probe is solved twice, and the
#: switch loses HiGHS's warm start).
PROBE_SOLVER = "HIGHS"
_CACHE_KEY = "probe:hull"


@dataclass(frozen=True)
class Probed:
    """What probing found at one state.

    Attributes
    ----------
    allowed : (N, n_modes) bool array
        The modes (0-based columns) that no probe excluded at each stage (a subset of the
        problem's allowed modes).
    empty_stage : int or None
        A stage with no mode left (the state is infeasible), else None.
    probes : int
        LPs solved.
    rounds : int
        Rounds of probing (the last excluded nothing, or left a stage empty).
    seconds : float
        Wall time.
    excluded : int
        (stage, mode) pairs excluded.
    """

    allowed: np.ndarray
    empty_stage: int | None
    probes: int
    rounds: int
    seconds: float
    excluded: int


class _Probe:
    """The feasibility LP of the hull relaxation with ``lo <= delta <= hi`` (parameters), built once per
    problem (the working one: :meth:`HorizonProblem.working_at`) and re-solved per probe (DPP)."""

    def __init__(self, working: HorizonProblem) -> None:
        import cvxpy as cp

        from .mld import model

        self.mld = model(working, "hull")
        relaxed = self.mld.relaxation
        delta = next(v for v in relaxed.variables() if v.name() == "delta")
        self.lo = cp.Parameter(delta.shape, value=np.zeros(delta.shape), name="probe_lo")
        self.hi = cp.Parameter(delta.shape, value=np.ones(delta.shape), name="probe_hi")
        self.problem = cp.Problem(cp.Minimize(0), relaxed.constraints + [delta >= self.lo, delta <= self.hi])

    def infeasible(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Whether the relaxation with ``lo <= delta <= hi`` is proven infeasible."""
        import cvxpy as cp

        self.lo.value, self.hi.value = lo, hi
        try:
            self.problem.solve(solver=PROBE_SOLVER)
        except cp.error.SolverError:
            return False
        return self.problem.status == cp.INFEASIBLE


def probe_modes(problem: HorizonProblem, theta: np.ndarray, max_rounds: int = 10) -> Probed:
    """Probe every allowed (stage, mode) of ``problem`` at ``theta`` on the convex hull (module docstring).

    Parameters
    ----------
    problem : HorizonProblem
    theta : array_like
        ``[u_{-1}; x_0]`` (:meth:`HorizonProblem.theta`), in the caller's units.
    max_rounds : int
        Rounds at most (each probes every mode still allowed, with the exclusions so far).

    Returns
    -------
    Probed
    """
    from .bounds import big_m

    t0 = time.perf_counter()
    theta = np.asarray(theta, dtype=float)
    unit = problem.unit_for(theta)
    working, th = problem.working_at(unit), theta / unit
    N, nm = problem.horizon, problem.system.n_modes
    allowed = np.zeros((N, nm), dtype=bool)
    for j in range(N):
        allowed[j, list(problem.allowed_modes(j))] = True
    total = int(allowed.sum())
    boxes = big_m(working, th)  # (the hull takes the boxes only, as method 'miqp' gives them)
    if boxes.empty:  # no reachable box: no stage has a mode
        return Probed(np.zeros_like(allowed), 0, 0, 0, time.perf_counter() - t0, total)
    probe = working.cache.get(_CACHE_KEY)
    if probe is None:
        probe = working.cache[_CACHE_KEY] = _Probe(working)
    probe.mld.set_state(th, boxes)
    probes, rounds, empty = 0, 0, None
    while rounds < max_rounds and empty is None:
        rounds += 1
        excluded = 0
        for j in range(N):
            for i in np.flatnonzero(allowed[j]):
                hi = allowed.astype(float)
                lo = np.zeros_like(hi)
                hi[j] = 0.0
                lo[j, i] = hi[j, i] = 1.0
                probes += 1
                if probe.infeasible(lo, hi):
                    allowed[j, i] = False
                    excluded += 1
            if not allowed[j].any():
                empty = j
                break
        if excluded == 0:
            break
    return Probed(allowed, empty, probes, rounds, time.perf_counter() - t0, total - int(allowed.sum()))
