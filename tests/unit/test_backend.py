import math

import pytest

from pliant.control.errors import InvalidInputError
from pliant.control.params import default_params
from pliant.hardware.backend import ActuatorCommand, PoseSetpoint, validate_joint_targets

V = default_params().vehicle
G = default_params().delta


def _ok(**kw):
    base = dict(T12=10.0, T34=10.0, T5=0.5, alpha0=0.1, alpha1=-0.1)
    base.update(kw)
    return ActuatorCommand(**base).validated(V.group_thrust_max, V.tail_thrust_max, V.tilt_max)


def test_backend_actuator_command_accepts_feasible_values():
    assert _ok().T12 == 10.0


@pytest.mark.parametrize(
    "bad",
    [dict(T12=math.nan), dict(T34=math.inf), dict(T12=-1.0), dict(T12=1e3), dict(T5=-1e3), dict(alpha0=2.0)],
)
def test_backend_actuator_command_rejects_unsafe_values(bad):
    with pytest.raises(InvalidInputError):
        _ok(**bad)


def test_backend_joint_targets_are_checked_against_limits():
    assert validate_joint_targets((0.1, 0.2, 0.3), G.theta_min, G.theta_max) == (0.1, 0.2, 0.3)
    for bad in [(math.nan, 0.1, 0.1), (-0.5, 0.1, 0.1), (0.1, 0.1, 2.0)]:
        with pytest.raises(InvalidInputError):
            validate_joint_targets(bad, G.theta_min, G.theta_max)
    with pytest.raises(InvalidInputError):
        validate_joint_targets((0.1, 0.2), G.theta_min, G.theta_max)


def test_backend_pose_setpoint_rejects_nan():
    with pytest.raises(InvalidInputError):
        PoseSetpoint((0.0, math.nan, -1.0), 0.0, 0.0).validated()
