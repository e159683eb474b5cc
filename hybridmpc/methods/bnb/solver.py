"""Methods layer ('bnb'): :class:`BnBSolver`, a persistent 'bnb' solver for one problem.

What a persistent model is to a MIQP solver (built once, only the right-hand sides change per
state), :class:`BnBSolver` is to method 'bnb': the problem's data, the tables and the
compilation are prepared once at construction; each call takes a state and returns the exact
:class:`~hybridmpc.Solution`, through the compiled step (:mod:`.compiled_step`) wherever it applies and
through the full path (:func:`hybridmpc.methods.full_path`) otherwise. Both give the same
answer, re-simulated through the true system. Importing this module loads no numba.
"""

from __future__ import annotations

import numpy as np

from ...errors import ModelError
from ...problem import HorizonProblem, Solution
from .method import shift_modes

__all__ = ["BnBSolver", "front_door"]

#: The key of the front door's :class:`.compiled_step.CompiledStep` in ``problem.cache`` (per time limit).
_FRONT_DOOR_KEY = "bnb-front-door"


def front_door(problem: HorizonProblem, x0, u_prev, time_limit=None) -> Solution | None:
    """``problem.solve(x0, u_prev, method='bnb', time_limit=time_limit)`` by the compiled control step
    (:class:`.compiled_step.CompiledStep`, built once per problem and time limit and kept in
    ``problem.cache``), or None where the full path must decide: a step that does not apply to
    the problem, a state it does not take (another working unit, a malformed state: the full
    path validates it and raises), a search that did not end with a checked answer. The answer
    is the full path's (the same search, re-simulated by :func:`.compiled_step.check_plan`, tested
    equal to :meth:`HorizonProblem.evaluate_theta`)."""
    if not isinstance(problem, HorizonProblem):
        return None
    steps = problem.cache.setdefault(_FRONT_DOOR_KEY, {})
    step = steps.get(time_limit)
    if step is None:
        from .compiled_step import CompiledStep

        step = steps[time_limit] = CompiledStep(problem, time_limit)
    if step.unavailable:
        return None
    try:
        return step(x0, u_prev)
    except (TypeError, ValueError):  # not a state: the full path says why
        return None


class BnBSolver:
    """A persistent 'bnb' solver: ``solver(x0, u_prev)`` is ``problem.solve(x0, u_prev, method='bnb')``.

    Parameters
    ----------
    problem : HorizonProblem
    compiled : bool
        Use the compiled step (default). False: every call takes the full path.
    **options
        Options of method 'bnb': ``time_limit`` (the compiled step takes it too); with
        ``max_nodes``, ``leaves`` or ``engine`` every call takes the full path, where they act.

    Attributes
    ----------
    compiled_unavailable : str
        Why the compiled step does not apply to ``problem`` ('' when it does; see
        :class:`.compiled_step.CompiledStep`).
    last_path : str
        'compiled' or 'full': which path answered the last call.

    Notes
    -----
    The compiled step hands a call to the full path whenever it is outside its reach: a state
    that needs another working unit (:meth:`HorizonProblem.unit_for`), references, a search that
    did not end optimal (infeasible states: the full path raises the :class:`InfeasibleError`),
    or an answer that fails a re-simulation check. The full path validates the state and raises
    the library's errors.
    """

    def __init__(self, problem: HorizonProblem, compiled: bool = True, **options) -> None:
        from .. import get

        if not isinstance(problem, HorizonProblem):
            raise ModelError(f"problem: expected a HorizonProblem, got {type(problem).__name__}")
        if "incumbent" in options:
            raise ModelError("incumbent: pass previous= to a call (the previous plan's modes), not an option")
        get("bnb").check_options(options)
        self.problem = problem
        self.options = options
        self.last_path = ""
        self._step = None
        others = sorted(set(options) - {"time_limit"})
        self.compiled_unavailable = "disabled (compiled=False)" if not compiled else (
            f"options {others} act on the full path" if others else "")
        if not self.compiled_unavailable:
            from .compiled_step import CompiledStep

            compiled = CompiledStep(problem, options.get("time_limit"))
            self.compiled_unavailable = compiled.unavailable
            self._step = None if compiled.unavailable else compiled

    @property
    def compiled_step(self):
        """The :class:`.compiled_step.CompiledStep` in use, or None where it does not apply."""
        return self._step

    def candidates(self, previous) -> list[tuple[int, ...]] | None:
        """The incumbents (1-based) from the previous plan's modes ``previous``, shifted by one:
        ``(s_1, ..., s_{N-1}, i)`` for each ``i`` of :func:`shift_modes`. None without a plan.

        Raises
        ------
        ModelError
            For ``previous`` that is not N mode numbers of the system.
        """
        if previous is None:
            return None
        p = self.problem
        modes = np.asarray(previous).reshape(-1)
        if modes.shape != (p.horizon,) or not all(float(m).is_integer() and 1 <= m <= p.system.n_modes
                                                   for m in modes.tolist()):
            raise ModelError(f"previous: expected the previous plan's {p.horizon} mode numbers in "
                             f"1..{p.system.n_modes}, got {np.asarray(previous).tolist()!r}")
        head = [int(m) for m in modes[1:]]
        out = [tuple(head + [mode + 1]) for mode in shift_modes(p)]
        out = [s for s in out if all(s[j] - 1 in p.allowed_modes(j) for j in range(p.horizon))]
        return out or None

    def __call__(self, x0, u_prev=None, previous=None, *, x_ref=None, u_ref=None) -> Solution:
        """The exact solution at ``x0`` and ``u_{-1} = u_prev``.

        ``previous``: the modes (1-based) of the previous step's plan, shifted into the
        incumbent (a receding-horizon warm start; it changes the work, never the answer).
        ``x_ref``, ``u_ref``: references (the full path).

        Raises
        ------
        ModelError, InfeasibleError, SolverError
            As :meth:`HorizonProblem.solve`.
        """
        if self._step is not None and x_ref is None and u_ref is None:
            sol = self._step(x0, u_prev, None if previous is None else np.asarray(previous))
            if sol is not None:
                self.last_path = "compiled"
                return sol
        self.last_path = "full"
        from .. import full_path, get

        options = dict(self.options, incumbent=self.candidates(previous))
        problem = self.problem if x_ref is None and u_ref is None else self.problem.with_tracking()
        return full_path(problem, x0, u_prev, get("bnb"), None, x_ref, u_ref, options)
