"""The simulator, closed loop, driven through the backend interfaces."""

import math

import numpy as np
import pytest

from pliant.control.delta import inverse_kinematics
from pliant.control.params import default_params
from pliant.hardware.backend import ActuatorCommand, ArmBackend, FlightBackend
from pliant.hardware.sim import SimArm, SimConfig, SimFlight, Simulator, Surface
from pliant.server.controller import Controller, Phase, Targets

P = default_params()


def _rig(cfg=None, targets=None):
    sim = Simulator(P, cfg or SimConfig())
    return sim, Controller(P, SimFlight(sim), SimArm(sim), targets or Targets())


def _fly(sim, ctl, seconds):
    for k in range(int(round(seconds / 0.001))):
        if k % 4 == 0:
            ctl.tick(0.004)
        sim.step()


def test_sim_is_deterministic_for_a_seed():
    def trace(seed):
        sim, ctl = _rig(SimConfig(seed=seed, gust_m_s=1.0))
        _fly(sim, ctl, 2.0)
        t = sim.truth()
        return (*t.p_WB, *t.q_WB, *t.theta)

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)


def hover_through_interfaces(flight: FlightBackend, arm: ArmBackend, step, seconds: float):
    """A minimal controller that only uses the backend interfaces (no simulator internals)."""
    from pliant.control.step import ControllerMemory, StepInput, control_step

    mem = ControllerMemory()
    th_target = tuple(inverse_kinematics([0.01, -0.01, 0.15], P.delta).theta.tolist())
    v = P.vehicle
    for _k in range(int(round(seconds / 0.004))):
        s = flight.read_state()
        a = arm.read_state()
        out, mem = control_step(
            StepInput(
                s.p_WB,
                s.v_WB,
                s.q_WB,
                s.w_B,
                a.theta,
                (0.0, 0.0, 0.0),
                (0.0, 0.0, -1.0),
                0.0,
                0.0,
                (0.01, -0.01, 0.15),
                compensate=False,
            ),
            mem,
            P,
            0.004,
        )
        flight.send_actuators(
            ActuatorCommand(out.T12, out.T34, out.T5, out.alpha0, out.alpha1).validated(
                v.group_thrust_max, v.tail_thrust_max, v.tilt_max
            )
        )
        arm.send_joint_targets(th_target)
        step(4)
    return flight.read_state(), arm.read_state(), th_target


def test_sim_driven_only_through_the_backend_interfaces():
    sim = Simulator(P, SimConfig(seed=1))
    flight, arm = SimFlight(sim), SimArm(sim)
    assert isinstance(flight, FlightBackend) and isinstance(arm, ArmBackend)

    def step(n):
        for _ in range(n):
            sim.step()

    s, a, th = hover_through_interfaces(flight, arm, step, 4.0)
    assert np.linalg.norm(np.array(s.p_WB) - [0, 0, -1.0]) < 0.02
    assert s.armed and not s.landed and 0.9 < s.battery_remaining < 1.0
    # the servos followed, to their 0.088 deg resolution
    assert np.allclose(a.theta, th, atol=math.radians(0.088))
    arm.set_torque(False)
    assert not arm.read_state().torque_enabled
    flight.kill()
    step(300)
    assert flight.read_state().v_WB[2] > 2.5  # falling freely (g t = 2.9 m/s)
    assert not flight.read_state().armed


def test_sim_actuators_have_lag_rate_and_range_limits():
    sim = Simulator(P, SimConfig(hold_body=True))
    v = P.vehicle
    w0 = sim.act.omega[0]
    sim.command_actuators(v.group_thrust_max * 4, v.group_thrust_max * 4, 0.0, 3.0, -3.0)
    sim.step()
    assert w0 < sim.act.omega[0] < v.omega_max  # first-order lag, not a jump
    sim.run(0.02)
    assert abs(sim.act.tilt[0]) <= v.tilt_rate_max * 0.021 + 1e-9  # rate limited
    sim.run(1.0)
    assert sim.act.omega[0] == pytest.approx(v.omega_max)  # speed limit
    assert sim.act.tilt[0] == pytest.approx(v.tilt_max, abs=1e-6)  # range limit
    sim.command_actuators(0.0, 0.0, -v.tail_thrust_max, 0.0, 0.0)
    sim.run(0.5)
    assert sim.act.omega[4] == pytest.approx(-v.omega_max, rel=1e-3)  # the tail runs backwards


