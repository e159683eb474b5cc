"""Systems layer: plants and piecewise-affine systems.

* :class:`LinearPlant` -- the stable linear plant (1), ``xi+ = A xi + B v``, ``y = C xi``.
* :class:`Backlash` -- the backlash nonlinearity (3) and its PWA form (4)-(6).
* :class:`PWAMode`, :class:`PWASystem` -- a general PWA system with ``nu >= 1`` inputs: each mode
  has affine dynamics ``x+ = A x + B u + c`` and a polyhedral region ``Ex x + Eu u <= e``.
* :class:`BacklashSystem` -- backlash in series with a linear plant, state ``x = [z; xi]`` with
  ``z_k = v_{k-1}`` (Section 2).
* :class:`LinearSystem` -- the linear plant alone as a one-mode PWA system (the uncompensated
  baseline of Figs 3-4).
* :func:`jump_rows` -- the boundaries a mode does not own across which the dynamics jump
  (Boundaries, below); :class:`hybridmpc.boundaries.StrictSystem` tightens them.

Boundaries
----------
Regions are closed polyhedra and may share boundaries. The true system (:meth:`PWASystem.step`)
takes the **first listed mode** whose region contains ``(x, u)`` (up to :data:`REGION_TOL`), so a
shared boundary belongs to the earlier mode. Where the two modes' dynamics agree on the boundary
(the backlash (3), any continuous PWA system) this is immaterial. Where they differ (Coulomb
friction, contact), the later mode is followed only strictly inside its side: the boundary is a
*jump row* of the later mode (:attr:`PWASystem.jumps`), a row ``a'(x, u) <= b`` whose opposite
``-a'(x, u) <= -b`` is a row of an earlier mode, with ``[A_i - A_j, B_i - B_j, c_i - c_j]`` not a
multiple of ``[a', -b]``. As the MLD literature models strict inequalities with a margin
(Bemporad & Morari 1999), the exact methods solve the problem of the true system with every jump
row tightened to ``a'(x, u) <= b - margin |a|`` (:func:`hybridmpc.boundaries.strict`; the margin is
``HorizonProblem.boundary_margin``, a distance in the working unit), so that an answer's states
follow its planned modes with room to spare.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._validate import as_matrix, as_scalar, as_vector
from .errors import ModelError
from .plant import LinearPlant

__all__ = ["LinearPlant", "Backlash", "PWAMode", "PWASystem", "BacklashSystem", "LinearSystem", "REGION_TOL",
           "BOUNDARY_MARGIN", "jump_rows"]

#: The one tolerance of region membership: ``(x, u)`` lies in a region when ``Ex x + Eu u <= e +
#: REGION_TOL (1 + |e|)`` row by row. Used by the true system (:meth:`PWASystem.step`), by every
#: method's re-simulation and by the benchmark harness's verdicts.
REGION_TOL = 1e-9

#: Default margin (a distance in the working unit) by which the exact methods keep a mode's
#: states off the boundaries it does not own where the dynamics jump (:func:`hybridmpc.boundaries.strict`).
#: Larger than the solvers' feasibility errors and :data:`REGION_TOL`, small enough that the cost
#: of keeping off a boundary is far below the 1e-6 relative tolerance of an ``optimal`` answer.
BOUNDARY_MARGIN = 1e-7

#: Relative tolerance of the row and dynamics comparisons of :func:`jump_rows`.
_SAME = 1e-9


@dataclass(frozen=True)
class Backlash:
    """Backlash nonlinearity (3) with slope ``m > 0``, right crossing ``r > 0``, left ``l < 0``.

    ``v_k = B(v_{k-1}, u_k)``: the output follows ``m (u - l)`` when pushed down, ``m (u - r)``
    when pushed up, and holds ``v_{k-1}`` in the dead zone between.
    """

    slope: float
    right: float
    left: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "slope", as_scalar(self.slope, "slope", positive=True))
        object.__setattr__(self, "right", as_scalar(self.right, "right", positive=True))
        object.__setattr__(self, "left", as_scalar(self.left, "left", negative=True))

    @property
    def width(self) -> float:
        """Width ``r - l`` of the dead zone in ``u``."""
        return self.right - self.left

    def __call__(self, v_prev: float, u: float) -> float:
        """Apply (3): the backlash output for previous output ``v_prev`` and input ``u``."""
        m = self.slope
        return float(min(max(v_prev, m * (u - self.right)), m * (u - self.left)))

    def region(self, v_prev: float, u: float) -> int:
        """The region number 1, 2 or 3 of (6) that ``(u, v_prev)`` lies in (1 and 3 win ties)."""
        m = self.slope
        if m * (u - self.left) <= v_prev:
            return 1
        if m * (u - self.right) >= v_prev:
            return 3
        return 2

    def pwa(self) -> list[dict[str, np.ndarray]]:
        """The PWA form (4)-(6): for i = 1, 2, 3 the scalars/arrays A_i, B_i, G_i, L_i, J_i, W_i.

        ``z+ = A_i z + B_i u + G_i`` and ``v = C_i z + D_i u + E_i`` with ``C_i = A_i`` etc., valid
        on ``R_i = {(u, z) : L_i u + J_i z <= W_i}``.
        """
        m, r, l = self.slope, self.right, self.left
        return [
            dict(A=np.array(0.0), B=np.array(m), G=np.array(-m * l),
                 L=np.array([m]), J=np.array([-1.0]), W=np.array([m * l])),
            dict(A=np.array(1.0), B=np.array(0.0), G=np.array(0.0),
                 L=np.array([m, -m]), J=np.array([-1.0, 1.0]), W=np.array([m * r, -m * l])),
            dict(A=np.array(0.0), B=np.array(m), G=np.array(-m * r),
                 L=np.array([-m]), J=np.array([1.0]), W=np.array([-m * r])),
        ]


@dataclass(frozen=True)
class PWAMode:
    """One mode of a PWA system: ``x+ = A x + B u + c`` on ``{(x, u) : Ex x + Eu u <= e}``.

    Parameters
    ----------
    A : (nx, nx) array_like
    B : (nx,) for a scalar input, or (nx, nu) for ``nu`` inputs
    c : (nx,) array_like
    Ex : (k, nx) array_like
    Eu : (k,) for a scalar input, or (k, nu)
    e : (k,) array_like
    label : str

    Notes
    -----
    A scalar-input mode keeps ``B`` and ``Eu`` as vectors (as given); :attr:`Bm` and :attr:`Eum`
    are the (nx, nu) and (k, nu) matrices for every mode, which the library uses.
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    Ex: np.ndarray
    Eu: np.ndarray
    e: np.ndarray
    label: str = ""

    def __post_init__(self) -> None:
        A = as_matrix(self.A, "A")
        n = A.shape[0]
        if A.shape != (n, n):
            raise ModelError(f"A: expected a square matrix, got shape {A.shape}")
        object.__setattr__(self, "A", A)
        B = np.asarray(self.B, dtype=float) if not isinstance(self.B, str) else self.B
        if np.ndim(B) == 2 and np.shape(B)[1] != 1:
            B = as_matrix(B, "B", (n, None))
            if B.shape[1] == 0:
                raise ModelError("B: expected at least one input column, got shape (n, 0)")
        else:
            B = as_vector(np.ravel(B) if np.ndim(B) == 2 else B, "B", n)
        nu = 1 if B.ndim == 1 else B.shape[1]
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "c", as_vector(self.c, "c", n))
        e = as_vector(self.e, "e")
        object.__setattr__(self, "e", e)
        object.__setattr__(self, "Ex", as_matrix(self.Ex, "Ex", (e.size, n)))
        if nu == 1:
            Eu = np.asarray(self.Eu, dtype=float) if not isinstance(self.Eu, str) else self.Eu
            Eu = as_vector(np.ravel(Eu) if np.ndim(Eu) == 2 and np.shape(Eu)[1] == 1 else Eu, "Eu", e.size)
        else:
            Eu = np.asarray(self.Eu, dtype=float) if not isinstance(self.Eu, str) else self.Eu
            if np.ndim(Eu) == 1 and e.size == 1:
                Eu = np.reshape(Eu, (1, -1))
            Eu = as_matrix(Eu, "Eu", (e.size, nu))
        object.__setattr__(self, "Eu", Eu)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return 1 if self.B.ndim == 1 else self.B.shape[1]

    @property
    def Bm(self) -> np.ndarray:
        """``B`` as an (nx, nu) matrix."""
        return self.B[:, None] if self.B.ndim == 1 else self.B

    @property
    def Eum(self) -> np.ndarray:
        """``Eu`` as a (k, nu) matrix."""
        return self.Eu[:, None] if self.Eu.ndim == 1 else self.Eu

    def contains(self, x: np.ndarray, u, tol: float = REGION_TOL) -> bool:
        """Whether ``(x, u)`` lies in the region (up to ``tol`` scaled by the data)."""
        lhs = self.Ex @ x + self.Eum @ np.atleast_1d(u)
        return bool(np.all(lhs <= self.e + tol * (1.0 + np.abs(self.e))))

    def step(self, x: np.ndarray, u) -> np.ndarray:
        """The affine successor ``A x + B u + c``."""
        return self.A @ x + self.Bm @ np.atleast_1d(u) + self.c


