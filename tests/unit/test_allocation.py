"""Actuator allocation, checked against an oracle written here from the robot's geometry.

The oracle (:func:`physics_wrench`) does not use the allocation matrix A of the paper: it sums, rotor
by rotor, the thrust vector of each (tilted) rotor, its moment about the centre of mass and the
reaction (drag) torque of its spin. Body frame B is FRD (x forward, y right, z down), all rotors lie
in the plane z_B = 0 through the CoM (``VehicleParams``), and a rotor's thrust for positive speed
points along -z_B (up) before tilting:

* group 12 (rotors 1, 2, coaxial) at ``(0, -l1, 0)`` (left), tilted by ``alpha1`` about the left arm's
  outward axis ``-y_B``;
* group 34 (rotors 3, 4, coaxial) at ``(0, +l1, 0)`` (right), tilted by ``alpha0`` about the right
  arm's outward axis ``+y_B``. The two tilt servos are mounted mirror-image, so a positive angle
  on both turns the two thrusts opposite ways in x (ERRATA 1: ``f_x = u0 - u2``);
* the tail rotor 5 at ``(-l2, 0, 0)``, never tilted, bidirectional: thrust ``k_f_rear w5 |w5|``
  along -z_B (a negative ``w5`` pushes down).

Per rotor, thrust ``k w |w|``; the drag (reaction) torque on the body is ``-spin * c * k w |w| n``
where ``n`` is the rotor's thrust axis, ``c`` its drag-to-thrust ratio (m) and ``spin = +1`` when
the rotor turns counter-clockwise about ``n`` (its angular velocity is ``spin * w * n``). The
two rotors of a coaxial group counter-rotate at the same speed (``spin`` +1 and -1), so their drag
torques cancel whatever their tilt and whatever ``c`` is (a deliberately different ``C_MAIN`` is
used to show it). The tail rotor turns with ``spin = -1``: pushing up (``n = -z_B``), its angular
velocity points down (+z_B, clockwise seen from above), so its reaction on the body is
counter-clockwise seen from above, a negative yaw torque ``-k_d T5`` (the sign the paper prints in
A; a propeller of the other hand would flip the sign of ``k_d``).

Wrench order as the allocation's: ``[f_x, f_z, tau_x, tau_y, tau_z]`` (the sixth component, f_y, is
zero by construction and is checked).
"""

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
    wrench_of_actuators,
)
from pliant.control.errors import InvalidInputError
from pliant.control.params import default_params

V = default_params().vehicle
TG = V.group_thrust_max
T5 = V.tail_thrust_max
W = V.weight_N
C_MAIN = 0.023  # m, main-rotor drag-to-thrust ratio: any value, the coaxial pairs cancel it

# --- the oracle ---------------------------------------------------------------------------------


def _rot(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues), written out here on purpose."""
    a = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


UP_B = np.array([0.0, 0.0, -1.0])  # an untilted rotor's thrust axis: -z_B in FRD


def _rotors(
    sp: ActuatorSetpoint, c_main: float = C_MAIN
) -> list[tuple[np.ndarray, np.ndarray, float, float, float, float]]:
    """(position, thrust axis, thrust coefficient, speed, spin, drag ratio) of rotors 1..5."""
    l1, l2 = V.l1, V.l2
    n12 = _rot((0.0, -1.0, 0.0), sp.alpha1) @ UP_B
    n34 = _rot((0.0, 1.0, 0.0), sp.alpha0) @ UP_B
    left, right, tail = np.array([0.0, -l1, 0.0]), np.array([0.0, l1, 0.0]), np.array([-l2, 0.0, 0.0])
    w = sp.omega
    return [
        (left, n12, V.k_f, w[0], +1.0, c_main),
        (left, n12, V.k_f, w[1], -1.0, c_main),
        (right, n34, V.k_f, w[2], +1.0, c_main),
        (right, n34, V.k_f, w[3], -1.0, c_main),
        (tail, UP_B, V.k_f_rear, w[4], -1.0, V.k_d),
    ]


def physics_wrench6(sp: ActuatorSetpoint, c_main: float = C_MAIN) -> np.ndarray:
    """Body force and torque (6,) ``[f_x, f_y, f_z, tau_x, tau_y, tau_z]`` from the rotor speeds and
    tilts of ``sp``, rotor by rotor (see the module docstring)."""
    f = np.zeros(3)
    tau = np.zeros(3)
    for r, n, k, w, spin, c in _rotors(sp, c_main):
        thrust = k * w * abs(w)  # signed: the tail pushes down when it spins backwards
        f += thrust * n
        tau += np.cross(r, thrust * n) - spin * c * thrust * n
    return np.concatenate([f, tau])


def physics_wrench(sp: ActuatorSetpoint) -> np.ndarray:
    """The oracle in the allocation's order (5,) ``[f_x, f_z, tau_x, tau_y, tau_z]``."""
    f = physics_wrench6(sp)
    assert abs(f[1]) < 1e-9, f  # no actuator makes a lateral force
    return f[[0, 2, 3, 4, 5]]


