"""The 3D view's rotor drawing agrees with the allocation: for random feasible wrenches, each drawn
thrust arrow points along R_WB times that rotor group's thrust direction, and each disc is tilted so
that its -z axis is that direction (web/scene.py, from control/allocation.py and ERRATA 1)."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pliant.control.allocation import allocate, wrench_of_actuators
from pliant.control.frames import quat_to_rot
from pliant.control.params import default_params
from pliant.web.ui import group_tilt_wxyz, ned_to_viser, rotor_forces_B, rotor_origins_B, thrust_segments

V = default_params().vehicle
W = V.mass * V.gravity

wrenches = st.tuples(
    st.floats(-0.4 * W, 0.4 * W),  # f_x
    st.floats(-1.6 * W, -0.3 * W),  # f_z (thrust acts along -z_B)
    st.floats(-1.5, 1.5),  # tau_x
    st.floats(-1.5, 1.5),  # tau_y
    st.floats(-0.6, 0.6),  # tau_z
)
quaternions = st.tuples(*(st.floats(-1.0, 1.0) for _ in range(4))).filter(
    lambda q: math.sqrt(sum(x * x for x in q)) > 0.2
)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _group_forces_from_allocation(sp) -> list[np.ndarray]:
    """Each group's force in B from the allocation's own forward map, one group at a time: the
    wrench's (f_x, f_z) is the force (the platform makes no f_y)."""
    out = []
    for T12, T34, T5 in ((sp.T12, 0.0, 0.0), (0.0, sp.T34, 0.0), (0.0, 0.0, sp.T5)):
        w = wrench_of_actuators(T12, T34, T5, sp.alpha0, sp.alpha1, V)
        out.append(np.array([w[0], 0.0, w[1]]))
    return out


@settings(max_examples=300, deadline=None)
@given(wrenches, quaternions)
def test_scene_thrust_arrows_point_along_each_groups_thrust_in_world(w, q):
    sp = allocate(w, V)
    assume(not sp.saturated)
    R_WB = quat_to_rot(q)
    forces = rotor_forces_B(sp.T12, sp.T34, sp.T5, sp.alpha0, sp.alpha1)
    segs = thrust_segments(forces, rotor_origins_B(V))
    expected = _group_forces_from_allocation(sp)
    for i, f_alloc in enumerate(expected):
        if np.linalg.norm(f_alloc) < 0.05:  # no thrust: no direction to draw
            continue
        start, tip = segs[3 * i]
        drawn_W = R_WB @ (tip - start)  # the segment is drawn under /ned/body, posed by q_WB
        assert _angle_deg(drawn_W, R_WB @ f_alloc) < 1.0, (i, drawn_W, f_alloc)
        assert np.allclose(start, rotor_origins_B(V)[i])


@settings(max_examples=300, deadline=None)
@given(wrenches)
def test_scene_rotor_discs_face_their_thrust(w):
    sp = allocate(w, V)
    assume(not sp.saturated)
    f12, f34, _ = _group_forces_from_allocation(sp)
    q12, q34 = group_tilt_wxyz(sp.alpha0, sp.alpha1)
    for q, f in ((q12, f12), (q34, f34)):
        if np.linalg.norm(f) < 0.05:
            continue
        minus_z = -quat_to_rot(q)[:, 2]  # the disc's axis, thrust side
        assert _angle_deg(minus_z, f) < 1.0


def test_scene_a_forward_force_leans_both_groups_forward():
    sp = allocate((4.0, -W, 0.0, 0.0, 0.0), V)
    assert not sp.saturated and sp.alpha1 > 0.0 > sp.alpha0  # mirrored tilt angles
    f = rotor_forces_B(sp.T12, sp.T34, sp.T5, sp.alpha0, sp.alpha1)
    assert f[0, 0] > 0.0 and f[1, 0] > 0.0  # both arrows forward (+x_B), not aft
    q12, q34 = group_tilt_wxyz(sp.alpha0, sp.alpha1)
    assert np.allclose(quat_to_rot(q12), quat_to_rot(q34))  # both discs tilt the same way
    assert f[:, 2].sum() == pytest.approx(-W, rel=1e-6)  # and hold the weight


def test_scene_arrow_heads_sit_at_the_tip_and_point_back():
    f = np.array([[2.0, 0.0, -10.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    segs = thrust_segments(f, rotor_origins_B(V))
    for i in (0, 2):
        start, tip = segs[3 * i]
        for k in (1, 2):
            a, b = segs[3 * i + k]
            assert np.allclose(a, tip)
            assert (b - a) @ (tip - start) < 0.0  # the head strokes go back along the shaft
    assert np.allclose(segs[3], segs[4]) or np.allclose(segs[3][0], segs[3][1])  # zero thrust: nothing


def test_scene_ned_to_viser_turns_down_into_minus_z():
    assert np.allclose(ned_to_viser((1.0, 2.0, -3.0)), (1.0, -2.0, 3.0))
