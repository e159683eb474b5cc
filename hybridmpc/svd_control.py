"""Control layer: the SVD Algorithm of Section 3, steps (1)-(3), with the Lyapunov guarantee of Theorem 2.

:class:`SVDController` keeps the current plan ``U*_k`` (N inputs) and its cost
``V*(zeta_k)`` of (13)-(14). At each step it

* computes the SVD sequence (21) and its value ``V^SVD`` (20) by method 'svd'
  (:func:`hybridmpc.methods.svd.solve_svd`) when ``zeta_k`` is admissible (Definition 1), and
  adopts it when ``V^SVD <= V*(zeta_{k-1}) - x_{k-1}'Q x_{k-1} - R u_{k-1}^2`` (step (2d),
  (22)-(23));
* otherwise (step (3)) applies the second move ``u*_1`` of the previous plan (24) and shifts the
  plan with a final 0 (25), ``V*(zeta_k)`` being the cost (13)-(14) of the shifted plan
  re-simulated from the current (true) state.

Theorem 2 then gives ``V*(zeta_{k+1}) <= V*(zeta_k) - x_k'Q x_k - R u_k^2`` at every step: in
step (3) with equality, because the shifted plan's last input 0 keeps ``z = 0`` (the dead zone
holds ``v = 0``), so its new terminal terms are ``xi_N'(A'Pbar A + Q_xi - Pbar) xi_N = 0`` by
(14). The simulation frame of :func:`hybridmpc.simulate` gets the columns ``lyapunov``
(``V*(zeta_k)``), ``fallback`` (step (3) taken), ``admissible`` (``zeta_k`` in Z_N) and
``svd_value`` (``V^SVD`` at ``zeta_k``, NaN when not admissible), so the theorem can be checked
from the data: ``lyapunov[k+1] <= lyapunov[k] - stage_cost[k]``.

The guarantee needs the plan to be followed exactly: the state handed in at step ``k`` must be
the true successor of the previous state under the applied input (no model mismatch in the
backlash; an additive disturbance on ``xi`` keeps the shifted plan feasible but breaks the
equality).
"""

from __future__ import annotations

import time

import numpy as np

from ._validate import as_scalar, as_vector
from .control import ControlStep, _modes_str
from .errors import InfeasibleError, ModelError
from .methods.svd import prepare
from .problem import HorizonProblem, Solution
from .systems import BacklashSystem

__all__ = ["SVDController"]