def _setpoint(T12: float, T34: float, T5_: float, a0: float, a1: float) -> ActuatorSetpoint:
    """Actuators as the oracle needs them (rotor speeds from the thrusts, eq. motor_relation)."""
    w12, w34 = math.sqrt(T12 / (2 * V.k_f)), math.sqrt(T34 / (2 * V.k_f))
    w5 = math.copysign(math.sqrt(abs(T5_) / V.k_f_rear), T5_)
    return ActuatorSetpoint(T12, T34, T5_, a0, a1, np.array([w12, w12, w34, w34, w5]))


def _close(a, b, tol=1e-9):  # noqa: ANN001, ANN202
    return np.allclose(np.asarray(a), np.asarray(b), rtol=0.0, atol=tol)


def _check_reproduces(w) -> ActuatorSetpoint:  # noqa: ANN001
    sp = allocate(w, V)
    assert not sp.saturated, (w, sp.limited)
    got = physics_wrench(sp)
    assert _close(got, w, 1e-9), (w, got)
    # The rotor speeds are the ones that make the group thrusts (two rotors per group).
    assert sp.T12 == pytest.approx(2 * V.k_f * sp.omega[0] ** 2, rel=1e-12, abs=1e-12)
    assert sp.T34 == pytest.approx(2 * V.k_f * sp.omega[2] ** 2, rel=1e-12, abs=1e-12)
    return sp


# --- random feasible wrenches: drawn as actuator states, pushed through the oracle -----------------

# Strictly inside every limit (the allocation may saturate exactly on a boundary); T >= 0.5 N so the
# tilt of a group is well defined.
actuator_states = st.tuples(
    st.floats(0.5, 0.98 * TG),
    st.floats(0.5, 0.98 * TG),
    st.floats(-0.98 * T5, 0.98 * T5),
    st.floats(-0.98 * V.tilt_max, 0.98 * V.tilt_max),
    st.floats(-0.98 * V.tilt_max, 0.98 * V.tilt_max),
)


@given(actuator_states)
def test_allocation_reproduces_every_feasible_wrench_by_rotor_physics(state):
    """Any wrench the rotors can make (generated by the oracle from actuators within their limits):
    the allocation's commands make exactly it, rotor by rotor, and, since A is invertible, they are
    the actuators that generated it."""
    w = physics_wrench(_setpoint(*state))
    sp = _check_reproduces(w)
    assert (sp.T12, sp.T34, sp.T5, sp.alpha0, sp.alpha1) == pytest.approx(state, rel=1e-7, abs=1e-7)


@given(actuator_states)
def test_allocation_forward_map_is_the_rotor_physics(state):
    """``wrench_of_actuators`` (what the simulator flies) agrees with the oracle: the simulator does
    not share a sign error with the allocation."""
    assert _close(wrench_of_actuators(*state, V), physics_wrench(_setpoint(*state)), 1e-9)


@given(actuator_states, st.floats(0.0, 0.2))
def test_coaxial_drag_cancels_whatever_the_ratio(state, c_main):
    """The main rotors' drag never reaches the body wrench (the pairs counter-rotate at one speed)."""
    sp = _setpoint(*state)
    assert _close(physics_wrench6(sp, c_main), physics_wrench6(sp, 0.0), 1e-9)


