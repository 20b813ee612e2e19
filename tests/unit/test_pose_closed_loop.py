"""Closed-loop evidence for the signs: pose controller + allocation + rigid-body model."""

import math

import numpy as np
import pytest

from pliant.control.allocation import allocate
from pliant.control.dynamics import RigidBodyState, body_force_of_wrench, step
from pliant.control.frames import euler_to_rot, rot_to_euler, rot_to_quat
from pliant.control.params import default_params
from pliant.control.pose import PoseReference, pose_control

P = default_params()
DT = 0.001
CTRL_EVERY = 4  # 250 Hz control, 1 kHz physics


def fly(state, ref_at, T):
    """Run the loop for T seconds; returns times, positions, Euler angles, saturation count."""
    integ = np.zeros(3)
    f_B = tau_B = np.zeros(3)
    ts, ps, eul, sat = [], [], [], 0
    for k in range(int(round(T / DT))):
        t = k * DT
        if k % CTRL_EVERY == 0:
            cmd = pose_control(state, ref_at(t), P.control, P.vehicle, integ, DT * CTRL_EVERY)
            integ = cmd.integral_W
            sp = allocate(cmd.wrench, P.vehicle)
            sat += sp.saturated
            f_B, tau_B = body_force_of_wrench(sp.wrench)
        state = step(state, f_B, tau_B, P.vehicle, DT)
        ts.append(t + DT)
        ps.append(state.p_WB)
        eul.append(rot_to_euler(state.R_WB))
    return np.array(ts), np.array(ps), np.degrees(np.array(eul)), sat


def test_pose_recovers_hover_from_half_metre_offset():
    target = np.array([0.0, 0.0, -1.0])
    s0 = RigidBodyState.hover(target + [0.5, -0.5, 0.5])
    t, p, e, _ = fly(s0, lambda t: PoseReference(target), 10.0)
    err = np.linalg.norm(p - target, axis=1)
    assert err[0] == pytest.approx(math.sqrt(0.75), abs=1e-3)
    after = t > 5.0
    # A noise-free model: measured 1.7 mm RMS after 5 s and 0.14 mm at 10 s; 3x and 7x margins
    # for gain tuning, tight enough that a 10x regression fails.
    assert math.sqrt(np.mean(err[after] ** 2)) < 0.005
    assert err[-1] < 0.001


def test_pose_recovers_from_20_degree_attitude_offsets():
    target = np.array([0.0, 0.0, -1.0])
    q = rot_to_quat(euler_to_rot(math.radians(20), math.radians(-20), math.radians(20)))
    s0 = RigidBodyState.hover(target, q)
    t, p, e, _ = fly(s0, lambda t: PoseReference(target), 8.0)
    after = t > 4.0
    err = np.linalg.norm(p - target, axis=1)
    assert math.sqrt(np.mean(err[after] ** 2)) < 0.02
    assert np.abs(e[-1]).max() < 0.5  # roll, pitch and yaw back to 0 within half a degree


@pytest.mark.parametrize("pitch_deg", [-20.0, 20.0])
def test_pose_holds_position_while_tracking_pitch(pitch_deg):
    target = np.array([0.0, 0.0, -1.0])
    s0 = RigidBodyState.hover(target)

    def ref(t):  # ramp the pitch over 2 s, then hold it
        return PoseReference(target, pitch=math.radians(pitch_deg) * min(t / 2.0, 1.0))

    t, p, e, sat = fly(s0, ref, 8.0)
    err = np.linalg.norm(p - target, axis=1)
    # Noise-free: measured 0.074 mm RMS and 6e-5 deg; bounds ~10x and ~150x (integrator tuning),
    # so a slip that lets the body drift or the pitch lag fails.
    assert math.sqrt(np.mean(err**2)) < 0.001  # position held throughout the manoeuvre
    settled = t > 3.0
    assert np.abs(e[settled, 1] - pitch_deg).max() < 0.01
    assert np.abs(e[settled, 0]).max() < 0.01  # no roll needed: the tilt rotors take the x-force
    assert sat == 0


def test_pose_tracks_yaw_reference_and_moves_along_y_by_rolling():
    s0 = RigidBodyState.hover([0.0, 0.0, -1.0])
    target = np.array([0.0, 0.4, -1.0])
    t, p, e, _ = fly(s0, lambda t: PoseReference(target, yaw=math.radians(30)), 10.0)
    assert np.linalg.norm(p[-1] - target) < 0.01
    assert e[-1, 2] == pytest.approx(30.0, abs=0.2)
    assert np.abs(e[: int(2 / DT), 0]).max() > 1.0  # it rolled to move sideways


def test_pose_output_is_finite_for_extreme_but_finite_states():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        s = RigidBodyState(
            rng.normal(size=3) * 1e3, rng.normal(size=3) * 1e2, q / np.linalg.norm(q), rng.normal(size=3) * 50
        )
        cmd = pose_control(
            s,
            PoseReference(rng.normal(size=3), pitch=rng.uniform(-1.5, 1.5)),
            P.control,
            P.vehicle,
            rng.normal(size=3),
            0.004,
        )
        assert np.all(np.isfinite(cmd.wrench))
        sp = allocate(cmd.wrench, P.vehicle)
        assert np.all(np.isfinite(sp.omega))


def test_pose_desired_rotation_keeps_reference_pitch_and_yaw():
    s = RigidBodyState.hover([0.3, -0.2, -1.0])
    ref = PoseReference(np.array([0.0, 0.0, -1.0]), pitch=math.radians(15), yaw=math.radians(40))
    cmd = pose_control(s, ref, P.control, P.vehicle)
    Rd = cmd.R_d
    assert np.allclose(Rd.T @ Rd, np.eye(3), atol=1e-12)
    assert np.allclose(Rd[:, 0], ref.R_WB[:, 0], atol=1e-12)  # x axis = x_ref exactly
    roll, pitch, yaw = rot_to_euler(Rd)
    assert pitch == pytest.approx(math.radians(15), abs=1e-9)
    assert yaw == pytest.approx(math.radians(40), abs=1e-9)
