"""Origami delta arm kinematics with the configuration-dependent distal length (paper Sec. III-B).

Conventions (ERRATA.md 4): frame D sits on the base plate, z_D points towards the end effector. Leg i
has its hip at ``Rz(phi_i) @ [0, r_D, 0]`` (phi_i about z_D, measured from the y_D axis), its hip axis
along ``Rz(phi_i) @ [1, 0, 0]``, and its knee at ``hip + Rz(phi_i) @ [0, l_p cos(theta_i),
l_p sin(theta_i)]``: theta is measured from the base plane towards +z_D. The ankle sits at
``p_DE + Rz(phi_i) @ [0, r_E, 0]`` (the plate only translates).

The origami universal joints are two perpendicular revolute folds whose axes do not meet, so the
knee-to-ankle distance is not constant (paper eq. distal_len). With ``p_par`` the component of p_DE
along the hip axis of leg i (its x in the leg frame)::

    l_d^2 = p_par^2 + (sqrt(l_m^2 - p_par^2) + 2 l_e)^2 = l_m^2 + 4 l_e^2 + 4 l_e sqrt(l_m^2 - p_par^2)

The closure of leg i is ``E cos(theta) + F sin(theta) + G = 0`` with, in the leg frame (x, y, z),
``E = 2 l_p (r_DE - y)``, ``F = -2 l_p z``, ``G = x^2 + (y - r_DE)^2 + z^2 + l_p^2 - l_d^2`` and
``r_DE = r_D - r_E``. The knee-outward branch is ``theta = 2 atan2(-F - sqrt(E^2+F^2-G^2), G - E)``
(ERRATA 4: the printed "+" root is the knee-inward branch). It is computed in the conjugate form
``theta = 2 atan2(G + E, sqrt(D) - F)`` with ``D = E^2 + F^2 - G^2`` (the same tangent of theta/2:
``(-F - sqrt D)(sqrt D - F) = F^2 - D = (G - E)(G + E)``). Near the arm's axis both ``-F - sqrt D``
and ``G - E`` cancel to ~1e-6 of their terms, which cost the printed form up to 1.2e-11 rad; the
conjugate's terms add (``-F = 2 l_p z > 0`` in the workspace), leaving at most ~1e-14 rad.

Inverse kinematics is closed-form; forward kinematics solves the exact closure (the paper does not) by
Newton's method with the analytic Jacobian, started from the classical delta solution.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control._check import finite
from pliant.control.errors import InvalidInputError

# Reason codes of an IK result (the batch form reports codes; the scalar form a sentence).
IK_OK = 0
IK_NONFINITE = 1
IK_LATERAL = 2
IK_REACH = 3
IK_LIMITS = 4
IK_REASONS = (
    "",
    "target is not finite",
    "target's offset along a hip axis is at least the parallelogram length l_m",
    "target is beyond a leg's reach (E^2 + F^2 - G^2 < 0)",
    "a joint angle is outside the joint limits",
)
_REASON_ARRAY = np.array(IK_REASONS, dtype=object)


@dataclass(frozen=True)
class DeltaGeometry:
    """Dimensions of the origami delta arm, metres and radians.

    ``r_D`` hip radius on the base, ``r_E`` ankle radius on the plate, ``l_p`` proximal link, ``l_m``
    parallelogram bar, ``l_e`` fold segment at each end of the bar (the classical distal length is
    ``l_m + 2 l_e``). ``leg_angles`` are phi_i about z_D from y_D; ``theta_min``/``theta_max`` the
    joint limits of the actuated hips.
    """

    r_D: float
    r_E: float
    l_p: float
    l_m: float
    l_e: float
    leg_angles: tuple[float, float, float] = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
    theta_min: float = 0.0
    theta_max: float = math.pi / 2.0
    # Derived constants (not init arguments).
    _cs: tuple[tuple[float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("r_D", "r_E", "l_p", "l_m", "l_e"):
            v = finite(getattr(self, name), name)
            if v <= 0.0:
                raise InvalidInputError(f"DeltaGeometry.{name} must be > 0, got {v}")
        if len(self.leg_angles) != 3:
            raise InvalidInputError("DeltaGeometry.leg_angles needs three angles")
        angles = tuple(finite(a, "leg_angles") for a in self.leg_angles)
        object.__setattr__(self, "leg_angles", angles)
        lo, hi = finite(self.theta_min, "theta_min"), finite(self.theta_max, "theta_max")
        if not -math.pi < lo < hi <= math.pi:
            raise InvalidInputError("DeltaGeometry joint limits need -pi < theta_min < theta_max <= pi")
        object.__setattr__(self, "_cs", tuple((math.cos(a), math.sin(a)) for a in angles))

    @property
    def r_DE(self) -> float:
        return self.r_D - self.r_E

    @property
    def l_d_classical(self) -> float:
        """Distal length of the ideal (universal-joint) delta, ``l_m + 2 l_e``."""
        return self.l_m + 2.0 * self.l_e


class IkResult(NamedTuple):
    """Inverse kinematics result.

    Scalar form: ``ok`` bool, ``theta`` shape (3,) rad, ``reason`` str ("" when ok), ``code`` int.
    Batch form: ``ok`` (N,), ``theta`` (N, 3), ``reason`` (N,) object array of str, ``code`` (N,).
    Where ``ok`` is False, ``theta`` is zeros and carries no meaning: check ``ok``. Never NaN.
    """

    ok: bool | NDArray[np.bool_]
    theta: NDArray[np.float64]
    reason: str | NDArray[np.object_]
    code: int | NDArray[np.int8] = 0


class FkResult(NamedTuple):
    """Forward kinematics result: ``p_DE`` shape (3,) m (zeros when not ok), ``reason`` str."""

    ok: bool
    p_DE: NDArray[np.float64]
    reason: str = ""
    iterations: int = 0
    residual_m: float = 0.0


# ---------------------------------------------------------------------------------------------------
# Scalar inverse kinematics (plain floats: one call must stay a few microseconds).


def _ik_leg(g: DeltaGeometry, c: float, s: float, x: float, y: float, z: float) -> tuple[int, float]:
    """Joint angle of one leg for the end effector at (x, y, z) in D. Returns (code, theta)."""
    xl = c * x + s * y  # leg frame: Rz(phi)^T p
    yl = c * y - s * x
    lm2 = g.l_m * g.l_m
    rem = lm2 - xl * xl
    if rem <= 0.0:
        return IK_LATERAL, 0.0
    ld2 = lm2 + 4.0 * g.l_e * g.l_e + 4.0 * g.l_e * math.sqrt(rem)
    dy = yl - g.r_DE
    E = -2.0 * g.l_p * dy
    F = -2.0 * g.l_p * z
    G = xl * xl + dy * dy + z * z + g.l_p * g.l_p - ld2
    D = E * E + F * F - G * G
    if not D >= 0.0:  # also catches NaN from overflowing squares of huge inputs
        return IK_REACH, 0.0
    th = 2.0 * math.atan2(G + E, math.sqrt(D) - F)
    if th > math.pi:
        th -= 2.0 * math.pi
    elif th <= -math.pi:
        th += 2.0 * math.pi
    if th < g.theta_min - 1e-12 or th > g.theta_max + 1e-12:
        return IK_LIMITS, th
    return IK_OK, th


def ik_tuple(g: DeltaGeometry, x: float, y: float, z: float) -> tuple[int, int, tuple[float, ...]]:
    """Plain-float IK for the hot path: (code, failing leg index or -1, (theta1, theta2, theta3)).

    Same arithmetic as :func:`_ik_leg`, with the three legs inlined (this runs at 1 kHz).
    """
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return IK_NONFINITE, -1, (0.0, 0.0, 0.0)
    lp = g.l_p
    lm2 = g.l_m * g.l_m
    le4 = 4.0 * g.l_e
    rde = g.r_DE
    F = -2.0 * lp * z
    FF = F * F
    # G without the leg-dependent terms: x^2 + y^2 + z^2 + r_DE^2 + l_p^2 - l_m^2 - 4 l_e^2
    base = x * x + y * y + z * z + rde * rde + lp * lp - lm2 - le4 * g.l_e
    lo, hi = g.theta_min - 1e-12, g.theta_max + 1e-12
    out = [0.0, 0.0, 0.0]
    pi = math.pi
    for i, (c, s) in enumerate(g._cs):
        xl = c * x + s * y
        yl = c * y - s * x
        rem = lm2 - xl * xl
        if not rem > 0.0:
            return IK_LATERAL, i, (0.0, 0.0, 0.0)
        E = 2.0 * lp * (rde - yl)
        G = base - 2.0 * rde * yl - le4 * math.sqrt(rem)
        D = E * E + FF - G * G
        if not D >= 0.0:  # also catches NaN from overflowing squares of huge inputs
            return IK_REACH, i, (0.0, 0.0, 0.0)
        th = 2.0 * math.atan2(G + E, math.sqrt(D) - F)
        if th > pi:
            th -= 2.0 * pi
        elif th <= -pi:
            th += 2.0 * pi
        if th < lo or th > hi:
            return IK_LIMITS, i, (0.0, 0.0, 0.0)
        out[i] = th
    return IK_OK, -1, (out[0], out[1], out[2])


def inverse_kinematics(p_DE: ArrayLike, geometry: DeltaGeometry) -> IkResult:
    """Hip angles for an end-effector position.

    Args:
        p_DE: end effector in D, m. Shape (3,) or a batch (N, 3).
        geometry: the arm's dimensions.

    Returns:
        IkResult; an unreachable or non-finite target is ``ok=False`` with a reason, never an exception.
        Raises InvalidInputError only for a wrong shape.
    """
    p = np.asarray(p_DE, dtype=np.float64)
    if p.ndim == 2 and p.shape[1] == 3:
        return _ik_batch(p, geometry)
    if p.shape != (3,):
        raise InvalidInputError(f"p_DE must have shape (3,) or (N, 3), got {p.shape}")
    x, y, z = p.tolist()
    code, leg, th = ik_tuple(geometry, x, y, z)
    if code == IK_OK:
        return IkResult(True, np.array(th), "", IK_OK)
    if code == IK_NONFINITE:
        return IkResult(False, np.zeros(3), IK_REASONS[code], code)
    if code == IK_LIMITS:
        _, t = _ik_leg(geometry, *geometry._cs[leg], x, y, z)
        reason = (
            f"leg {leg + 1}: theta = {math.degrees(t):.2f} deg is outside the joint limits "
            f"[{math.degrees(geometry.theta_min):.1f}, {math.degrees(geometry.theta_max):.1f}] deg"
        )
    else:
        reason = f"leg {leg + 1}: {IK_REASONS[code]}"
    return IkResult(False, np.zeros(3), reason, code)


def _ik_batch(p: NDArray[np.float64], g: DeltaGeometry) -> IkResult:
    """Vectorised IK over (N, 3) points; same arithmetic as the scalar form."""
    n = p.shape[0]
    x = np.ascontiguousarray(p[:, 0])
    y = np.ascontiguousarray(p[:, 1])
    z = np.ascontiguousarray(p[:, 2])
    code = np.zeros(n, dtype=np.int8)
    # Huge finite inputs overflow to inf in the squares; they end as "unreachable", not as warnings.
    with np.errstate(over="ignore", invalid="ignore"):
        return _ik_batch_body(x, y, z, code, n, g)


def _ik_batch_body(x, y, z, code, n, g):
    finite_mask = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    all_finite = bool(finite_mask.all())
    if not all_finite:
        x = np.where(finite_mask, x, 0.0)
        y = np.where(finite_mask, y, 0.0)
        z = np.where(finite_mask, z, 0.0)
    theta = np.empty((3, n))
    lp, lm2, le = g.l_p, g.l_m * g.l_m, g.l_e
    # Constant part of G: r_DE^2 + l_p^2 - l_m^2 - 4 l_e^2; x_l^2 + y_l^2 = x^2 + y^2 for every leg.
    k0 = g.r_DE * g.r_DE + lp * lp - lm2 - 4.0 * le * le
    base = x * x
    base += y * y
    base += z * z
    base += k0
    F = z * (-2.0 * lp)
    F2 = F * F
    nF = -F
    xl = np.empty(n)
    yl = np.empty(n)
    t = np.empty(n)
    G = np.empty(n)
    flags = []
    for i, (c, s) in enumerate(g._cs):
        np.multiply(x, c, out=xl)
        xl += s * y
        np.multiply(y, c, out=yl)
        yl -= s * x
        # rem = l_m^2 - xl^2 (lateral reach); its sqrt enters l_d^2.
        np.multiply(xl, xl, out=t)
        np.subtract(lm2, t, out=t)
        bad_lat = ~(t > 0.0)
        np.maximum(t, 0.0, out=t)
        np.sqrt(t, out=t)
        # G = base - 2 r_DE yl - 4 l_e sqrt(rem);  E = 2 l_p (r_DE - yl) (kept in yl)
        np.multiply(yl, -2.0 * g.r_DE, out=G)
        G += base
        t *= 4.0 * le
        G -= t
        E = yl
        E *= -2.0 * lp
        E += 2.0 * lp * g.r_DE
        # D = E^2 + F^2 - G^2
        np.multiply(E, E, out=t)
        t += F2
        t -= G * G
        bad_reach = ~(t >= 0.0)  # NaN (overflow) counts as unreachable
        np.maximum(t, 0.0, out=t)
        np.sqrt(t, out=t)
        t += nF  # denominator sqrt(D) - F (the conjugate form: see the module's docstring)
        G += E  # numerator G + E
        # theta = 2 atan2(num, den) wrapped to (-pi, pi]: flip both signs where den < 0 so that
        # atan2 sees a non-negative x and returns (-pi/2, pi/2]; this is the same angle mod 2 pi.
        sgn = np.copysign(1.0, t, out=xl)
        G *= sgn
        np.abs(t, out=t)
        th = np.arctan2(G, t, out=theta[i])
        th *= 2.0
        bad_lim = (th < g.theta_min - 1e-12) | (th > g.theta_max + 1e-12)
        flags.append((bad_lat, bad_reach, bad_lim))
    any_bad = not all_finite
    for bl, br, bm in flags:
        any_bad = any_bad or bool(bl.any() or br.any() or bm.any())
    out = theta.T
    if not any_bad:
        return IkResult(np.ones(n, dtype=bool), out, _REASON_ARRAY[code], code)
    # First failing leg decides the code, as in the scalar form.
    per_leg = [
        np.where(bl, IK_LATERAL, np.where(br, IK_REACH, np.where(bm, IK_LIMITS, IK_OK))).astype(np.int8)
        for bl, br, bm in flags
    ]
    c = np.where(per_leg[0] != 0, per_leg[0], np.where(per_leg[1] != 0, per_leg[1], per_leg[2]))
    code = np.where(finite_mask, c, IK_NONFINITE).astype(np.int8)
    ok = code == IK_OK
    out = np.ascontiguousarray(out)
    out[~ok] = 0.0
    return IkResult(ok, out, _REASON_ARRAY[code], code)


# ---------------------------------------------------------------------------------------------------
# Forward kinematics


def _leg_residual_and_grad(
    g: DeltaGeometry, c: float, s: float, th: float, x: float, y: float, z: float
) -> tuple[float, float, float, float, float] | None:
    """Closure residual f (m^2) of one leg, its gradient wrt p (in D) and wrt theta. None if invalid."""
    xl = c * x + s * y
    yl = c * y - s * x
    rem = g.l_m * g.l_m - xl * xl
    if rem <= 0.0:
        return None
    sq = math.sqrt(rem)
    ld2 = g.l_m * g.l_m + 4.0 * g.l_e * g.l_e + 4.0 * g.l_e * sq
    ct, st = math.cos(th), math.sin(th)
    dy = yl - g.r_DE - g.l_p * ct
    dz = z - g.l_p * st
    f = xl * xl + dy * dy + dz * dz - ld2
    # d f / d(xl, yl, z) in the leg frame; d(l_d^2)/d xl = -4 l_e xl / sq.
    gx = 2.0 * xl + 4.0 * g.l_e * xl / sq
    gy = 2.0 * dy
    gz = 2.0 * dz
    # Rotate the gradient back to D: grad_p = Rz(phi) @ (gx, gy, gz).
    dth = 2.0 * dy * (g.l_p * st) - 2.0 * dz * (g.l_p * ct)
    return f, c * gx - s * gy, s * gx + c * gy, gz, dth


def _solve3(a: tuple[float, ...], b: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """Solve the row-major 3x3 system a @ x = b by Cramer's rule; None if singular."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    c0 = a4 * a8 - a5 * a7
    c1 = a5 * a6 - a3 * a8
    c2 = a3 * a7 - a4 * a6
    det = a0 * c0 + a1 * c1 + a2 * c2
    scale = abs(a0) + abs(a1) + abs(a2) + abs(a3) + abs(a4) + abs(a5) + abs(a6) + abs(a7) + abs(a8)
    if abs(det) <= 1e-14 * scale**3:
        return None
    b0, b1, b2 = b
    x0 = (b0 * c0 + b1 * (a2 * a7 - a1 * a8) + b2 * (a1 * a5 - a2 * a4)) / det
    x1 = (b0 * c1 + b1 * (a0 * a8 - a2 * a6) + b2 * (a2 * a3 - a0 * a5)) / det
    x2 = (b0 * c2 + b1 * (a1 * a6 - a0 * a7) + b2 * (a0 * a4 - a1 * a3)) / det
    return x0, x1, x2