# --- named single-axis cases, signs derived by hand -------------------------------------------------
#
# Hover adds f_z = -W (thrust up, -z_B) to every case below so both groups carry thrust; each row
# then asks for one more wrench component. From the oracle (r x F per group; n12 = (sin a1, 0,
# -cos a1), n34 = (-sin a0, 0, -cos a0); tail drag -k_d T5 about z):
#   f_x   =  T12 sin a1 - T34 sin a0
#   f_z   = -T12 cos a1 - T34 cos a0 - T5
#   tau_x =  l1 (T12 cos a1 - T34 cos a0)
#   tau_y = -l2 T5
#   tau_z =  l1 (T12 sin a1 + T34 sin a0) - k_d T5
#
# * +f_x (push forward): tau_y = 0 -> T5 = 0; tau_z = 0 and f_x > 0 -> T12 sin a1 = -T34 sin a0 > 0;
#   tau_x = 0 -> equal vertical parts, so equal thrusts: a1 > 0 (left group leans forward), a0 = -a1
#   (right group leans forward too: its positive angle leans back), T12 = T34 = hypot(f_x, W) / 2.
# * -f_x: the mirror image, a1 < 0, a0 = -a1 > 0.
# * +tau_z (yaw right, nose towards +y): the left group must push forward and the right group back:
#   a1 > 0 and a0 > 0 (the same sign, opposite directions), equal thrusts, T5 = 0,
#   tan a = tau_z / (l1 W).
# * -tau_z: a1 < 0 and a0 < 0.
# * +tau_x (roll right, right side down): more thrust on the left group: T12 > T34,
#   T12 - T34 = tau_x / l1, no tilt, T5 = 0.
# * +tau_y (nose up): the tail pushes down, T5 = -tau_y / l2 < 0, its rotor spins backwards (w5 < 0);
#   the groups carry W - T5 = W + tau_y / l2 between them; the tail's drag -k_d T5 > 0 is cancelled
#   by tilting both groups to a small negative yaw: a0 = a1 < 0 with l1 (T12 + T34) sin a = k_d T5.
# * -tau_y (nose down): the tail pushes up, T5 > 0, w5 > 0, the groups carry less, a0 = a1 > 0.

FX, TAU = 4.0, 0.5
NAMED = {
    "+f_x": [FX, -W, 0, 0, 0],
    "-f_x": [-FX, -W, 0, 0, 0],
    "+tau_z": [0, -W, 0, 0, TAU],
    "-tau_z": [0, -W, 0, 0, -TAU],
    "+tau_x": [0, -W, TAU, 0, 0],
    "+tau_y": [0, -W, 0, TAU, 0],
    "-tau_y": [0, -W, 0, -TAU, 0],
}


def test_allocation_hover_is_level_and_shared():
    sp = _check_reproduces([0, -W, 0, 0, 0])
    assert sp.T12 == pytest.approx(W / 2) and sp.T34 == pytest.approx(W / 2)
    assert sp.T5 == pytest.approx(0.0, abs=1e-12)
    assert sp.alpha0 == pytest.approx(0.0) and sp.alpha1 == pytest.approx(0.0)
    assert sp.omega[:4] == pytest.approx([hover_rotor_speed(V)] * 4)
    assert hover_rotor_speed(V) == pytest.approx(778.0, abs=1.0)


def test_allocation_forward_force_leans_both_groups_forward():
    for sign in (1.0, -1.0):
        sp = _check_reproduces(NAMED["+f_x" if sign > 0 else "-f_x"])
        assert math.copysign(1.0, sp.alpha1) == sign and sp.alpha0 == pytest.approx(-sp.alpha1)
        assert sp.alpha1 == pytest.approx(sign * math.atan(FX / W))
        assert sp.T12 == pytest.approx(math.hypot(FX, W) / 2) and sp.T34 == pytest.approx(sp.T12)
        assert sp.T5 == pytest.approx(0.0, abs=1e-12)


def test_allocation_yaw_tilts_the_groups_opposite_ways():
    for sign in (1.0, -1.0):
        sp = _check_reproduces(NAMED["+tau_z" if sign > 0 else "-tau_z"])
        assert math.copysign(1.0, sp.alpha1) == sign and math.copysign(1.0, sp.alpha0) == sign
        assert sp.alpha0 == pytest.approx(sp.alpha1)
        assert sp.alpha1 == pytest.approx(sign * math.atan(TAU / (V.l1 * W)))
        assert sp.T12 == pytest.approx(sp.T34)
        assert sp.T5 == pytest.approx(0.0, abs=1e-12)
        # Physically: the left group's thrust leans forward for a right yaw, the right group's back.
        n12, n34 = _rotors(sp)[0][1], _rotors(sp)[2][1]
        assert math.copysign(1.0, n12[0]) == sign and math.copysign(1.0, n34[0]) == -sign


def test_allocation_roll_loads_the_left_group():
    sp = _check_reproduces(NAMED["+tau_x"])
    assert sp.T12 > sp.T34
    assert sp.T12 - sp.T34 == pytest.approx(TAU / V.l1)
    assert sp.alpha0 == pytest.approx(0.0, abs=1e-12) and sp.alpha1 == pytest.approx(0.0, abs=1e-12)
    assert sp.T5 == pytest.approx(0.0, abs=1e-12)