class SVDController:
    """The SVD Algorithm (Section 3, steps (1)-(3)) as a closed-loop controller.

    Parameters
    ----------
    problem : HorizonProblem
        A problem on a :class:`~hybridmpc.BacklashSystem` with the terminal constraint (12) and
        the terminal weight (14). If its last mode may be the dead zone, the SVD construction
        runs over ``problem.restricted()`` (method 'svd').
    name : str
        Label in simulation frames.
    solver : {'clarabel', 'highs'}, optional
        LP backend of the construction's interior point.
    **options
        Options of method 'svd' (``interior``, ``margin``, ``no_deadzone``, ``min_radius``,
        ``early_exit``; ``docs/svd.md``).

    Attributes
    ----------
    name, Q, R : label and the problem's weights (closed-loop stage cost).
    plan : (N,) array or None
        ``U*_k``, the plan after the last call (None before the first).
    lyapunov : float or None
        ``V*(zeta_k)`` after the last call.

    Raises
    ------
    ModelError
        If the problem is not a backlash problem with (12) and (14), or if the zero appended
        in (25) would break the rate limit (10) (``max(r, -l) > Delta``) or the input bounds.

    Notes
    -----
    At ``k = 0`` the algorithm needs ``zeta_0`` in Z_N; otherwise the call raises
    :class:`~hybridmpc.InfeasibleError` (there is no plan to fall back on).
    """

    def __init__(self, problem: HorizonProblem, name: str = "svd", *, solver: str | None = None,
                 **options) -> None:
        if not isinstance(problem, HorizonProblem):
            raise ModelError(f"problem: expected a HorizonProblem, got {type(problem).__name__}")
        system = problem.system
        if not isinstance(system, BacklashSystem):
            raise ModelError("problem: the SVD Algorithm (Section 3) needs a problem on a BacklashSystem, "
                             f"got one on {type(system).__name__}")
        T = problem.terminal
        if T is None or T.shape[0] != 1 or not np.allclose(T / np.max(np.abs(T)), system.terminal_constraint()):
            raise ModelError("problem: the SVD Algorithm needs the terminal constraint (12), z_N = 0 "
                             "(terminal='system'); Theorem 2 rests on it")
        Pbar = problem.P[1:, 1:]
        A = system.plant.A
        residual = A.T @ Pbar @ A + problem.Q[1:, 1:] - Pbar
        if np.max(np.abs(residual)) > 1e-8 * (1.0 + np.max(np.abs(Pbar))):
            raise ModelError("P: the SVD Algorithm needs the terminal weight (14), P = blkdiag(0, Pbar) with "
                             "Pbar = A'Pbar A + Q_xi (the default P); Theorem 2's step (3) rests on it")
        blk = system.backlash
        if max(blk.right, -blk.left) > problem.rate_limit:
            raise ModelError(
                f"rate_limit: the shifted plan (25) ends with u = 0 after u_(N-1) = l or r, which needs "
                f"max(r, -l) = {max(blk.right, -blk.left):g} <= Delta = {problem.rate_limit:g}")
        lo, hi = problem.input_bounds
        if not lo <= 0.0 <= hi:
            raise ModelError(f"input_bounds: the shifted plan (25) appends u = 0, outside ({lo:g}, {hi:g})")
        self.problem = problem
        self.name = name
        self.Q, self.R = problem.Q, problem.R
        self.solver = solver
        self.options = options
        # validate the options and build the restricted problem, its condensed QPs and SVDs (18)
        # once, outside the loop
        prepare(problem, solver, **options)
        self.reset()

    def reset(self) -> None:
        """Forget the plan: the next call is step (1), ``k = 0``."""
        self.plan: np.ndarray | None = None
        self.lyapunov: float | None = None
        self._x_prev: np.ndarray | None = None
        self._u_applied: float | None = None

    # -----------------------------------------------------------------------------------------
    def _svd(self, x: np.ndarray, u_prev: float) -> tuple[Solution | None, float]:
        """The SVD sequence (21) at ``zeta = [u_prev; x]`` (None if not in Z_N) and its time."""
        t0 = time.perf_counter()
        try:
            sol = self.problem.solve(x, u_prev, method="svd", solver=self.solver, **self.options)
        except InfeasibleError:
            return None, time.perf_counter() - t0
        return sol, sol.solve_time

    def __call__(self, x, u_prev, x_ref=None, u_ref=None) -> ControlStep:
        """One step of the SVD Algorithm at the true state ``x`` with ``u_{k-1} = u_prev``.

        Raises
        ------
        ModelError
            With a reference (``x_ref``, ``u_ref``): the algorithm regulates to the origin, the
            equilibrium of its Lyapunov function ``V*`` (Theorem 2); it does not track.
        InfeasibleError
            At ``k = 0`` when ``zeta_0`` is not in the admissible set Z_N.
        ModelError
            When ``u_prev`` is not the input applied at the previous call (call :meth:`reset`
            to start a new trajectory).
        """
        t_call = time.perf_counter()
        if x_ref is not None or u_ref is not None:
            raise ModelError("x_ref/u_ref: the SVD Algorithm regulates to the origin, where its Lyapunov function "
                             "V* of Theorem 2 vanishes; it does not track a reference (use RecedingHorizonController "
                             "or BnBController)")
        p = self.problem
        x = as_vector(x, "x", p.system.nx)
        u_prev = as_scalar(u_prev, "u_prev")
        sol, solve_time = self._svd(x, u_prev)
        svd_value = sol.cost if sol is not None else float("nan")
        if self.plan is None:  # step (1): k = 0
            if sol is None:
                raise InfeasibleError(
                    f"SVD Algorithm step (1): zeta_0 = [u_(-1); x_0] = {[u_prev] + x.tolist()} is not in the "
                    f"admissible set Z_N (Definition 1): no mode sequence of the restricted problem "
                    f"(N = {p.horizon}) has an interior point of (17), so there is no SVD sequence (21) "
                    f"to start from; try another initial state or a longer horizon", x0=x, u_prev=u_prev)
            accept = True
        else:
            if abs(u_prev - self._u_applied) > 1e-12 * (1.0 + abs(self._u_applied)):
                raise ModelError(f"u_prev: expected the input applied at the previous step, "
                                 f"{self._u_applied!r}, got {u_prev!r}; call reset() to start a new trajectory")
            bound = self.lyapunov - p.stage_cost(self._x_prev, self._u_applied)
            accept = sol is not None and sol.cost <= bound  # step (2c)-(2d)
        if accept:  # (22)-(23)
            plan, value, modes = np.array(sol.inputs, dtype=float), float(sol.cost), _modes_str(sol.modes)
            u, fallback = float(plan[0]), False
        else:  # step (3): (24)-(25), V* re-evaluated by (13)-(14) from the true state
            t0 = time.perf_counter()
            plan = np.concatenate([self.plan[1:], [0.0]])
            ev = p.evaluate(x, u_prev, plan)
            if ev.violation > p.feasibility_tol(x, u_prev):
                raise InfeasibleError(
                    f"SVD Algorithm step (3): the shifted plan (25) {plan.tolist()} violates the constraints "
                    f"by {ev.violation:.3g} from x = {x.tolist()}, u_prev = {u_prev:g}; the state is not the "
                    f"predicted successor (model mismatch?)", x0=x, u_prev=u_prev)
            value = float(ev.cost)
            modes = _modes_str(p.system.mode_of(ev.states[j], plan[j]) for j in range(p.horizon))
            u, fallback = float(plan[0]), True
            solve_time += time.perf_counter() - t0
        self.plan, self.lyapunov = plan, value
        self._x_prev, self._u_applied = x.copy(), u
        info = {"lyapunov": value, "fallback": fallback, "admissible": sol is not None, "svd_value": svd_value,
                "method_time": solve_time}
        return ControlStep(u, time.perf_counter() - t_call, modes, sol if accept else None, info)