def _classical_start(g: DeltaGeometry, th: tuple[float, ...]) -> tuple[float, float, float] | None:
    """End effector of the ideal delta (constant distal length): three equal spheres, z > 0 root."""
    L = g.l_d_classical
    cs = []
    for (c, s), t in zip(g._cs, th, strict=True):
        rad = g.r_DE + g.l_p * math.cos(t)
        cs.append((-s * rad, c * rad, g.l_p * math.sin(t)))
    (x1, y1, z1), (x2, y2, z2), (x3, y3, z3) = cs
    # |p - c_i|^2 = L^2 for all i; differences give two planes through the solution line p0 + t n.
    a = (x2 - x1, y2 - y1, z2 - z1)
    b = (x3 - x1, y3 - y1, z3 - z1)
    n = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    nn = n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
    if nn < 1e-20:
        return None
    k1 = 0.5 * ((x2 * x2 + y2 * y2 + z2 * z2) - (x1 * x1 + y1 * y1 + z1 * z1))
    k2 = 0.5 * ((x3 * x3 + y3 * y3 + z3 * z3) - (x1 * x1 + y1 * y1 + z1 * z1))
    # Point on the line: least-norm solution of [a; b] p = [k1; k2] (p0 = alpha a + beta b).
    aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
    bb = b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
    ab = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    det = aa * bb - ab * ab
    alpha = (k1 * bb - k2 * ab) / det
    beta = (k2 * aa - k1 * ab) / det
    p0 = tuple(alpha * a[i] + beta * b[i] for i in range(3))
    # |p0 + t n - c1|^2 = L^2
    d = (p0[0] - x1, p0[1] - y1, p0[2] - z1)
    qb = 2.0 * (d[0] * n[0] + d[1] * n[1] + d[2] * n[2])
    qc = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - L * L
    disc = qb * qb - 4.0 * nn * qc
    if disc < 0.0:
        return None
    r = math.sqrt(disc)
    t1, t2 = (-qb + r) / (2.0 * nn), (-qb - r) / (2.0 * nn)
    s1 = (p0[0] + t1 * n[0], p0[1] + t1 * n[1], p0[2] + t1 * n[2])
    s2 = (p0[0] + t2 * n[0], p0[1] + t2 * n[1], p0[2] + t2 * n[2])
    return s1 if s1[2] >= s2[2] else s2


