"""Pure parts of the MAVLink driver: URIs, keys, actuator normalisation, attitude quaternions."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pliant.control.errors import InvalidInputError
from pliant.control.frames import euler_to_rot, quat_to_rot
from pliant.control.params import default_params
from pliant.hardware.backend import ActuatorCommand
from pliant.hardware.mavlink import (
    TYPEMASK_POSITION_YAW,
    actuator_controls,
    actuators_of_controls,
    load_signing_key,
    mav,
    parse_fc_uri,
    quat_pitch_yaw,
)

V = default_params().vehicle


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
