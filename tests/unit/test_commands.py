"""The command processor (server/commands.py): what each command means and when it is allowed,
applied through the one authority, on a flying simulator (no loop: each command applied directly)."""

from __future__ import annotations

import itertools
import math

import pytest

from pliant.control.delta import IK_OK, home_position, ik_tuple
from pliant.control.params import default_params
from pliant.hardware.sim import SimArm, SimConfig, SimFlight, Simulator
from pliant.server import messages as m
from pliant.server.commands import CommandError, CommandProcessor, Deferred, outcome_of
from pliant.server.controller import Controller, Phase
from pliant.server.sessions import Sessions
from pliant.server.settings import Settings

P = default_params()
HOME = tuple(home_position(P.delta).tolist())
_ids = itertools.count(1)


@pytest.fixture
def rig():
    sim = Simulator(P, SimConfig(seed=0))
    ctl = Controller(P, SimFlight(sim), SimArm(sim), phase=Phase.FLYING)
    sessions = Sessions(0.5)
    sid = sessions.open("script (HTTP)", "script")
    prot = {"now": ""}
    acks: list[tuple[int, int]] = []
    proc = CommandProcessor(
        ctl, P, Settings(), sessions, protection=lambda: prot["now"],
        acknowledge=lambda seq, by: acks.append((seq, by)) or 1,
    )  # fmt: skip
    return proc, ctl, sim, sessions, sid, prot, acks


def cmd(cls, sid, **kw):  # noqa: ANN001
    return cls(id=next(_ids), deadline=1e12, session=sid, **kw)


def apply(proc, c):  # noqa: ANN001
    res = proc.apply(c)
    assert not isinstance(res, Deferred)
    return outcome_of(c, res)


def refused(proc, c) -> CommandError:  # noqa: ANN001
    with pytest.raises(CommandError) as e:
        proc.apply(c)
    return e.value


def test_commands_arm_target_inside_is_applied_outside_is_clamped_or_refused(rig):
    proc, ctl, _, _, sid, _, _ = rig
    o = apply(proc, cmd(m.ArmTarget, sid, p_DE=(0.0, 0.0, 0.15)))
    assert (
        ctl.targets.p_DE == (0.0, 0.0, 0.15) and o.applied.clamped is False and o.applied.clamped_by_mm == 0.0
    )
    far = (0.0, 0.0, 0.5)
    o = apply(proc, cmd(m.ArmTarget, sid, p_DE=far))
    q = ctl.targets.p_DE
    assert o.applied.clamped is True and ik_tuple(P.delta, *q)[0] == IK_OK
    assert o.applied.clamped_by_mm == pytest.approx(math.dist(far, q) * 1e3) and o.applied.clamped_by_mm > 100
    assert "clamped by" in o.warnings[0]
    e = refused(proc, cmd(m.ArmTarget, sid, p_DE=far, clamp=False))
    assert e.status == 422 and "outside the workspace" in str(e) and ctl.targets.p_DE == q
    e = refused(proc, cmd(m.ArmTarget, sid, p_DE=(0.0, math.nan, 0.15)))
    assert e.status == 422 and "finite" in str(e)


def test_commands_height_and_stiffness_keep_the_lateral_offset_and_say_so(rig):
    proc, ctl, _, _, sid, _, _ = rig
    o = apply(proc, cmd(m.ArmHeight, sid, height_mm=150.0))
    assert ctl.targets.p_DE == pytest.approx((0.0, 0.0, 0.15)) and not o.warnings
    assert o.applied.stiffness_N_per_m == pytest.approx(P.stiffness.stiffness_clamped(0.15))
    apply(proc, cmd(m.ArmTarget, sid, p_DE=(0.01, 0.0, 0.15)))
    o = apply(proc, cmd(m.Stiffness, sid, k_N_per_m=200.0))
    z = P.stiffness.height_for(200.0)
    assert ctl.targets.p_DE == pytest.approx((0.01, 0.0, z)) and "lateral offset" in o.warnings[0]
    assert o.applied.k_N_per_m == 200.0 and o.applied.height_mm == pytest.approx(z * 1e3)
    e = refused(proc, cmd(m.Stiffness, sid, k_N_per_m=400.0))
    assert e.status == 422 and ctl.targets.p_DE == pytest.approx((0.01, 0.0, z))


