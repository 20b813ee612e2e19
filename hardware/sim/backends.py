"""The simulator behind the backend interfaces of :mod:`pliant.hardware.backend`."""

from __future__ import annotations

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
from pliant.hardware.sim.simulator import Simulator


class SimFlight(FlightBackend):
    """Flight side of the simulator: the estimate is motion-capture-like (noise and latency).

    ``inject_link_loss(True)`` freezes the state stream (the last state, reported ``LOST``), as a
    telemetry link that stopped would; commands still reach the simulated vehicle, standing in for
    the autopilot's own hold and land failsafe."""

    def __init__(self, sim: Simulator) -> None:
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