def test_allocation_pitch_uses_the_tail_and_cancels_its_drag():
    for sign in (1.0, -1.0):
        sp = _check_reproduces(NAMED["+tau_y" if sign > 0 else "-tau_y"])
        assert sp.T5 == pytest.approx(-sign * TAU / V.l2)
        assert math.copysign(1.0, sp.omega[4]) == -sign  # nose up: the tail spins backwards
        vertical = sp.T12 * math.cos(sp.alpha1) + sp.T34 * math.cos(sp.alpha0)
        assert vertical == pytest.approx(W + sign * TAU / V.l2, rel=1e-9)
        # The tail's drag yaw is cancelled by the groups: same-sign tilts, opposite to the pitch.
        assert math.copysign(1.0, sp.alpha0) == -sign and sp.alpha0 == pytest.approx(sp.alpha1)
        expect = math.asin(V.k_d * sp.T5 / (V.l1 * (sp.T12 + sp.T34)))
        assert sp.alpha1 == pytest.approx(expect, rel=1e-6)


def test_allocation_matches_the_matrix_of_errata():
    """The closed form equals a numpy solve of the printed A (ERRATA 1): a second check of the
    inversion itself (the oracle above checks A's signs)."""
    l1, l2, kd = V.l1, V.l2, V.k_d
    A = np.array(
        [[1, 0, -1, 0, 0], [0, -1, 0, -1, -1], [0, l1, 0, -l1, 0], [0, 0, 0, 0, -l2], [l1, 0, l1, 0, -kd]],
        dtype=float,
    )
    w = np.array([2.0, -20.0, 0.3, -0.4, 0.2])
    u = np.linalg.solve(A, w)
    sp = allocate(w, V)
    assert sp.T12 == pytest.approx(math.hypot(u[0], u[1]))
    assert sp.alpha1 == pytest.approx(math.atan2(u[0], u[1]))
    assert sp.T34 == pytest.approx(math.hypot(u[2], u[3]))
    assert sp.alpha0 == pytest.approx(math.atan2(u[2], u[3]))
    assert sp.T5 == pytest.approx(u[4])


wrenches = st.tuples(
    st.floats(-30, 30), st.floats(-60, 5), st.floats(-5, 5), st.floats(-5, 5), st.floats(-3, 3)
)


@given(wrenches)
def test_allocation_reports_the_wrench_it_makes(w):
    """Feasible or not, ``sp.wrench`` and ``wrench_of`` are what the rotors make (oracle)."""
    sp = allocate(w, V)
    assert _close(sp.wrench, physics_wrench(sp), 1e-9)
    assert _close(wrench_of(sp, V), physics_wrench(sp), 1e-9)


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
    w = [80.0, -W, 0.2, 0.1, 0.05]
    sp = allocate(w, V)
    assert sp.saturated and sp.limited == ("f_x",)
    got = physics_wrench(sp)
    assert got[1:] == pytest.approx(w[1:], abs=1e-9)  # thrust and attitude kept
    assert 0 < got[0] < 80.0  # as much forward force as is left


def test_allocation_saturation_keeps_thrust_over_torque():
    w = [0.0, -40.0, 8.0, 0.0, 0.0]  # near max thrust with a large roll torque
    sp = allocate(w, V)
    got = physics_wrench(sp)
    assert "roll_pitch" in sp.limited
    assert got[1] == pytest.approx(-40.0)
    assert 0 < got[2] < 8.0


def test_allocation_clips_impossible_thrust():
    sp = allocate([0, -100.0, 0, 0, 0], V)
    assert sp.limited[0] == "thrust"
    assert physics_wrench(sp)[1] == pytest.approx(-2 * TG, rel=1e-6)
    sp = allocate([0, 10.0, 0, 0, 0], V)  # asks to be pushed down
    assert physics_wrench(sp)[1] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("bad", [[math.nan, 0, 0, 0, 0], [0, math.inf, 0, 0, 0], [1, 2, 3], "x"])
def test_allocation_rejects_invalid_input(bad):
    with pytest.raises(InvalidInputError):
        allocate(bad, V)


def test_allocation_max_thrust_matches_paper():
    assert max_thrust_N(V) == pytest.approx(47.6, abs=0.05)
    assert isinstance(allocate([0, -10, 0, 0, 0], V), ActuatorSetpoint)
