import math
import re

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from pliant.control.delta import (
    IK_LIMITS,
    IK_REACH,
    DeltaGeometry,
    clamp_to_workspace,
    forward_kinematics,
    home_position,
    inverse_kinematics,
    is_reachable,
    jacobian,
    on_axis_height_range,
    workspace_margins,
)
from pliant.control.errors import InvalidInputError
from pliant.control.params import default_params

G = default_params().delta
LO, HI = G.theta_min, G.theta_max

thetas = st.tuples(*[st.floats(LO, HI, allow_nan=False) for _ in range(3)])
finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
any_float = st.floats(allow_nan=True, allow_infinity=True)


def _leg_closure(theta, p, g=G):
    """Independent check of the closure: |ankle - knee| equals the origami distal length."""
    out = []
    for phi, th in zip(g.leg_angles, theta, strict=True):
        c, s = math.cos(phi), math.sin(phi)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        knee = Rz @ [0, g.r_D + g.l_p * math.cos(th), g.l_p * math.sin(th)]
        ankle = p + Rz @ [0, g.r_E, 0]
        p_par = (Rz.T @ p)[0]
        l_d = math.sqrt(p_par**2 + (math.sqrt(g.l_m**2 - p_par**2) + 2 * g.l_e) ** 2)
        out.append(np.linalg.norm(ankle - knee) - l_d)
    return np.array(out)


def test_delta_on_axis_range_matches_errata():
    lo, hi = on_axis_height_range(G)
    assert lo == pytest.approx(0.0765, abs=5e-4)
    assert hi == pytest.approx(0.1979, abs=5e-4)


@pytest.mark.parametrize("z_mm, theta_deg", [(80, 3.0), (195, 84.0)])
def test_delta_on_axis_angles_match_errata(z_mm, theta_deg):
    r = inverse_kinematics([0, 0, z_mm / 1000], G)
    assert r.ok
    assert np.degrees(r.theta) == pytest.approx([theta_deg] * 3, abs=0.5)


def test_delta_ik_is_knee_outward_branch():
    r = inverse_kinematics([0.01, 0.02, 0.15], G)
    assert r.ok
    for th in r.theta:
        # knee outward: knee radius larger than hip radius
        assert G.r_D + G.l_p * math.cos(th) > G.r_D
    assert np.abs(_leg_closure(r.theta, np.array([0.01, 0.02, 0.15]))).max() < 1e-12


def _angle_error_extended(theta, p, g=G):
    """Each leg's angle error (rad) in extended precision, from the geometry, not the IK's formula:
    the closure residual |ankle - knee|^2 - l_d^2 over its derivative in theta."""
    L = np.longdouble
    out = []
    px, py, pz = (L(v) for v in p)
    lp, rD, rE, lm, le = (L(v) for v in (g.l_p, g.r_D, g.r_E, g.l_m, g.l_e))
    for phi, th in zip(g.leg_angles, theta, strict=True):
        c, s = np.cos(L(phi)), np.sin(L(phi))
        x, y = c * px + s * py, -s * px + c * py  # leg frame
        ct, st_ = np.cos(L(th)), np.sin(L(th))
        dy, dz = y + rE - rD - lp * ct, pz - lp * st_  # knee -> ankle
        l_d2 = x * x + (np.sqrt(lm * lm - x * x) + 2 * le) ** 2
        res = x * x + dy * dy + dz * dz - l_d2
        d_res = 2 * dy * lp * st_ - 2 * dz * lp * ct
        out.append(float(abs(res / d_res)))
    return np.array(out)


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason="needs an extended-precision longdouble")
@pytest.mark.parametrize("batch", [False, True], ids=["scalar", "batch"])
def test_delta_ik_keeps_full_precision_near_the_axis(batch):
    # Near the axis the printed root's numerator and denominator both cancel to ~1e-6 of their terms
    # (found by the batch-equals-scalar property, 1.3e-12 rad apart at (0.2 mm, 0, 130.6 mm)); the
    # conjugate form leaves 1.0e-15 rad on these points. Bound 1e-13: 100x that, and 100x under what
    # the printed form gave near the axis (up to 1.2e-11).
    rng = np.random.default_rng(7)
    pts = np.column_stack(
        [rng.uniform(-1e-3, 1e-3, 400), rng.uniform(-1e-3, 1e-3, 400), rng.uniform(0.08, 0.195, 400)]
    )
    pts[0] = (0.000200825146707502, 0.0, 0.13056272889205217)
    res = inverse_kinematics(pts, G) if batch else None
    worst = 0.0
    for i, p in enumerate(pts):
        r = inverse_kinematics(p, G)
        assert r.ok
        th = res.theta[i] if res is not None else r.theta
        worst = max(worst, _angle_error_extended(th, p).max())
    assert worst < 1e-13


@given(thetas)
def test_delta_fk_then_ik_returns_the_angles(theta):
    fk = forward_kinematics(theta, G)
    assert fk.ok, fk.reason
    assert np.abs(_leg_closure(theta, fk.p_DE)).max() < 1e-10
    ik = inverse_kinematics(fk.p_DE, G)
    if not ik.ok:  # a joint exactly at a limit may round a hair outside it
        assert ik.code == IK_LIMITS
        return
    assert np.allclose(ik.theta, theta, atol=1e-8)


@given(thetas)
def test_delta_ik_then_fk_returns_the_point_to_1e_9_m(theta):
    p = forward_kinematics(theta, G).p_DE  # a point of the workspace
    ik = inverse_kinematics(p, G)
    assume(ik.ok)
    fk = forward_kinematics(ik.theta, G)
    assert fk.ok
    assert np.linalg.norm(fk.p_DE - p) < 1e-9