def fk_tuple(
    g: DeltaGeometry,
    th: tuple[float, ...],
    tol_m: float = 1e-12,
    max_iter: int = 30,
    start: tuple[float, float, float] | None = None,
    accept: bool = False,
) -> tuple[bool, tuple[float, float, float], str, int, float]:
    """Plain-float FK: (ok, p, reason, iterations, last Newton step in m).

    ``start`` is an optional warm start (e.g. the previous solution in a loop); by default the
    classical-delta solution is used. ``accept`` returns the iterate after ``max_iter`` iterations
    even if not converged (tracking use: one iteration per step from the last solution).
    """
    if not all(map(math.isfinite, th)):
        return False, (0.0, 0.0, 0.0), "joint angles are not finite", 0, math.inf
    p = start if start is not None else _classical_start(g, th)
    if p is None:
        # Degenerate start (legs in a plane): begin on the axis, mid-height.
        p = (0.0, 0.0, 0.5 * (g.l_p + g.l_d_classical))
    x, y, z = p
    lm2 = g.l_m * g.l_m
    le = g.l_e
    k_ld = lm2 + 4.0 * le * le
    # Per leg: (c, s, knee offset along the leg's y and z). The knee is fixed by theta.
    legs = [
        (c, s, g.r_DE + g.l_p * math.cos(t), g.l_p * math.sin(t)) for (c, s), t in zip(g._cs, th, strict=True)
    ]
    step = math.inf
    for it in range(1, max_iter + 1):
        rows: list[float] = []
        res: list[float] = []
        for c, s, ky, kz in legs:
            xl = c * x + s * y
            rem = lm2 - xl * xl
            if rem <= 0.0:
                return (
                    False,
                    (0.0, 0.0, 0.0),
                    "no assembly: a leg's lateral offset exceeds l_m",
                    it,
                    math.inf,
                )
            sq = math.sqrt(rem)
            dy = c * y - s * x - ky
            dz = z - kz
            res.append(-(xl * xl + dy * dy + dz * dz - k_ld - 4.0 * le * sq))
            gx = 2.0 * xl + 4.0 * le * xl / sq
            gy = 2.0 * dy
            rows.extend((c * gx - s * gy, s * gx + c * gy, 2.0 * dz))
        dp = _solve3(tuple(rows), (res[0], res[1], res[2]))
        if dp is None:
            return (
                False,
                (0.0, 0.0, 0.0),
                "singular configuration: closure Jacobian is singular",
                it,
                math.inf,
            )
        x, y, z = x + dp[0], y + dp[1], z + dp[2]
        step = math.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
        # Newton converges quadratically: after a step of s the error left is ~ s^2 / l (l ~ 0.1 m),
        # so a step below sqrt(tol * l) already leaves less than tol.
        if step < tol_m or step * step < tol_m * 0.01:
            return True, (x, y, z), "", it, step
    if step < 1e-9 or accept:  # ``accept``: the caller tracks a moving solution one step at a time
        return True, (x, y, z), "", max_iter, step
    return (
        False,
        (0.0, 0.0, 0.0),
        f"Newton did not converge (last step {step:.2e} m)",
        max_iter,
        step,
    )


