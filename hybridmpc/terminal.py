"""Systems layer: the terminal weight ``P`` of (13) -- the paper's (14), the LQR weight of the
linear part (``P="lqr"``), or the user's matrix -- chosen in one place for every system.

* :func:`riccati` -- the discrete algebraic Riccati equation, with errors that say what to give.
* :func:`lqr_weight` -- ``P="lqr"``: the Riccati solution of a system's linear part.
* :func:`resolve_terminal_weight` -- what :class:`~hybridmpc.HorizonProblem` does with its ``P``.

Why a choice is needed: (14), ``Pbar = A' Pbar A + Q_xi``, is the cost of letting the plant run
with zero input after the horizon (the backlash rests in its dead zone once ``z_N = 0``); it
exists only for a Schur stable plant. For an integrator (a position servo) or an unstable plant
the tail cost is that of a stabilising feedback instead, the unconstrained LQR of the linear part.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg

from ._validate import as_psd
from .errors import ModelError, ModelWarning
from .plant import LinearPlant
from .systems import BacklashSystem, LinearSystem, PWASystem

__all__ = ["riccati", "lqr_weight", "resolve_terminal_weight"]


def riccati(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, what: str = "the system") -> np.ndarray:
    """The stabilising solution ``P`` of ``P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q``.

    ``scipy.linalg.solve_discrete_are``, symmetrised. ``B`` is (n,) or (n, m), ``R`` (m, m).

    Raises
    ------
    ModelError
        When no stabilising solution exists (``(A, B)`` not stabilisable, ``R`` singular, or
        ``Q`` leaving an unstable mode unobserved), naming ``what`` and saying to give ``P``.
    """
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 1e-12 * max(1.0, np.abs(R).max()):
        raise ModelError(f"P='lqr': the Riccati equation of {what} needs R > 0 (positive definite), got "
                         f"{R.tolist()}; give the terminal weight P as a matrix")
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ModelError(f"P='lqr': the Riccati equation of {what} has no stabilising solution ({exc}); "
                         f"(A, B) must be stabilisable and Q must see every unstable mode; give the "
                         f"terminal weight P as a matrix") from None
    if not np.all(np.isfinite(P)):
        raise ModelError(f"P='lqr': the Riccati equation of {what} has no finite solution; give P as a matrix")
    return 0.5 * (P + P.T)


def lqr_weight(system: PWASystem, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``P="lqr"``: the Riccati weight of the system's linear part, for stage weights ``Q``, ``R``.

    * :class:`~hybridmpc.BacklashSystem`: ``blkdiag(0, Pbar)`` with ``Pbar`` the Riccati solution
      of the plant ``(A, B)`` for ``Q_xi`` (the xi block of ``Q``) and the input weight
      ``R / m^2`` (in contact the plant's input is ``v = m (u - r)`` or ``m (u - l)``, so
      ``R u^2`` is ``R v^2 / m^2`` up to the play). The z entry is 0, as in (14): (12) pins ``z_N``.
    * :class:`~hybridmpc.systems.LinearSystem`: the Riccati solution of ``(A, B, Q, R)``.
    * any other PWA system: that of the first mode whose region holds the origin ``(x, u) = 0``
      and whose affine term ``c`` is zero (the mode the system rests in at the origin).

    Raises
    ------
    ModelError
        When no mode holds the origin with ``c = 0``, or the Riccati equation has no
        stabilising solution (:func:`riccati`).
    """
    if isinstance(system, BacklashSystem):
        plant, m = system.plant, system.backlash.slope
        P = np.zeros((system.nx, system.nx))
        P[1:, 1:] = riccati(plant.A, plant.B, Q[1:, 1:], np.atleast_2d(R) / m ** 2, "the plant (1)")
        return P
    if isinstance(system, LinearSystem):
        return riccati(system.plant.A, system.plant.B, Q, R, "the plant (1)")
    origin_x, origin_u = np.zeros(system.nx), np.zeros(system.nu)
    for i, mode in enumerate(system.modes):
        if mode.contains(origin_x, origin_u) and np.allclose(mode.c, 0.0, rtol=0.0, atol=1e-12):
            return riccati(mode.A, mode.Bm, Q, R, f"mode {i + 1} (the mode that holds the origin)")
    raise ModelError("P='lqr': no mode holds the origin (x, u) = 0 with c = 0, so the system has no linear part "
                     "at the origin to take a Riccati weight from; give the terminal weight P as a matrix")


def resolve_terminal_weight(system: PWASystem, P, Q: np.ndarray, R: np.ndarray,
                            terminal: np.ndarray | None) -> np.ndarray:
    """The terminal weight of (13) that :class:`~hybridmpc.HorizonProblem` uses for its ``P``.

    Parameters
    ----------
    system : PWASystem
    P : None, "lqr" or an (nx, nx) PSD matrix (a scalar means ``P`` times the identity)
        None: the system's default (:meth:`PWASystem.terminal_weight`; (14) for the backlash,
        which needs a Schur stable plant); where the system has none, ``P = 0`` with a
        :class:`~hybridmpc.ModelWarning` unless the terminal equality pins the whole state
        (``T`` of rank ``nx``, so that ``x_N = 0`` and ``P`` plays no part).
        "lqr": :func:`lqr_weight`.
    Q, R : the stage weights (validated).
    terminal : the terminal equality matrix ``T`` (validated) or None.

    Raises
    ------
    ModelError
        For a backlash on a plant that is not Schur stable with ``P=None`` (no (14)): the
        message says to give ``P`` or ``P="lqr"``; for an unknown string; from :func:`lqr_weight`.
    """
    nx = system.nx
    if isinstance(P, str):
        if P != "lqr":
            raise ModelError(f"P: expected None, 'lqr' or a matrix, got {P!r}")
        return lqr_weight(system, Q, R)
    if P is not None:
        return as_psd(P, "P", nx)
    plant: LinearPlant | None = getattr(system, "plant", None)
    if plant is not None and not plant.stable:
        raise ModelError(
            f"P: the default terminal weight (14), Pbar = A'Pbar A + Q_xi, exists only for a Schur stable plant, "
            f"and this plant's A has spectral radius {plant.spectral_radius:.6g}; give P='lqr' (the Riccati "
            f"weight of the plant) or P as a matrix")
    default = system.terminal_weight(Q)
    if default is not None:
        return default
    if terminal is None or np.linalg.matrix_rank(terminal) < nx:
        warnings.warn(
            f"P: {type(system).__name__} has no default terminal weight, so P = 0: the cost ignores the state "
            f"after the horizon and the controller may be short-sighted. Give P='lqr' (the Riccati weight of the "
            f"mode that holds the origin), P as a matrix, or P=0 to silence this", ModelWarning, stacklevel=3)
    return np.zeros((nx, nx))
