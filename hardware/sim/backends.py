"""The simulator behind the backend interfaces of :mod:`pliant.hardware.backend`, on either plant.

``physics`` chooses the plant the simulator flies: ``builtin`` (:class:`~pliant.hardware.sim.simulator.
Simulator`, the in-house rigid body with a quasi-static arm) or ``mujoco``
(:class:`~pliant.hardware.sim.mujoco_plant.MujocoSimulator`, the MuJoCo model built from the robot's
own description, ``robot.toml``). Both offer the same interface to the backends, the loop and the SITL.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

from pliant.control.params import Params
from pliant.hardware.backend import (
    V3,
    ActuatorCommand,
    ArmBackend,
    ArmState,
    FlightBackend,
    LinkStatus,
    ServoStatus,
    VehicleState,
)
from pliant.hardware.sim.mujoco_plant import MUJOCO_DT_S, MujocoSimulator
from pliant.hardware.sim.simulator import Simulator
from pliant.hardware.sim.world import SimConfig

#: A simulator on either plant (the same interface).
AnySimulator = Simulator | MujocoSimulator
Physics = Literal["builtin", "mujoco"]
PHYSICS: tuple[Physics, ...] = ("builtin", "mujoco")


def build_simulator(physics: str, params: Params, config: SimConfig) -> AnySimulator:
    """The simulator on the chosen plant. ``mujoco``: the MuJoCo model of the shipped robot
    description at the plant's converged step (:data:`MUJOCO_DT_S`, whatever ``config.dt_s`` says);
    of the parameter file it gets only the constant the arm's driver converts servo current with
    (``arm_servo.torque_per_amp``, the Dynamixel driver's, not the plant's): the plant itself never
    reads the controller's parameters. ``builtin``: the in-house plant of the controller's model."""
    if physics == "mujoco":
        return MujocoSimulator(replace(config, dt_s=MUJOCO_DT_S), None, params.arm_servo.torque_per_amp)
    if physics != "builtin":
        raise ValueError(f"physics must be one of {', '.join(PHYSICS)}, got {physics!r}")
    return Simulator(params, config)


class SimFlight(FlightBackend):
    """Flight side of the simulator: the estimate is motion-capture-like (noise and latency).

    ``inject_link_loss(True)`` freezes the state stream (the last state, reported ``LOST``), as a
    telemetry link that stopped would; commands still reach the simulated vehicle, standing in for
    the autopilot's own hold and land failsafe."""

    def __init__(self, sim: AnySimulator) -> None:
        self.sim = sim
        self._link_lost = False
        self._last: VehicleState | None = None

    def inject_link_loss(self, lost: bool) -> None:
        self._link_lost = bool(lost)

    def read_state(self) -> VehicleState:
        if self._link_lost and self._last is not None:
            return self._last._replace(link=LinkStatus.LOST)
        s = self.sim
        p, v, q, w = s.estimate()
        self._last = VehicleState(
            s.t, p, v, q, w, s.armed, s.landed, s.battery_voltage(), s.battery_remaining(), LinkStatus.OK
        )
        return self._last

    def send_actuators(self, cmd: ActuatorCommand) -> None:
        self.sim.command_actuators(cmd.T12, cmd.T34, cmd.T5, cmd.alpha0, cmd.alpha1)

    def arm(self) -> None:
        self.sim.set_armed(True)

    def disarm(self) -> None:
        self.sim.set_armed(False)

    def kill(self) -> None:
        self.sim.kill()


class SimArm(ArmBackend):
    """Arm side of the simulator: quantised angles, servo torques from the contact force."""

    def __init__(self, sim: AnySimulator) -> None:
        self.sim = sim

    _status_cache: tuple[tuple[str, ...], tuple[ServoStatus, ...]] | None = None

    def read_state(self) -> ArmState:
        s = self.sim
        key = tuple(s.servo_faults)
        if self._status_cache is None or self._status_cache[0] != key:
            self._status_cache = (key, tuple(ServoStatus(ok=not f, fault=f) for f in key))
        faults = self._status_cache[1]
        return ArmState(
            s.t,
            s.measured_theta(),
            (0.0, 0.0, 0.0),
            s.servo_torques(),
            s.torque_enabled,
            faults,
            1.0 / s.config.dt_s,
        )

    def send_joint_targets(self, theta: V3) -> None:
        if any(f == "missing" for f in self.sim.servo_faults):
            return  # a missing servo does not take the sync write (the others do on real hardware)
        self.sim.command_arm(theta)

    def set_torque(self, enabled: bool) -> None:
        self.sim.torque_enabled = bool(enabled)

    def limit_torque(self, fraction: float) -> None:
        """Limit the servos' torque to ``fraction`` of their maximum: they move that much slower."""
        self.sim.servo_speed_fraction = min(max(float(fraction), 0.0), 1.0)
