"""Configuration-dependent axial stiffness of the origami arm (paper Sec. IV-B).

The paper pushes the centred end effector along z_D in 1 mm steps at heights 80-195 mm, fits a linear
spring ``F_z = k_s delta_z`` at each height, then a quadratic ``k_s(z) = c0 + c1 z + c2 z^2`` over the
height. :func:`fit_stiffness` repeats that identification on raw samples; :class:`StiffnessModel`
evaluates and inverts the quadratic over the characterised range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control._check import finite
from pliant.control.errors import InvalidInputError, OutOfRangeError


@dataclass(frozen=True)
class StiffnessModel:
    """``k_s(z) = c0 + c1 z + c2 z^2`` (N/m, z in m) characterised over ``[z_min, z_max]``.

    The model must be positive and strictly monotonic over its range so that :meth:`height_for` is a
    function (the paper's is increasing: stiffer when extended).
    """

    c0: float
    c1: float
    c2: float
    z_min: float
    z_max: float

    def __post_init__(self) -> None:
        for name in ("c0", "c1", "c2", "z_min", "z_max"):
            object.__setattr__(self, name, finite(getattr(self, name), f"stiffness.{name}"))
        if not 0.0 < self.z_min < self.z_max:
            raise InvalidInputError("stiffness range needs 0 < z_min < z_max")
        d_lo = self.c1 + 2.0 * self.c2 * self.z_min
        d_hi = self.c1 + 2.0 * self.c2 * self.z_max
        if d_lo * d_hi <= 0.0:
            raise InvalidInputError(
                "stiffness model is not monotonic over [z_min, z_max]: its inverse is not unique"
            )
        if min(self._eval(self.z_min), self._eval(self.z_max)) <= 0.0:
            raise InvalidInputError("stiffness model must be positive over its range")

    def _eval(self, z: float) -> float:
        return self.c0 + (self.c1 + self.c2 * z) * z

    @property
    def k_range(self) -> tuple[float, float]:
        """(k_min, k_max) over the characterised heights, N/m."""
        a, b = self._eval(self.z_min), self._eval(self.z_max)
        return (a, b) if a <= b else (b, a)

    @property
    def increasing(self) -> bool:
        return self._eval(self.z_max) > self._eval(self.z_min)

    def stiffness(self, z_m: float) -> float:
        """Axial stiffness (N/m) at end-effector height ``z_m`` along z_D.

        Raises OutOfRangeError outside ``[z_min, z_max]``: the model is not characterised there.
        """
        z = finite(z_m, "z_m")
        if z < self.z_min - 1e-12 or z > self.z_max + 1e-12:
            raise OutOfRangeError(
                f"height {z * 1e3:.1f} mm is outside the characterised range "
                f"{self.z_min * 1e3:.1f}-{self.z_max * 1e3:.1f} mm"
            )
        return self._eval(z)

    def stiffness_clamped(self, z_m: float) -> float:
        """Stiffness at ``z_m`` clamped into the characterised range (for display and the simulator)."""
        return self._eval(min(max(z_m, self.z_min), self.z_max))

    def height_for(self, k_N_per_m: float) -> float:
        """Height (m) at which the arm has stiffness ``k_N_per_m``: the inverse of :meth:`stiffness`.

        Raises OutOfRangeError outside the characterised stiffness range.
        """
        k = finite(k_N_per_m, "k_N_per_m")
        lo, hi = self.k_range
        # 0.1 % of slack absorbs the rounding of published coefficients (the paper's 290 N/m is
        # 289.98 N/m with ERRATA's c0..c2); such a value maps to the end of the range.
        tol = 1e-3 * hi
        if k < lo - tol or k > hi + tol:
            raise OutOfRangeError(
                f"stiffness {k:.1f} N/m is outside the characterised range {lo:.1f}-{hi:.1f} N/m"
            )
        k = min(max(k, lo), hi)
        a, b, c = self.c2, self.c1, self.c0 - k
        if abs(a) < 1e-15:
            z = -c / b
        else:
            disc = math.sqrt(max(b * b - 4.0 * a * c, 0.0))
            # Numerically stable pair of roots; keep the one inside the range.
            q = -0.5 * (b + math.copysign(disc, b))
            roots = [q / a, c / q if q != 0.0 else math.inf]
            z = min(roots, key=lambda r: max(self.z_min - r, r - self.z_max, 0.0))
        return min(max(z, self.z_min), self.z_max)


@dataclass(frozen=True)
class StiffnessFit:
    """Result of :func:`fit_stiffness`.

    ``heights_m`` (H,) the distinct heights, ``stiffness_N_per_m`` (H,) the spring fit at each,
    ``spring_rmse_N`` (H,) the RMS force residual of each spring fit, ``coefficients`` (c0, c1, c2),
    ``poly_residuals_N_per_m`` (H,) the quadratic's residuals, ``fit_rmse_N`` the RMS force residual
    of the final model over every sample.
    """

    model: StiffnessModel
    heights_m: NDArray[np.float64]
    stiffness_N_per_m: NDArray[np.float64]
    spring_rmse_N: NDArray[np.float64]
    coefficients: tuple[float, float, float]
    poly_residuals_N_per_m: NDArray[np.float64]
    fit_rmse_N: float


def fit_stiffness(
    heights_m: ArrayLike,
    displacements_m: ArrayLike,
    forces_N: ArrayLike,
    height_resolution_m: float = 1e-4,
) -> StiffnessFit:
    """Identify the stiffness model from raw load-cell samples, as the paper does.

    Args:
        heights_m: shape (N,), the commanded end-effector height of each sample, m.
        displacements_m: shape (N,), the push displacement delta_z of each sample (>= 0), m.
        forces_N: shape (N,), the measured axial force of each sample, N.
        height_resolution_m: samples whose heights agree to this belong to one spring fit.

    A linear spring through the origin ``F = k delta`` is least-squares fitted at each distinct height
    (``k = sum(F delta) / sum(delta^2)``), then ``k(z)`` is fitted with a quadratic. Needs at least
    three distinct heights, each with a non-zero displacement.
    """
    h = np.asarray(heights_m, dtype=np.float64).ravel()
    d = np.asarray(displacements_m, dtype=np.float64).ravel()
    f = np.asarray(forces_N, dtype=np.float64).ravel()
    if not (h.shape == d.shape == f.shape) or h.size == 0:
        raise InvalidInputError("heights_m, displacements_m and forces_N must have one equal length")
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(d)) and np.all(np.isfinite(f))):
        raise InvalidInputError("stiffness samples must be finite")
    keys = np.round(h / height_resolution_m).astype(np.int64)
    uniq = np.unique(keys)
    if uniq.size < 3:
        raise InvalidInputError("need samples at three or more distinct heights for a quadratic")
    hs, ks, rm = [], [], []
    for key in uniq:
        m = keys == key
        dd, ff = d[m], f[m]
        den = float(np.dot(dd, dd))
        if den <= 0.0:
            raise InvalidInputError(f"no non-zero displacement at height {h[m][0] * 1e3:.1f} mm")
        k = float(np.dot(dd, ff)) / den
        hs.append(float(np.mean(h[m])))
        ks.append(k)
        rm.append(float(np.sqrt(np.mean((ff - k * dd) ** 2))))
    H = np.array(hs)
    K = np.array(ks)
    c2, c1, c0 = np.polyfit(H, K, 2)
    model = StiffnessModel(float(c0), float(c1), float(c2), float(H.min()), float(H.max()))
    poly_res = K - (c0 + c1 * H + c2 * H * H)
    k_each = c0 + c1 * h + c2 * h * h
    fit_rmse = float(np.sqrt(np.mean((f - k_each * d) ** 2)))
    return StiffnessFit(model, H, K, np.array(rm), (float(c0), float(c1), float(c2)), poly_res, fit_rmse)
