import math

import numpy as np
import pytest

from pliant.control.coupling import end_effector_W
from pliant.control.delta import forward_kinematics, is_reachable
from pliant.control.errors import InvalidInputError
from pliant.control.params import default_params
from pliant.control.pose import reference_rotation
from pliant.control.step import ControllerMemory, StepInput, control_step

P = default_params()


def _inp(**kw):
    base = dict(
        p_WB=(0.0, 0.0, -1.0),
        v_WB=(0.0, 0.0, 0.0),
        q_WB=(1.0, 0.0, 0.0, 0.0),
        w_B=(0.0, 0.0, 0.0),
        theta_meas=(0.6, 0.6, 0.6),
        f_contact_D=(0.0, 0.0, 0.0),
        p_WB_ref=(0.0, 0.0, -1.0),
        pitch_ref=0.0,
        yaw_ref=0.0,
        p_DE_ref=(0.0, 0.0, 0.13),
    )
    base.update(kw)
    return StepInput(**base)


def test_step_hover_commands_level_hover_and_the_reference_arm():
    out, mem = control_step(_inp(), ControllerMemory(), P, 0.004)
    assert out.T12 == pytest.approx(P.vehicle.weight_N / 2)
    assert not out.arm_clamped and out.p_DE_cmd == pytest.approx((0.0, 0.0, 0.13))
    assert forward_kinematics(out.theta_cmd, P.delta).p_DE == pytest.approx([0, 0, 0.13], abs=1e-12)
    assert out.folding is not None and out.folding.level == "ok"
    assert mem.theta_last == out.theta_cmd


def test_step_compensation_keeps_the_end_effector_in_place():
    p_ref = (0.0, 0.0, -1.0)
    p = (0.02, -0.015, -0.99)
    q = (math.cos(0.03), 0.0, math.sin(0.03), 0.0)  # 3.4 deg pitch error
    out, _ = control_step(_inp(p_WB=p, q_WB=q, p_WB_ref=p_ref), ControllerMemory(), P, 0.004)
    from pliant.control.frames import quat_to_rot

    ee = end_effector_W(
        p, quat_to_rot(q), P.mount.p_BD, P.mount.R_BD, forward_kinematics(out.theta_cmd, P.delta).p_DE
    )
    ee_ref = end_effector_W(
        p_ref, np.array(reference_rotation(0, 0)).reshape(3, 3), P.mount.p_BD, P.mount.R_BD, [0, 0, 0.13]
    )
    assert np.linalg.norm(ee - ee_ref) < 1e-9


def test_step_without_compensation_holds_the_arm_reference():
    out, _ = control_step(_inp(p_WB=(0.05, 0, -1.0), compensate=False), ControllerMemory(), P, 0.004)
    assert out.p_DE_cmd == (0.0, 0.0, 0.13)


def test_step_unreachable_target_is_clamped_with_a_reason():
    out, _ = control_step(_inp(p_DE_ref=(0.0, 0.0, 0.5)), ControllerMemory(), P, 0.004)
    assert out.arm_clamped and "reach" in out.arm_reason
    assert is_reachable(out.p_DE_cmd, P.delta)
    assert all(math.isfinite(t) for t in out.theta_cmd)


