"""Validation helpers for public entry points (shapes and finiteness)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control.errors import InvalidInputError


def vec(x: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """Return ``x`` as a finite float array of shape (n,), or raise InvalidInputError naming it."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric, got {x!r}") from exc
    if a.shape != (n,):
        raise InvalidInputError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name} must be finite, got {a.tolist()}")
    return a


def mat3(x: ArrayLike, name: str) -> NDArray[np.float64]:
    """Return ``x`` as a finite (3, 3) float array."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric, got {x!r}") from exc
    if a.shape != (3, 3):
        raise InvalidInputError(f"{name} must have shape (3, 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name} must be finite")
    return a


def rotation(x: ArrayLike, name: str, tol: float = 1e-6) -> NDArray[np.float64]:
    """Return ``x`` as a rotation matrix, checking orthonormality and det = +1 to ``tol``."""
    a = mat3(x, name)
    if not np.allclose(a.T @ a, np.eye(3), atol=tol) or abs(np.linalg.det(a) - 1.0) > tol:
        raise InvalidInputError(f"{name} must be a rotation matrix (orthonormal, det = +1)")
    return a


def finite(x: Any, name: str) -> float:
    """Return ``x`` as a finite float."""
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a number, got {x!r}") from exc
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} must be finite, got {v}")
    return v


def positive(x: Any, name: str) -> float:
    v = finite(x, name)
    if v <= 0.0:
        raise InvalidInputError(f"{name} must be > 0, got {v}")
    return v
