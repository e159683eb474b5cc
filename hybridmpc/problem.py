"""Problem layer: the fixed-horizon problem (7)-(14) and its validation (its Solution: :mod:`.solution`).

Pure data: this module imports no formulation and no method. :meth:`HorizonProblem.solve` is a
thin delegate of :func:`hybridmpc.methods.solve`, the methods layer's front door, which that
layer installs here when the package is imported (:func:`_install_front_door`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Iterable
from functools import cached_property
from typing import Any

import numpy as np
import scipy.linalg

from ._validate import as_bounds, as_limits, as_psd, as_scalar, as_vector
from .boundaries import check_regions, strict
from .errors import InfeasibleError, ModelError
from .solution import STATUSES, Evaluation, Solution
from .systems import BOUNDARY_MARGIN, BacklashSystem, PWASystem
from .terminal import resolve_terminal_weight

__all__ = ["HorizonProblem", "Solution", "Evaluation", "STATUSES"]

#: The methods layer's front door, :func:`hybridmpc.methods.solve` (installed at package import).
_FRONT_DOOR: list[Callable[..., Solution]] = []


def _install_front_door(solve: Callable[..., Solution]) -> None:
    """Called once by :mod:`hybridmpc.methods`: the function :meth:`HorizonProblem.solve` delegates to."""
    _FRONT_DOOR[:] = [solve]


class HorizonProblem:
    """The horizon-N problem (7)-(14) for a PWA system with ``nu >= 1`` inputs.

    ``min V_N = sum_{j<N} x_j'Q x_j + u_j'R u_j + x_N'P x_N`` (13) over ``u_0 .. u_{N-1}`` subject to
    the system's dynamics and regions (4)-(6), the rate limit (10)-(11), input and state bounds and
    the terminal equality (12). State bounds may be soft: an exact l1 penalty on their violation.

    Parameters
    ----------
    system : PWASystem
        E.g. a :class:`~hybridmpc.BacklashSystem` (state ``x = [z; xi]``).
    horizon : int
        N >= 1.
    Q : (nx, nx) symmetric PSD matrix, or a scalar (times the identity)
        Stage weight on x in (13).
    R : (nu, nu) symmetric PSD matrix, or a scalar >= 0 (times the identity)
        Input weight in (13). ``R = 0`` is allowed; the optimum may then not be unique.
    rate_limit : None, float > 0 or (nu,) vector
        Delta of (10): ``|u_j - u_{j-1}| <= Delta`` (per input) with ``u_{-1}`` given (11); None
        or infinite entries for none.
    input_bounds : (lo, hi), optional
        ``lo <= u_j <= hi`` (footnote 1): scalars or (nu,) vectors; None or infinite entries for none.
    state_bounds : (lo, hi), optional
        ``lo <= x_j <= hi`` for ``j = 1 .. N``: scalars or (nx,) vectors; None or infinite for none.
    soft_weight : None, float > 0 or (nx,) vector
        Soft state bounds: component ``i`` of the state bounds with a finite weight ``w_i`` becomes
        ``lo_i - s_ji <= x_ji <= hi_i + s_ji``, ``s_ji >= 0``, with ``w_i s_ji + rho s_ji^2`` added
        to (13) for every stage ``j = 1 .. N``; infinite entries (and None) keep the bound hard.
        The l1 term makes the penalty exact: when the hard problem is feasible and ``w_i`` exceeds
        the largest multiplier of that bound, the slack is zero and the answer is the hard one;
        otherwise the bound is violated as little as the weight asks. A closed loop under
        disturbances then stays feasible; :attr:`Solution.slack` reports the slack used.
    soft_quadratic : float > 0, optional
        ``rho`` above, which keeps the QPs strictly convex in the slacks (it has no effect where
        the slack is zero). Default: ``1e-2`` times the largest eigenvalue of Q (1e-2 if Q = 0).
    P : (nx, nx) matrix, "lqr" or None
        Terminal weight (:func:`hybridmpc.terminal.resolve_terminal_weight`). None (default):
        the system's, ``blkdiag(0, Pbar)`` of (14) for a backlash on a Schur stable plant (an
        error for another plant, which takes "lqr"); 0 with a :class:`~hybridmpc.ModelWarning`
        for a PWA system that has no default. "lqr": the Riccati weight of the linear part
        (the plant; for a PWA system the mode that holds the origin).
    terminal : (k, nx) matrix, None or "system"
        Terminal equality ``T x_N = 0``; "system" (default) takes the system's, (12) for the
        backlash; None drops it.
    exclude_modes : iterable of int
        Modes (1-based) excluded at every stage, e.g. ``{2}``: the paper's 2^N restriction
        (no dead zone), valid as a simplification when Delta > r - l.
    exclude_last_modes : iterable of int
        Modes excluded at the last stage only, e.g. ``{2}``: the paper's assumption that
        ``(u_{N-1}, z_{N-1})`` is not in R_2, so that (15) fixes ``u_{N-1}``.
    tracking : bool
        Whether ``theta`` carries references ``x_ref`` (N + 1 stages) and ``u_ref`` (N stages): the
        cost becomes ``sum (x_j - x_ref_j)'Q(x_j - x_ref_j) + (u_j - u_ref_j)'R(u_j - u_ref_j) +
        (x_N - x_ref_N)'P(x_N - x_ref_N)``. :meth:`solve` with ``x_ref`` or ``u_ref`` uses
        :meth:`with_tracking` itself; only the layout of ``theta`` depends on it.
    unit : "auto", float > 0 or None
        The unit of states and inputs the methods work in (:meth:`scaled`): the solvers'
        tolerances are partly absolute, so data far from order one is solved in units of
        ``unit`` and the answer mapped back (and re-simulated in the caller's units). "auto"
        (default): chosen at each solve by :meth:`unit_for` from the state and the data (not the
        rate limit); :attr:`unit` is the one for states no larger than the data. A number: that
        unit for every solve; None or 1: no scaling.
    boundary_margin : float > 0
        Where the dynamics jump across a region boundary (a discontinuous PWA system: friction,
        contact), the true system follows the mode that owns the boundary (the first listed), and
        a later mode only strictly inside its side. An answer whose planned states sit on a
        boundary they do not own is solved again with those sides tightened by this distance (in
        the working unit; :func:`hybridmpc.boundaries.strict`, :meth:`strict_at`). Default
        :data:`hybridmpc.systems.BOUNDARY_MARGIN` (1e-7). Continuous systems never use it.

    Notes
    -----
    By default the problem is exact: every mode at every stage (3^N sequences for the backlash).
    The restrictions are options that can only raise the optimal value. For a scalar input
    (``nu = 1``) ``R``, ``rate_limit`` and ``input_bounds`` read back as floats, as in the paper;
    the arrays ``Rm``, ``rate``, ``u_lo``, ``u_hi``, ``x_lo``, ``x_hi`` hold every case.
    """

    def __init__(self, system: PWASystem, horizon: int, Q, R, rate_limit=None, input_bounds=None,
                 state_bounds=None, *, soft_weight=None, soft_quadratic=None, P=None, terminal="system",
                 exclude_modes: Iterable[int] = (), exclude_last_modes: Iterable[int] = (), unit="auto",
                 tracking: bool = False, boundary_margin: float = BOUNDARY_MARGIN) -> None:
        if not isinstance(system, PWASystem):
            raise ModelError(f"system: expected a PWASystem, got {type(system).__name__}")
        if isinstance(horizon, (bool, np.bool_)) or not isinstance(horizon, numbers.Integral) or horizon < 1:
            raise ModelError(f"horizon: expected a positive integer, got {horizon!r}")
        self.system = system
        self.horizon = int(horizon)
        nx, nu = system.nx, system.nu
        self.nx, self.nu = nx, nu
        if not isinstance(tracking, (bool, np.bool_)):
            raise ModelError(f"tracking: expected True or False, got {tracking!r}")
        self.tracking = bool(tracking)
        self.Q = as_psd(Q, "Q", nx)
        self.Rm = as_psd(R, "R", nu)
        self.rate = as_limits(rate_limit, "rate_limit", nu)
        self.u_lo, self.u_hi = as_bounds(input_bounds, "input_bounds", nu)
        self.x_lo, self.x_hi = as_bounds(state_bounds, "state_bounds", nx)
        check_regions(system, self.x_lo, self.x_hi, self.u_lo, self.u_hi)
        self._soft_state(soft_weight, soft_quadratic)
        if isinstance(system, BacklashSystem) and terminal is not None:
            bl, lo, hi = system.backlash, float(self.u_lo[0]), float(self.u_hi[0])
            if hi < bl.left or lo > bl.right:
                raise ModelError(
                    f"input_bounds: ({lo}, {hi}) excludes [l, r] = [{bl.left}, {bl.right}], where u_(N-1) "
                    f"must lie for z_N = 0 (12); the terminal constraint could never be met")
        if isinstance(terminal, str):
            if terminal != "system":
                raise ModelError(f"terminal: expected 'system', None or a matrix, got {terminal!r}")
            terminal = system.terminal_constraint()
        if terminal is not None:
            T = np.atleast_2d(np.asarray(terminal, dtype=float))
            if T.ndim != 2 or T.shape[1] != nx or not np.all(np.isfinite(T)):
                raise ModelError(f"terminal: expected a finite (k, {nx}) matrix, got shape {T.shape}")
            terminal = T
        self.terminal = terminal
        self.P = resolve_terminal_weight(system, P, self.Q, self.Rm, terminal)
        self.exclude_modes = self._mode_set(exclude_modes, "exclude_modes")
        self.exclude_last_modes = self._mode_set(exclude_last_modes, "exclude_last_modes")
        for j in (0, self.horizon - 1):
            if not self.allowed_modes(j):
                raise ModelError(f"exclude_modes/exclude_last_modes: no mode is left at stage {j}")
        self._unit_arg = unit
        self.auto_unit = isinstance(unit, str) and unit == "auto"
        self.data_scale = self._data_scale()
        self._rate_matters = bool(np.isfinite(self.rate).any())
        if self.auto_unit:
            unit = _power_of_two_unit(self.data_scale)
        self.unit = 1.0 if unit is None else as_scalar(unit, "unit", positive=True)
        self.boundary_margin = as_scalar(boundary_margin, "boundary_margin", positive=True)
        self.cache: dict[str, Any] = {}

    def _soft_state(self, weight, quadratic) -> None:
        """Validate the soft state bounds: :attr:`soft` (mask), :attr:`soft_w`, :attr:`soft_rho`."""
        w = as_limits(weight, "soft_weight", self.nx)
        bounded = np.isfinite(self.x_lo) | np.isfinite(self.x_hi)
        soft = np.isfinite(w)
        if np.any(soft & ~bounded):
            i = int(np.flatnonzero(soft & ~bounded)[0])
            raise ModelError(f"soft_weight: state component {i + 1} has a finite weight but no finite state bound "
                             f"to soften; give it a bound or an infinite weight")
        self.soft = soft
        self.soft_w = np.where(soft, w, 0.0)
        self._soft_quadratic_arg = quadratic
        if quadratic is None:
            lam = float(np.linalg.eigvalsh(self.Q).max()) if self.nx else 0.0
            # (a Q of denormal size: 1e-2 lam would underflow to 0, the smallest normal float instead)
            quadratic = max(1e-2 * lam, np.finfo(float).tiny) if lam > 0 else 1e-2
        self.soft_rho = as_scalar(quadratic, "soft_quadratic", positive=True)
        #: the hard part of the state bounds (soft components unbounded)
        self.hard_x_lo = np.where(soft, -np.inf, self.x_lo)
        self.hard_x_hi = np.where(soft, np.inf, self.x_hi)

    @property
    def n_soft(self) -> int:
        """Number of softened state components (slacks per stage)."""
        return int(np.count_nonzero(self.soft))

    @property
    def n_slack(self) -> int:
        """Slack variables of the horizon problem: :attr:`n_soft` per stage ``j = 1 .. N``."""
        return self.horizon * self.n_soft

    @property
    def soft_weight(self):
        """The l1 weights of the soft state bounds as an (nx,) vector (inf: hard), or None if none is soft."""
        return np.where(self.soft, self.soft_w, np.inf) if self.soft.any() else None

    # the user's forms of the per-input data ------------------------------------------------------
    @property
    def R(self):
        """The input weight: a float for a scalar input, else the (nu, nu) matrix :attr:`Rm`."""
        return float(self.Rm[0, 0]) if self.nu == 1 else self.Rm

    @property
    def rate_limit(self):
        """Delta of (10): a float (inf: none) for a scalar input, else the (nu,) vector :attr:`rate`."""
        return float(self.rate[0]) if self.nu == 1 else self.rate

    @property
    def input_bounds(self):
        """``(lo, hi)``: floats for a scalar input, else (nu,) vectors (infinite: none)."""
        if self.nu == 1:
            return float(self.u_lo[0]), float(self.u_hi[0])
        return self.u_lo, self.u_hi

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(lo, hi)`` on ``x_1 .. x_N`` as (nx,) vectors, or None when every entry is infinite."""
        if not (np.isfinite(self.x_lo).any() or np.isfinite(self.x_hi).any()):
            return None
        return self.x_lo, self.x_hi

    @property
    def has_rate_limit(self) -> bool:
        """Whether some input has a finite rate limit (then ``u_prev`` is part of the state)."""
        return self._rate_matters

    def _data_scale(self) -> float:
        """The largest finite magnitude of the length-like data that bound where states and inputs
        can be: the input and state bounds, and every mode's affine term ``c`` and region offsets
        ``e`` (0 when there are none). The rate limit is not among them: a loose rate limit
        (1e6 as "no limit") says nothing about the size of the answer."""
        parts = [self.u_lo, self.u_hi, self.x_lo, self.x_hi]
        for mode in self.system.modes:
            parts += [mode.c, mode.e]
        vals = np.abs(np.concatenate(parts))
        vals = vals[np.isfinite(vals)]
        return float(vals.max()) if vals.size else 0.0

    def unit_for(self, theta: np.ndarray) -> float:
        """The working unit of a solve at ``theta = [u_{-1}; x_0]`` (:attr:`unit` unless "auto").

        "auto": the largest of ``|x_0|``, ``|u_{-1}|`` (where a rate limit makes it matter) and
        :attr:`data_scale`, rounded to a power of two when it is outside [1/64, 64], else 1. So a
        problem whose data and states are all of size ``s`` is solved at the scale of one, while
        data of order one (the paper's) never changes unit.
        """
        if not self.auto_unit:
            return self.unit
        # plain floats: for a state of a few entries this is several times faster than numpy's reductions
        values = theta.tolist()
        skip = 0 if self._rate_matters else self.nu  # u_prev matters only where a rate limit is set
        scale = max(self.data_scale, *map(abs, values[skip:]))  # the state and the references
        return _power_of_two_unit(scale)

    def working_at(self, unit: float) -> HorizonProblem:
        """The problem in units of ``unit`` (cached per unit): :attr:`working` for :attr:`unit`."""
        if unit == 1.0:
            return self
        if unit == self.unit:
            return self.working
        cache = self.cache.setdefault("working_at", {})
        work = cache.get(unit)
        if work is None:
            if len(cache) >= 16:  # states spanning many orders of magnitude: bounded memory
                cache.clear()
            work = cache[unit] = self.scaled(unit)
        return work

    def _mode_set(self, modes, name: str) -> frozenset[int]:
        out = set()
        for m in modes:
            if isinstance(m, bool) or not isinstance(m, numbers.Integral) or not 1 <= m <= self.system.n_modes:
                raise ModelError(f"{name}: expected mode numbers in 1..{self.system.n_modes}, got {m!r}")
            out.add(int(m))
        return frozenset(out)

    # structure ----------------------------------------------------------------------------------
    def allowed_modes(self, stage: int) -> tuple[int, ...]:
        """Allowed modes (0-based) at ``stage``."""
        excluded = set(self.exclude_modes)
        if stage == self.horizon - 1:
            excluded |= self.exclude_last_modes
        return tuple(i for i in range(self.system.n_modes) if i + 1 not in excluded)

    @cached_property
    def n_sequences(self) -> int:
        """Number of allowed mode sequences (3^N for the exact backlash problem)."""
        return int(np.prod([len(self.allowed_modes(j)) for j in range(self.horizon)]))

    @property
    def ntheta(self) -> int:
        """Length of ``theta``: ``nu + nx`` (``[u_{-1}; x_0]``), plus :attr:`nref` when tracking."""
        return self.nu + self.nx + self.nref

    @property
    def nref(self) -> int:
        """Reference entries of ``theta``: ``(N + 1) nx + N nu`` when tracking, else 0."""
        return (self.horizon + 1) * self.nx + self.horizon * self.nu if self.tracking else 0

    def with_tracking(self) -> HorizonProblem:
        """The same problem with references in ``theta`` (cached; ``self`` when already tracking)."""
        if self.tracking:
            return self
        twin = self.cache.get("tracking")
        if twin is None:
            twin = self.cache["tracking"] = self.replace(tracking=True)
        return twin

    def replace(self, **changes) -> HorizonProblem:
        """A new problem with some arguments changed (caches are not shared)."""
        args = dict(system=self.system, horizon=self.horizon, Q=self.Q, R=self.Rm,
                    rate_limit=self.rate, input_bounds=(self.u_lo, self.u_hi),
                    state_bounds=(self.x_lo, self.x_hi), soft_weight=self.soft_weight,
                    soft_quadratic=self._soft_quadratic_arg, P=self.P, terminal=self.terminal,
                    exclude_modes=self.exclude_modes,
                    exclude_last_modes=self.exclude_last_modes, unit=self._unit_arg, tracking=self.tracking,
                    boundary_margin=self.boundary_margin)
        if "Q" in changes and "P" not in changes:
            args["P"] = None
        args.update(changes)
        return HorizonProblem(**args)

    def scaled(self, unit: float) -> HorizonProblem:
        """The same problem with states and inputs measured in ``unit`` (``x / unit``, ``u / unit``).

        The system's affine terms, the rate limit (10), the bounds and the soft bounds' l1 weights
        are divided by ``unit``; Q, R, P, the terminal set (12) and the slacks' quadratic weight are
        unchanged, so the optimal value at
        ``theta / unit`` is ``V(theta) / unit^2`` with the same minimising mode sequence and
        inputs ``u* / unit``. The scaled problem has ``unit=None`` (it is not scaled again).
        """
        unit = as_scalar(unit, "unit", positive=True)
        return self.replace(system=self.system.scaled(unit), rate_limit=self.rate / unit,
                            input_bounds=(self.u_lo / unit, self.u_hi / unit),
                            state_bounds=(self.x_lo / unit, self.x_hi / unit),
                            soft_weight=None if self.soft_weight is None else self.soft_weight / unit,
                            P=self.P, unit=None)

    @cached_property
    def working(self) -> HorizonProblem:
        """The problem the methods solve: ``self``, or :meth:`scaled` by :attr:`unit` when it is not 1."""
        return self if self.unit == 1.0 else self.scaled(self.unit)

    def strict_at(self, unit: float) -> HorizonProblem:
        """The problem of the true system with margins, in units of ``unit`` (cached per unit): every
        jump row of the system (a boundary a mode does not own, where the dynamics jump) tightened
        by :attr:`boundary_margin` in that unit (:func:`hybridmpc.boundaries.strict`), then scaled
        as :meth:`working_at`; :meth:`working_at` itself for a continuous system. Its answers
        follow their planned modes; its system's :meth:`~hybridmpc.PWASystem.step` is the true one."""
        if self.system.continuous:
            return self.working_at(unit)
        cache = self.cache.setdefault("strict_at", {})
        out = cache.get(unit)
        if out is None:
            if len(cache) >= 16:
                cache.clear()
            twin = self.replace(system=strict(self.system, self.boundary_margin * unit))
            out = cache[unit] = twin if unit == 1.0 else twin.scaled(unit)
        return out

    def restricted(self, no_deadzone: bool | None = None) -> HorizonProblem:
        """The paper's restricted problem for a backlash system.

        The last mode is never the dead zone (so (15) fixes ``u_{N-1}``), and, when
        ``no_deadzone`` (default: when Delta > r - l), no stage uses it (2^N sequences).
        """
        if not isinstance(self.system, BacklashSystem):
            raise ModelError("restricted: only defined for a BacklashSystem")
        dz = BacklashSystem.DEADZONE
        if no_deadzone is None:
            no_deadzone = self.rate_limit > self.system.backlash.width
        return self.replace(exclude_modes={dz} if no_deadzone else set(), exclude_last_modes={dz})

    # data at a state ----------------------------------------------------------------------------
    def theta(self, x0, u_prev=None, x_ref=None, u_ref=None) -> np.ndarray:
        """Validated parameter ``theta = [u_{-1}; x_0]`` of (17) (``u_{-1}``: ``nu`` entries), followed
        by the references ``[x_ref_0 .. x_ref_N; u_ref_0 .. u_ref_{N-1}]`` on a tracking problem.

        ``u_prev`` may be None only where no rate limit is set (then it does not matter). ``x_ref``:
        (nx,) constant or (N + 1, nx) per stage (a preview); ``u_ref``: (nu,) or (N, nu) (a scalar
        or (N,) for one input); None is zero.
        """
        x0 = as_vector(x0, "x0", self.nx)
        if u_prev is None:
            if self.has_rate_limit:
                raise ModelError(f"u_prev: the previous input u_(-1) is needed by the rate limit (10), "
                                 f"|u_0 - u_(-1)| <= {_fmt(self.rate_limit)}; pass u_prev")
            u = np.zeros(self.nu)
        elif self.nu == 1:
            u = np.array([as_scalar(u_prev, "u_prev")])
        else:
            u = as_vector(u_prev, "u_prev", self.nu)
        if not self.tracking:
            if x_ref is not None or u_ref is not None:
                raise ModelError("x_ref/u_ref: this problem has no references; use problem.with_tracking() "
                                 "(problem.solve does it for you)")
            return np.concatenate([u, x0])
        N = self.horizon
        xr = self._reference(x_ref, "x_ref", N + 1, self.nx)
        ur = self._reference(u_ref, "u_ref", N, self.nu)
        return np.concatenate([u, x0, xr.ravel(), ur.ravel()])

    def check_theta(self, theta) -> np.ndarray:
        """``theta`` for the method functions (``solve_bnb(problem, theta)``, ...), as :meth:`theta` builds it."""
        arr = as_vector(theta, "theta")  # (a ModelError for text, a ragged or 2-D array, a non-finite entry)
        if arr.shape != (self.ntheta,):
            refs = ", then the references" if self.tracking else ""
            raise ModelError(f"theta: expected {self.ntheta} entries ([u_(-1); x_0]: nu = {self.nu}, nx = {self.nx}"
                             f"{refs}), got shape {arr.shape}; build it with problem.theta(x0, u_prev)")
        return arr

    @staticmethod
    def _reference(value, name: str, stages: int, n: int) -> np.ndarray:
        """A reference as a (stages, n) array: None is zero, a constant is repeated."""
        if value is None:
            return np.zeros((stages, n))
        arr = np.array(value, dtype=float) if not isinstance(value, str) else None
        if arr is None or arr.dtype.kind not in "fiu":
            raise ModelError(f"{name}: expected a numeric vector or array, got {value!r}")
        if n == 1 and arr.ndim <= 1 and arr.size in (1, stages):
            arr = arr.reshape(-1, 1)
        if arr.shape in ((n,), (1, n)):
            arr = np.tile(arr.reshape(1, n), (stages, 1))
        if arr.shape != (stages, n):
            raise ModelError(f"{name}: expected shape ({n},) or ({stages}, {n}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ModelError(f"{name}: every entry must be finite")
        return arr

    def split_theta(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x0, u_prev)`` of ``theta`` (``u_prev`` an (nu,) array)."""
        return theta[self.nu:self.nu + self.nx], theta[:self.nu]

    def references(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x_ref, u_ref)`` of ``theta`` as (N + 1, nx) and (N, nu) arrays (zeros without tracking)."""
        N, nx, nu = self.horizon, self.nx, self.nu
        if not self.tracking:
            return np.zeros((N + 1, nx)), np.zeros((N, nu))
        k = nu + nx
        xr = theta[k:k + (N + 1) * nx].reshape(N + 1, nx)
        return xr, theta[k + (N + 1) * nx:].reshape(N, nu)

    def input_array(self, u: np.ndarray) -> np.ndarray:
        """Inputs in the user's shape: (N,) for a scalar input, (N, nu) otherwise."""
        u = np.asarray(u, dtype=float)
        return u.reshape(self.horizon) if self.nu == 1 else u.reshape(self.horizon, self.nu)

    def stage_cost(self, x, u) -> float:
        """``x'Qx + u'Ru``, one term of (13)."""
        x = np.asarray(x, dtype=float)
        u = np.atleast_1d(np.asarray(u, dtype=float))
        return float(x @ self.Q @ x + u @ self.Rm @ u)

    def evaluate(self, x0, u_prev, inputs) -> Evaluation:
        """Re-simulate ``inputs`` through the true system and evaluate (13), (10), the bounds and (12)."""
        theta = self.theta(x0, u_prev)
        if self.nu == 1:
            inputs = as_vector(inputs, "inputs", self.horizon)
        else:
            inputs = np.asarray(inputs, dtype=float)
            if inputs.shape != (self.horizon, self.nu) or not np.all(np.isfinite(inputs)):
                raise ModelError(f"inputs: expected a finite ({self.horizon}, {self.nu}) array, got shape "
                                 f"{inputs.shape}")
        return self.evaluate_theta(theta, inputs)

    def evaluate_theta(self, theta: np.ndarray, u: np.ndarray, modes=None) -> Evaluation:
        """:meth:`evaluate` for a validated ``theta = [u_{-1}; x_0]`` and inputs (no checks).

        With ``modes`` (1-based, one per stage) the states follow those modes' dynamics whatever
        their regions (:meth:`~hybridmpc.PWASystem.rollout_modes`): the trajectory and cost a method
        planned, not the true system's.
        """
        if self.nu == 1 and self.state_bounds is None and not self.tracking:
            return self._evaluate_scalar(theta, np.asarray(u, dtype=float).reshape(-1), modes)
        U = np.asarray(u, dtype=float).reshape(self.horizon, self.nu)
        x0, _ = self.split_theta(theta)
        inputs = U if self.nu > 1 else U[:, 0]
        if modes is None:
            x, outside = self.system.rollout_checked(x0, inputs)
        else:
            x, outside = self.system.rollout_modes(x0, inputs, modes), 0.0
        xr, ur = self.references(theta)
        ex, eu = (x - xr).ravel(), U - ur
        cost = float(ex @ (self._trajectory_weight @ ex)) + float(np.einsum("ji,ik,jk->", eu, self.Rm, eu))
        steps = np.abs(np.diff(np.vstack([theta[:self.nu], U]), axis=0))
        viol = max(float(np.max(steps - self.rate)), float(np.max(self.u_lo - U)), float(np.max(U - self.u_hi)),
                   float(np.max(self.hard_x_lo - x[1:])), float(np.max(x[1:] - self.hard_x_hi)), outside)
        if self.terminal is not None:
            viol = max(viol, float(np.max(np.abs(self.terminal @ x[-1]))))
        slack = None
        if self.soft.any():
            # the least slack that makes x_1 .. x_N meet the soft bounds, and its penalty in (13)
            slack = np.where(self.soft, np.maximum(0.0, np.maximum(x[1:] - self.x_hi, self.x_lo - x[1:])), 0.0)
            cost += float(np.sum(slack @ self.soft_w)) + self.soft_rho * float(np.sum(slack * slack))
        return Evaluation(cost, x, max(0.0, viol), slack)

    def _evaluate_scalar(self, theta: np.ndarray, u: np.ndarray, modes=None) -> Evaluation:
        """:meth:`evaluate_theta` for a scalar input and no state bounds (the solve loop's case)."""
        if modes is None:
            x, outside = self.system.rollout_checked(theta[1:], u)
        else:
            x, outside = self.system.rollout_modes(theta[1:], u, modes), 0.0
        flat = x.ravel()
        cost = float(flat @ (self._trajectory_weight @ flat)) + float(self.Rm[0, 0]) * float(u @ u)
        # plain floats: for the horizons of MPC this is faster than numpy's reductions
        us = u.tolist()
        steps = map(abs, map(float.__sub__, us, [float(theta[0])] + us[:-1]))
        lo, hi = float(self.u_lo[0]), float(self.u_hi[0])
        viol = max(max(steps) - float(self.rate[0]), lo - min(us), max(us) - hi, outside)
        if self.terminal is not None:
            viol = max([viol, *map(abs, (self.terminal @ x[-1]).tolist())])
        return Evaluation(cost, x, max(0.0, viol))

    @cached_property
    def _trajectory_weight(self) -> np.ndarray:
        """``blkdiag(Q, ..., Q, P)``: (13) without the input terms is ``x' W x`` for the stacked states."""
        return scipy.linalg.block_diag(*([self.Q] * self.horizon + [self.P]))

    def feasibility_tol(self, x0, u_prev) -> float:
        """Tolerance on re-simulated constraint violations: 1e-6 relative to the scale of the
        solve (the working unit, the state, the previous input and :attr:`data_scale`; not the
        rate limit, which may be loose). ``u_prev`` None (no rate limit) counts as zero."""
        u = np.zeros(self.nu) if u_prev is None else np.atleast_1d(np.asarray(u_prev, dtype=float))
        x = np.asarray(x0, dtype=float)
        theta = np.concatenate([u, x])
        return 1e-6 * max(self.unit_for(theta), self.data_scale, *map(abs, theta.tolist()))

    def constraint_names(self) -> str:
        """The constraints of this problem in words, for messages (e.g. 'the rate limit |du| <= 1 and
        the terminal constraint (12)')."""
        parts = []
        if self.has_rate_limit:
            parts.append(f"the rate limit |du| <= {_fmt(self.rate_limit)} (10)")
        if np.isfinite(self.u_lo).any() or np.isfinite(self.u_hi).any():
            parts.append(f"the input bounds {_fmt(self.input_bounds[0])} <= u <= {_fmt(self.input_bounds[1])}")
        if np.isfinite(self.hard_x_lo).any() or np.isfinite(self.hard_x_hi).any():
            kind = "hard state bounds" if self.soft.any() else "state bounds"
            parts.append(f"the {kind} {_fmt(self.hard_x_lo)} <= x <= {_fmt(self.hard_x_hi)}")
        if self.terminal is not None:
            parts.append("the terminal constraint (12)" if isinstance(self.system, BacklashSystem)
                         else "the terminal equality T x_N = 0")
        if any(m.e.size for m in self.system.modes):
            parts.append("the mode regions (6)" if isinstance(self.system, BacklashSystem)
                         else "the modes' regions")
        if not parts:
            return "the dynamics"
        return ", ".join(parts[:-1]) + (" and " if len(parts) > 1 else "") + parts[-1]

    def infeasible(self, theta: np.ndarray, detail: str) -> InfeasibleError:
        """The :class:`InfeasibleError` for ``theta = [u_{-1}; x_0]``: which constraints, from which
        state, and ``detail`` (what the method found), with the system's hint where it has one."""
        x0, u = self.split_theta(theta)
        u_prev = float(u[0]) if self.nu == 1 else u
        hint = self.system.infeasibility_hint(x0, u_prev, self.horizon, self.rate_limit) if self.nu == 1 else ""
        msg = (f"no input sequence meets {self.constraint_names()} from x0 = {np.round(x0, 12).tolist()}, "
               f"u_prev = {_fmt(u_prev)} (N = {self.horizon}): {detail}")
        if hint:
            msg += f"; {hint}"
        return InfeasibleError(msg, x0=x0, u_prev=u_prev, detail=detail)

    # solving ------------------------------------------------------------------------------------
    def solve(self, x0, u_prev=None, method: str = "enumerate", solver: str | None = None, *,
              x_ref=None, u_ref=None, **options) -> Solution:
        """Solve (7)-(14) at state ``x0`` (``[z_0; xi_0]`` for the backlash) and ``u_{-1} = u_prev``.

        A thin delegate of :func:`hybridmpc.methods.solve` (parameters, returns and errors there):
        ``method`` is a name of :data:`hybridmpc.methods.REGISTRY` ('enumerate', 'miqp', 'bnb',
        'svd'), ``solver`` the method's backend, ``options`` the method's options. ``u_prev`` is
        needed where a rate limit is set; ``x_ref``, ``u_ref`` are references to track (see
        :meth:`theta`).
        """
        return _FRONT_DOOR[0](self, x0, u_prev, method, solver=solver, x_ref=x_ref, u_ref=u_ref, **options)

    def __repr__(self) -> str:
        R = _fmt(self.R) if self.nu == 1 else np.round(self.Rm, 12).tolist()
        soft = f", soft_weight={_fmt(self.soft_weight)}" if self.soft.any() else ""
        return (f"HorizonProblem({self.system!r}, horizon={self.horizon}, nu={self.nu}, R={R}, "
                f"rate_limit={_fmt(self.rate_limit)}{soft}, n_sequences={self.n_sequences})")


def _power_of_two_unit(scale: float) -> float:
    """1 for a scale in [1/64, 64] (or 0), else the scale rounded to a power of two (exact scaling)."""
    if scale == 0.0 or 2.0 ** -6 <= scale <= 2.0 ** 6:
        return 1.0
    return 2.0 ** round(math.log2(scale))


def _fmt(v) -> str:
    """A number or a vector for messages."""
    if np.ndim(v) == 0:
        return f"{float(v):g}"
    return "[" + ", ".join(f"{float(a):g}" for a in np.ravel(v)) + "]"