def forward_kinematics(theta: ArrayLike, geometry: DeltaGeometry) -> FkResult:
    """End-effector position of the exact origami closure for hip angles ``theta`` (shape (3,), rad).

    Joint limits are not enforced here (a measured angle may sit a tick beyond one); use
    :func:`within_joint_limits`. A configuration that cannot be assembled is ``ok=False`` with a reason.
    """
    th = np.asarray(theta, dtype=np.float64)
    if th.shape != (3,):
        raise InvalidInputError(f"theta must have shape (3,), got {th.shape}")
    ok, p, reason, it, res = fk_tuple(geometry, tuple(th.tolist()))
    return FkResult(ok, np.array(p), reason, it, res)


def within_joint_limits(theta: ArrayLike, geometry: DeltaGeometry) -> bool:
    th = np.asarray(theta, dtype=np.float64)
    return bool(np.all(th >= geometry.theta_min - 1e-12) and np.all(th <= geometry.theta_max + 1e-12))


def jacobian(theta: ArrayLike, geometry: DeltaGeometry) -> NDArray[np.float64]:
    """dp_DE/dtheta at a configuration, shape (3, 3) (m/rad), from the implicit closure.

    Raises InvalidInputError if the configuration cannot be assembled or is singular.
    """
    th = np.asarray(theta, dtype=np.float64)
    if th.shape != (3,):
        raise InvalidInputError(f"theta must have shape (3,), got {th.shape}")
    tt = tuple(th.tolist())
    ok, p, reason, _, _ = fk_tuple(geometry, tt)
    if not ok:
        raise InvalidInputError(f"no Jacobian: {reason}")
    A = np.empty((3, 3))
    B = np.zeros((3, 3))
    for i, ((c, s), t) in enumerate(zip(geometry._cs, tt, strict=True)):
        r = _leg_residual_and_grad(geometry, c, s, t, *p)
        assert r is not None  # fk succeeded, so every leg is valid
        A[i] = r[1:4]
        B[i, i] = r[4]
    # A dp + B dtheta = 0
    if abs(np.linalg.det(A)) < 1e-18:
        raise InvalidInputError("no Jacobian: parallel singularity")
    J = np.asarray(-np.linalg.solve(A, B), dtype=np.float64)
    return J