@pytest.mark.parametrize("field", ["p_WB", "v_WB", "w_B", "theta_meas", "f_contact_D", "p_DE_ref"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_step_rejects_non_finite_inputs(field, bad):
    with pytest.raises(InvalidInputError, match=field):
        control_step(_inp(**{field: (bad, 0.0, 0.1)}), ControllerMemory(), P, 0.004)


def test_step_rejects_a_non_unit_quaternion_and_bad_dt():
    with pytest.raises(InvalidInputError, match="unit quaternion"):
        control_step(_inp(q_WB=(2.0, 0.0, 0.0, 0.0)), ControllerMemory(), P, 0.004)
    with pytest.raises(InvalidInputError):
        control_step(_inp(), ControllerMemory(), P, math.nan)
    with pytest.raises(InvalidInputError, match="pitch_ref"):
        control_step(_inp(pitch_ref=math.nan), ControllerMemory(), P, 0.004)


def test_step_huge_finite_values_are_not_mistaken_for_nan():
    out, _ = control_step(_inp(p_WB_ref=(1e308, 1e308, -1.0)), ControllerMemory(), P, 0.004)
    assert all(math.isfinite(x) for x in (out.T12, out.T34, out.T5, out.alpha0, out.alpha1))


def test_step_folding_monitor_sees_the_contact_force():
    th = (1.466, 1.466, 1.466)  # ~195 mm, the stiffest configuration
    out, _ = control_step(_inp(theta_meas=th, f_contact_D=(0.0, 0.0, -3.5)), ControllerMemory(), P, 0.004)
    assert out.folding.level == "critical" and out.folding.mode == "knee"


def test_step_contact_force_from_servo_torques():
    from pliant.control.delta import joint_torques_for_force

    th = (1.2, 1.2, 1.2)
    f = (0.3, -0.2, -2.5)
    # the servos hold the contact and the moving parts' weight (at level hover along -x_D, at a
    # 20 deg nose-up pitch partly along -z_D too, where it would read as a push): the weight goes
    for pitch in (0.0, math.radians(20.0)):
        q = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
        R = np.array(reference_rotation(pitch, 0.0)).reshape(3, 3)
        w_D = P.mount.R_BD.T @ R.T @ [0.0, 0.0, P.control.arm_moving_mass_kg * P.vehicle.gravity]
        if pitch == 0.0:
            assert w_D == pytest.approx([-0.481, 0.0, 0.0], abs=1e-3)
        else:
            assert w_D[2] == pytest.approx(-0.164, abs=1e-3)
        tau = tuple(joint_torques_for_force(th, np.add(f, w_D), P.delta).tolist())
        inp = _inp(theta_meas=th, q_WB=q, pitch_ref=pitch, joint_torque_Nm=tau)
        out, _ = control_step(inp, ControllerMemory(), P, 0.004)
        assert out.f_contact_D == pytest.approx(f, abs=1e-9)
        assert out.folding.load_N == pytest.approx(2.5 + math.hypot(0.3, 0.2), abs=1e-9)
        # the weight alone (free flight) is no contact
        tau0 = tuple(joint_torques_for_force(th, w_D, P.delta).tolist())
        free, _ = control_step(inp._replace(joint_torque_Nm=tau0), ControllerMemory(), P, 0.004)
        assert free.f_contact_D == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_step_reuses_the_configuration_of_a_repeated_reading_exactly():
    mem = ControllerMemory()
    out1, mem = control_step(_inp(theta_meas=(0.7, 0.6, 0.5), f_contact_D=(0, 0, -1.0)), mem, P, 0.004)
    out2, mem = control_step(_inp(theta_meas=(0.7, 0.6, 0.5), f_contact_D=(0, 0, -1.5)), mem, P, 0.004)
    fresh, _ = control_step(
        _inp(theta_meas=(0.7, 0.6, 0.5), f_contact_D=(0, 0, -1.5)), ControllerMemory(), P, 0.004
    )
    assert out2.p_DE_meas == pytest.approx(fresh.p_DE_meas, abs=1e-12)
    assert out2.folding.workspace == fresh.folding.workspace
    assert out2.folding.load_N == fresh.folding.load_N == 1.5  # the force is never cached


# --- the kinematic coupling in contact -------------------------------------------------------------
# At level hover z_D points along +x_W: a body behind its reference in x (pushed back off a surface
# ahead) asks the arm to extend, a body ahead of it (overshooting towards the surface) to retract.
BEHIND = (-0.02, 0.01, -1.005)  # 2 cm behind, 1 cm right, 5 mm high: lateral compensation too
AHEAD = (0.02, 0.01, -1.005)


def _cmd(p_WB, f_compress_N):
    out, _ = control_step(
        _inp(p_WB=p_WB, f_contact_D=(0.1, -0.05, -f_compress_N)), ControllerMemory(), P, 0.004
    )
    return out.p_DE_cmd


def test_step_in_contact_the_arm_does_not_extend_to_compensate():
    """Compensating a body pushed back off a surface would extend the arm into it (a runaway: see
    tests/integration/test_contact.py); in contact the arm keeps its reference height along z_D, so
    the stiffness stays the one asked for, and still compensates across the surface."""
    c = P.control
    free = _cmd(BEHIND, 0.0)
    assert free[2] == pytest.approx(0.13 + 0.02, abs=1e-9)  # free flight: the full compensation
    held = _cmd(BEHIND, c.contact_hold_N)
    assert held[2] == pytest.approx(0.13, abs=1e-12)
    assert held[:2] == pytest.approx(free[:2], abs=1e-12)  # x_D, y_D: unchanged
    assert _cmd(BEHIND, 3.0)[2] == pytest.approx(0.13, abs=1e-12)
    # between the release and the hold force the extension fades, monotonically and continuously
    fs = np.linspace(0.0, c.contact_hold_N + 0.05, 41)
    zs = [_cmd(BEHIND, f)[2] for f in fs]
    assert all(b <= a + 1e-15 for a, b in zip(zs, zs[1:], strict=False))
    assert max(abs(b - a) for a, b in zip(zs, zs[1:], strict=False)) < 0.02 / 10
    assert _cmd(BEHIND, c.contact_release_N)[2] == pytest.approx(free[2], abs=1e-12)
    mid = 0.5 * (c.contact_release_N + c.contact_hold_N)
    assert _cmd(BEHIND, mid)[2] == pytest.approx(0.13 + 0.01, abs=1e-9)


def test_step_in_contact_the_arm_still_retracts_to_compensate():
    """A body overshooting towards the surface is taken up by the arm retracting, in contact too."""
    free = _cmd(AHEAD, 0.0)
    assert free[2] == pytest.approx(0.13 - 0.02, abs=1e-9)
    assert _cmd(AHEAD, 3.0) == pytest.approx(free, abs=1e-12)
    # a pull (tension along z_D) is not a push on a surface: the compensation is whole
    out, _ = control_step(_inp(p_WB=BEHIND, f_contact_D=(0.0, 0.0, 1.0)), ControllerMemory(), P, 0.004)
    assert out.p_DE_cmd == pytest.approx(_cmd(BEHIND, 0.0), abs=1e-12)


def test_step_in_contact_the_position_integral_holds_its_force_along_the_arm():
    """A force regulator pushing on a surface with the reference 5 cm past the body (the contact force
    is the pose loop's spring times it): the position integral does not wind up along the arm's axis: its forward force
    holds still over 2 s of contact, while in free air the same error integrates, and the height error
    integrates in contact too (the axis across the push)."""
    c = P.control

    def run(f_compress_N, force_hold=True):
        mem = ControllerMemory()
        inp = _inp(p_WB_ref=(0.05, 0.0, -1.01), f_contact_D=(0.0, 0.0, -f_compress_N), force_hold=force_hold)
        for _ in range(500):
            _out, mem = control_step(inp, mem, P, 0.004)
        return mem.integral_W

    free, pushing = run(0.0), run(1.5)
    # without a force regulator (the paper's pushes: the body holds its place) it integrates as ever
    assert run(1.5, force_hold=False) == pytest.approx(free, rel=1e-12)
    assert free[0] == pytest.approx(0.05 * 2.0, rel=0.01)  # free air: 5 cm for 2 s
    assert pushing[0] == pytest.approx(
        0.05 * 0.004, rel=1e-6
    )  # the first step only (the hold is a step late)
    assert c.ki[0] * pushing[0] < 0.01 * c.ki[0] * free[0]
    assert pushing[2] == pytest.approx(free[2], rel=1e-9)  # down: integrates, contact or not
    assert pushing[2] == pytest.approx(-0.01 * 2.0, rel=0.01)  # 1 cm up (NED) for 2 s
