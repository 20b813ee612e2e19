import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from pliant.control import _fast
from pliant.control.allocation import allocate_tuple, rotor_speeds, setpoint_of_u
from pliant.control.params import default_params
from pliant.control.pose import pose_tuple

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
