"""One full control step of the aerial manipulator, as a pure function.

pose controller -> allocation (platform) and coupling -> clamp -> IK (arm), plus the folding monitor.
The server's loop and the simulator's experiments call this and nothing else computes control. Inputs
and outputs are plain floats (tuples) because this runs at 250 Hz-1 kHz; every input is checked for
finiteness here, so nothing non-finite reaches an actuator.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

from pliant.control import _fast
from pliant.control.allocation import allocate_tuple, rotor_speeds, setpoint_of_u
from pliant.control.coupling import compensated_tuple, free_load_tuple
from pliant.control.delta import (
    IK_OK,
    IK_REASONS,
    DeltaGeometry,
    WorkspaceMargins,
    _closure_parts,
    clamp_tuple,
    fk_tuple,
    home_position,
    ik_tuple,
)
from pliant.control.errors import InvalidInputError
from pliant.control.folding import FoldingStatus, assess_tuple
from pliant.control.params import ControlGains, Params
from pliant.control.pose import pose_tuple_i, reference_rotation

V3 = tuple[float, float, float]


class StepInput(NamedTuple):
    """Measurements and references for one step (SI, frames as in STYLE.md).

    ``theta_meas`` the measured hip angles (rad) give the arm's configuration for the folding monitor;
    ``f_contact_D`` the contact force on the end effector in D (N; measured or estimated);
    ``p_DE_ref`` the arm reference in D; ``compensate`` whether the arm compensates body motion.
    """

    p_WB: V3
    v_WB: V3
    q_WB: tuple[float, float, float, float]
    w_B: V3
    theta_meas: V3
    f_contact_D: V3
    p_WB_ref: V3
    pitch_ref: float
    yaw_ref: float
    p_DE_ref: V3
    v_WB_ref: V3 = (0.0, 0.0, 0.0)
    a_WB_ref: V3 = (0.0, 0.0, 0.0)
    compensate: bool = True
    stiffness_N_per_m: float | None = None
    joint_torque_Nm: V3 | None = None  # measured servo loads; when given, the contact force for the
    # folding monitor is the one they hold (statics through the arm), not ``f_contact_D``
    force_hold: bool = False  # the body reference is a force regulator's: in contact the position
    # integral holds its force along the arm's axis (see control_step)


class ControllerMemory(NamedTuple):
    """What the controller carries between steps: the position integral and the last good arm
    command (held when a target cannot be reached at all)."""

    integral_W: V3 = (0.0, 0.0, 0.0)
    theta_last: V3 | None = None
    p_DE_meas_last: V3 | None = None  # warm start of the forward kinematics
    # The servos report quantised angles that repeat between ticks: the configuration's FK and
    # workspace margins are kept for the last reading and reused while it does not change.
    theta_meas_last: V3 | None = None
    margins_last: WorkspaceMargins | None = None
    # The attitude integral's state (rad s, body frame) and whether the allocation saturated on the
    # previous step (both integrals then hold still: anti-windup).
    integral_R: V3 = (0.0, 0.0, 0.0)
    saturated: bool = False
    margins_theta: V3 | None = None  # the angles the cached workspace margins were computed at
    statics: tuple[V3, tuple[tuple[float, ...], V3]] | None = None  # (angles, arm statics A, B)
    # In contact, the arm's axis z_D in W scaled by the share of the position integral held along it
    # (pliant.control.pose._hold_projection), from the last step's contact force: one step late.
    contact_hold_W: V3 = (0.0, 0.0, 0.0)


class StepOutput(NamedTuple):
    """Commands and diagnostics of one step.

    Platform: ``T12, T34, T5`` (N), ``alpha0, alpha1`` (rad), ``omega`` (5,) rad/s, ``wrench`` the
    requested [f_x, f_z, tau_x, tau_y, tau_z], ``saturated``/``limited`` from the allocation.
    Arm: ``theta_cmd`` (3,) rad, ``p_DE_cmd`` the target actually commanded, ``p_DE_requested`` the
    exact compensation, ``arm_clamped`` and ``arm_reason`` when the request was not reachable.
    ``p_DE_meas`` is the FK of the measured angles (None if it failed), ``f_contact_D`` the contact
    force the monitor used, ``folding`` the monitor.
    """

    T12: float
    T34: float
    T5: float
    alpha0: float
    alpha1: float
    omega: tuple[float, ...]
    wrench: tuple[float, float, float, float, float]
    saturated: bool
    limited: tuple[str, ...]
    theta_cmd: V3
    p_DE_cmd: V3
    p_DE_requested: V3
    arm_clamped: bool
    arm_reason: str
    p_DE_meas: V3 | None
    f_contact_D: V3
    e_p_B: V3
    e_R: V3
    R_d: _fast.Mat3
    folding: FoldingStatus | None


_VECTORS = (
    "p_WB",
    "v_WB",
    "q_WB",
    "w_B",
    "theta_meas",
    "f_contact_D",
    "p_WB_ref",
    "p_DE_ref",
    "v_WB_ref",
    "a_WB_ref",
)


def _check_finite(inp: StepInput) -> None:
    isf = math.isfinite
    vals = (
        *inp.p_WB,
        *inp.v_WB,
        *inp.q_WB,
        *inp.w_B,
        *inp.theta_meas,
        *inp.f_contact_D,
        *inp.p_WB_ref,
        *inp.p_DE_ref,
        *inp.v_WB_ref,
        *inp.a_WB_ref,
        inp.pitch_ref,
        inp.yaw_ref,
    )
    try:
        # Fast path: a sum of finite values is finite; any NaN or inf makes it non-finite.
        if isf(math.fsum(vals)):
            _check_quat(inp.q_WB)
            return
    except OverflowError:
        pass
    for name in _VECTORS:
        v = getattr(inp, name)
        if not all(map(isf, v)):
            raise InvalidInputError(f"{name} is not finite: {v}")
    if not (isf(inp.pitch_ref) and isf(inp.yaw_ref)):
        raise InvalidInputError("pitch_ref and yaw_ref must be finite")
    _check_quat(inp.q_WB)


def _check_quat(q: tuple[float, float, float, float]) -> None:
    qn = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    if abs(qn - 1.0) > 1e-3:
        raise InvalidInputError(f"q_WB must be a unit quaternion (|q|^2 = {qn:.4f})")


def _axial_weight(f_compress_N: float, c: ControlGains) -> float:
    """Share of the kinematic compensation kept along z_D at the compressive contact force
    ``f_compress_N``: 1 up to ``contact_release_N``, 0 from ``contact_hold_N``, linear between."""
    if f_compress_N <= c.contact_release_N:
        return 1.0
    if f_compress_N >= c.contact_hold_N:
        return 0.0
    return (c.contact_hold_N - f_compress_N) / (c.contact_hold_N - c.contact_release_N)


def control_step(
    inp: StepInput, mem: ControllerMemory, params: Params, dt_s: float, with_reason: bool = True
) -> tuple[StepOutput, ControllerMemory]:
    """Run one full control step. Raises InvalidInputError for a non-finite input."""
    _check_finite(inp)
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise InvalidInputError(f"dt_s must be finite and >= 0, got {dt_s}")
    veh = params.vehicle
    R = _fast.quat_to_mat(inp.q_WB)
    wrench, _f_c, Rd, e_p, e_R, integ, integ_R = pose_tuple_i(
        inp.p_WB,
        inp.v_WB,
        R,
        inp.w_B,
        inp.p_WB_ref,
        inp.v_WB_ref,
        inp.a_WB_ref,
        inp.pitch_ref,
        inp.yaw_ref,
        mem.integral_W,
        mem.integral_R,
        dt_s,
        params.control,
        veh,
        freeze=mem.saturated,
        hold_W=mem.contact_hold_W,
    )
    u, limited = allocate_tuple(wrench, veh)
    T12, T34, T5, a0, a1 = setpoint_of_u(u, veh)
    omega = rotor_speeds(T12, T34, T5, veh)

    g = params.delta
    margins = None
    th_m = inp.theta_meas
    last = mem.theta_meas_last
    if last == th_m and mem.p_DE_meas_last is not None:
        ok, p_meas, margins = True, mem.p_DE_meas_last, mem.margins_last
    else:
        ok = False
        if last is not None and mem.p_DE_meas_last is not None:
            d = max(abs(th_m[0] - last[0]), abs(th_m[1] - last[1]), abs(th_m[2] - last[2]))
            if d < 2e-2:
                # Tracking: one Newton step from the last solution; after a step s the error left is
                # ~ s^2 / (2 l) (l ~ 0.1 m), so a step below 1 mm leaves < 5 um (the servo's tick is
                # 0.1 mm at the end effector). Otherwise a full solve.
                ok, p_meas, _r, _it, st = fk_tuple(
                    g, th_m, tol_m=1e-10, max_iter=1, start=mem.p_DE_meas_last, accept=True
                )
                ok = ok and st < 1e-3
            if ok and mem.margins_theta is not None:
                # The workspace margins move by less than the angle change: reuse them within 5 mrad
                # (0.35 mm at the knee; the caution thresholds are 35 mrad and 3 mm).
                mt = mem.margins_theta
                if max(abs(th_m[0] - mt[0]), abs(th_m[1] - mt[1]), abs(th_m[2] - mt[2])) < 5e-3:
                    margins = mem.margins_last
        if not ok:
            ok, p_meas, _r, _it, _res = fk_tuple(g, th_m, start=mem.p_DE_meas_last)
            if not ok and mem.p_DE_meas_last is not None:  # a bad warm start must not hide a solution
                ok, p_meas, _r, _it, _res = fk_tuple(g, th_m)
    folding = None
    statics = mem.statics
    f_used = inp.f_contact_D
    if ok and inp.joint_torque_Nm is not None:
        tau = inp.joint_torque_Nm
        if not all(map(math.isfinite, tau)):
            raise InvalidInputError(f"joint_torque_Nm is not finite: {tau}")
        # The statics' Jacobian parts are reused while the angles move less than 15 mrad in all
        # (they change by ~1.5 % over that: below the servo current's 1 mA steps and noise).
        sp = mem.statics
        th_s = inp.theta_meas
        if (
            sp is None
            or abs(th_s[0] - sp[0][0]) + abs(th_s[1] - sp[0][1]) + abs(th_s[2] - sp[0][2]) >= 1.5e-2
        ):
            parts = _closure_parts(g, inp.theta_meas, p_meas)
            sp = (inp.theta_meas, parts) if parts is not None else None
        statics = sp
        if sp is not None:
            A, B = sp[1]
            if min(abs(B[0]), abs(B[1]), abs(B[2])) >= 1e-12:
                s0, s1, s2 = tau[0] / B[0], tau[1] / B[1], tau[2] / B[2]
                # The servos hold the plate's load: the contact and the moving parts' weight
                # (quasi-static: the body's acceleration is not measured here). The weight goes.
                R_BD_t = params.mount.R_BD_t
                w_D = free_load_tuple(params.control.arm_moving_mass_kg, R, R_BD_t, params.vehicle.gravity)  # type: ignore[arg-type]
                f_used = (
                    A[0] * s0 + A[3] * s1 + A[6] * s2 - w_D[0],
                    A[1] * s0 + A[4] * s1 + A[7] * s2 - w_D[1],
                    A[2] * s0 + A[5] * s1 + A[8] * s2 - w_D[2],
                )
    mount = params.mount
    if inp.compensate:
        R_ref = reference_rotation(inp.pitch_ref, inp.yaw_ref)
        p_BD, R_BD = mount.p_BD_t, mount.R_BD_t
        req = compensated_tuple(inp.p_DE_ref, inp.p_WB, R, inp.p_WB_ref, R_ref, p_BD, R_BD)  # type: ignore[arg-type]
        # In contact the arm stops extending to compensate: compensating the body's push-back there
        # extends the arm into the surface, which pushes the body further back (loop gain k_s / K_p,x,
        # about 7 to 10: a runaway), and it overrides the height, hence the stiffness, the operator
        # chose. Retracting still compensates (a body overshooting towards the surface at the impact
        # is taken up by the arm, not by the contact), and so do x_D and y_D, across the surface.
        dz = req[2] - inp.p_DE_ref[2]
        if dz > 0.0:
            w = _axial_weight(-f_used[2], params.control)
            if w < 1.0:
                req = (req[0], req[1], inp.p_DE_ref[2] + w * dz)
    else:
        req = inp.p_DE_ref
    code, leg, th = ik_tuple(g, *req)
    clamped = False
    reason = ""
    p_cmd = req
    if code != IK_OK:
        clamped = True
        reason = f"leg {leg + 1}: {IK_REASONS[code]}" if leg >= 0 else IK_REASONS[code]
        home = _home(params)
        p_cmd, _ = clamp_tuple(g, req, home)
        code, leg, th = ik_tuple(g, *p_cmd)
        if code != IK_OK:  # pragma: no cover - the clamp returns a reachable point
            th = mem.theta_last if mem.theta_last is not None else ik_tuple(g, *home)[2]
            p_cmd = home
    if ok:
        folding = assess_tuple(
            p_meas,
            f_used,
            inp.stiffness_N_per_m,
            g,
            params.stiffness,
            params.folding,
            with_reason,
            inp.theta_meas,
            margins,
        )
    out = StepOutput(
        T12,
        T34,
        T5,
        a0,
        a1,
        omega,
        wrench,
        bool(limited),
        limited,
        th,  # type: ignore[arg-type]
        p_cmd,
        req,
        clamped,
        reason,
        p_meas if ok else None,
        f_used,
        e_p,
        e_R,
        Rd,
        folding,
    )
    # A force regulator pushing on a surface (the same compressive force along z_D that stops the arm
    # extending): the position integral holds its force along the arm's axis, so that the contact
    # force is the pose loop's spring K_p in series with the arm times the reference's offset, not
    # the integral's slow wind-up against the surface (pliant.control.pose._hold_projection derives
    # the poles). Without a regulator (the paper's pushes: a fixed body target, the arm extending)
    # the integral keeps the body where it was asked to be, as in free flight.
    share = 1.0 - _axial_weight(-f_used[2], params.control) if inp.force_hold else 0.0
    if share > 0.0:
        R_BD_m = params.mount.R_BD_t
        zD_B = (R_BD_m[2], R_BD_m[5], R_BD_m[8])
        zD_W = _fast.mv(R, zD_B)
        hold: V3 = (share * zD_W[0], share * zD_W[1], share * zD_W[2])
    else:
        hold = (0.0, 0.0, 0.0)
    return out, ControllerMemory(
        integ,
        th,  # type: ignore[arg-type]
        p_meas if ok else None,
        inp.theta_meas if ok else None,
        folding.workspace if folding else None,
        integ_R,
        bool(limited),
        (mem.margins_theta if (margins is not None and folding is not None) else inp.theta_meas)
        if ok
        else None,
        statics,
        hold,
    )


@functools.lru_cache(maxsize=32)
def _home_of(g: DeltaGeometry) -> V3:
    return tuple(home_position(g).tolist())


def _home(params: Params) -> V3:
    return _home_of(params.delta)