def test_commands_body_target_obeys_the_geofence_and_the_altitude_band(rig):
    proc, ctl, _, _, sid, _, _ = rig
    s = Settings()
    o = apply(proc, cmd(m.BodyTarget, sid, p_WB=(0.5, -0.5, -1.5)))
    assert ctl.targets.p_WB == (0.5, -0.5, -1.5) and o.applied.p_WB == (0.5, -0.5, -1.5)
    for p in ((s.geofence_xy_m + 0.1, 0.0, -1.0), (0.0, -s.geofence_xy_m - 0.1, -1.0)):
        e = refused(proc, cmd(m.BodyTarget, sid, p_WB=p))
        assert e.status == 422 and "geofence" in str(e)
    apply(proc, cmd(m.BodyTarget, sid, p_WB=(s.geofence_xy_m, 0.0, -1.0)))  # on the fence: allowed
    for alt in (s.altitude_min_m - 0.05, s.altitude_max_m + 0.05):
        e = refused(proc, cmd(m.BodyTarget, sid, p_WB=(0.0, 0.0, -alt)))
        assert e.status == 422 and "altitude" in str(e)
    apply(proc, cmd(m.BodyTarget, sid, p_WB=(0.0, 0.0, -s.altitude_max_m)))
    ctl._phase = Phase.IDLE
    e = refused(proc, cmd(m.BodyTarget, sid, p_WB=(0.0, 0.0, -1.0)))
    assert e.status == 409 and "idle" in str(e)


def test_commands_pitch_limit_and_yaw_wrap(rig):
    proc, ctl, _, _, sid, _, _ = rig
    lim = Settings().pitch_max_deg
    apply(proc, cmd(m.Pitch, sid, pitch_deg=lim))
    assert ctl.targets.pitch == pytest.approx(math.radians(lim))
    e = refused(proc, cmd(m.Pitch, sid, pitch_deg=-lim - 0.5))
    assert e.status == 422 and ctl.targets.pitch == pytest.approx(math.radians(lim))
    o = apply(proc, cmd(m.Yaw, sid, yaw_deg=190.0))
    assert o.applied.yaw_deg == pytest.approx(-170.0) and ctl.targets.yaw == pytest.approx(math.radians(-170))
    assert apply(proc, cmd(m.Yaw, sid, yaw_deg=-180.0)).applied.yaw_deg == pytest.approx(-180.0)


def test_commands_ee_target_moves_the_arm_when_it_reaches_else_the_body(rig):
    proc, ctl, sim, _, sid, _, _ = rig
    s0 = ctl.tick(0.004)  # a body reference
    ee = ctl.targets
    base = apply(proc, cmd(m.ArmHeight, sid, height_mm=137.5))
    assert base.ok
    from pliant.control.coupling import end_effector_tuple
    from pliant.control.pose import reference_rotation

    R = reference_rotation(ee.pitch, ee.yaw)
    p = end_effector_tuple(s0.body_ref, R, P.mount.p_BD_t, P.mount.R_BD_t, (0.0, 0.0, 0.15))
    o = apply(proc, cmd(m.EeTarget, sid, p_WE=p))
    assert o.applied.moved == "arm" and ctl.targets.p_DE == pytest.approx((0.0, 0.0, 0.15), abs=1e-9)
    body0 = ctl.targets.p_WB
    far = (p[0] + 1.0, p[1], p[2])
    o = apply(proc, cmd(m.EeTarget, sid, p_WE=far))  # beyond reach: the body goes
    assert o.applied.moved == "body" and ctl.targets.p_WB[0] == pytest.approx(body0[0] + 1.0, abs=0.01)
    o = apply(proc, cmd(m.EeTarget, sid, p_WE=far, mode="arm"))  # the arm only: clamped
    assert o.applied.moved == "arm" and o.applied.clamped is True


def test_commands_vehicle_phases(rig):
    proc, ctl, sim, sessions, sid, _, _ = rig
    e = refused(proc, cmd(m.Takeoff, sid, altitude_m=1.0))
    assert e.status == 409 and "flying" in str(e)  # already in the air
    e = refused(proc, cmd(m.Takeoff, sid, altitude_m=Settings().altitude_max_m + 1))
    assert e.status == 422
    e = refused(proc, cmd(m.ArmMotors, sid))
    assert e.status == 409 and "ground" in str(e)
    e = refused(proc, cmd(m.DisarmMotors, sid))
    assert e.status == 409 and "ground" in str(e)
    o = apply(proc, cmd(m.Land, sid))
    assert ctl.phase == Phase.LANDING and o.applied.by == sessions.who(sid)
    assert ctl.landing_by == sessions.who(sid)
    e = refused(proc, cmd(m.Land, sid))
    assert e.status == 409 and "landing" in str(e)
    e = refused(proc, cmd(m.ResetKill, sid))
    assert e.status == 409 and "not killed" in str(e)


