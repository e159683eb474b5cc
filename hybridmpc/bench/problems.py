"""Bench layer: the problem set in the harness -- names, variants, and the sampled initial states.

The harness runs the problems of :data:`hybridmpc.examples.PROBLEMS` (``hybridmpc bench --problem
NAME ...``; ``all`` for every one). Each problem has its variants (:func:`variants_of`: the paper's
``restricted`` 2^N set exists for ``seron2005`` only) and its seeded initial states
(:func:`sample_instances`):

* ``seron2005``: the paper's Section 4 state (instance 0), then the backlash sampler of the
  paper's problem (unchanged since the first results, so committed rows still match).
* every other problem: states drawn uniformly from a box (:func:`sample_box`: the problem's finite
  state bounds, ``[-2, 2]`` for an unbounded entry; a documented box for ``humanoid_walls``, a
  quarter of the bounds' box for ``pendulum_wall`` and half of it for ``two_mass_backlash``,
  :data:`SAMPLE_BOXES`), ``u_{-1}`` only where the problem has a rate limit (uniform in its finite
  input bounds, else ``[-1, 1]``; for a backlash, ``dc_motor_servo``, uniform where it is also
  consistent with ``z_0``, as the paper's sampler draws it), rounded to 6 decimals and kept when
  the problem is feasible at N = 2 (``enumerate`` with DAQP).
  Without a terminal constraint feasibility at N implies it at every smaller N, not at larger
  ones: a state may be infeasible at the larger horizons of a grid, and its rows then say
  'infeasible'.
* the fixed-state benchmarks of :data:`hybridmpc.examples.BENCHMARKS` (``ball_and_paddle_flip``):
  one instance, the benchmark's own initial state, whatever the number asked for. They are named
  on their own (``--problem ball_and_paddle_flip``), not part of ``all``.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np

from .. import examples
from ..errors import InfeasibleError, ModelError, SolverError
from ..problem import HorizonProblem
from ..systems import BacklashSystem

__all__ = ["PAPER", "LEGACY_PROBLEM", "DEFAULT_PROBLEMS", "QUICK_PROBLEMS", "VARIANTS", "Instance",
           "problem_names", "variants_of", "make_problem", "n_sequences", "is_backlash", "sample_box",
           "sample_instances", "u_argument", "CHECK_HORIZON", "SAMPLE_BOXES", "UNBOUNDED_BOX", "U_PREV_BOX"]

#: The paper's problem (Seron, Yoo & Goodwin 2005).
PAPER = "seron2005"
#: The problem of rows written before the ``problem`` column existed.
LEGACY_PROBLEM = PAPER
#: Problems run when none is named (the results of earlier runs stay valid).
DEFAULT_PROBLEMS = (PAPER,)
#: Problems of ``--quick`` when none is named: the paper's and two cheap ones of the set.
QUICK_PROBLEMS = (PAPER, "bemporad_morari1999", "dead_zone")
#: Problem variants of the paper's problem: all 3^N mode sequences, and its restricted 2^N set.
VARIANTS = ("exact", "restricted")
#: Horizon at which sampled states are checked for feasibility.
CHECK_HORIZON = 2
#: Sampling box of a state entry without a finite bound (the paper's xi box).
UNBOUNDED_BOX = 2.0
#: Sampling box of ``u_{-1}`` for an input without finite bounds.
U_PREV_BOX = 1.0
#: Problems whose sampling box is not their state bounds' box: a fraction of it, or its own
#: ``(lo, hi)``. ``pendulum_wall`` is open-loop unstable with |u| <= 1: from most of its bounds'
#: box no input keeps it inside at N >= 5 (of 20 states feasible at N = 2, 9 are feasible at
#: N = 5 when drawn from the whole box, 18 when drawn from a quarter of it). ``humanoid_walls``:
#: its bounds (|theta| <= pi, |theta'| <= 5 pi) admit leans beyond the horizontal; the box keeps
#: both walls within reach (a hand touches from |theta| >= 0.18) around the source's start
#: (theta = 5 degrees, at rest): |theta| <= 0.4, |theta'| <= 2. ``two_mass_backlash``: with
#: |u| <= 5, a twist near its bound 0.2 closing at speeds near 2 overruns it: of 40 states drawn
#: from the bounds' box 37 are feasible at N = 2 and 32 at N = 4 and 8; from half of it (|delta|
#: <= 0.1 = 2 alpha, |omega| <= 1) 39 at each.
SAMPLE_BOXES: dict[str, float | tuple[tuple[float, ...], tuple[float, ...]]] = {
    "pendulum_wall": 0.25, "humanoid_walls": ((-0.4, -2.0), (0.4, 2.0)), "two_mass_backlash": 0.5}


@dataclass(frozen=True)
class Instance:
    """An initial condition of a problem; ``index`` 0 of ``seron2005`` is the paper's.

    Attributes
    ----------
    index : int
    x0 : the initial state (``[z_0, xi_0]`` for the backlash).
    u : ``u_{-1}``, one entry per input; empty when the problem has no rate limit (it does not matter).
    """

    index: int
    x0: tuple[float, ...]
    u: tuple[float, ...]

    @property
    def u_prev(self) -> float | tuple[float, ...] | None:
        """``u_{-1}`` as :meth:`HorizonProblem.solve` takes it: a float for one input, a tuple for
        several, None without a rate limit."""
        return u_argument(self.u)


def u_argument(u: tuple[float, ...]) -> float | tuple[float, ...] | None:
    """``u_{-1}`` as :meth:`HorizonProblem.solve` takes it, from its entries: a float for one input,
    the tuple for several, None for none (no rate limit)."""
    if not u:
        return None
    return u[0] if len(u) == 1 else tuple(u)


def problem_names(names: Iterable[str] | None, quick: bool = False) -> tuple[str, ...]:
    """The problems named on the command line (``all``: every one), checked; the default when None.

    Raises
    ------
    ModelError
        For a name not in :data:`hybridmpc.examples.PROBLEMS` (the message lists the names).
    """
    if names is None:
        return QUICK_PROBLEMS if quick else DEFAULT_PROBLEMS
    names = [str(n) for n in names]
    known = [*examples.PROBLEMS, *examples.BENCHMARKS]
    if not names:
        raise ModelError(f"problem: expected some of {', '.join(known)} or 'all'")
    out: list[str] = []
    for name in names:
        if name == "all":
            out += list(examples.PROBLEMS)
            continue
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ModelError(f"problem: unknown problem {name!r}{hint}; expected some of "
                             f"{', '.join(known)} or 'all'")
        out.append(name)
    return tuple(dict.fromkeys(out))


def variants_of(problem: str) -> tuple[str, ...]:
    """The variants of a problem: ``exact`` and ``restricted`` for the paper's, ``exact`` otherwise."""
    return VARIANTS if problem == PAPER else ("exact",)


