"""The simulator behind the backend interfaces of :mod:`hardware.backend`."""

from __future__ import annotations

from hardware.backend import (
    V3,
    ActuatorCommand,
    ArmBackend,
    ArmState,
    FlightBackend,
    LinkStatus,
    ServoStatus,
    VehicleState,
)
from hardware.sim.simulator import Simulator


class SimFlight(FlightBackend):
    """Flight side of the simulator: the estimate is motion-capture-like (noise and latency)."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim

    def read_state(self) -> VehicleState:
        s = self.sim
        p, v, q, w = s.estimate()
        return VehicleState(
            s.t, p, v, q, w, s.armed, s.landed, s.battery_voltage(), s.battery_remaining(), LinkStatus.OK
        )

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

    def __init__(self, sim: Simulator) -> None:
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
            faults,  # type: ignore[arg-type]
            1.0 / s.config.dt_s,
        )

    def send_joint_targets(self, theta: V3) -> None:
        if any(f == "missing" for f in self.sim.servo_faults):
            return  # a missing servo does not take the sync write (the others do on real hardware)
        self.sim.command_arm(theta)

    def set_torque(self, enabled: bool) -> None:
        self.sim.torque_enabled = bool(enabled)
