"""Base layer: argument validation shared by the constructors (validate once, at the boundary)."""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import ModelError


def _has_text(value) -> bool:
    """Whether ``value`` holds a string anywhere: numbers given as text ('1', b'1') are rejected
    everywhere, never parsed (a scalar of text already fails :func:`as_scalar`)."""
    if isinstance(value, (str, bytes)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "SU" or (value.dtype.kind == "O" and any(_has_text(v) for v in value.flat))
    if isinstance(value, (list, tuple)):
        return any(_has_text(v) for v in value)
    return False


def as_matrix(value, name: str, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array, or raise :class:`ModelError` naming ``name``."""
    if _has_text(value):
        raise ModelError(f"{name}: expected a numeric matrix, got text {value!r} (give numbers, not strings)")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{name}: expected a numeric matrix, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ModelError(f"{name}: expected a 2-D matrix, got an array of shape {arr.shape}")
    if shape is not None:
        expected = tuple(s if s is not None else arr.shape[i] for i, s in enumerate(shape))
        if arr.shape != expected:
            raise ModelError(f"{name}: expected shape {expected}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name}: every entry must be finite, got {arr.tolist()}")
    return arr


def as_vector(value, name: str, length: int | None = None, *, allow_inf: bool = False) -> np.ndarray:
    """Return ``value`` as a 1-D float array (finite unless ``allow_inf``)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1 \
            and (length is None or value.size == length) and math.isfinite(value.sum()):
        return value.copy()  # fast path (a finite sum means finite entries): the solve loop's case
    if _has_text(value):
        raise ModelError(f"{name}: expected a numeric vector, got text {value!r} (give numbers, not strings)")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{name}: expected a numeric vector, got {value!r}") from exc
    arr = np.atleast_1d(arr)
    if arr.ndim != 1:
        expected = f"shape ({length},)" if length is not None else "a 1-D vector"
        raise ModelError(f"{name}: expected {expected}, got an array of shape {arr.shape}")
    if length is not None and arr.shape != (length,):
        raise ModelError(f"{name}: expected shape ({length},), got {arr.shape}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if np.any(bad):
        raise ModelError(f"{name}: every entry must be finite, got {arr.tolist()}")
    return arr


def as_scalar(value, name: str, *, positive: bool = False, negative: bool = False,
              nonnegative: bool = False) -> float:
    """Return ``value`` as a finite float with an optional sign condition."""
    if type(value) is float and math.isfinite(value) and not (positive or negative or nonnegative):
        return value  # fast path: the solve loop's case
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise ModelError(f"{name}: expected a real number, got {value!r}")
    arr = np.asarray(value, dtype=float)
    if arr.size != 1 or arr.ndim > 1:  # a (1,) vector is a scalar input's vector; (1, 1) is a matrix
        raise ModelError(f"{name}: expected a scalar, got an array of shape {arr.shape}")
    x = float(arr.reshape(()))
    if not np.isfinite(x):
        raise ModelError(f"{name}: expected a finite number, got {x}")
    if positive and not x > 0:
        raise ModelError(f"{name}: expected a number > 0, got {x}")
    if negative and not x < 0:
        raise ModelError(f"{name}: expected a number < 0, got {x}")
    if nonnegative and not x >= 0:
        raise ModelError(f"{name}: expected a number >= 0, got {x}")
    return x


def as_psd(value, name: str, size: int) -> np.ndarray:
    """Return a symmetric positive semidefinite ``size`` x ``size`` matrix (a scalar means s*I)."""
    arr = np.array(value, dtype=float) if np.ndim(value) > 0 else None
    if arr is None:
        s = as_scalar(value, name, nonnegative=True)
        return s * np.eye(size)
    mat = as_matrix(value, name, (size, size))
    if not np.allclose(mat, mat.T, rtol=1e-10, atol=1e-12):
        raise ModelError(f"{name}: expected a symmetric matrix, got {mat.tolist()}")
    mat = 0.5 * (mat + mat.T)
    lam = np.linalg.eigvalsh(mat).min()
    if lam < -1e-10 * max(1.0, np.abs(mat).max()):
        raise ModelError(f"{name}: expected a positive semidefinite matrix, smallest eigenvalue {lam:.3g}")
    return mat


def as_bounds(value, name: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` bounds on an ``n``-vector as two (n,) arrays; None or infinite entries mean none.

    ``value`` is None or a pair ``(lo, hi)`` of scalars (the same for every entry) or (n,) vectors.
    """
    if value is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ModelError(f"{name}: expected (lo, hi) with scalars or vectors of length {n}, got {value!r}") from None
    out = []
    for side, v in (("lo", lo), ("hi", hi)):
        label = f"{name} ({side})"
        if v is None:
            out.append(np.full(n, -np.inf if side == "lo" else np.inf))
        elif np.ndim(v) == 0:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (numbers.Real, np.ndarray)) or math.isnan(v):
                raise ModelError(f"{label}: expected a number, a vector of {n} or None, got {v!r}")
            out.append(np.full(n, float(v)))
        else:
            out.append(as_vector(v, label, n, allow_inf=True))
    lo, hi = out
    if np.any(lo > hi) or np.any(lo == np.inf) or np.any(hi == -np.inf):
        raise ModelError(f"{name}: expected lo <= hi with non-empty intervals, got ({lo.tolist()}, {hi.tolist()})")
    return lo, hi


def as_limits(value, name: str, n: int) -> np.ndarray:
    """Per-entry positive limits as an (n,) array: None means none (inf), a scalar is the same for all."""
    if value is None:
        return np.full(n, np.inf)
    if np.ndim(value) == 0:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
            raise ModelError(f"{name}: expected a positive number, a vector of {n} or None, got {value!r}")
        v = float(value)
        if math.isnan(v) or not v > 0:
            raise ModelError(f"{name}: expected a number > 0 (or None for no limit), got {v}")
        return np.full(n, v)
    arr = as_vector(value, name, n, allow_inf=True)
    if not np.all(arr > 0):
        raise ModelError(f"{name}: expected entries > 0 (inf for no limit), got {arr.tolist()}")
    return arr