def is_backlash(problem: str) -> bool:
    """Whether the ``linear`` baseline and the SVD Algorithm's Lyapunov logic apply to ``problem``:
    the paper's only. ``dc_motor_servo`` is a backlash too, but on an integrating plant: both rest
    on the terminal weight (14) of a Schur stable plant (its ``P`` is ``"lqr"``), so its closed
    loops run as the other problems' do."""
    return problem == PAPER


def make_problem(variant: str, horizon: int, problem: str = PAPER) -> HorizonProblem:
    """The horizon problem of a catalogue name (:func:`hybridmpc.examples.problem`) and a variant.

    Raises
    ------
    ModelError
        For an unknown problem, or a variant the problem does not have (:func:`variants_of`).
    """
    if problem not in examples.PROBLEMS and problem not in examples.BENCHMARKS:
        problem_names([problem])  # raises, listing the names
    if variant not in variants_of(problem):
        raise ModelError(f"variant: problem {problem!r} has the variants {variants_of(problem)}, got {variant!r}")
    if problem == PAPER:
        return examples.seron2005(int(horizon), restricted=variant == "restricted")
    return examples.problem(problem, int(horizon))


@cache
def _n_modes(problem: str) -> int:
    return make_problem("exact", 1, problem).system.n_modes


def n_sequences(problem: str, variant: str, horizon: int) -> int:
    """Allowed mode sequences of a problem's variant at ``horizon`` (modes^N; 2^N when restricted)."""
    return 2 ** int(horizon) if variant == "restricted" else _n_modes(problem) ** int(horizon)


