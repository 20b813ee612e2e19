"""Pure parts of the MAVLink driver: URIs, keys, actuator normalisation, attitude quaternions; and
its link supervision and lifecycle without a peer (a fake clock, a stand-in stop event, counted
file descriptors)."""

import math
import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pliant.control.errors import InvalidInputError
from pliant.control.frames import euler_to_rot, quat_to_rot
from pliant.control.params import default_params
from pliant.hardware.backend import ActuatorCommand, BackendError, LinkStatus
from pliant.hardware.mavlink import (
    TYPEMASK_POSITION_YAW,
    MavlinkFlight,
    actuator_controls,
    actuators_of_controls,
    load_signing_key,
    mav,
    parse_fc_uri,
    quat_pitch_yaw,
)

P = default_params()
V = P.vehicle


def test_uris():
    assert parse_fc_uri("serial:///dev/ttyACM0:921600").device == "/dev/ttyACM0"
    assert parse_fc_uri("serial:///dev/ttyACM0:921600").baud == 921600
    assert parse_fc_uri("serial:///dev/serial0").baud == 921600
    assert parse_fc_uri("udpin://0.0.0.0:14550").device == "udpin:0.0.0.0:14550"
    assert parse_fc_uri("udpout://127.0.0.1:14550").device == "udpout:127.0.0.1:14550"
    assert parse_fc_uri("tcp://10.0.0.2:5760").device == "tcp:10.0.0.2:5760"
    for bad in (
        "udp://x:1",
        "serial://",
        "serial:///dev/x:fast",
        "udpin://:14550",
        "tcp://host",
        "/dev/ttyACM0",
    ):
        with pytest.raises(InvalidInputError):
            parse_fc_uri(bad)


def test_signing_key_formats(tmp_path):
    raw = bytes(range(32))
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "pass").write_text("correct horse\n")
    assert load_signing_key(tmp_path / "raw") == raw
    assert load_signing_key(tmp_path / "hex") == raw
    import hashlib

    assert load_signing_key(tmp_path / "pass") == hashlib.sha256(b"correct horse").digest()
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(InvalidInputError):
        load_signing_key(tmp_path / "empty")


def test_position_yaw_typemask_keeps_position_and_yaw():
    keep = (
        mav.POSITION_TARGET_TYPEMASK_X_IGNORE
        | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE
        | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    )
    assert TYPEMASK_POSITION_YAW & keep == 0
    assert not TYPEMASK_POSITION_YAW & mav.POSITION_TARGET_TYPEMASK_FORCE_SET  # PX4 drops force setpoints
    assert TYPEMASK_POSITION_YAW == 2552  # the commonly quoted 4088 also ignores yaw
    assert 4088 & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE


cmds = st.builds(
    ActuatorCommand,
    st.floats(0, V.group_thrust_max),
    st.floats(0, V.group_thrust_max),
    st.floats(-V.tail_thrust_max, V.tail_thrust_max),
    st.floats(-V.tilt_max, V.tilt_max),
    st.floats(-V.tilt_max, V.tilt_max),
)


@given(cmds)
def test_actuator_normalisation_round_trips(cmd):
    c = actuator_controls(cmd, V)
    assert len(c) == 8 and all(-1.0 <= x <= 1.0 for x in c) and all(x >= 0 for x in c[:4])
    back = actuators_of_controls(c, V)
    ref = (cmd.T12, cmd.T34, cmd.T5, cmd.alpha0, cmd.alpha1)
    assert back == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_hover_is_a_sensible_throttle():
    hover = V.weight_N / 2
    c = actuator_controls(ActuatorCommand(hover, hover, 0.0, 0.0, 0.0), V)
    assert c[0] == pytest.approx(math.sqrt(hover / 2 / V.k_f) / V.omega_max)
    assert 0.3 < c[0] < 0.9


@pytest.mark.parametrize(
    "bad",
    [[math.nan] + [0.0] * 7, [0.5] * 6, [1.5] + [0.0] * 7, [-0.2] + [0.0] * 7, [0.0] * 5 + [math.inf, 0, 0]],
)
def test_bad_controls_are_rejected(bad):
    with pytest.raises(InvalidInputError):
        actuators_of_controls(bad, V)


@given(st.floats(-1.2, 1.2), st.floats(-3.1, 3.1))
def test_pitch_yaw_quaternion_is_rz_ry(pitch, yaw):
    R = quat_to_rot(np.array(quat_pitch_yaw(pitch, yaw)))
    assert np.allclose(R, euler_to_rot(0.0, pitch, yaw), atol=1e-12)


# --- supervision and lifecycle ---------------------------------------------------------------------


def _idle_driver(uri: str = "udpout://127.0.0.1:9", **kw) -> MavlinkFlight:  # noqa: ANN003
    return MavlinkFlight(uri, P, start=False, **kw)


def test_link_is_lost_only_after_the_heartbeat_timeout():
    """The owner thread's supervision with a fake clock: OK up to ``heartbeat_timeout_s`` without
    a heartbeat, LOST after it, OK again with the next heartbeat; stale state is DEGRADED."""
    d = _idle_driver(heartbeat_timeout_s=1.5)
    try:
        tel = d._tel
        tel.last_heartbeat = tel.last_state = 100.0
        d._supervise(100.0)
        assert d.link == LinkStatus.OK and any("link up" in e for e in d.events)
        for now in (100.5, 101.0, 101.5):  # the state keeps coming, the heartbeat does not
            tel.last_state = now
            d._supervise(now)
            assert d.link == LinkStatus.OK, now
        tel.last_state = 101.51
        d._supervise(101.51)
        assert d.link == LinkStatus.LOST and "link lost: no heartbeat" in d.events[-1]
        tel.last_heartbeat = tel.last_state = 102.0
        d._supervise(102.0)
        assert d.link == LinkStatus.OK and "link up" in d.events[-1]
        d._supervise(102.0 + 0.11)  # heartbeats fine, no state message for 0.11 s at 250 Hz
        assert d.link == LinkStatus.DEGRADED
    finally:
        d.close()


