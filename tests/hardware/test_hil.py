"""Hardware in the loop: the drivers against the real robot. Skipped unless ``PLIANT_HIL=1``.

    PLIANT_HIL=1 PLIANT_HIL_FC=serial:///dev/ttyACM0:921600 \\
    PLIANT_HIL_ARM='dynamixel:///dev/ttyUSB0?baud=1000000&ids=1,2,3' make test ARGS="-m hardware"

Props off. The arm moves a few degrees around its present position; the motors are never armed
(arming on the bench is a manual step through the UI)."""

from __future__ import annotations

import math
import os
import time

import pytest

from pliant.control.params import default_params, load_params

pytestmark = [
    pytest.mark.hardware,
    pytest.mark.skipif(os.environ.get("PLIANT_HIL") != "1", reason="needs the robot: set PLIANT_HIL=1"),
]
PARAMS = load_params(os.environ["PLIANT_PARAMS"]) if os.environ.get("PLIANT_PARAMS") else default_params()


def _need(var: str) -> str:
    v = os.environ.get(var)
    if not v:
        pytest.skip(f"set {var}")
    return v


def test_flight_controller_link_and_state():
    from pliant.hardware.backend import LinkStatus
    from pliant.hardware.mavlink import MavlinkFlight

    fc = MavlinkFlight(_need("PLIANT_HIL_FC"), PARAMS)
    try:
        t_end = time.monotonic() + 5
        while fc.link != LinkStatus.OK and time.monotonic() < t_end:
            time.sleep(0.05)
        assert fc.link == LinkStatus.OK, list(fc.events)
        s = fc.read_state()
        assert abs(math.sqrt(sum(x * x for x in s.q_WB)) - 1.0) < 1e-3
        assert s.battery_V > 0 and not s.armed
    finally:
        fc.close()


def test_arm_servos_follow_a_small_move():
    from pliant.hardware.dynamixel import DynamixelArm

    arm = DynamixelArm(_need("PLIANT_HIL_ARM"), PARAMS)
    try:
        st = arm.read_state()
        assert st.ok, st.servos
        lo, hi = PARAMS.delta.theta_min + 0.1, PARAMS.delta.theta_max - 0.1
        goal = tuple(min(max(t + math.radians(3.0), lo), hi) for t in st.theta)
        for _ in range(100):
            arm.send_joint_targets(goal)  # type: ignore[arg-type]
            time.sleep(0.01)
        st = arm.read_state()
        assert max(abs(a - b) for a, b in zip(st.theta, goal, strict=True)) < math.radians(1.0)
        assert st.cycle_hz > 50
    finally:
        arm.close()