def sample_box(p: HorizonProblem, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The box initial states of problem ``name`` (``p`` at any horizon) are drawn from.

    The finite state bounds, ``+-UNBOUNDED_BOX`` for an entry without one, or the box of
    :data:`SAMPLE_BOXES` (a fraction of that box, or a box of its own) where the problem has one.
    """
    box = SAMPLE_BOXES.get(name, 1.0)
    if not isinstance(box, (int, float)):
        return np.array(box[0], dtype=float), np.array(box[1], dtype=float)
    lo, hi = p.x_lo.copy(), p.x_hi.copy()
    lo[~np.isfinite(lo)] = -UNBOUNDED_BOX
    hi[~np.isfinite(hi)] = UNBOUNDED_BOX
    frac = float(box)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    return mid - frac * half, mid + frac * half


def _feasible(variants: Iterable[HorizonProblem], x0: np.ndarray, u_prev) -> bool:
    """Whether every problem of ``variants`` is feasible at the state (a state whose check fails
    numerically is not kept either)."""
    for p in variants:
        try:
            p.solve(x0, u_prev, method="enumerate", solver="daqp")
        except (InfeasibleError, SolverError):
            return False
    return True


def _seron2005(n: int, seed: int) -> list[Instance]:
    """The paper's state, then the backlash sampler of the first results (unchanged)."""
    out = [Instance(0, tuple(float(v) for v in examples.SERON2005_X0), (float(examples.SERON2005_U_PREV),))]
    rng = np.random.default_rng(seed)
    blk = examples.seron2005_backlash()
    checks = [make_problem(v, CHECK_HORIZON) for v in VARIANTS]
    attempts = 0
    while len(out) < n:
        attempts += 1
        if attempts > 1000 * n:
            raise ModelError(f"instances: could not sample {n} feasible states (seed {seed})")
        xi = rng.uniform(-2.0, 2.0, size=2)
        z0 = rng.uniform(-1.0, 1.0)
        # a backlash state consistent with u_{-1}: z0 = v_{-1} in [m(u_{-1} - r), m(u_{-1} - l)]
        u_prev = rng.uniform(z0 / blk.slope + blk.left, z0 / blk.slope + blk.right)
        x0 = np.round(np.array([z0, *xi]), 6)
        u_prev = float(np.round(u_prev, 6))
        if _feasible(checks, x0, u_prev):
            out.append(Instance(len(out), tuple(float(v) for v in x0), (u_prev,)))
    return out


def _general(name: str, n: int, seed: int) -> list[Instance]:
    """Uniform states in :func:`sample_box`, ``u_{-1}`` where a rate limit makes it matter (for a
    backlash uniform in the input box where ``z_0 = v_{-1}`` is reachable from it, :func:`_u_box`)."""
    check = make_problem("exact", CHECK_HORIZON, name)
    lo, hi = sample_box(check, name)
    u_lo, u_hi = check.u_lo.copy(), check.u_hi.copy()
    u_lo[~np.isfinite(u_lo)] = -U_PREV_BOX
    u_hi[~np.isfinite(u_hi)] = U_PREV_BOX
    rng = np.random.default_rng(seed)
    out: list[Instance] = []
    attempts = 0
    while len(out) < n:
        attempts += 1
        if attempts > 1000 * n:
            raise ModelError(f"instances: could not sample {n} feasible states of {name} (seed {seed})")
        x0 = np.round(rng.uniform(lo, hi), 6)
        box = _u_box(check, x0, u_lo, u_hi)
        if box is None:
            continue
        u = tuple(float(v) for v in np.round(rng.uniform(*box), 6)) if check.has_rate_limit else ()
        if _feasible([check], x0, u_argument(u)):
            out.append(Instance(len(out), tuple(float(v) for v in x0), u))
    return out


def _u_box(p: HorizonProblem, x0: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray):
    """The box ``u_{-1}`` is drawn from: the input box, for a backlash intersected with the inputs
    consistent with ``z_0`` (``m (u - r) <= z_0 <= m (u - l)``); None when that is empty."""
    if not isinstance(p.system, BacklashSystem):
        return u_lo, u_hi
    bl, z0 = p.system.backlash, float(x0[0])
    lo, hi = np.maximum(u_lo, z0 / bl.slope + bl.left), np.minimum(u_hi, z0 / bl.slope + bl.right)
    return (lo, hi) if np.all(lo <= hi) else None


def _fixed(problem: str) -> list[Instance]:
    """The one instance of a fixed-state benchmark (:data:`hybridmpc.examples.BENCHMARKS`): its state,
    ``u_{-1}`` only where the problem has a rate limit (zero)."""
    x0 = examples.BENCHMARKS[problem][1]
    p = make_problem("exact", 1, problem)
    u = tuple(0.0 for _ in range(p.nu)) if p.has_rate_limit else ()
    return [Instance(0, tuple(float(v) for v in x0), u)]


@lru_cache(maxsize=64)
def _instances(problem: str, n: int, seed: int) -> tuple[Instance, ...]:
    if problem in examples.BENCHMARKS:
        return tuple(_fixed(problem))
    return tuple(_seron2005(n, seed) if problem == PAPER else _general(problem, n, seed))


def sample_instances(n: int, seed: int = 0, problem: str = PAPER) -> list[Instance]:
    """``n`` initial conditions of ``problem`` (see the module's docstring for the samplers).

    ``seron2005``: the paper's state (index 0), then ``xi_0 ~ U[-2, 2]^2``, ``z_0 ~ U[-1, 1]`` and
    ``u_{-1}`` uniform in the interval consistent with the backlash (``z_0 = v_{-1}`` reachable
    from ``u_{-1}``), kept when the exact and the restricted problems are feasible at N = 2 (hence
    at every N >= 2). Other problems: uniform in :func:`sample_box`, kept when feasible at
    N = 2. Values are rounded to 6 decimals (so the CSV holds them exactly). The first ``k``
    instances do not depend on ``n``: a larger run extends a smaller one. A fixed-state benchmark
    (:data:`hybridmpc.examples.BENCHMARKS`) has one instance, its own state, whatever ``n``.

    Parameters
    ----------
    n : int
        Number of instances (>= 1).
    seed : int
    problem : str
        A name of :data:`hybridmpc.examples.PROBLEMS` or :data:`hybridmpc.examples.BENCHMARKS`.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ModelError(f"instances: expected a positive integer, got {n!r}")
    problem_names([problem])
    return list(_instances(problem, int(n), int(seed)))
