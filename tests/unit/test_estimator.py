import numpy as np

from pliant.control.dynamics import RigidBodyState, step
from pliant.control.estimator import WrenchEstimate, update_wrench_estimate
from pliant.control.params import default_params

V = default_params().vehicle


def test_estimator_converges_to_a_constant_external_wrench():
    s = RigidBodyState.hover()
    f_cmd = np.array([0.0, 0.0, -V.weight_N])
    tau_cmd = np.zeros(3)
    f_ext = np.array([1.5, -0.8, 0.5])
    tau_ext = np.array([0.02, -0.01, 0.03])
    est = WrenchEstimate.zero()
    dt = 0.001
    for _ in range(2000):
        R_applied = s.R_WB  # the attitude the command acted at over the step
        s = step(s, f_cmd, tau_cmd, V, dt, f_ext_W=f_ext, tau_ext_B=tau_ext)
        est = update_wrench_estimate(est, s.v_WB, R_applied, s.w_B, f_cmd, tau_cmd, V, dt)
    assert np.allclose(est.f_ext_W, f_ext, atol=0.02)
    assert np.allclose(est.tau_ext_B, tau_ext, atol=2e-3)


def test_estimator_is_zero_without_disturbance():
    s = RigidBodyState.hover()
    f_cmd = np.array([0.0, 0.0, -V.weight_N])
    est = WrenchEstimate.zero()
    for _ in range(500):
        s = step(s, f_cmd, np.zeros(3), V, 0.001)
        est = update_wrench_estimate(est, s.v_WB, s.R_WB, s.w_B, f_cmd, np.zeros(3), V, 0.001)
    assert np.abs(est.f_ext_W).max() < 1e-9


def test_estimator_force_in_delta_frame():
    P = default_params()
    est = WrenchEstimate(np.array([-3.0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3), True)
    # a surface ahead pushes the body backwards: in D that is -z_D (towards the base)
    assert np.allclose(est.f_ext_D(np.eye(3), P.mount.R_BD), [0, 0, -3.0])
