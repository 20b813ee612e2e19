"""Building a :class:`~pliant.server.messages.Snapshot`: a pure function of typed parts.

The loop gathers the parts (the tick's result, the targets, the supervisor's, sessions' and
recorder's views, the simulator's truth when it flies) and calls :func:`build_snapshot`; nothing here
reads a clock or a device, so a test can build any snapshot it wants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, cast

from pliant.control import _fast
from pliant.control.battery import flight_time_min, remaining_time_s
from pliant.control.coupling import end_effector_tuple
from pliant.control.folding import margin_level
from pliant.control.params import Params
from pliant.control.pose import reference_rotation
from pliant.hardware.sim.simulator import SimTruth, Surface
from pliant.server.controller import Targets, TickResult
from pliant.server.messages import (
    ActuatorsView,
    AlertsView,
    ArmRefChangeView,
    BatteryView,
    ContactView,
    ControlView,
    DevicesView,
    FoldingView,
    FoldLevel,
    LinkView,
    LoopStats,
    MissionView,
    RecorderView,
    SafetyView,
    ServoView,
    SimView,
    Snapshot,
    SurfaceView,
    TeleopView,
)

V3 = tuple[float, float, float]


@dataclass(frozen=True)
class Parts:
    """Everything besides the tick that a snapshot shows."""

    seq: int
    mono_time: float
    wall_time: float
    loop: LoopStats
    safety: SafetyView
    teleop: TeleopView
    control: ControlView
    operator_link: LinkView
    warnings: tuple[str, ...] = ()
    recorder: RecorderView | None = None
    devices: DevicesView | None = None
    sim_truth: SimTruth | None = None
    sim_surface: Surface | None = None
    energy_used_Wh: float | None = None  # the simulator's, when it flies the vehicle
    killed: bool = False
    kill_reason: str = ""
    mission: MissionView | None = None
    alerts: AlertsView = AlertsView()
    boot_id: str = ""  # this start of the flight core (pliant.server.loop)
    arm_ref_change: ArmRefChangeView = ArmRefChangeView()


def build_snapshot(r: TickResult, targets: Targets, params: Params, parts: Parts) -> Snapshot:
    P = params
    vs, ast, out = r.vehicle, r.arm, r.out
    tg = targets
    R = _fast.quat_to_mat(vs.q_WB)
    eul: V3 = tuple(math.degrees(a) for a in _fast.euler_of(R))  # type: ignore[assignment]
    p_meas = out.p_DE_meas if out is not None else None
    p_BD: V3 = P.mount.p_BD_t  # type: ignore[assignment]  # shape (3,)
    R_BD: tuple[float, float, float, float, float, float, float, float, float] = P.mount.R_BD_t  # type: ignore[assignment]
    ee_W = end_effector_tuple(vs.p_WB, R, p_BD, R_BD, p_meas) if p_meas is not None else None
    Rr = reference_rotation(tg.pitch, tg.yaw)
    ee_ref = end_effector_tuple(r.body_ref, Rr, p_BD, R_BD, tg.p_DE)
    z = p_meas[2] if p_meas is not None else tg.p_DE[2]
    f_D: V3 = out.f_contact_D if out is not None else (0.0, 0.0, 0.0)
    fold = None
    if out is not None and out.folding is not None:
        f = out.folding
        fold = FoldingView(
            level=cast(FoldLevel, f.level),
            knee_margin=f.knee_margin,
            ankle_margin=f.ankle_margin,
            knee_level=cast(FoldLevel, margin_level(f.knee_margin, P.folding)),
            ankle_level=cast(FoldLevel, margin_level(f.ankle_margin, P.folding)),
            mode=cast(Literal["knee", "ankle"], f.mode),
            load_N=f.load_N,
            knee_force_N=f.knee_force_N,
            ankle_force_N=f.ankle_force_N,
            compression_to_fold_mm=f.compression_to_fold_m * 1e3,
            reason=f.reason,
            unmeasured=f.unmeasured,
        )
    act = None
    if out is not None:
        act = ActuatorsView(
            T12_N=out.T12,
            T34_N=out.T34,
            T5_N=out.T5,
            alpha0_deg=math.degrees(out.alpha0),
            alpha1_deg=math.degrees(out.alpha1),
            omega_rad_s=tuple(out.omega),
            saturated=out.saturated,
            limited=tuple(out.limited),
            sent=r.sent_actuators is not None,
        )
    m = P.vehicle.mass
    used = parts.energy_used_Wh
    rem_s = (
        remaining_time_s(used, m, P.battery)
        if used is not None
        else vs.battery_remaining * flight_time_min(m, P.battery) * 60
    )
    sim = None
    tr = parts.sim_truth
    if tr is not None:
        surf = parts.sim_surface
        sim = SimView(
            p_WB_true=tr.p_WB,
            ee_W_true=tr.p_WE,
            contact_true_N=tr.contact_normal_N,
            ft_sensor_N=tr.ft_normal_N,
            folded=tr.folded,
            surface=None if surf is None else SurfaceView(point_W=surf.point_W, normal_W=surf.normal_W),
        )
    # One snapshot, one truth: a kill latched at any moment of the tick (the channel reader's) shows
    # in every field alike, sampled once (parts.killed).
    killed = parts.killed
    safety = parts.safety
    if killed and safety.state != "killed":
        safety = SafetyView(
            state="killed",
            reason=f"kill requested: motors off ({parts.kill_reason or 'kill'})",
            severity="critical",
        )
    return Snapshot(
        seq=parts.seq,
        boot_id=parts.boot_id,
        t_s=vs.t_s,
        wall_time=parts.wall_time,
        mono_time=parts.mono_time,
        phase="killed" if killed else r.phase.value,
        armed=vs.armed and not killed,
        landed=vs.landed,
        link=vs.link.value,
        p_WB=vs.p_WB,
        v_WB=vs.v_WB,
        q_WB=vs.q_WB,
        euler_deg=eul,
        body_ref=r.body_ref,
        p_WB_target=tg.p_WB,
        pitch_ref_deg=math.degrees(tg.pitch),
        yaw_ref_deg=math.degrees(tg.yaw),
        compensate=tg.compensate,
        p_DE_ref=tg.p_DE,
        p_DE_cmd=out.p_DE_cmd if out else tg.p_DE,
        p_DE_meas=p_meas,
        theta_meas=ast.theta,
        theta_cmd=out.theta_cmd if out else None,
        arm_clamped=out.arm_clamped if out else False,
        arm_reason=out.arm_reason if out else "",
        ee_W=ee_W,
        ee_ref_W=ee_ref,
        stiffness_N_per_m=P.stiffness.stiffness_clamped(z),
        stiffness_target_N_per_m=P.stiffness.stiffness_clamped(tg.p_DE[2]),
        arm_height_mm=z * 1e3,
        ee_error_m=math.dist(ee_W, ee_ref) if ee_W is not None else None,
        folding=fold,
        contact=ContactView(estimate_N=max(0.0, -f_D[2]), estimate_D=f_D),
        actuators=act,
        battery=BatteryView(
            voltage_V=vs.battery_V, remaining=vs.battery_remaining, flight_time_remaining_s=rem_s
        ),
        servos=tuple(ServoView(ok=s.ok, fault=s.fault, temperature_C=s.temperature_C) for s in ast.servos),
        loop=parts.loop,
        teleop=parts.teleop,
        warnings=parts.warnings,
        safety=safety,
        error=r.error,
        sim=sim,
        devices=parts.devices,
        arm_torque_enabled=ast.torque_enabled,
        killed=killed,
        control=parts.control,
        recorder=parts.recorder,
        operator_link=parts.operator_link,
        mission=parts.mission,
        alerts=parts.alerts,
        arm_ref_change=parts.arm_ref_change,
    )