class PWASystem:
    """A piecewise-affine system with ``nu >= 1`` inputs (the same for every mode).

    Parameters
    ----------
    modes : sequence of PWAMode
        The modes, numbered 1, 2, ... in the order given. Regions may share boundaries; where
        they overlap, :meth:`step` uses the first mode that contains the point.
    state_names : sequence of str, optional
        Names of the state components (``x1 ... xn`` by default).

    Notes
    -----
    The horizon machinery (condensing, MLD, enumeration) works for any such system. Subclasses
    can supply a terminal weight, a terminal constraint and tighter reachable bounds.
    """

    def __init__(self, modes: Sequence[PWAMode], state_names: Sequence[str] | None = None) -> None:
        modes = tuple(modes)
        if not modes:
            raise ModelError("modes: expected at least one PWAMode, got none")
        for i, mode in enumerate(modes):
            if not isinstance(mode, PWAMode):
                raise ModelError(f"modes[{i}]: expected a PWAMode, got {type(mode).__name__}")
        nx = modes[0].A.shape[0]
        nu = modes[0].nu
        for i, mode in enumerate(modes):
            if mode.A.shape[0] != nx:
                raise ModelError(f"modes[{i}]: expected {nx} states like modes[0], got {mode.A.shape[0]}")
            if mode.nu != nu:
                raise ModelError(f"modes[{i}]: expected {nu} inputs like modes[0], got {mode.nu}")
        self.modes = modes
        self.nx = nx
        self.nu = nu
        names = tuple(state_names) if state_names is not None else tuple(f"x{i + 1}" for i in range(nx))
        if len(names) != nx:
            raise ModelError(f"state_names: expected {nx} names, got {len(names)}")
        self.state_names = names
        #: Per mode, a boolean mask of its jump rows (:func:`jump_rows`).
        self.jumps = jump_rows(modes)
        #: Whether no region has a jump row: the dynamics agree on every shared boundary, so which
        #: mode owns a boundary never changes a trajectory (see Boundaries in :mod:`hybridmpc.systems`).
        self.continuous = not any(rows.any() for rows in self.jumps)

    @property
    def true_system(self) -> PWASystem:
        """The system whose :meth:`step` is the truth.

        ``self`` (a :class:`~hybridmpc.boundaries.StrictSystem`'s original).
        """
        return self

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return len(self.modes)

    def mode_of(self, x: np.ndarray, u, tol: float = REGION_TOL) -> int:
        """The (1-based) number of the first mode whose region contains ``(x, u)``.

        Raises
        ------
        ModelError
            If ``(x, u)`` lies in no region.
        """
        for i, mode in enumerate(self.modes):
            if mode.contains(x, u, tol):
                return i + 1
        raise ModelError(f"(x, u) = ({np.asarray(x).tolist()}, {np.asarray(u).tolist()}) lies in no region of "
                         f"the PWA system")

    def step(self, x: np.ndarray, u) -> np.ndarray:
        """The true successor state ``f(x, u)``."""
        u = float(u) if self.nu == 1 and np.ndim(u) == 0 else np.asarray(u, dtype=float)
        return self.modes[self.mode_of(x, u) - 1].step(np.asarray(x, dtype=float), u)

    def rollout(self, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """States ``x_0 ... x_N`` of the true system under ``inputs`` ((N,) or (N, nu)): an (N + 1, nx) array."""
        x = np.empty((len(inputs) + 1, self.nx))
        x[0] = x0
        for j, u in enumerate(inputs):
            x[j + 1] = self.step(x[j], u)
        return x

    def locate(self, x: np.ndarray, u) -> tuple[int, float]:
        """``(mode, violation)``: the (1-based) mode the true system takes at ``(x, u)`` with
        violation 0 (as :meth:`mode_of`), or, where no region contains the point, the mode whose
        region is nearest (the least largest row excess ``Ex x + Eu u - e``) and that excess.

        A re-simulation (:meth:`rollout_checked`) counts the excess as a constraint violation: an
        answer a hair outside every region (a solver's feasibility tolerance) is judged by the
        same tolerance as its other constraints, not rejected for its last digits.
        """
        for i, mode in enumerate(self.modes):
            if mode.contains(x, u):
                return i + 1, 0.0
        u1 = np.atleast_1d(u)
        excess = [float(np.max(m.Ex @ x + m.Eum @ u1 - m.e)) for m in self.modes]
        best = int(np.argmin(excess))
        return best + 1, excess[best]

    def rollout_checked(self, x0: np.ndarray, inputs: np.ndarray) -> tuple[np.ndarray, float]:
        """:meth:`rollout` that never stops: ``(states, region_violation)``, where a point in no
        region follows its nearest mode and its excess is the violation (:meth:`locate`)."""
        system = self.true_system
        if type(system).rollout is not PWASystem.rollout:  # a system with its own (complete) dynamics
            return system.rollout(x0, inputs), 0.0
        x = np.empty((len(inputs) + 1, system.nx))
        x[0] = x0
        violation = 0.0
        for j, u in enumerate(inputs):
            mode, excess = system.locate(x[j], u)
            violation = max(violation, excess)
            x[j + 1] = system.modes[mode - 1].step(x[j], u)
        return x, violation

    def modes_followed(self, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """The (1-based) modes the true system takes at ``(x_j, u_j)``, ``j = 0 .. N-1`` (the nearest
        region's where a point lies in none: :meth:`locate`)."""
        system = self.true_system
        return np.array([system.locate(x, u)[0] for x, u in zip(states, inputs)], dtype=int)

    def rollout_modes(self, x0: np.ndarray, inputs: np.ndarray, modes) -> np.ndarray:
        """States under ``inputs`` when stage ``j`` follows mode ``modes[j]`` (1-based) whatever its
        region: the trajectory a method planned. An (N + 1, nx) array."""
        x = np.empty((len(inputs) + 1, self.nx))
        x[0] = x0
        for j, (u, m) in enumerate(zip(inputs, modes)):
            x[j + 1] = self.modes[int(m) - 1].step(x[j], u)
        return x

    def scaled(self, unit: float) -> PWASystem:
        """The system with states and input measured in ``unit``: ``c / unit`` and ``e / unit``.

        ``x -> x / unit``, ``u -> u / unit`` maps the trajectories of (4)-(6) onto those of the
        returned system (A, B, Ex, Eu are unchanged). Subclasses return their own type.
        """
        return PWASystem([PWAMode(m.A, m.B, m.c / unit, m.Ex, m.Eu, m.e / unit, m.label) for m in self.modes],
                         self.state_names)

    def terminal_weight(self, Q: np.ndarray) -> np.ndarray | None:
        """Default terminal weight ``P`` for stage weight ``Q`` (None: no terminal cost)."""
        return None

    def terminal_constraint(self) -> np.ndarray | None:
        """Default terminal equality ``T x_N = 0`` as the matrix ``T`` (None: no constraint)."""
        return None

    def state_box(self, x0: np.ndarray, u_lo: np.ndarray, u_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval bounds on ``x_0 ... x_N`` valid on every trajectory with ``u_j`` in its box
        (``u_lo``, ``u_hi``: (N,) for a scalar input, (N, nu) otherwise).

        Interval arithmetic of each mode's affine map, hulled over the modes. Valid for any PWA
        system, but loose when ``|A|`` expands boxes; subclasses override it with tighter bounds.

        Returns
        -------
        lo, hi : (N + 1, nx) arrays
        """
        N = len(u_lo)
        lo = np.empty((N + 1, self.nx))
        hi = np.empty((N + 1, self.nx))
        lo[0] = hi[0] = x0
        for j in range(N):
            xc, xr = 0.5 * (lo[j] + hi[j]), 0.5 * (hi[j] - lo[j])
            uc, ur = 0.5 * (u_lo[j] + u_hi[j]), 0.5 * (u_hi[j] - u_lo[j])
            cands = [(m.A @ xc + m.Bm @ np.atleast_1d(uc) + m.c, np.abs(m.A) @ xr + np.abs(m.Bm) @ np.atleast_1d(ur))
                     for m in self.modes]
            lo[j + 1] = np.min([c - r for c, r in cands], axis=0)
            hi[j + 1] = np.max([c + r for c, r in cands], axis=0)
        return lo, hi

    def input_box(self, u_lo: np.ndarray, u_hi: np.ndarray, rate_limit: float) -> tuple[np.ndarray, np.ndarray]:
        """Tighten the input box with what the terminal constraint implies (none by default)."""
        return u_lo, u_hi

    def infeasibility_hint(self, x0: np.ndarray, u_prev: float, horizon: int, rate_limit: float) -> str:
        """A sentence that explains why the horizon problem can be infeasible ('' if unknown)."""
        return ""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_modes={self.n_modes}, nx={self.nx})"


class BacklashSystem(PWASystem):
    """Backlash (3) at the input of a linear plant (1): the PWA system of Section 2.

    State ``x = [z; xi]`` with ``z_k = v_{k-1}``; mode ``i`` combines (4)-(6) with (1):
    ``z+ = A_i z + B_i u + G_i`` and ``xi+ = A xi + B (A_i z + B_i u + G_i)``.

    Modes are numbered as the paper's regions: 1 (pushing down), 2 (dead zone), 3 (pushing up).
    """

    #: The dead-zone mode (region R_2).
    DEADZONE = 2

    def __init__(self, plant: LinearPlant, backlash: Backlash) -> None:
        if not isinstance(plant, LinearPlant):
            raise ModelError(f"plant: expected a LinearPlant, got {type(plant).__name__}")
        if not isinstance(backlash, Backlash):
            raise ModelError(f"backlash: expected a Backlash, got {type(backlash).__name__}")
        self.plant = plant
        self.backlash = backlash
        n = plant.n
        labels = ("1: pushing down, v = m(u - l)", "2: dead zone, v = z", "3: pushing up, v = m(u - r)")
        modes = []
        for data, label in zip(backlash.pwa(), labels):
            Ai, Bi, Gi = float(data["A"]), float(data["B"]), float(data["G"])
            A = np.zeros((n + 1, n + 1))
            A[0, 0] = Ai
            A[1:, 0] = plant.B * Ai
            A[1:, 1:] = plant.A
            B = np.concatenate([[Bi], plant.B * Bi])
            c = np.concatenate([[Gi], plant.B * Gi])
            Ex = np.zeros((data["L"].size, n + 1))
            Ex[:, 0] = data["J"]
            modes.append(PWAMode(A, B, c, Ex, data["L"], data["W"], label))
        super().__init__(modes, ("z",) + tuple(f"xi{i + 1}" for i in range(n)))

    def scaled(self, unit: float) -> BacklashSystem:
        """The same plant behind the backlash ``(m, r / unit, l / unit)``: (3) is positively
        homogeneous, ``B(s z, s u) = s B(z, u)`` for a backlash with crossings ``s r, s l``."""
        bl = self.backlash
        return BacklashSystem(self.plant, Backlash(bl.slope, bl.right / unit, bl.left / unit))

    def step(self, x: np.ndarray, u: float) -> np.ndarray:
        """The true successor: backlash (3), then the plant (1)."""
        v = self.backlash(float(x[0]), float(u))
        out = np.empty(self.nx)
        out[0] = v
        out[1:] = self.plant.A @ x[1:] + self.plant.B * v
        return out

    def rollout(self, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """States under ``inputs``: the backlash (3) in scalar arithmetic, then the plant (1)."""
        m, r, l = self.backlash.slope, self.backlash.right, self.backlash.left
        N = len(inputs)
        v = float(x0[0])
        zs = []
        for u in np.asarray(inputs, dtype=float).tolist():
            v = min(max(v, m * (u - r)), m * (u - l))
            zs.append(v)
        Phi, Gamma = self.plant.lifted(N)
        x = np.empty((N + 1, self.nx))
        x[0] = x0
        x[1:, 0] = zs
        x[1:, 1:] = (Phi @ x[0, 1:] + Gamma @ x[1:, 0]).reshape(N, self.nx - 1)
        return x

    def output(self, x: np.ndarray) -> float:
        """Plant output ``y = C xi``."""
        return float(self.plant.C @ np.asarray(x)[1:])

    def steady_state(self, y: float) -> tuple[np.ndarray, float]:
        """A set-point with output ``y``: the state ``x = [v; xi]`` of the plant's equilibrium
        (:meth:`LinearPlant.steady_state`) and the input ``u = v / m + (l + r) / 2``, the centre
        of the inputs that hold the backlash output at ``z = v`` (the band ``m(u - r) <= z <=
        m(u - l)`` of (3)). Tracking ``x_ref = x`` with ``u_ref = u`` has no offset; the terminal
        constraint (12), ``z_N = 0``, conflicts with ``z = v != 0`` (use ``terminal=None``)."""
        xi, v = self.plant.steady_state(y)
        bl = self.backlash
        return np.concatenate([[v], xi]), v / bl.slope + 0.5 * (bl.left + bl.right)

    def terminal_weight(self, Q: np.ndarray) -> np.ndarray:
        """``P = blkdiag(0, Pbar)`` of (14), with ``Pbar = A' Pbar A + Q_xi`` (the xi block of Q)."""
        P = np.zeros_like(Q)
        P[1:, 1:] = self.plant.terminal_weight(Q[1:, 1:])
        return P

    def terminal_constraint(self) -> np.ndarray:
        """The terminal constraint (12), ``[1 0 ... 0] x_N = 0`` (``z_N = 0``)."""
        T = np.zeros((1, self.nx))
        T[0, 0] = 1.0
        return T

    def input_box(self, u_lo, u_hi, rate_limit):
        """Tighten with (12): ``z_N = v_{N-1} = 0`` needs ``l <= u_{N-1} <= r``, and the rate limit."""
        N = len(u_lo)
        back = rate_limit * np.arange(N - 1, -1, -1)
        return (np.maximum(u_lo, self.backlash.left - back),
                np.minimum(u_hi, self.backlash.right + back))

    def state_box(self, x0, u_lo, u_hi):
        """Bounds from the band ``m(u - r) <= v <= m(u - l)`` and exact linear superposition.

        Every backlash output lies in the band, so ``z_{j+1} = v_j`` is bounded by the input box
        and ``xi_j = A^j xi_0 + sum_k A^(j-1-k) B v_k`` is bounded without the wrapping effect of
        step-by-step interval arithmetic.
        """
        m, r, l = self.backlash.slope, self.backlash.right, self.backlash.left
        N = len(u_lo)
        v_lo, v_hi = m * (np.asarray(u_lo) - r), m * (np.asarray(u_hi) - l)
        lo = np.empty((N + 1, self.nx))
        hi = np.empty((N + 1, self.nx))
        lo[0] = hi[0] = x0
        lo[1:, 0], hi[1:, 0] = v_lo, v_hi
        vc, vr = 0.5 * (v_lo + v_hi), 0.5 * (v_hi - v_lo)
        Phi, Gamma = self.plant.lifted(N)
        centre = (Phi @ np.asarray(x0[1:], dtype=float) + Gamma @ vc).reshape(N, -1)
        radius = (np.abs(Gamma) @ vr).reshape(N, -1)
        lo[1:, 1:], hi[1:, 1:] = centre - radius, centre + radius
        return lo, hi

    def infeasibility_hint(self, x0, u_prev, horizon, rate_limit):
        m, r, l = self.backlash.slope, self.backlash.right, self.backlash.left
        reach_lo, reach_hi = u_prev - horizon * rate_limit, u_prev + horizon * rate_limit
        if reach_lo > r:
            return (f"z_N = v_(N-1) >= m(u_(N-1) - r) >= m(u_prev - N*Delta - r) = {m * (reach_lo - r):.6g} > 0: "
                    f"the rate limit cannot bring u into [l, r] = [{l}, {r}] within N = {horizon} steps")
        if reach_hi < l:
            return (f"z_N = v_(N-1) <= m(u_(N-1) - l) <= m(u_prev + N*Delta - l) = {m * (reach_hi - l):.6g} < 0: "
                    f"the rate limit cannot bring u into [l, r] = [{l}, {r}] within N = {horizon} steps")
        return ""


class LinearSystem(PWASystem):
    """The linear plant alone as a one-mode PWA system: state ``xi``, input ``v`` (no backlash)."""

    def __init__(self, plant: LinearPlant) -> None:
        if not isinstance(plant, LinearPlant):
            raise ModelError(f"plant: expected a LinearPlant, got {type(plant).__name__}")
        self.plant = plant
        n = plant.n
        mode = PWAMode(plant.A, plant.B, np.zeros(n), np.zeros((0, n)), np.zeros(0), np.zeros(0), "linear")
        super().__init__([mode], tuple(f"xi{i + 1}" for i in range(n)))

    def scaled(self, unit: float) -> LinearSystem:
        """A linear system has no affine terms: itself."""
        return self

    def terminal_weight(self, Q: np.ndarray) -> np.ndarray:
        """``Pbar = A' Pbar A + Q`` of (14)."""
        return self.plant.terminal_weight(Q)


def jump_rows(modes: Sequence[PWAMode]) -> tuple[np.ndarray, ...]:
    """For each mode, a boolean mask of its *jump rows*: the boundaries it shares with an earlier
    mode (which owns them) across which the dynamics differ.

    Row ``a'(x, u) <= b`` of mode ``i`` is a jump row when some mode ``j < i`` has the opposite row
    ``-a'(x, u) <= -b`` (both normalised; the two regions lie on either side of the hyperplane) and
    the difference of the affine maps, ``[A_i - A_j, B_i - B_j, c_i - c_j]``, does not vanish on
    the hyperplane, i.e. is not ``lambda [a', -b]`` for a vector ``lambda``.
    """
    rows = [np.hstack([m.Ex, m.Eum, m.e[:, None]]) for m in modes]
    normed = []
    for R in rows:
        n = np.linalg.norm(R[:, :-1], axis=1)
        normed.append(np.where(n[:, None] > 0, R / np.where(n > 0, n, 1.0)[:, None], np.nan))
    maps = [np.hstack([m.A, m.Bm, m.c[:, None]]) for m in modes]
    out = []
    for i, Ri in enumerate(normed):
        mask = np.zeros(Ri.shape[0], dtype=bool)
        for r, row in enumerate(Ri):
            if not np.all(np.isfinite(row)):
                continue
            for j in range(i):
                scale = 1.0 + np.abs(row[-1])
                if not np.any(np.max(np.abs(normed[j] + row), axis=1) <= _SAME * scale):
                    continue
                a = np.concatenate([row[:-1], [-row[-1]]])  # the map [x; u; 1] -> a'(x, u) - b
                D = maps[i] - maps[j]
                residual = D - np.outer(D @ a / (a @ a), a)
                if np.max(np.abs(residual), initial=0.0) > _SAME * max(1.0, np.max(np.abs(maps[i]))):
                    mask[r] = True
                    break
        out.append(mask)
    return tuple(out)
