import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pliant.control.allocation import (
    ActuatorSetpoint,
    allocate,
    hover_rotor_speed,
    max_thrust_N,
    wrench_of,
)
from pliant.control.errors import InvalidInputError
from pliant.control.params import default_params

V = default_params().vehicle
TG = V.group_thrust_max
T5 = V.tail_thrust_max


def _u(w):
    """Reference A^-1 by numpy, from the matrix written out as in ERRATA 1."""
    l1, l2, kd = V.l1, V.l2, V.k_d
    A = np.array(
        [
            [1, 0, -1, 0, 0],
            [0, -1, 0, -1, -1],
            [0, l1, 0, -l1, 0],
            [0, 0, 0, 0, -l2],
            [l1, 0, l1, 0, -kd],
        ],
        dtype=float,
    )
    return np.linalg.solve(A, w), A


def _feasible(w):
    u, _ = _u(np.asarray(w))
    return (
        math.hypot(u[0], u[1]) <= TG
        and math.hypot(u[2], u[3]) <= TG
        and u[1] >= 0
        and u[3] >= 0
        and abs(u[4]) <= T5
    )


wrenches = st.tuples(
    st.floats(-30, 30), st.floats(-60, 5), st.floats(-5, 5), st.floats(-5, 5), st.floats(-3, 3)
)


def test_allocation_hover_is_level_and_shared():
    sp = allocate([0, -V.weight_N, 0, 0, 0], V)
    assert not sp.saturated
    assert sp.T12 == pytest.approx(V.weight_N / 2)
    assert sp.T34 == pytest.approx(V.weight_N / 2)
    assert sp.T5 == pytest.approx(0.0, abs=1e-12)
    assert sp.alpha0 == pytest.approx(0.0) and sp.alpha1 == pytest.approx(0.0)
    assert sp.omega[:4] == pytest.approx([hover_rotor_speed(V)] * 4)
    assert hover_rotor_speed(V) == pytest.approx(778.0, abs=1.0)


def test_allocation_matches_the_matrix_of_errata():
    w = np.array([2.0, -20.0, 0.3, -0.4, 0.2])
    u, A = _u(w)
    sp = allocate(w, V)
    assert sp.T12 == pytest.approx(math.hypot(u[0], u[1]))
    assert sp.alpha1 == pytest.approx(math.atan2(u[0], u[1]))
    assert sp.T34 == pytest.approx(math.hypot(u[2], u[3]))
    assert sp.alpha0 == pytest.approx(math.atan2(u[2], u[3]))
    assert sp.T5 == pytest.approx(u[4])


def test_allocation_signs_are_physical():
    # positive pitch torque (nose up in FRD) needs the tail to push up
    sp = allocate([0, -V.weight_N, 0, 0.5, 0], V)
    assert wrench_of(sp, V)[3] == pytest.approx(0.5)
    assert sp.T5 == pytest.approx(-0.5 / V.l2)
    assert sp.omega[4] < 0  # bidirectional tail spins backwards for negative thrust
    # positive roll torque (right side down) needs more thrust on the left group 12 (y = -l1)
    sp = allocate([0, -V.weight_N, 0.5, 0, 0], V)
    assert sp.T12 > sp.T34
    # forward force tilts group 12 forward and group 34 the mirrored way
    sp = allocate([4.0, -V.weight_N, 0, 0, 0], V)
    assert sp.alpha1 > 0 and sp.alpha0 < 0


@given(wrenches)
def test_allocation_round_trip_for_feasible_wrenches(w):
    sp = allocate(w, V)
    if _feasible(w):
        assert not sp.saturated
        assert np.allclose(wrench_of(sp, V), w, atol=1e-9)
    assert np.allclose(wrench_of(sp, V), sp.wrench, atol=1e-9)


@given(st.tuples(*[st.floats(-1e308, 1e308) for _ in range(5)]))
def test_allocation_output_is_finite_and_within_limits(w):
    sp = allocate(w, V)
    vals = [sp.T12, sp.T34, sp.T5, sp.alpha0, sp.alpha1, *sp.omega.tolist()]
    assert all(math.isfinite(x) for x in vals)
    assert sp.T12 <= TG * (1 + 1e-6) and sp.T34 <= TG * (1 + 1e-6)
    assert abs(sp.T5) <= T5 * (1 + 1e-6)
    assert abs(sp.alpha0) <= V.tilt_max + 1e-9 and abs(sp.alpha1) <= V.tilt_max + 1e-9
    assert np.all(np.abs(sp.omega) <= V.omega_max * (1 + 1e-6))


def test_allocation_saturation_gives_up_fx_first():
    # Hover thrust and a small attitude torque, with an impossible forward force.
    w = [80.0, -V.weight_N, 0.2, 0.1, 0.05]
    sp = allocate(w, V)
    assert sp.saturated and sp.limited == ("f_x",)
    got = wrench_of(sp, V)
    assert got[1:] == pytest.approx(w[1:], abs=1e-9)  # thrust and attitude kept
    assert 0 < got[0] < 80.0  # as much forward force as is left


def test_allocation_saturation_keeps_thrust_over_torque():
    w = [0.0, -40.0, 8.0, 0.0, 0.0]  # near max thrust with a large roll torque
    sp = allocate(w, V)
    got = wrench_of(sp, V)
    assert "roll_pitch" in sp.limited
    assert got[1] == pytest.approx(-40.0)
    assert 0 < got[2] < 8.0


def test_allocation_clips_impossible_thrust():
    sp = allocate([0, -100.0, 0, 0, 0], V)
    assert sp.limited[0] == "thrust"
    assert wrench_of(sp, V)[1] == pytest.approx(-2 * TG, rel=1e-6)
    sp = allocate([0, 10.0, 0, 0, 0], V)  # asks to be pushed down
    assert wrench_of(sp, V)[1] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("bad", [[math.nan, 0, 0, 0, 0], [0, math.inf, 0, 0, 0], [1, 2, 3], "x"])
def test_allocation_rejects_invalid_input(bad):
    with pytest.raises(InvalidInputError):
        allocate(bad, V)


def test_allocation_max_thrust_matches_paper():
    assert max_thrust_N(V) == pytest.approx(47.6, abs=0.05)
    assert isinstance(allocate([0, -10, 0, 0, 0], V), ActuatorSetpoint)