class _StopAfter:
    """Stands in for the driver's stop event: records each wait, is set after ``n`` of them."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.waits: list[float] = []

    def is_set(self) -> bool:
        return len(self.waits) >= self.n

    def wait(self, timeout: float) -> bool:
        self.waits.append(timeout)
        return self.is_set()

    def set(self) -> None:
        self.n = 0


def test_reconnect_waits_a_second_between_tries_instead_of_spinning():
    d = _idle_driver("serial:///dev/pliant-no-such-device:921600")
    stop = _StopAfter(3)
    d._stop = stop  # type: ignore[assignment]
    try:
        d._reconnect()  # returns when stopped: the device never came back
        assert stop.waits == [1.0, 1.0, 1.0]
        assert d.link == LinkStatus.LOST and d.counters["reconnects"] == 0
        assert sum("cannot open" in e for e in d.events) == 1  # said once, not once a second
    finally:
        d.close()


def _fds(kind: str) -> set[int]:
    out = set()
    for name in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{name}").startswith(kind):
                out.add(int(name))
        except OSError:
            pass  # closed meanwhile (the listing's own descriptor)
    return out


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="counts descriptors in /proc")
def test_a_driver_that_cannot_start_leaves_no_file_open(tmp_path):
    """A link that cannot be opened, or a tlog that cannot be: the wake pipe (and the half-open
    socket) are closed, not leaked once per attempt (a server retrying would run out of files)."""
    pipes0, socks0 = _fds("pipe:"), _fds("socket:")
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    for _ in range(5):
        with pytest.raises(BackendError, match="cannot open"):
            MavlinkFlight("serial:///dev/pliant-no-such-device:921600", P)
        with pytest.raises(OSError):
            MavlinkFlight("udpout://127.0.0.1:9", P, tlog=blocker / "link.tlog")
    assert _fds("pipe:") <= pipes0 and _fds("socket:") <= socks0


def test_close_twice_closes_nothing_that_reused_the_numbers():
    d = _idle_driver()
    d.close()
    r, w = os.pipe()  # likely the numbers the driver's wake pipe had
    try:
        d.close()
        os.write(w, b"x")
        assert os.read(r, 1) == b"x"
    finally:
        os.close(r)
        os.close(w)


def _from_autopilot(msg):  # noqa: ANN001, ANN202
    """``msg`` as the driver receives it from system 1, component 1 (packed and parsed again)."""
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    (m,) = link.parse_buffer(msg.pack(link))
    return m


def test_odometry_mode_state_comes_from_odometry_alone():
    """The autopilot's default ATTITUDE_QUATERNION / LOCAL_POSITION_NED streams keep coming in
    ODOMETRY mode; they must not overwrite part of an ODOMETRY state (its stamp would then belong
    to another message's position)."""
    d = _idle_driver(odometry=True)
    try:
        d.target = (1, 1)
        q = [math.cos(0.4), 0.0, 0.0, math.sin(0.4)]  # yawed 46 deg
        odo = mav.MAVLink_odometry_message(
            5_000_000, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, 1.0, 2.0, -3.0, q, 0.5, 0.0, 0.0,
            0.0, 0.0, 0.1, [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20, 0, mav.MAV_ESTIMATOR_TYPE_VISION, 100,
        )  # fmt: skip
        d._handle(_from_autopilot(odo), "ODOMETRY")
        s = d.read_state()
        lpn = mav.MAVLink_local_position_ned_message(5_001, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0)
        att = mav.MAVLink_attitude_quaternion_message(5_002, 1.0, 0.0, 0.0, 0.0, 9.0, 9.0, 9.0, [0, 0, 0, 0])
        d._handle(_from_autopilot(lpn), "LOCAL_POSITION_NED")
        d._handle(_from_autopilot(att), "ATTITUDE_QUATERNION")
        assert d.read_state() == s
        assert s.t_s == pytest.approx(5.0) and s.p_WB == pytest.approx((1.0, 2.0, -3.0))
        R = quat_to_rot(np.array(q, dtype=np.float32).astype(float))
        assert s.v_WB == pytest.approx(tuple(R @ np.array([0.5, 0.0, 0.0])), abs=1e-6)  # body -> NED
    finally:
        d.close()


def test_attitude_and_position_streams_make_the_state_without_odometry():
    d = _idle_driver()
    try:
        d.target = (1, 1)
        lpn = mav.MAVLink_local_position_ned_message(5_001, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
        att = mav.MAVLink_attitude_quaternion_message(5_002, 1.0, 0.0, 0.0, 0.0, 0.4, 0.5, 0.6, [0, 0, 0, 0])
        d._handle(_from_autopilot(lpn), "LOCAL_POSITION_NED")
        d._handle(_from_autopilot(att), "ATTITUDE_QUATERNION")
        s = d.read_state()
        assert s.t_s == pytest.approx(5.002) and s.p_WB == pytest.approx((1.0, 2.0, -3.0))
        assert s.v_WB == pytest.approx((0.1, 0.2, 0.3))
        assert s.q_WB == (1.0, 0.0, 0.0, 0.0) and s.w_B == pytest.approx((0.4, 0.5, 0.6))
    finally:
        d.close()
