import math

import numpy as np
import pytest

from pliant.control.dynamics import (
    RigidBodyState,
    angular_momentum_W,
    derivatives,
    kinetic_energy,
    step,
)
from pliant.control.errors import InvalidInputError
from pliant.control.frames import is_rotation
from pliant.control.params import default_params

V = default_params().vehicle


def test_dynamics_free_fall_in_ned_goes_down():
    s = RigidBodyState.hover([0, 0, -10.0])
    for _ in range(1000):
        s = step(s, np.zeros(3), np.zeros(3), V, 0.001)
    assert s.v_WB[2] == pytest.approx(V.gravity, rel=1e-9)
    assert s.p_WB[2] == pytest.approx(-10.0 + 0.5 * V.gravity, abs=0.01)


def test_dynamics_hover_thrust_balances_gravity():
    s = RigidBodyState.hover()
    for _ in range(1000):
        s = step(s, [0, 0, -V.weight_N], np.zeros(3), V, 0.001)
    assert np.allclose(s.p_WB, [0, 0, -1.0], atol=1e-12)


def test_dynamics_body_force_is_rotated_into_world():
    # pitched nose-up by 90 deg, body -z points south (world -x): thrust accelerates it south
    q = np.array([math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0])
    s = RigidBodyState.hover([0, 0, 0], q)
    _, vd, _, _ = derivatives(s, [0, 0, -1.0], np.zeros(3), V)
    assert vd[0] == pytest.approx(-1.0 / V.mass)


def test_dynamics_torque_free_rotation_keeps_energy_and_momentum():
    s = RigidBodyState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.array([0.3, 4.0, 0.2]))
    e0, h0 = kinetic_energy(s, V), angular_momentum_W(s, V)
    for _ in range(2000):
        s = step(s, np.zeros(3), np.zeros(3), V, 0.0005)
    # gravity adds only translational energy: 1/2 m (g t)^2 after t = 1 s of free fall
    rot = kinetic_energy(s, V) - 0.5 * V.mass * float(s.v_WB @ s.v_WB)
    assert rot == pytest.approx(e0, rel=5e-3)
    assert np.allclose(angular_momentum_W(s, V), h0, rtol=5e-3, atol=1e-4)
    assert is_rotation(s.R_WB, tol=1e-9)


def test_dynamics_rejects_bad_input():
    s = RigidBodyState.hover()
    with pytest.raises(InvalidInputError):
        step(s, [math.nan, 0, 0], np.zeros(3), V, 0.001)
    with pytest.raises(InvalidInputError):
        step(s, np.zeros(3), np.zeros(3), V, -0.001)