# ---------------------------------------------------------------------------------------------------
# Workspace


def on_axis_height(theta: float, geometry: DeltaGeometry) -> float:
    """End-effector height along z_D when all three hips are at ``theta`` (on-axis configuration)."""
    g = geometry
    rad = g.r_DE + g.l_p * math.cos(theta)
    L = g.l_d_classical  # on the axis p_par = 0, so l_d = l_m + 2 l_e exactly
    return g.l_p * math.sin(theta) + math.sqrt(max(L * L - rad * rad, 0.0))


@functools.lru_cache(maxsize=32)
def on_axis_height_range(geometry: DeltaGeometry, samples: int = 2001) -> tuple[float, float]:
    """(z_min, z_max) in m reachable on the z_D axis within the joint limits."""
    ts = np.linspace(geometry.theta_min, geometry.theta_max, samples)
    zs = [on_axis_height(float(t), geometry) for t in ts]
    return float(min(zs)), float(max(zs))


def home_position(geometry: DeltaGeometry) -> NDArray[np.float64]:
    """On-axis point at the middle of the on-axis height range: the clamping centre."""
    lo, hi = on_axis_height_range(geometry)
    return np.array([0.0, 0.0, 0.5 * (lo + hi)])


def is_reachable(p_DE: ArrayLike, geometry: DeltaGeometry) -> bool:
    """True if the arm reaches ``p_DE`` (D, m; shape (3,)) within its joint limits."""
    p = np.asarray(p_DE, dtype=np.float64)
    if p.shape != (3,):
        raise InvalidInputError(f"p_DE must have shape (3,), got {p.shape}")
    return ik_tuple(geometry, *p.tolist())[0] == IK_OK


