import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from pliant.control.coupling import (
    body_keeping_end_effector,
    compensated_arm_target,
    compensated_arm_target_clamped,
    end_effector_W,
)
from pliant.control.delta import forward_kinematics, inverse_kinematics, is_reachable
from pliant.control.frames import exp_so3
from pliant.control.params import default_params

P = default_params()
G = P.delta
p_BD, R_BD = P.mount.p_BD, P.mount.R_BD

small = st.floats(-0.03, 0.03)
ang = st.floats(-0.08, 0.08)
vec3 = st.tuples(small, small, small)
rot3 = st.tuples(ang, ang, ang)


@given(
    vec3,
    rot3,
    st.floats(-0.3, 0.3),
    st.floats(-0.5, 0.5),
    st.tuples(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02), st.floats(0.11, 0.16)),
)
def test_coupling_end_effector_stays_at_its_reference(dp, drot, pitch, yaw, p_DE_ref):
    p_ref = np.array([1.0, -2.0, -1.5])
    R_ref = exp_so3([0.0, pitch, 0.0]) @ exp_so3([0.0, 0.0, yaw])
    p = p_ref + np.array(dp)
    R = R_ref @ exp_so3(drot)
    target = compensated_arm_target(p_DE_ref, p, R, p_ref, R_ref, p_BD, R_BD)
    ik = inverse_kinematics(target, G)
    assume(ik.ok)
    # Drive the arm with the IK angles and read where the end effector really is (FK).
    p_DE = forward_kinematics(ik.theta, G).p_DE
    ee = end_effector_W(p, R, p_BD, R_BD, p_DE)
    ee_ref = end_effector_W(p_ref, R_ref, p_BD, R_BD, p_DE_ref)
    assert np.linalg.norm(ee - ee_ref) < 1e-9


def test_coupling_is_identity_without_error():
    R = exp_so3([0.1, 0.2, 0.3])
    p = np.array([0.5, 0.1, -1.0])
    ref = np.array([0.01, -0.01, 0.13])
    assert np.allclose(compensated_arm_target(ref, p, R, p, R, p_BD, R_BD), ref, atol=1e-15)


def test_coupling_translation_only_reduces_to_paper_form():
    R = exp_so3([0.0, 0.2, 0.1])
    p_ref = np.array([0.0, 0.0, -1.0])
    p = p_ref + [0.02, -0.01, 0.015]
    ref = np.array([0.0, 0.0, 0.13])
    e_p = R.T @ (p_ref - p)
    assert np.allclose(compensated_arm_target(ref, p, R, p_ref, R, p_BD, R_BD), ref + R_BD.T @ e_p)


def test_coupling_clamps_unreachable_targets_and_says_so():
    R = np.eye(3)
    p_ref = np.array([0.0, 0.0, -1.0])
    out = compensated_arm_target_clamped([0, 0, 0.19], p_ref + [-0.2, 0, 0], R, p_ref, R, p_BD, R_BD, G)
    assert out.clamped and out.error_m > 0.1
    assert is_reachable(out.p_DE, G)
    ok = compensated_arm_target_clamped([0, 0, 0.13], p_ref, R, p_ref, R, p_BD, R_BD, G)
    assert not ok.clamped and ok.error_m == 0.0


@given(
    st.floats(-0.3, 0.3),
    st.floats(-3.2, 3.2),
    st.floats(0.09, 0.19),
    st.floats(0.09, 0.19),
    st.tuples(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02)),
)
def test_coupling_body_keeping_end_effector_keeps_it_when_the_arm_height_changes(pitch, yaw, z0, z1, xy):
    """A stiffness change (the arm's height from z0 to z1): the body moves, the end effector not."""
    p_WB = np.array([0.4, -0.2, -1.0])
    R = exp_so3([0.0, pitch, 0.0]) @ exp_so3([0.0, 0.0, yaw])
    a, b = (xy[0], xy[1], z0), (xy[0], xy[1], z1)
    q = body_keeping_end_effector(p_WB, R, R_BD, a, b)
    before = end_effector_W(p_WB, R, p_BD, R_BD, a)
    after = end_effector_W(q, R, p_BD, R_BD, b)
    assert np.linalg.norm(after - before) < 1e-12
    assert abs(np.linalg.norm(q - p_WB) - abs(z1 - z0)) < 1e-12  # the body moves by the arm's change
