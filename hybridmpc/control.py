"""Control layer: receding-horizon controllers, one call per sampling instant, ``controller(x, u_prev)``.

Every controller is built as ``Controller(problem, ..., name=..., **options)`` and validates its
method and options at construction (:func:`hybridmpc.methods.get`).

* :class:`RecedingHorizonController` -- any method of :meth:`HorizonProblem.solve`; applies
  the first input of each horizon solution (the paper's RHOptC with an exact method).
* :class:`BnBController` -- method 'bnb' warm-started with the previous plan shifted by one.
* :class:`LinearMPCController` -- the uncompensated baseline of Figs 3-4: MPC for the linear
  plant alone under the same rate limit, cost ``sum xi'Q xi + R v^2 + xi_N' Pbar xi_N``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.linalg

from .errors import InfeasibleError, ModelError, SolverError
from .methods import get as get_method
from .problem import HorizonProblem, Solution
from .systems import BacklashSystem, LinearPlant, LinearSystem

__all__ = ["ControlStep", "Controller", "RecedingHorizonController", "BnBController", "LinearMPCController"]


@dataclass(frozen=True)
class ControlStep:
    """What a controller returns at one step.

    Attributes
    ----------
    u : the input applied now.
    solve_time : seconds of wall time of the controller call (state in, input out): what a
        control loop pays. The method's own share (:attr:`Solution.solve_time`) is
        ``info['method_time']``.
    modes : the planned mode sequence as a string of mode numbers (e.g. '13311'), '' if none.
    solution : the horizon solution behind ``u`` (None for a fallback move).
    info : extra columns for the simulation frame (e.g. ``lyapunov``, ``fallback``).
    """

    u: float
    solve_time: float
    modes: str = ""
    solution: Solution | None = None
    info: dict[str, Any] = field(default_factory=dict)


class Controller(Protocol):
    """The controller protocol used by :func:`hybridmpc.simulate`."""

    name: str
    Q: np.ndarray  # stage weight on the true system's state, for the closed-loop cost
    R: float

    def reset(self) -> None:
        """Forget any state kept between steps."""

    def __call__(self, x: np.ndarray, u_prev: float) -> ControlStep:
        """The input for state ``x`` (the true system's state) and previous input ``u_prev``.

        Controllers that track take ``x_ref`` and ``u_ref`` keywords as well (:func:`simulate`
        passes them only when given a reference); one that cannot track raises ModelError."""


def _modes_str(modes) -> str:
    return "".join(str(int(m)) for m in modes)


class RecedingHorizonController:
    """Apply the first input of ``problem.solve(x, u_prev, method, solver, **options)``.

    Parameters
    ----------
    problem : HorizonProblem
    method : str
        Any name in :data:`hybridmpc.METHODS`.
    solver : str, optional
    name : str, optional
        Label in simulation frames; defaults to the method name.
    fallback : bool
        When a solve fails (:class:`~hybridmpc.InfeasibleError` after a disturbance,
        :class:`~hybridmpc.SolverError`, a time limit with no incumbent), apply the next move of
        the last successful plan, shifted as in (25), and record ``fallback=True`` with the
        reason; only when the plan's moves are used up does the error propagate. False: every
        failure propagates at once.
    **options
        Passed to ``problem.solve`` (e.g. ``time_limit``).
    """

    def __init__(self, problem: HorizonProblem, method: str = "enumerate", solver: str | None = None,
                 name: str | None = None, fallback: bool = True, **options) -> None:
        if not isinstance(problem, HorizonProblem):
            raise ModelError(f"problem: expected a HorizonProblem, got {type(problem).__name__}")
        get_method(method).check_options(options)
        self.problem = problem
        self.method = method
        self.solver = solver
        self.options = options
        self.name = name or method
        self.fallback = bool(fallback)
        self.Q, self.R = problem.Q, problem.R
        self._plan: list[float] = []
        self._plan_modes = ""

    def reset(self) -> None:
        """Forget the stored plan."""
        self._plan, self._plan_modes = [], ""

    def __call__(self, x, u_prev, x_ref=None, u_ref=None) -> ControlStep:
        t0 = time.perf_counter()
        try:
            sol = self.problem.solve(x, u_prev, method=self.method, solver=self.solver, x_ref=x_ref, u_ref=u_ref,
                                     **self.options)
        except (InfeasibleError, SolverError) as exc:
            if not (self.fallback and self._plan):
                raise
            u = self._plan.pop(0)
            self._plan_modes = self._plan_modes[1:]
            reason = f"{type(exc).__name__}: {exc}"
            return ControlStep(u, time.perf_counter() - t0, self._plan_modes, None,
                               {"fallback": True, "fallback_reason": reason[:300], "method_time": float("nan")})
        self._plan = [v if np.ndim(v) else float(v) for v in sol.inputs[1:]]
        modes = _modes_str(sol.modes)
        self._plan_modes = modes
        return ControlStep(sol.first_input, time.perf_counter() - t0, modes, sol,
                           {"fallback": False, "fallback_reason": "", "method_time": sol.solve_time})


class BnBController:
    """Receding-horizon control by 'bnb', warm-started with the previous plan shifted by one.

    At each step the previous optimal mode sequence ``(s_0, ..., s_{N-1})`` becomes the
    incumbent ``(s_1, ..., s_{N-1}, i)`` (:meth:`hybridmpc.methods.bnb.BnBSolver.candidates`): for the backlash ``i``
    is the dead zone (the shifted plan ends at ``z = 0`` and the dead zone holds it), otherwise
    every mode allowed at the last stage is tried. The incumbent only changes the work; the
    result is the exact optimum (the same as a cold solve). Each step runs through a persistent
    :class:`~hybridmpc.methods.bnb.BnBSolver`: the compiled control step (state checked, search
    and re-simulation through the true system in three compiled calls, validation done once at
    construction) wherever it applies, the full path (``problem.solve``) otherwise
    (``info['path']``).

    Parameters
    ----------
    problem : HorizonProblem
    warm_start : bool
        Use the shifted previous plan (default); False gives cold solves.
    name : str
        Label in simulation frames.
    compiled : bool
        Use the compiled control step where it applies (default True; same answers).
    **options
        Further options of method 'bnb': ``time_limit``, and ``max_nodes``, ``leaves``, ``engine``
        (with these each step takes the full path, where they act).
    """

    def __init__(self, problem: HorizonProblem, warm_start: bool = True, name: str = "bnb", compiled: bool = True,
                 **options) -> None:
        from .methods.bnb.solver import BnBSolver

        if "incumbent" in options:
            raise ModelError("incumbent: set by BnBController itself from the previous plan; do not pass it")
        self.solver = BnBSolver(problem, compiled=compiled, **options)
        self.problem = problem
        self.warm_start = bool(warm_start)
        self.options = options
        self.name = name
        self.Q, self.R = problem.Q, problem.R
        self.previous: np.ndarray | None = None
        self._mode_strings: dict[bytes, str] = {}

    @property
    def step(self):
        """The compiled control step in use (None where it does not apply)."""
        return self.solver.compiled_step

    def reset(self) -> None:
        """Forget the previous plan."""
        self.previous = None

    def candidates(self) -> list[tuple[int, ...]] | None:
        """The incumbent sequences (1-based) for the next step, or None without a plan."""
        return self.solver.candidates(self.previous) if self.warm_start else None

    def __call__(self, x, u_prev, x_ref=None, u_ref=None) -> ControlStep:
        t0 = time.perf_counter()
        try:
            sol = self.solver(x, u_prev, self.previous if self.warm_start else None, x_ref=x_ref, u_ref=u_ref)
        except Exception:
            self.previous = None
            raise
        self.previous = sol.modes
        key = sol.modes.tobytes()
        modes = self._mode_strings.get(key)
        if modes is None:  # (the plans of a loop repeat: 1.3 us a string saved)
            modes = self._mode_strings[key] = _modes_str(sol.modes)
        return ControlStep(sol.first_input, time.perf_counter() - t0, modes, sol,
                           {"nodes": sol.extra["nodes"], "n_qp": sol.n_qp, "method_time": sol.solve_time,
                            "path": self.solver.last_path})


class LinearMPCController:
    """MPC for the linear plant alone (no backlash model) under the rate limit (Figs 3-4).

    Solves ``min sum_{j<N} (xi_j'Q xi_j + R v_j^2) + xi_N'Pbar xi_N`` subject to
    ``|v_j - v_{j-1}| <= Delta``, a single QP (the one-mode PWA system :class:`LinearSystem`).
    Called with the backlash system's state ``x = [z; xi]``, it uses ``xi``.

    Parameters
    ----------
    plant : LinearPlant
    horizon, Q_xi, R, rate_limit, input_bounds : as in :class:`HorizonProblem` (``Q_xi`` weights xi).
    name : str
    """

    def __init__(self, plant: LinearPlant, horizon: int, Q_xi, R, rate_limit, input_bounds=None,
                 name: str = "linear") -> None:
        self.problem = HorizonProblem(LinearSystem(plant), horizon, Q_xi, R, rate_limit, input_bounds,
                                      terminal=None)
        self.name = name
        self.Q = scipy.linalg.block_diag(0.0, self.problem.Q)
        self.R = self.problem.R

    @classmethod
    def like(cls, problem: HorizonProblem, name: str = "linear") -> LinearMPCController:
        """The baseline with the horizon, weights and limits of a backlash ``problem``.

        The closed-loop stage cost then uses the backlash problem's ``Q`` and ``R``.
        """
        if not isinstance(problem.system, BacklashSystem):
            from .errors import ModelError

            raise ModelError("problem: expected a problem on a BacklashSystem")
        ctrl = cls(problem.system.plant, problem.horizon, problem.Q[1:, 1:], problem.R,
                   problem.rate_limit, problem.input_bounds, name=name)
        ctrl.Q = problem.Q
        return ctrl

    def reset(self) -> None:
        """Nothing is kept between steps."""

    def __call__(self, x, u_prev, x_ref=None, u_ref=None) -> ControlStep:
        """The input for the backlash system's state ``x = [z; xi]``; ``x_ref`` (references for
        ``[z; xi]``, (nx,) or (N + 1, nx)) is tracked on its ``xi`` part, ``u_ref`` taken as ``v_ref``."""
        t0 = time.perf_counter()
        if x_ref is not None:
            x_ref = np.asarray(x_ref, dtype=float)[..., 1:]
        sol = self.problem.solve(np.asarray(x, dtype=float)[1:], u_prev, method="enumerate", prune=False,
                                 x_ref=x_ref, u_ref=u_ref)
        return ControlStep(sol.first_input, time.perf_counter() - t0, "", sol, {"method_time": sol.solve_time})