def clamp_tuple(
    g: DeltaGeometry,
    p: tuple[float, float, float],
    home: tuple[float, float, float],
    tol_m: float = 1e-6,
) -> tuple[tuple[float, float, float], bool]:
    """Plain-float clamp: the reachable point farthest from ``home`` on the segment home -> p,
    within ``tol_m`` of the boundary on the reachable side (1 um: 1/100 of a servo tick at l_p)."""
    if ik_tuple(g, *p)[0] == IK_OK:
        return p, False
    dx, dy, dz = p[0] - home[0], p[1] - home[1], p[2] - home[2]
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    ratio = length / tol_m
    iters = 60 if not ratio < 2.0**60 else max(1, math.ceil(math.log2(max(ratio, 1.0))))
    lo, hi = 0.0, 1.0  # fraction along home -> p; lo reachable, hi not
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        q = (
            home[0] + mid * (p[0] - home[0]),
            home[1] + mid * (p[1] - home[1]),
            home[2] + mid * (p[2] - home[2]),
        )
        if ik_tuple(g, *q)[0] == IK_OK:
            lo = mid
        else:
            hi = mid
    return (
        home[0] + lo * (p[0] - home[0]),
        home[1] + lo * (p[1] - home[1]),
        home[2] + lo * (p[2] - home[2]),
    ), True