def test_commands_a_landing_ends_a_teleop_hold_and_the_kill_latch_refuses_flight(rig):
    proc, ctl, _, sessions, sid, _, _ = rig
    t = sessions.open("teleop", "teleop")
    sessions.feed(t, 1.0)
    assert sessions.poll(5.0)[0]
    apply(proc, cmd(m.Land, sid))  # always allowed, from anyone
    assert not sessions.poll(5.1)[0]
    ctl.kill("test")
    e = refused(proc, cmd(m.Compensation, t, enabled=False))
    assert e.status == 409 and e.refusal.kind == "protection" and e.refusal.name == "killed"
    assert apply(proc, cmd(m.ArmTorque, t, enabled=False)).applied.torque is False  # always allowed


def test_commands_torque_and_compensation_and_acknowledgements(rig):
    proc, ctl, sim, _, sid, _, acks = rig
    assert apply(proc, cmd(m.Compensation, sid, enabled=False)).applied.compensate is False
    assert ctl.targets.compensate is False
    assert apply(proc, cmd(m.ArmTorque, sid, enabled=False)).applied.torque is False
    assert apply(proc, cmd(m.ArmTorque, sid, enabled=True)).applied.torque is True
    sim.inject_servo_fault(1, "overload")
    e = refused(proc, cmd(m.ArmTorque, sid, enabled=True))
    assert e.status == 409 and "overload" in str(e)
    o = apply(proc, cmd(m.AckAlert, sid, seq=7))
    assert acks == [(7, sid)] and o.applied.acknowledged == 1


def test_commands_the_protection_in_force_refuses_its_rows_inputs_with_its_reason(rig):
    proc, ctl, _, _, sid, prot, _ = rig
    proc.protection_reason = lambda: "critical folding risk"
    prot["now"] = "fold_retract"
    e = refused(proc, cmd(m.ArmHeight, sid, height_mm=150.0))
    assert e.status == 409 and e.refusal.name == "fold_retract" and "critical folding risk" in str(e)
    assert apply(proc, cmd(m.Compensation, sid, enabled=True)).ok  # not in the retract's row
    prot["now"] = ""
    assert apply(proc, cmd(m.ArmHeight, sid, height_mm=150.0)).ok
    e = refused(proc, m.ArmHeight(id=1, deadline=1e12, session=0, height_mm=150.0))
    assert e.status == 422 and e.refusal.kind == "principal"
    e = refused(proc, cmd(m.ArmHeight, 999, height_mm=150.0))
    assert e.status == 409 and e.refusal.kind == "principal"


def test_commands_stiffness_in_flight_keeps_the_end_effector_unless_told_to_keep_the_body(rig):
    from pliant.control.coupling import end_effector_W
    from pliant.control.pose import reference_rotation

    proc, ctl, _sim, _sessions, sid, _prot, _acks = rig

    def ee() -> list[float]:
        R = [reference_rotation(ctl.targets.pitch, ctl.targets.yaw)[i : i + 3] for i in (0, 3, 6)]
        return end_effector_W(ctl.targets.p_WB, R, P.mount.p_BD, P.mount.R_BD, ctl.targets.p_DE).tolist()

    e0, b0 = ee(), ctl.targets.p_WB
    res = proc.apply(cmd(m.Stiffness, sid, k_N_per_m=290.0))
    assert ee() == pytest.approx(e0, abs=1e-9) and ctl.targets.p_WB != b0
    assert res.applied["ee_moved_mm"] == 0.0 and res.applied["body_moved_mm"] > 40
    assert ctl.arm_ref_change.by == "command" and "stiffness" in ctl.arm_ref_change.text
    e1, b1 = ee(), ctl.targets.p_WB
    res = proc.apply(cmd(m.Stiffness, sid, k_N_per_m=120.0, keep="body"))  # a mission's push
    assert ctl.targets.p_WB == b1 and math.dist(ee(), e1) * 1e3 == pytest.approx(res.applied["ee_moved_mm"])
    assert res.applied["ee_moved_mm"] > 40 and any("keeps the body" in w for w in res.warnings)
