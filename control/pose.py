"""Geometric pose controller of the overactuated platform (paper Sec. III-A, with ERRATA.md 2-3).

Position loop (body frame)::

    e_p = R_BW (p_ref - p),   e_v = R_BW v_ref - v_B
    f_c = K_p e_p + D_p e_v - f_g,B + m R_BW a_ref  [+ R_BW R_WH sat(K_i * integral of R_HW (p_ref - p) dt)]

The integral integrates the error clipped to ``integral_zone_m`` per axis, so any steady offset
engages it (an error of 15 cm integrates as one of 10 cm: large transients cannot wind it up faster
than that), each axis is bounded by ``integral_limit_N`` (anti-windup), and it holds still while the
allocation saturates (``freeze``: conditional integration on saturation, not on the error's size).
The position and velocity errors, the acceleration reference and the body rates are bounded by the
``*_max`` gains: a far target is flown at bounded force, and no finite input can overflow.

Derivation note: the paper also adds ``m w x v_B`` to the feed-forward. With the body-frame dynamics
``m (dv_B/dt + w x v_B) = f_g + f_c`` that term leaves ``-m w x (R_BW v_ref)`` in the error dynamics,
which does not vanish while the body rotates and moves; without it the error dynamics are
``m de_v/dt = -K_p e_p - D_p e_v - m w x e_v`` (the last term is skew: V = K_p|e_p|^2/2 + m|e_v|^2/2
decreases as -D_p|e_v|^2). So the term is left out; it is zero at hover either way. The integral is
an addition (off with ``ki = 0``) that removes steady offsets from wind; it is bounded (anti-windup).

Desired attitude: the x-force is produced directly by tilting the rotors, so it is removed from the
command, ``fbar = [0, f_c,y, f_c,z]``; the body must roll so that thrust covers y and z:
``z_d = -R_WB fbar / |R_WB fbar|`` (ERRATA 2: thrust acts along -z_B in NED), ``y_d = z_d x x_ref /
|...|`` and ``R_d = [x_ref, y_d, x_ref x y_d]``, which keeps the reference pitch and yaw exactly.

Attitude loop (ERRATA 3, Lee-Leok-McClamroch 2010)::

    e_R = 1/2 (R_d^T R - R^T R_d)^vee,   e_w = w - R^T R_d w_d
    tau = -K_R e_R - D_w e_w + w x J w - J (hat(w) R^T R_d w_d - R^T R_d dw_d)  [- K_I,R integral of e_R dt]

The attitude integral (:func:`pose_tuple_i`; gains ``kiR``, bound ``integral_limit_Nm``, clip
``integral_zone_rad``) removes the steady attitude error of a constant torque the model does not
know: a CoM offset (m g times the offset), a payload, unequal rotor drags. With ``J s^3 + D_w s^2 +
K_R s + K_I,R`` its slowest pole sits near -K_I,R / K_R (about -1.5 1/s with the default gains).

Output: the allocation wrench ``[f_c,x, f_c,z, tau_x, tau_y, tau_z]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control import _fast
from pliant.control._check import finite, vec
from pliant.control.dynamics import RigidBodyState
from pliant.control.errors import InvalidInputError
from pliant.control.params import ControlGains, VehicleParams

V3 = tuple[float, float, float]


@dataclass(frozen=True)
class PoseReference:
    """Body reference in W: position (3,) m, velocity (3,) m/s, acceleration (3,) m/s^2, pitch and
    yaw (rad, ZYX Euler; roll is not independent on this platform), optional angular velocity and
    acceleration references in W (3,)."""

    p_WB: NDArray[np.float64]
    v_WB: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    a_WB: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    pitch: float = 0.0
    yaw: float = 0.0
    w_W: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    dw_W: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("p_WB", "v_WB", "a_WB", "w_W", "dw_W"):
            object.__setattr__(self, name, vec(getattr(self, name), 3, name))
        object.__setattr__(self, "pitch", finite(self.pitch, "pitch"))
        object.__setattr__(self, "yaw", finite(self.yaw, "yaw"))

    @property
    def R_WB(self) -> NDArray[np.float64]:
        """Reference attitude ``Rz(yaw) Ry(pitch)``."""
        return np.array(reference_rotation(self.pitch, self.yaw)).reshape(3, 3)


@dataclass(frozen=True)
class PoseCommand:
    """Controller output: ``wrench`` (5,) for :func:`pliant.control.allocation.allocate`; ``f_c_B`` (3,) the
    full body-frame force command (its y part is realised by rolling); ``R_d`` (3, 3) the attitude
    target; ``e_p_B``, ``e_R`` (3,) the errors; ``integral_W`` (3,) the integrator state to pass back
    (in the heading frame H: world turned by the reference yaw)."""

    wrench: NDArray[np.float64]
    f_c_B: NDArray[np.float64]
    R_d: NDArray[np.float64]
    e_p_B: NDArray[np.float64]
    e_R: NDArray[np.float64]
    integral_W: NDArray[np.float64]


def reference_rotation(pitch: float, yaw: float) -> _fast.Mat3:
    """Row-major ``Rz(yaw) @ Ry(pitch)`` as a 9-tuple."""
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (cy * cp, -sy, cy * sp, sy * cp, cy, sy * sp, -sp, 0.0, cp)


def _clip(x: float, m: float) -> float:
    return m if x > m else (-m if x < -m else x)


def _clip_norm(v: V3, m: float) -> V3:
    """v scaled down to norm m if longer (overflow-safe for any finite v)."""
    a = max(abs(v[0]), abs(v[1]), abs(v[2]))
    if a <= m / 1.7320508075688772:  # |v| <= sqrt(3) max|v_i| <= m: nothing to do (fast path)
        return v
    u = (v[0] / a, v[1] / a, v[2] / a)
    n = a * math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if n <= m:
        return v
    s = m / n
    return (v[0] * s, v[1] * s, v[2] * s)


def _integrate(
    i: float, e: float, ki: float, lim: float, zone: float, dt: float, freeze: bool = False
) -> tuple[float, float]:
    """One axis of the bounded integral of the clipped error: (new state, output ``ki * state``).

    Any steady error integrates (at most at the rate of ``zone``); the state is bounded so that
    ``|ki * state| <= lim`` (anti-windup) and holds still while ``freeze`` (saturated actuators)."""
    if ki <= 0.0:
        return 0.0, 0.0
    if not freeze:
        i += (zone if e > zone else (-zone if e < -zone else e)) * dt
    bound = lim / ki
    if i > bound:
        i = bound
    elif i < -bound:
        i = -bound
    return i, ki * i


def _hold_projection(e: V3, h: V3, ki: V3) -> V3:
    """The error ``e`` (heading frame) the integral may integrate when its force must hold still along
    the direction of ``h`` (heading frame, length in [0, 1]: the share held).

    The integral's force is ``K_i I`` (``K_i`` diagonal), so an increment ``dI`` changes the force
    along a unit ``d`` by ``(K_i d) . dI``: removing ``e``'s component along ``u = K_i d / |K_i d|``
    (scaled by the share ``|h|``) leaves the force along ``d`` unchanged (to first order in the share:
    exactly when fully held), whatever ``K_i``'s anisotropy, and every other direction integrates.

    Why, in contact: the pose loop's integral removes steady offsets the model does not know (wind, a
    thrust shortfall). Against a surface the position error along the push is asked for (the contact
    force is ``K_p`` times it), and integrating it makes the loop infinitely stiff at DC: the contact
    force is then set by the integral, whose slowest pole against a surface of stiffness ``k_s`` moves
    from about ``-K_i / K_p`` to ``-K_i / (K_p + k_s)`` (-0.53 to -0.07 1/s at K_p,x = 30 N/m, K_i,x =
    16 N/(m s), k_s = 200 N/m): the force answers a reference step in seconds, and a force regulator
    around it (an integrator too) overshoots. Held, the loop is the spring ``K_p`` in series with the
    contact: ``F = K_p k_s / (K_p + k_s) dp_ref``, with the poles of ``m s^2 + D_p s + K_p + k_s``."""
    n2 = h[0] * h[0] + h[1] * h[1] + h[2] * h[2]
    if n2 <= 0.0:
        return e
    share = min(1.0, math.sqrt(n2))
    u = (ki[0] * h[0], ki[1] * h[1], ki[2] * h[2])
    nu2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    if nu2 <= 0.0:
        return e
    c = share * (e[0] * u[0] + e[1] * u[1] + e[2] * u[2]) / nu2
    return (e[0] - c * u[0], e[1] - c * u[1], e[2] - c * u[2])


def pose_tuple(
    p: V3,
    v: V3,
    R: _fast.Mat3,
    w: V3,
    p_ref: V3,
    v_ref: V3,
    a_ref: V3,
    pitch: float,
    yaw: float,
    integral: V3,
    dt: float,
    gains: ControlGains,
    veh: VehicleParams,
    w_ref_W: V3 = (0.0, 0.0, 0.0),
    dw_ref_W: V3 = (0.0, 0.0, 0.0),
    freeze: bool = False,
) -> tuple[tuple[float, float, float, float, float], V3, _fast.Mat3, V3, V3, V3]:
    """Plain-float controller for the hot path: (wrench, f_c_B, R_d, e_p_B, e_R, integral_W), with the
    position integral only (see :func:`pose_tuple_i` for the attitude integral too)."""
    out = pose_tuple_i(
        p,
        v,
        R,
        w,
        p_ref,
        v_ref,
        a_ref,
        pitch,
        yaw,
        integral,
        _ZERO,
        dt,
        gains,
        veh,
        w_ref_W,
        dw_ref_W,
        freeze,
        False,
    )
    return out[0], out[1], out[2], out[3], out[4], out[5]


_ZERO: V3 = (0.0, 0.0, 0.0)


def pose_tuple_i(
    p: V3,
    v: V3,
    R: _fast.Mat3,
    w: V3,
    p_ref: V3,
    v_ref: V3,
    a_ref: V3,
    pitch: float,
    yaw: float,
    integral: V3,
    integral_R: V3,
    dt: float,
    gains: ControlGains,
    veh: VehicleParams,
    w_ref_W: V3 = (0.0, 0.0, 0.0),
    dw_ref_W: V3 = (0.0, 0.0, 0.0),
    freeze: bool = False,
    attitude_integral: bool = True,
    hold_W: V3 = (0.0, 0.0, 0.0),
) -> tuple[tuple[float, float, float, float, float], V3, _fast.Mat3, V3, V3, V3, V3]:
    """Plain-float controller with both integrals: (wrench, f_c_B, R_d, e_p_B, e_R, integral_W,
    integral_R). ``integral_R`` (3,) rad s is the attitude integral's state; ``freeze`` holds both
    integrals (the allocation saturated on the previous step). ``hold_W`` (3,) in W: a direction
    along which the position integral's force holds still (conditional integration in contact, see
    :func:`_hold_projection`); its length in [0, 1] is the share held (0: integrate freely)."""
    m = veh.mass
    g = veh.gravity
    lim_c = gains
    # Bounded errors and references (parameters [control].*_max): a far target is flown at bounded
    # force, and no finite input can overflow into inf/NaN on its way to the actuators.
    ex_W = _clip_norm((p_ref[0] - p[0], p_ref[1] - p[1], p_ref[2] - p[2]), lim_c.position_error_max_m)
    if a_ref != _ZERO:
        a_ref = _clip_norm(a_ref, lim_c.accel_ref_max)
    rmax = lim_c.rate_max
    w = (_clip(w[0], rmax), _clip(w[1], rmax), _clip(w[2], rmax))
    if w_ref_W != _ZERO or dw_ref_W != _ZERO:
        w_ref_W = _clip_norm(w_ref_W, rmax)
        dw_ref_W = _clip_norm(dw_ref_W, 100.0 * rmax)
    # Integral of the error in the heading frame H (world rotated by the reference yaw: forward,
    # right, down), each axis bounded so that |K_i * I| <= limit; applied back in W.
    ki = gains.ki
    lim = gains.integral_limit_N
    zone = gains.integral_zone_m
    iw0, iw1, iw2 = integral
    fi0 = fi1 = fi2 = 0.0
    if ki[0] > 0.0 or ki[1] > 0.0 or ki[2] > 0.0:
        cy, sy = math.cos(yaw), math.sin(yaw)
        eh0 = cy * ex_W[0] + sy * ex_W[1]
        eh1 = -sy * ex_W[0] + cy * ex_W[1]
        # Only axes that are not moving towards their reference integrate (|velocity error| below
        # integral_speed_zone_m_s): a ramped reference (take-off, landing) or a fast transient
        # is not a steady offset and must not wind the integral up.
        vz_ = gains.integral_speed_zone_m_s
        dv0, dv1, dv2 = v_ref[0] - v[0], v_ref[1] - v[1], v_ref[2] - v[2]
        dvh0 = cy * dv0 + sy * dv1
        dvh1 = -sy * dv0 + cy * dv1
        eh2 = ex_W[2]
        if hold_W != _ZERO:  # clipped before and scaled after, so that no clip undoes the projection
            eh0, eh1, eh2 = _hold_projection(
                (_clip(eh0, zone), _clip(eh1, zone), _clip(eh2, zone)),
                (cy * hold_W[0] + sy * hold_W[1], -sy * hold_W[0] + cy * hold_W[1], hold_W[2]),
                ki,
            )
            big = max(abs(eh0), abs(eh1), abs(eh2))
            if big > zone:
                eh0, eh1, eh2 = eh0 * zone / big, eh1 * zone / big, eh2 * zone / big
        iw0, fh0 = _integrate(iw0, eh0, ki[0], lim, zone, dt, freeze or not -vz_ < dvh0 < vz_)
        iw1, fh1 = _integrate(iw1, eh1, ki[1], lim, zone, dt, freeze or not -vz_ < dvh1 < vz_)
        iw2, fi2 = _integrate(iw2, eh2, ki[2], lim, zone, dt, freeze or not -vz_ < dv2 < vz_)
        fi0 = cy * fh0 - sy * fh1
        fi1 = sy * fh0 + cy * fh1
    else:
        iw0 = iw1 = iw2 = 0.0
    e_p = _fast.mtv(R, ex_W)
    e_v = _clip_norm(
        _fast.mtv(R, (v_ref[0] - v[0], v_ref[1] - v[1], v_ref[2] - v[2])), lim_c.velocity_error_max
    )
    # - f_g,B + m R_BW a_ref + R_BW f_i  =  R_BW (m a_ref - m g e3 + f_i)
    ff = _fast.mtv(R, (m * a_ref[0] + fi0, m * a_ref[1] + fi1, m * (a_ref[2] - g) + fi2))
    kp, kd = gains.kp, gains.kd
    f_c = (
        kp[0] * e_p[0] + kd[0] * e_v[0] + ff[0],
        kp[1] * e_p[1] + kd[1] * e_v[1] + ff[1],
        kp[2] * e_p[2] + kd[2] * e_v[2] + ff[2],
    )
    # Desired attitude (eq. desRot with ERRATA 2).
    Rr = reference_rotation(pitch, yaw)
    x_ref = (Rr[0], Rr[3], Rr[6])
    fbar_W = _fast.mv(R, (0.0, f_c[1], f_c[2]))
    nf = _fast.norm(fbar_W)
    if nf > 1e-9:
        z_d = (-fbar_W[0] / nf, -fbar_W[1] / nf, -fbar_W[2] / nf)
    else:  # no y/z force asked (free fall): keep the reference's z axis
        z_d = (Rr[2], Rr[5], Rr[8])
    y_d = _fast.cross(z_d, x_ref)
    ny = _fast.norm(y_d)
    y_d = (y_d[0] / ny, y_d[1] / ny, y_d[2] / ny) if ny > 1e-9 else (Rr[1], Rr[4], Rr[7])
    z3 = _fast.cross(x_ref, y_d)
    n3 = _fast.norm(z3)
    z3 = (z3[0] / n3, z3[1] / n3, z3[2] / n3)
    Rd = (x_ref[0], y_d[0], z3[0], x_ref[1], y_d[1], z3[1], x_ref[2], y_d[2], z3[2])
    # Attitude errors and torque (ERRATA 3).
    RdtR = _fast.mtm(Rd, R)  # R_d^T R ; (R^T R_d) = its transpose
    e_R = (
        0.5 * (RdtR[7] - RdtR[5]),
        0.5 * (RdtR[2] - RdtR[6]),
        0.5 * (RdtR[3] - RdtR[1]),
    )
    J = veh.inertia_diag
    Jw = (J[0] * w[0], J[1] * w[1], J[2] * w[2])
    gyro = _fast.cross(w, Jw)
    if w_ref_W == _ZERO and dw_ref_W == _ZERO:  # the common case: no angular reference (hot path)
        e_w = w
        wxwd = dwd = _ZERO
    else:
        # R^T R_d w_d with w_d in the body frame of R_d: w_d,B = R_d^T w_ref_W.
        wd_Bd = _fast.mtv(Rd, w_ref_W)
        dwd_Bd = _fast.mtv(Rd, dw_ref_W)
        wd = _fast.mtv(RdtR, wd_Bd)  # (R_d^T R)^T = R^T R_d
        dwd = _fast.mtv(RdtR, dwd_Bd)
        e_w = (w[0] - wd[0], w[1] - wd[1], w[2] - wd[2])
        wxwd = _fast.cross(w, wd)
    kR, kw = gains.kR, gains.kw
    # Attitude integral (body frame): a constant unknown torque leaves no steady attitude error.
    kiR = gains.kiR
    ir0, ir1, ir2 = integral_R
    ti0 = ti1 = ti2 = 0.0
    if attitude_integral and (kiR[0] > 0.0 or kiR[1] > 0.0 or kiR[2] > 0.0):
        limR, zoneR = gains.integral_limit_Nm, gains.integral_zone_rad
        ir0, ti0 = _integrate(ir0, e_R[0], kiR[0], limR, zoneR, dt, freeze)
        ir1, ti1 = _integrate(ir1, e_R[1], kiR[1], limR, zoneR, dt, freeze)
        ir2, ti2 = _integrate(ir2, e_R[2], kiR[2], limR, zoneR, dt, freeze)
    else:
        ir0 = ir1 = ir2 = 0.0
    tau = (
        -kR[0] * e_R[0] - kw[0] * e_w[0] + gyro[0] - J[0] * (wxwd[0] - dwd[0]) - ti0,
        -kR[1] * e_R[1] - kw[1] * e_w[1] + gyro[1] - J[1] * (wxwd[1] - dwd[1]) - ti1,
        -kR[2] * e_R[2] - kw[2] * e_w[2] + gyro[2] - J[2] * (wxwd[2] - dwd[2]) - ti2,
    )
    wrench = (f_c[0], f_c[2], tau[0], tau[1], tau[2])
    return wrench, f_c, Rd, e_p, e_R, (iw0, iw1, iw2), (ir0, ir1, ir2)


def pose_control(
    state: RigidBodyState,
    ref: PoseReference,
    gains: ControlGains,
    vehicle: VehicleParams,
    integral_W: ArrayLike = (0.0, 0.0, 0.0),
    dt_s: float = 0.0,
) -> PoseCommand:
    """One update of the pose controller.

    Args:
        state: measured body state.
        ref: body reference (position, velocity, acceleration, pitch, yaw).
        gains, vehicle: parameters.
        integral_W: integrator state from the previous call, shape (3,) m s.
        dt_s: time since the previous call (0 freezes the integrator).
    """
    s = state.as_tuple()
    for name, a in zip(("p_WB", "v_WB", "q_WB", "w_B"), s, strict=True):
        if not all(math.isfinite(x) for x in a):
            raise InvalidInputError(f"state.{name} is not finite")
    R = _fast.quat_to_mat(s[2])
    out = pose_tuple(
        s[0],
        s[1],
        R,
        s[3],
        tuple(ref.p_WB.tolist()),
        tuple(ref.v_WB.tolist()),
        tuple(ref.a_WB.tolist()),
        ref.pitch,
        ref.yaw,
        tuple(vec(integral_W, 3, "integral_W").tolist()),
        finite(dt_s, "dt_s"),
        gains,
        vehicle,
        tuple(ref.w_W.tolist()),
        tuple(ref.dw_W.tolist()),
    )
    wrench, f_c, Rd, e_p, e_R, iw = out
    return PoseCommand(
        np.array(wrench),
        np.array(f_c),
        np.array(Rd).reshape(3, 3),
        np.array(e_p),
        np.array(e_R),
        np.array(iw),
    )