def clamp_to_workspace(
    p_DE: ArrayLike, geometry: DeltaGeometry, home: ArrayLike | None = None
) -> tuple[NDArray[np.float64], bool]:
    """Clamp a target into the reachable workspace (joint limits included).

    A reachable target comes back unchanged with ``False``. Otherwise the result is the reachable point
    farthest along the segment from ``home`` (default :func:`home_position`) towards the target, found
    by bisection to within 1 um of the boundary, and ``True``. A non-finite target raises InvalidInputError:
    there is no direction to clamp along.
    """
    p = np.asarray(p_DE, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InvalidInputError("p_DE must be a finite array of shape (3,)")
    h = home_position(geometry) if home is None else np.asarray(home, dtype=np.float64)
    hx, hy, hz = h.tolist()
    if ik_tuple(geometry, hx, hy, hz)[0] != IK_OK:
        raise InvalidInputError("clamp centre is not reachable")
    q, clamped = clamp_tuple(geometry, tuple(p.tolist()), (hx, hy, hz))
    return np.array(q), clamped


class WorkspaceMargins(NamedTuple):
    """Distances of a configuration from the limits of the arm.

    ``boundary_m``: first-order distance to the reach boundary (E^2+F^2-G^2 = 0 or |p_par| = l_m),
    m; ``joint_limit_rad``: smallest distance of a hip angle to its limits; ``ik_singularity``:
    min over legs of sqrt(E^2+F^2-G^2)/sqrt(E^2+F^2) in [0, 1] (0 where a leg is stretched or folded
    flat); ``parallel_singularity``: |det| of the three unit distal-link directions in [0, 1].
    All are negative or zero when the target is unreachable.
    """

    boundary_m: float
    joint_limit_rad: float
    ik_singularity: float
    parallel_singularity: float


def margins_tuple(
    g: DeltaGeometry, x: float, y: float, z: float, theta: tuple[float, ...] | None = None
) -> WorkspaceMargins:
    """Workspace margins at the end-effector position (x, y, z) in D. ``theta``, when known (the
    measured angles whose FK gave the point), saves re-solving the IK."""
    boundary = g.l_m
    jl = math.inf
    sing = 1.0
    dirs = []
    lm2 = g.l_m * g.l_m
    le = g.l_e
    lp = g.l_p
    k0 = lm2 + 4.0 * le * le
    for i, (c, s) in enumerate(g._cs):
        xl = c * x + s * y
        yl = c * y - s * x
        rem = lm2 - xl * xl
        lat = g.l_m - abs(xl)
        if lat < boundary:
            boundary = lat
        if rem <= 0.0:
            return WorkspaceMargins(min(boundary, 0.0), -1.0, 0.0, 0.0)
        sq = math.sqrt(rem)
        dy = yl - g.r_DE
        E = -2.0 * lp * dy
        F = -2.0 * lp * z
        G = xl * xl + dy * dy + z * z + lp * lp - k0 - 4.0 * le * sq
        D = E * E + F * F - G * G
        if D < 0.0:
            return WorkspaceMargins(min(boundary, 0.0), -1.0, 0.0, 0.0)
        # First-order distance to D = 0: D / |grad D| (the gradient's norm is frame-independent).
        gx = -2.0 * G * (2.0 * xl + 4.0 * le * xl / sq)
        gy = -4.0 * lp * E - 4.0 * G * dy
        gz = -4.0 * lp * F - 4.0 * G * z
        gn = math.sqrt(gx * gx + gy * gy + gz * gz)
        if gn > 0.0 and D / gn < boundary:
            boundary = D / gn
        ef2 = E * E + F * F
        r = math.sqrt(D / ef2) if ef2 > 0.0 else 0.0
        if r < sing:
            sing = r
        if theta is not None:
            th = theta[i]
        else:
            th = 2.0 * math.atan2(G + E, math.sqrt(D) - F)
            if th > math.pi:
                th -= 2.0 * math.pi
            elif th <= -math.pi:
                th += 2.0 * math.pi
        a = th - g.theta_min
        b = g.theta_max - th
        m = a if a < b else b
        if m < jl:
            jl = m
        # Distal link direction knee -> ankle (leg frame), rotated into D.
        dx = xl
        dyy = yl + g.r_E - g.r_D - lp * math.cos(th)
        dz = z - lp * math.sin(th)
        n = math.sqrt(dx * dx + dyy * dyy + dz * dz)
        dirs.append(((c * dx - s * dyy) / n, (s * dx + c * dyy) / n, dz / n))
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = dirs
    det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
    return WorkspaceMargins(boundary, jl, sing, abs(det))


def workspace_margins(p_DE: ArrayLike, geometry: DeltaGeometry) -> WorkspaceMargins:
    """Margins of :class:`WorkspaceMargins` at ``p_DE`` (shape (3,), m)."""
    p = np.asarray(p_DE, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InvalidInputError("p_DE must be a finite array of shape (3,)")
    return margins_tuple(geometry, *p.tolist())


# ---------------------------------------------------------------------------------------------------
# Statics: servo torques <-> end-effector force


def _closure_parts(
    g: DeltaGeometry, th: tuple[float, ...], p: tuple[float, float, float]
) -> tuple[tuple[float, ...], tuple[float, float, float]] | None:
    """Rows of A = df/dp (row-major 9) and the diagonal of B = df/dtheta at a solution."""
    A: list[float] = []
    B: list[float] = []
    for (c, s), t in zip(g._cs, th, strict=True):
        r = _leg_residual_and_grad(g, c, s, t, *p)
        if r is None:
            return None
        A.extend(r[1:4])
        B.append(r[4])
    return tuple(A), (B[0], B[1], B[2])


def force_from_torques_tuple(
    g: DeltaGeometry, th: tuple[float, ...], p: tuple[float, float, float], tau: tuple[float, ...]
) -> tuple[float, float, float] | None:
    """External force on the end effector (D, N) balanced by hip torques ``tau`` (N m) at the
    configuration (th, p). Virtual work: ``tau = -J^T F`` with ``J = -A^-1 B``, so
    ``F = A^T (tau_i / B_ii)``. None at a singular configuration (B_ii = 0)."""
    parts = _closure_parts(g, th, p)
    if parts is None:
        return None
    A, B = parts
    if min(abs(B[0]), abs(B[1]), abs(B[2])) < 1e-12:
        return None
    s0, s1, s2 = tau[0] / B[0], tau[1] / B[1], tau[2] / B[2]
    return (
        A[0] * s0 + A[3] * s1 + A[6] * s2,
        A[1] * s0 + A[4] * s1 + A[7] * s2,
        A[2] * s0 + A[5] * s1 + A[8] * s2,
    )


def torques_for_force_tuple(
    g: DeltaGeometry, th: tuple[float, ...], p: tuple[float, float, float], f: tuple[float, float, float]
) -> tuple[float, float, float] | None:
    """Hip torques (N m) that hold the external end-effector force ``f`` (D, N): ``tau = B A^-T f``."""
    parts = _closure_parts(g, th, p)
    if parts is None:
        return None
    A, B = parts
    At = (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])
    y = _solve3(At, f)
    if y is None:
        return None
    return (B[0] * y[0], B[1] * y[1], B[2] * y[2])


def force_from_joint_torques(
    theta: ArrayLike, tau_Nm: ArrayLike, geometry: DeltaGeometry
) -> NDArray[np.float64]:
    """External end-effector force (3,) in D that the measured hip torques ``tau_Nm`` (3,) hold.

    Raises InvalidInputError if the configuration cannot be assembled or is singular.
    """
    th = tuple(np.asarray(theta, dtype=np.float64).reshape(3).tolist())
    tau = tuple(np.asarray(tau_Nm, dtype=np.float64).reshape(3).tolist())
    ok, p, reason, _, _ = fk_tuple(geometry, th)
    if not ok:
        raise InvalidInputError(f"no statics: {reason}")
    f = force_from_torques_tuple(geometry, th, p, tau)
    if f is None:
        raise InvalidInputError("no statics: singular configuration")
    return np.array(f)


def joint_torques_for_force(theta: ArrayLike, f_D: ArrayLike, geometry: DeltaGeometry) -> NDArray[np.float64]:
    """Hip torques (3,) N m that hold an external end-effector force ``f_D`` (3,) N in D."""
    th = tuple(np.asarray(theta, dtype=np.float64).reshape(3).tolist())
    f = tuple(np.asarray(f_D, dtype=np.float64).reshape(3).tolist())
    ok, p, reason, _, _ = fk_tuple(geometry, th)
    if not ok:
        raise InvalidInputError(f"no statics: {reason}")
    tau = torques_for_force_tuple(geometry, th, p, f)  # type: ignore[arg-type]
    if tau is None:
        raise InvalidInputError("no statics: singular configuration")
    return np.array(tau)
