"""Actuator allocation of the tri-tiltrotor (paper eq. allocation, with ERRATA.md 1).

The wrench ``w = [f_x, f_z, tau_x, tau_y, tau_z]`` in B maps linearly to the input vector
``u = [T12 sin a1, T12 cos a1, T34 sin a0, T34 cos a0, T5]`` through ``w = A u`` with::

    A = [[ 1,   0,  -1,   0,    0  ],      group 12 at y = -l1, group 34 at y = +l1, mirrored tilts
         [ 0,  -1,   0,  -1,   -1  ],      thrust along -z_B
         [ 0,  l1,   0, -l1,    0  ],
         [ 0,   0,   0,   0,  -l2  ],      tail at x = -l2, signed (bidirectional) thrust T5
         [l1,   0,  l1,   0,  -k_d ]]      tail drag torque -k_d T5; coaxial pairs cancel their drag

A is inverted in closed form, then ``T12 = hypot(u0, u1)``, ``a1 = atan2(u0, u1)``, ``T34 =
hypot(u2, u3)``, ``a0 = atan2(u2, u3)``, ``T5 = u4`` and the rotor speeds follow from ``T = k_f w^2``
(the two rotors of a coaxial group share its thrust).

Saturation is explicit. The feasible set of u (group thrust <= 2 k_f w_max^2, tilt within +-tilt_max,
|T5| <= k_f_rear w_max^2) is convex and u is linear in w, so the feasible wrenches form a convex set.
When the command lies outside it, the wrench is rebuilt in priority order, each stage keeping the
largest feasible fraction of its components (an exact line search, no iteration):

1. thrust ``f_z`` (clipped to what the main groups give with no torque),
2. roll and pitch torque ``tau_x, tau_y`` (scaled together, keeping their direction),
3. yaw torque ``tau_z``,
4. forward force ``f_x`` (given up first).

The result says which stages were limited and carries the wrench actually produced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control._check import vec
from pliant.control.params import VehicleParams

Wrench5 = tuple[float, float, float, float, float]

STAGES = ("thrust", "roll_pitch", "yaw", "f_x")


@dataclass(frozen=True)
class ActuatorSetpoint:
    """Actuator commands. Thrusts in N (T5 signed), tilts in rad, ``omega`` (5,) rad/s
    ``[w1, w2, w3, w4, w5]`` (w5 signed). ``saturated`` is True when the requested wrench was not
    feasible; ``limited`` names the stages that were cut (see module doc) and ``wrench`` (5,) is the
    wrench these commands produce."""

    T12: float
    T34: float
    T5: float
    alpha0: float
    alpha1: float
    omega: NDArray[np.float64]
    saturated: bool = False
    limited: tuple[str, ...] = ()
    wrench: NDArray[np.float64] | None = None


def _u_of(w: Wrench5, l1: float, l2: float, kd: float) -> Wrench5:
    """u = A^-1 w in closed form."""
    fx, fz, tx, ty, tz = w
    t5 = -ty / l2
    s13 = -fz - t5  # u1 + u3
    d13 = tx / l1  # u1 - u3
    d02 = fx  # u0 - u2
    s02 = (tz + kd * t5) / l1  # u0 + u2
    return (0.5 * (s02 + d02), 0.5 * (s13 + d13), 0.5 * (s02 - d02), 0.5 * (s13 - d13), t5)


def _w_of(u: Wrench5, l1: float, l2: float, kd: float) -> Wrench5:
    """w = A u."""
    u0, u1, u2, u3, u4 = u
    return (u0 - u2, -u1 - u3 - u4, l1 * (u1 - u3), -l2 * u4, l1 * (u0 + u2) - kd * u4)


class _Limits:
    __slots__ = ("tg", "t5", "sa", "ca")

    def __init__(self, v: VehicleParams) -> None:
        self.tg = 2.0 * v.k_f * v.omega_max * v.omega_max
        self.t5 = v.k_f_rear * v.omega_max * v.omega_max
        self.sa = math.sin(v.tilt_max)
        ca = math.cos(v.tilt_max)
        self.ca = 0.0 if abs(ca) < 1e-12 else ca  # cos(pi/2) is 6e-17 in floats, not 0


_LIMITS: dict[int, tuple[VehicleParams, _Limits]] = {}


def _limits(v: VehicleParams) -> _Limits:
    """The limits of ``v``, cached by identity (hashing the frozen dataclass costs more than the
    allocation's arithmetic); the entry keeps ``v`` alive, so its id cannot be reused."""
    c = _LIMITS.get(id(v))
    if c is not None and c[0] is v:
        return c[1]
    if len(_LIMITS) > 64:
        _LIMITS.clear()
    lim = _Limits(v)
    _LIMITS[id(v)] = (v, lim)
    return lim


def _feasible(u: Wrench5, lim: _Limits, eps: float = 1e-9) -> bool:
    u0, u1, u2, u3, u4 = u
    tg2 = lim.tg * lim.tg * (1.0 + eps)
    if u0 * u0 + u1 * u1 > tg2 or u2 * u2 + u3 * u3 > tg2:
        return False
    if abs(u4) > lim.t5 * (1.0 + eps):
        return False
    # The tilt cone is exact (no tolerance): a group cannot pull, so no negative thrust slips in.
    sa, ca = lim.sa, lim.ca
    return u1 * sa - abs(u0) * ca >= 0.0 and u3 * sa - abs(u2) * ca >= 0.0


def _max_step(ua: Wrench5, du: Wrench5, lim: _Limits) -> float:
    """Largest s in [0, 1] with ua + s du feasible, for a feasible ua (convex set: exact)."""
    s = 1.0
    for i0, i1 in ((0, 1), (2, 3)):
        a0, a1, d0, d1 = ua[i0], ua[i1], du[i0], du[i1]
        # |a + s d|^2 <= T^2
        qa = d0 * d0 + d1 * d1
        if qa > 0.0:
            qb = a0 * d0 + a1 * d1
            qc = a0 * a0 + a1 * a1 - lim.tg * lim.tg
            disc = qb * qb - qa * qc
            root = (-qb + math.sqrt(max(disc, 0.0))) / qa
            s = min(s, root)
        # tilt cone: a1 sa -+ a0 ca >= 0 (both sides)
        for sign in (1.0, -1.0):
            g0 = a1 * lim.sa - sign * a0 * lim.ca
            gd = d1 * lim.sa - sign * d0 * lim.ca
            if gd < 0.0:
                s = min(s, max(g0, 0.0) / -gd)
    a4, d4 = ua[4], du[4]
    if d4 > 0.0:
        s = min(s, (lim.t5 - a4) / d4)
    elif d4 < 0.0:
        s = min(s, (-lim.t5 - a4) / d4)
    return max(0.0, min(1.0, s)) * (1.0 - 1e-12)


def allocate_tuple(w: Wrench5, v: VehicleParams) -> tuple[Wrench5, tuple[str, ...]]:
    """Plain-float allocation: (u, limited stages). ``w`` must be finite."""
    l1, l2, kd = v.l1, v.l2, v.k_d
    lim = _limits(v)
    # Any component beyond 1e6 (N or N m) is saturated anyway; bounding it first keeps the closed
    # form from overflowing for any finite input.
    if max(map(abs, w)) > 1e6:
        w = tuple(min(max(x, -1e6), 1e6) for x in w)  # type: ignore[assignment]
    u = _u_of(w, l1, l2, kd)
    if _feasible(u, lim):
        return u, ()
    fx, fz, tx, ty, tz = w
    limited = []
    fz0 = min(max(fz, -2.0 * lim.tg), 0.0)
    if fz0 != fz:
        limited.append("thrust")
    ua = _u_of((0.0, fz0, 0.0, 0.0, 0.0), l1, l2, kd)
    for name, dw in (
        ("roll_pitch", (0.0, 0.0, tx, ty, 0.0)),
        ("yaw", (0.0, 0.0, 0.0, 0.0, tz)),
        ("f_x", (fx, 0.0, 0.0, 0.0, 0.0)),
    ):
        if dw == (0.0, 0.0, 0.0, 0.0, 0.0):
            continue
        du = _u_of(dw, l1, l2, kd)  # A^-1 is linear
        s = _max_step(ua, du, lim)
        if s < 1.0 - 1e-9:
            limited.append(name)
        ua = (ua[0] + s * du[0], ua[1] + s * du[1], ua[2] + s * du[2], ua[3] + s * du[3], ua[4] + s * du[4])
    return ua, tuple(limited)


def setpoint_of_u(u: Wrench5, v: VehicleParams) -> tuple[float, float, float, float, float]:
    """(T12, T34, T5, alpha0, alpha1) from the input vector (ERRATA 1 form of eq. thrusts_tilts)."""
    u0, u1, u2, u3, u4 = u
    am = v.tilt_max
    T12, T34 = math.hypot(u0, u1), math.hypot(u2, u3)
    # A zero thrust has no tilt; rounding inside the feasibility tolerance must not flip a tilt by pi.
    a1 = min(max(math.atan2(u0, max(u1, 0.0)), -am), am) if T12 > 0.0 else 0.0
    a0 = min(max(math.atan2(u2, max(u3, 0.0)), -am), am) if T34 > 0.0 else 0.0
    return T12, T34, u4, a0, a1


def rotor_speeds(T12: float, T34: float, T5: float, v: VehicleParams) -> tuple[float, ...]:
    """(w1..w5) rad/s from the thrusts (eq. motor_relation); w5 carries the sign of T5."""
    w12 = math.sqrt(max(T12, 0.0) / (2.0 * v.k_f))
    w34 = math.sqrt(max(T34, 0.0) / (2.0 * v.k_f))
    w5 = math.copysign(math.sqrt(abs(T5) / v.k_f_rear), T5)
    return (w12, w12, w34, w34, w5)


def allocate(wrench: ArrayLike, vehicle: VehicleParams) -> ActuatorSetpoint:
    """Actuator commands for a body wrench ``[f_x, f_z, tau_x, tau_y, tau_z]`` (shape (5,), N, N m).

    Raises InvalidInputError for a wrong shape or a non-finite entry: nothing unvalidated reaches an
    actuator. An infeasible wrench is saturated in the documented priority and flagged.
    """
    w = vec(wrench, 5, "wrench").tolist()
    u, limited = allocate_tuple(tuple(w), vehicle)
    T12, T34, T5, a0, a1 = setpoint_of_u(u, vehicle)
    om = rotor_speeds(T12, T34, T5, vehicle)
    achieved = _w_of(u, vehicle.l1, vehicle.l2, vehicle.k_d)
    return ActuatorSetpoint(T12, T34, T5, a0, a1, np.array(om), bool(limited), limited, np.array(achieved))


def wrench_of(setpoint: ActuatorSetpoint, vehicle: VehicleParams) -> NDArray[np.float64]:
    """Forward map: the body wrench (5,) produced by thrusts and tilts (ignores ``omega``)."""
    sp = setpoint
    return np.array(wrench_of_actuators(sp.T12, sp.T34, sp.T5, sp.alpha0, sp.alpha1, vehicle))


def wrench_of_actuators(
    T12: float, T34: float, T5: float, alpha0: float, alpha1: float, vehicle: VehicleParams
) -> Wrench5:
    """Plain-float forward map for the simulator's hot path."""
    u = (T12 * math.sin(alpha1), T12 * math.cos(alpha1), T34 * math.sin(alpha0), T34 * math.cos(alpha0), T5)
    return _w_of(u, vehicle.l1, vehicle.l2, vehicle.k_d)


def max_thrust_N(vehicle: VehicleParams) -> float:
    """Total thrust with every rotor at w_max: ``4 k_f w^2 + k_f_rear w^2`` (ERRATA 6), N."""
    return (4.0 * vehicle.k_f + vehicle.k_f_rear) * vehicle.omega_max**2


def hover_rotor_speed(vehicle: VehicleParams, mass_kg: float | None = None) -> float:
    """Main-rotor speed (rad/s) for level hover on the two groups alone (T5 = 0)."""
    m = vehicle.mass if mass_kg is None else mass_kg
    return math.sqrt(m * vehicle.gravity / (4.0 * vehicle.k_f))