def test_sim_arm_servos_delay_quantise_and_rate_limit():
    sim = Simulator(P, SimConfig(hold_body=True))
    th0 = sim.measured_theta()
    goal = tuple(inverse_kinematics([0, 0, 0.19], P.delta).theta.tolist())
    sim.command_arm(goal)
    sim.step()
    assert sim.measured_theta() == th0  # the delay
    sim.run(0.05)
    moved = max(abs(a - b) for a, b in zip(sim.theta, th0, strict=True))
    assert 0 < moved <= P.arm_servo.rate_max * 0.051
    sim.run(1.0)
    res = P.arm_servo.resolution
    for t in sim.measured_theta():
        assert abs(t / res - round(t / res)) < 1e-9  # ticks of 0.088 deg
    assert np.allclose(sim.measured_theta(), goal, atol=res)


def test_sim_contact_force_follows_the_arm_stiffness():
    sim = Simulator(P, SimConfig(hold_body=True, ft_noise_N=0.0, servo_torque_noise_Nm=0.0))
    e = np.array(sim.truth().p_WE)
    n = np.array([-1.0, 0.0, 0.0])  # z_D points along +x_W at level hover
    sim.set_surface(Surface(tuple((e + 0.004 * n).tolist()), tuple(n.tolist())))
    sim.run(0.2)
    k = P.stiffness.stiffness(sim.truth().p_DE_kin[2])
    assert sim.truth().contact_normal_N == pytest.approx(k * 0.004, rel=1e-6)
    assert sim.ft_normal_N() == pytest.approx(k * 0.004, rel=1e-3)
    # the servos hold it and the moving parts' weight (along -x_D at level hover): statics through
    # the arm gives the plate load back, to the current register's 1 mA steps (0.35 mN m per servo,
    # about 0.01 N at the plate)
    from pliant.control.delta import force_from_joint_torques

    f_D = force_from_joint_torques(sim.measured_theta(), sim.servo_torques(), P.delta)
    weight = sim.plant.arm_moving_mass_kg * P.vehicle.gravity
    assert f_D == pytest.approx([-weight, 0, -k * 0.004], abs=0.02)


def test_sim_folding_is_an_event_that_stays():
    sim = Simulator(P, SimConfig(hold_body=True, ft_noise_N=0.0))
    goal = tuple(inverse_kinematics([0, 0, 0.195], P.delta).theta.tolist())
    sim.command_arm(goal)
    sim.run(1.0)
    e = np.array(sim.truth().p_WE)
    n = np.array([-1.0, 0.0, 0.0])
    sim.set_surface(Surface(tuple((e + 0.010 * n).tolist()), tuple(n.tolist())))  # 2.9 N: no fold
    sim.run(0.2)
    assert not sim.folded
    sim.set_surface(Surface(tuple((e + 0.016 * n).tolist()), tuple(n.tolist())))  # 4.6 N: knee fold
    sim.run(0.2)
    assert sim.folded == "knee"
    f_after = sim.truth().contact_normal_N
    assert f_after < 1.0  # the folded arm no longer pushes
    before = tuple(sim.theta)
    sim.command_arm(tuple(inverse_kinematics([0, 0, 0.12], P.delta).theta.tolist()))
    sim.set_surface(None)
    sim.run(0.5)
    assert tuple(sim.theta) == before and sim.folded == "knee"  # ignores targets, stays folded
    sim.reset_fold()
    sim.command_arm(tuple(inverse_kinematics([0, 0, 0.12], P.delta).theta.tolist()))
    sim.run(0.5)
    assert not sim.folded and sim.truth().p_DE_kin[2] == pytest.approx(0.12, abs=1e-3)


def test_sim_takeoff_fly_and_land_on_the_ground():
    sim, ctl = _rig(SimConfig(start_hovering=False))
    ctl.phase = Phase.IDLE
    _fly(sim, ctl, 0.5)
    assert sim.landed and sim.truth().p_WB[2] == pytest.approx(-0.12)
    ctl.flight.arm()
    ctl.takeoff(1.0)
    _fly(sim, ctl, 5.0)
    assert not sim.landed and ctl.phase == Phase.FLYING
    assert sim.truth().p_WB[2] == pytest.approx(-1.0, abs=0.03)
    ctl.land()
    _fly(sim, ctl, 5.0)
    assert sim.landed and not sim.armed and ctl.phase == Phase.IDLE
    assert sim.energy_Wh > 0


def test_sim_gusts_move_the_body_and_the_estimate_lags_and_is_noisy():
    sim, ctl = _rig(SimConfig(seed=2, gust_m_s=1.5))
    errs = []
    for k in range(8000):
        if k % 4 == 0:
            ctl.tick(0.004)
        sim.step()
        if k > 2000 and k % 20 == 0:
            errs.append(np.linalg.norm(np.array(sim.truth().p_WB) - [0, 0, -1]))
    assert 0.01 < np.median(errs) < 0.2
    est = sim.estimate()
    assert est[0] != sim.state[0]
