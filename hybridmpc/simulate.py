"""Simulate layer: closed-loop simulation, the controller in the loop with the true system, one row per step."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ._validate import as_scalar, as_vector
from .control import Controller
from .errors import HybridMPCError, ModelError
from .systems import Backlash, BacklashSystem, PWASystem

__all__ = ["simulate", "SimulationError"]


class SimulationError(HybridMPCError):
    """The closed loop could not go on; ``frame`` holds every row recorded before the failure."""

    def __init__(self, message: str, frame: pd.DataFrame) -> None:
        super().__init__(message)
        self.frame = frame


def simulate(system: PWASystem, controller: Controller, x0, u_prev=0.0, steps: int = 40, *,
             backlash_in_loop: bool = True, true_backlash: Backlash | None = None,
             disturbance=None, reference=None, input_reference=None) -> pd.DataFrame:
    """Simulate the closed loop for ``steps`` steps.

    Parameters
    ----------
    system : PWASystem
        The true system. For a :class:`BacklashSystem` the state is ``x = [z; xi]``.
    controller : Controller
        E.g. a :class:`~hybridmpc.control.RecedingHorizonController`.
    x0 : array_like
        Initial state (``[z_0, xi_0]`` for the backlash).
    u_prev : float, or (nu,) for several inputs
        ``u_{-1}``.
    backlash_in_loop : bool
        Backlash systems only: False bypasses the backlash (``v = u``), as in Fig 3.
    true_backlash : Backlash, optional
        Backlash systems only: the backlash actually in the loop when it differs from the
        controller's model (robustness studies).
    disturbance : (steps, nx) array_like, optional
        Additive disturbance on ``x_{k+1}``; for a backlash system also (steps, n), on
        ``xi_{k+1}`` only. (For the backlash, no disturbance can make (7)-(14) infeasible: its
        feasibility depends on ``u_{-1}`` alone, since from ``u_{N-1}`` in ``[l, r]`` the
        backlash output can always be brought to ``z_N = 0``.)
    reference : (nx,) or (steps, nx) array_like, optional
        A state reference to track, constant or one per step (e.g. piecewise constant). At step
        ``k`` the controller is called with ``x_ref`` = the next ``N + 1`` references (the last
        one repeated past the end): a preview, for a controller with a ``problem`` of horizon N,
        else the current reference. The frame's ``stage_cost`` is then ``(x - r)'Q(x - r) + u'Ru``
        and it has columns ``r1 ... rnx``.
    input_reference : float, (nu,) or (steps, nu) array_like, optional
        An input reference ``u_ref`` (constant or one per step), passed with the next ``N`` values
        the same way: the steady-state input of the set-point, without which a set-point that
        needs a non-zero input is reached with an offset (the cost pulls ``u`` to 0). Needs a
        controller that tracks (its ``problem`` is then solved with ``x_ref`` and ``u_ref``); the
        stage cost becomes ``(x - r)'Q(x - r) + (u - u_ref)'R(u - u_ref)``, columns ``ur1 ...``.
        Without ``reference``, the state reference is 0.

    Returns
    -------
    pandas.DataFrame
        One row per step ``k``: ``k, y, u, v, z, xi1 ... xin`` (backlash) or ``k, u, x1 ...``
        (other PWA systems; ``u1 ... u_nu`` for several inputs), ``stage_cost``
        (``x_k'Q x_k + R u_k^2`` with the controller's weights), ``solve_time``, ``modes`` (the planned
        sequence), ``slack`` (with soft state bounds: the largest slack of the plan,
        :attr:`Solution.slack`) and the controller's extras.

    Raises
    ------
    SimulationError
        When the controller fails; its ``frame`` keeps the rows recorded so far.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ModelError(f"steps: expected a positive integer, got {steps!r}")
    x = as_vector(x0, "x0", system.nx).copy()
    nu = system.nu
    u_prev = as_scalar(u_prev, "u_prev") if nu == 1 else as_vector(u_prev, "u_prev", nu)
    is_backlash = isinstance(system, BacklashSystem)
    if not is_backlash and (true_backlash is not None or not backlash_in_loop):
        raise ModelError("true_backlash/backlash_in_loop: only for a BacklashSystem")
    nx = system.nx
    shapes = ((steps, nx - 1), (steps, nx)) if is_backlash else ((steps, nx),)
    dist = np.zeros((steps, nx)) if disturbance is None else np.asarray(disturbance, dtype=float)
    if dist.shape not in shapes or not np.all(np.isfinite(dist)):
        raise ModelError(f"disturbance: expected a finite array of shape {' or '.join(map(str, shapes))}, "
                         f"got shape {dist.shape}")
    if dist.shape[1] == nx - 1:  # on xi only
        dist = np.column_stack([np.zeros(steps), dist])
    if is_backlash:
        blk = true_backlash if true_backlash is not None else system.backlash
        plant = system.plant
    ref = _reference(reference, steps, nx, "reference")
    uref = _reference(input_reference, steps, nu, "input_reference")
    if uref is not None and ref is None:
        ref = np.zeros((steps, nx))
    horizon = getattr(getattr(controller, "problem", None), "horizon", 0)
    Q, R = np.asarray(controller.Q, dtype=float), np.atleast_2d(np.asarray(controller.R, dtype=float))
    controller.reset()
    rows = []
    for k in range(steps):
        try:
            if ref is None:
                step = controller(x, u_prev)
            elif uref is None:
                step = controller(x, u_prev, x_ref=_window(ref, k, horizon + 1 if horizon else 0))
            else:
                step = controller(x, u_prev, x_ref=_window(ref, k, horizon + 1 if horizon else 0),
                                  u_ref=_window(uref, k, horizon))
        except HybridMPCError as exc:
            frame = pd.DataFrame(rows)
            raise SimulationError(f"controller {controller.name!r} failed at step {k}: {exc}", frame) from exc
        u = float(step.u) if nu == 1 else np.asarray(step.u, dtype=float)
        row = {"k": k}
        if is_backlash:
            v = blk(x[0], u) if backlash_in_loop else u
            row |= {"y": system.output(x), "u": u, "v": v, "z": x[0]}
            row |= {f"xi{i + 1}": x[1 + i] for i in range(plant.n)}
            x_next = np.concatenate([[v], plant.A @ x[1:] + plant.B * v]) + dist[k]
        else:
            row |= {"u": u} if nu == 1 else {f"u{i + 1}": u[i] for i in range(nu)}
            row |= {name: x[i] for i, name in enumerate(system.state_names)}
            x_next = system.step(x, u) + dist[k]
        e = x if ref is None else x - ref[k]
        if ref is not None:
            row |= {f"r{i + 1}": ref[k, i] for i in range(nx)}
        uu = np.atleast_1d(u)
        if uref is not None:
            row |= {f"ur{i + 1}": uref[k, i] for i in range(nu)}
            uu = uu - uref[k]
        row |= {"stage_cost": float(e @ Q @ e + uu @ R @ uu), "solve_time": step.solve_time, "modes": step.modes}
        if step.solution is not None and step.solution.slack is not None:
            row["slack"] = float(step.solution.slack.max())  # the plan's largest soft-bound violation
        row |= step.info
        rows.append(row)
        x, u_prev = x_next, u
    return pd.DataFrame(rows)


def _reference(reference, steps: int, n: int, name: str) -> np.ndarray | None:
    """A reference as a (steps, n) array (None without one); a scalar for ``n = 1``."""
    if reference is None:
        return None
    ref = np.asarray(reference, dtype=float)
    if ref.shape == (n,) or (n == 1 and ref.ndim == 0):
        ref = np.tile(ref.reshape(n), (steps, 1))
    if ref.shape != (steps, n) or not np.all(np.isfinite(ref)):
        raise ModelError(f"{name}: expected a finite array of shape ({n},) or ({steps}, {n}), got {ref.shape}")
    return ref


def _window(ref: np.ndarray, k: int, length: int) -> np.ndarray:
    """The ``length`` references from step ``k`` (the last one repeated past the end); ``ref[k]``
    alone for ``length = 0`` (a controller without a horizon)."""
    if not length:
        return ref[k]
    return ref[np.minimum(np.arange(k, k + length), len(ref) - 1)]
