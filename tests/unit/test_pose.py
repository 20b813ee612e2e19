import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pliant.control import _fast
from pliant.control.allocation import allocate_tuple, rotor_speeds, setpoint_of_u
from pliant.control.params import default_params
from pliant.control.pose import pose_tuple, pose_tuple_i

P = default_params()
big = st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False)
v3 = st.tuples(big, big, big)
quat = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(lambda q: sum(x * x for x in q) > 1e-2)


@given(v3, v3, quat, v3, v3, v3, v3, big, big, v3)
def test_pose_no_nan_or_inf_for_any_finite_input(p, v, q, w, p_ref, v_ref, a_ref, pitch, yaw, integ):
    n = math.sqrt(sum(x * x for x in q))
    R = _fast.quat_to_mat(tuple(x / n for x in q))
    pitch, yaw = math.fmod(pitch, 10.0), math.fmod(yaw, 10.0)
    wrench, f_c, Rd, e_p, e_R, iw = pose_tuple(
        p, v, R, w, p_ref, v_ref, a_ref, pitch, yaw, integ, 0.004, P.control, P.vehicle
    )
    for part in (wrench, f_c, Rd, e_p, e_R, iw):
        assert all(math.isfinite(x) for x in part)
    u, _ = allocate_tuple(wrench, P.vehicle)
    sp = setpoint_of_u(u, P.vehicle)
    assert all(math.isfinite(x) for x in (*sp, *rotor_speeds(sp[0], sp[1], sp[2], P.vehicle)))
    assert np.allclose(np.array(Rd).reshape(3, 3) @ np.array(Rd).reshape(3, 3).T, np.eye(3), atol=1e-9)


small = st.floats(-0.09, 0.09)  # inside integral_zone_m: the clip does not act


@given(
    st.tuples(small, small, small),
    st.floats(-3.2, 3.2),
    st.tuples(*[st.floats(-1, 1) for _ in range(3)]).filter(lambda d: sum(x * x for x in d) > 1e-2),
)
def test_pose_integral_held_along_a_direction_keeps_its_force_there_and_integrates_the_rest(e, yaw, d):
    """In contact (``hold_W``: the arm's axis), the position integral's force along the push holds
    still whatever the error, the heading and the gains' anisotropy, and the directions across it
    still integrate: the integral's force changes exactly as without the hold, less its part along
    ``K_i d``."""
    n = math.sqrt(sum(x * x for x in d))
    d_W = tuple(x / n for x in d)
    p = (0.0, 0.0, -1.0)
    p_ref = (p[0] + e[0], p[1] + e[1], p[2] + e[2])
    I0 = (0.0, 0.0, 0.0)  # the increments alone (no cancellation against a state)
    R = _fast.quat_to_mat((1.0, 0.0, 0.0, 0.0))
    z = (0.0, 0.0, 0.0)
    c = P.control
    ki = c.ki

    def step(hold):
        out = pose_tuple_i(p, z, R, z, p_ref, z, z, 0.0, yaw, I0, z, 0.004, c, P.vehicle, hold_W=hold)
        return out[5]

    free, held = step(z), step(d_W)
    cy, sy = math.cos(yaw), math.sin(yaw)
    d_H = (cy * d_W[0] + sy * d_W[1], -sy * d_W[0] + cy * d_W[1], d_W[2])
    dF_held = [ki[i] * (held[i] - I0[i]) for i in range(3)]  # the integral's force change, in H
    assert abs(sum(dF_held[i] * d_H[i] for i in range(3))) < 1e-12
    # the rest integrates: the held increment is the free one less its part along u = K_i d
    u = [ki[i] * d_H[i] for i in range(3)]
    dI_free = [free[i] - I0[i] for i in range(3)]
    k = sum(dI_free[i] * u[i] for i in range(3)) / sum(x * x for x in u)
    want = [dI_free[i] - k * u[i] for i in range(3)]
    got = [held[i] - I0[i] for i in range(3)]
    n2 = sum(x * x for x in want)
    if n2 > 1e-24:
        # scaled down as a whole (never clipped per axis) when a component leaves integral_zone_m
        s = sum(got[i] * want[i] for i in range(3)) / n2
        full = max(abs(x) for x in want) <= c.integral_zone_m * 0.004
        assert s == pytest.approx(1.0, abs=1e-9) if full else 0.0 < s <= 1.0
        for i in range(3):
            assert got[i] == pytest.approx(s * want[i], abs=1e-12)
    # no hold: unchanged (the controller of every flight without contact)
    assert step(z) == pose_tuple(p, z, R, z, p_ref, z, z, 0.0, yaw, I0, 0.004, c, P.vehicle)[5]
