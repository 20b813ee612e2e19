import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from pliant.control.frames import (
    euler_to_rot,
    exp_so3,
    hat,
    is_rotation,
    log_so3,
    ned_to_enu,
    quat_mul,
    quat_normalize,
    quat_to_rot,
    rot_to_euler,
    rot_to_quat,
    vee,
)

quats = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(lambda q: sum(x * x for x in q) > 1e-3)
vecs = st.tuples(*[st.floats(-3, 3) for _ in range(3)])


@given(quats)
def test_frames_quaternion_round_trip(q):
    R = quat_to_rot(q)
    assert is_rotation(R)
    q1, q2 = rot_to_quat(R), quat_normalize(q)
    assert np.allclose(q1, q2, atol=1e-9) or np.allclose(q1, -q2, atol=1e-9)  # w = 0: both signs
    assert q1[0] >= 0


@given(quats, quats)
def test_frames_quaternion_product_composes_rotations(a, b):
    assert np.allclose(
        quat_to_rot(quat_mul(quat_normalize(a), quat_normalize(b))),
        quat_to_rot(a) @ quat_to_rot(b),
        atol=1e-9,
    )


@given(vecs, vecs)
def test_frames_hat_is_cross_product_and_vee_inverts_it(a, b):
    assert np.allclose(hat(a) @ np.array(b), np.cross(a, b), atol=1e-12)
    assert np.allclose(vee(hat(a)), a)


@given(vecs)
def test_frames_exp_log_round_trip(w):
    w = np.array(w)
    if np.linalg.norm(w) >= math.pi:
        w = w / np.linalg.norm(w) * 3.0
    R = exp_so3(w)
    assert is_rotation(R)
    assert np.allclose(log_so3(R), w, atol=1e-8)


@given(st.floats(-3, 3), st.floats(-1.5, 1.5), st.floats(-3, 3))
def test_frames_euler_round_trip(roll, pitch, yaw):
    r, p, y = rot_to_euler(euler_to_rot(roll, pitch, yaw))
    assert np.allclose(euler_to_rot(r, p, y), euler_to_rot(roll, pitch, yaw), atol=1e-9)


def test_frames_ned_conventions():
    # positive pitch raises the nose: the body x axis points up (negative z in NED)
    assert euler_to_rot(0, 0.3, 0)[2, 0] < 0
    # yaw 90 deg points the nose east
    assert np.allclose(euler_to_rot(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert np.allclose(ned_to_enu([1, 2, 3]), [2, 1, -3])