@given(st.lists(st.tuples(finite, finite, st.floats(-0.05, 0.3)), min_size=1, max_size=40))
def test_delta_batch_ik_equals_scalar_ik(points):
    P = np.array(points)
    batch = inverse_kinematics(P, G)
    for i, p in enumerate(P):
        one = inverse_kinematics(p, G)
        assert bool(batch.ok[i]) == one.ok
        assert batch.code[i] == one.code
        if one.ok:
            assert np.allclose(batch.theta[i], one.theta, atol=1e-12, rtol=0)


@given(st.tuples(any_float, any_float, any_float))
def test_delta_ik_never_returns_nan_or_raises(p):
    r = inverse_kinematics(np.array(p), G)
    assert np.all(np.isfinite(r.theta))
    if not r.ok:
        assert r.reason
    b = inverse_kinematics(np.array([p, p]), G)
    assert np.all(np.isfinite(b.theta))


def test_delta_ik_unreachable_is_a_reason_not_an_exception():
    far = inverse_kinematics([0, 0, 0.5], G)
    assert not far.ok and far.code == IK_REACH and "reach" in far.reason
    low = inverse_kinematics([0, 0, 0.06], G)
    assert not low.ok and low.code == IK_LIMITS and "joint limits" in low.reason
    nan = inverse_kinematics([math.nan, 0, 0.1], G)
    assert not nan.ok and "finite" in nan.reason
    with pytest.raises(InvalidInputError):
        inverse_kinematics([0, 0], G)


def test_delta_batch_reports_reasons():
    r = inverse_kinematics(np.array([[0, 0, 0.12], [0, 0, 0.5], [np.nan, 0, 0]]), G)
    assert r.ok.tolist() == [True, False, False]
    assert r.reason[0] == "" and "reach" in r.reason[1] and "finite" in r.reason[2]


@given(thetas)
def test_delta_jacobian_matches_finite_differences(theta):
    theta = np.clip(np.array(theta), LO + 1e-3, HI - 1e-3)
    J = jacobian(theta, G)
    h = 1e-6
    Jn = np.empty((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        Jn[:, j] = (forward_kinematics(theta + d, G).p_DE - forward_kinematics(theta - d, G).p_DE) / (2 * h)
    assert np.allclose(J, Jn, atol=1e-6)


def test_delta_origami_differs_from_classical_off_axis():
    # The configuration-dependent distal length matters: a classical delta would put the plate
    # elsewhere for the same angles.
    classical = DeltaGeometry(G.r_D, G.r_E, G.l_p, G.l_d_classical, 1e-9)
    th = inverse_kinematics([0.04, 0.0, 0.14], G).theta
    p_orig = forward_kinematics(th, G).p_DE
    p_class = forward_kinematics(th, classical).p_DE
    assert np.linalg.norm(p_orig - p_class) > 1e-3


@given(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.1, 0.4)))
def test_delta_clamp_gives_a_reachable_point(p):
    q, clamped = clamp_to_workspace(p, G)
    assert is_reachable(q, G)
    if not clamped:
        assert np.allclose(q, p)
    else:
        home = home_position(G)
        # on the segment home -> p
        d = np.asarray(p) - home
        t = np.dot(q - home, d) / np.dot(d, d)
        assert np.allclose(home + t * d, q, atol=1e-12)
        assert 0.0 <= t < 1.0


def test_delta_clamp_rejects_non_finite():
    with pytest.raises(InvalidInputError):
        clamp_to_workspace([math.nan, 0, 0.1], G)


def test_delta_margins_shrink_towards_limits():
    mid = workspace_margins(home_position(G), G)
    near = workspace_margins([0, 0, 0.197], G)
    assert mid.joint_limit_rad > near.joint_limit_rad > 0
    assert 0 < near.ik_singularity < mid.ik_singularity <= 1
    assert 0 < mid.parallel_singularity <= 1


def test_delta_geometry_validates():
    with pytest.raises(InvalidInputError):
        DeltaGeometry(-0.06, 0.02, 0.07, 0.11, 0.012)
    with pytest.raises(InvalidInputError):
        DeltaGeometry(0.06, 0.02, 0.07, 0.11, 0.012, theta_min=1.0, theta_max=0.5)


@given(thetas, st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5)))
def test_delta_statics_round_trip_and_virtual_work(theta, f):
    from pliant.control.delta import force_from_joint_torques, joint_torques_for_force

    theta = np.clip(np.array(theta), LO + 1e-2, HI - 1e-2)
    tau = joint_torques_for_force(theta, f, G)
    assert np.allclose(force_from_joint_torques(theta, tau, G), f, atol=1e-6)
    # virtual work: the servos' power balances the external force's: tau . dtheta = -F . dp
    J = jacobian(theta, G)
    assert np.allclose(tau, -J.T @ np.asarray(f), atol=1e-9)


def test_delta_ik_joint_limit_reason_gives_the_knee_outward_angle():
    """The joint-limit reason names the angle the leg would need: the knee-outward root that closes
    that leg's loop (the reason computes it with its own per-leg arithmetic, so it is checked here)."""
    p = (0.004, -0.003, 0.06)  # below the lowest reachable height: the hips past their limit
    low = inverse_kinematics(p, G)
    assert low.code == IK_LIMITS
    leg = int(re.search(r"leg (\d)", low.reason).group(1)) - 1
    th = math.radians(float(re.search(r"theta = (-?\d+\.\d+) deg", low.reason).group(1)))
    assert not G.theta_min <= th <= G.theta_max
    assert G.r_D + G.l_p * math.cos(th) > G.r_D  # knee outward
    theta = [th if i == leg else 0.0 for i in range(3)]
    assert _angle_error_extended(theta, p)[leg] < 2e-4  # the reason's 0.01 deg rounding: 8.7e-5 rad
