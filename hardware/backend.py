"""Backend interfaces the server drives: a flight side and an arm side.

The simulator (``pliant.hardware.sim``) and the real drivers (pymavlink, dynamixel-sdk) implement these, so
the server cannot tell them apart. Every method is non-blocking: a driver that talks to a device owns
its own thread and these methods only exchange the latest state and command with it. State and
command types are in SI units and the project's frames (STYLE.md); unit conversion to ticks, PWM or
MAVLink frames happens inside each implementation. Commands are validated here, once, before any
implementation sees them: nothing non-finite or out of range reaches an actuator.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

from pliant.control.errors import InvalidInputError, PliantError

V3 = tuple[float, float, float]


class BackendError(PliantError):
    """A device refused a command, did not answer, or is unusable; the message says which and why."""


class DeviceTimeout(BackendError):
    """A device did not answer a command in time (after the driver's retries)."""


class LinkLost(BackendError):
    """The flight controller's link is down (no heartbeat within the timeout)."""


class ServoFault(BackendError):
    """An arm servo fault: ``kind`` is one of ``missing``, ``timeout``, ``overload``,
    ``overheating``, ``voltage``, ``encoder``, ``electrical shock``, ``wrong model``, ``setup``."""

    def __init__(self, dxl_id: int, kind: str, detail: str = "") -> None:
        self.dxl_id = dxl_id
        self.kind = kind
        super().__init__(f"servo {dxl_id}: {kind}" + (f" ({detail})" if detail else ""))


class LinkStatus(StrEnum):
    OK = "ok"
    DEGRADED = "degraded"  # late or missing messages
    LOST = "lost"


def _finite(name: str, values: tuple[float, ...]) -> None:
    if not all(map(math.isfinite, values)):
        raise InvalidInputError(f"{name} must be finite, got {values}")


class VehicleState(NamedTuple):
    """The flight side's state estimate at ``t_s`` (backend clock, s).

    ``p_WB`` m, ``v_WB`` m/s (W, NED), ``q_WB`` wxyz, ``w_B`` rad/s; ``armed``; ``landed`` (on the
    ground); ``battery_V``; ``battery_remaining`` in [0, 1]; ``link`` the link's health.
    """

    t_s: float
    p_WB: V3
    v_WB: V3
    q_WB: tuple[float, float, float, float]
    w_B: V3
    armed: bool
    landed: bool
    battery_V: float
    battery_remaining: float
    link: LinkStatus = LinkStatus.OK


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """Platform actuator command: thrusts (N; ``T5`` signed: the tail is bidirectional) and tilts (rad).

    Built by the server from :class:`pliant.control.step.StepOutput`; :meth:`validated` checks it against the
    vehicle's limits before any backend sees it.
    """

    T12: float
    T34: float
    T5: float
    alpha0: float
    alpha1: float

    def validated(self, thrust_group_max: float, thrust_tail_max: float, tilt_max: float) -> ActuatorCommand:
        _finite("ActuatorCommand", (self.T12, self.T34, self.T5, self.alpha0, self.alpha1))
        tol = 1e-6
        if not (
            -tol <= self.T12 <= thrust_group_max * (1 + tol)
            and -tol <= self.T34 <= thrust_group_max * (1 + tol)
        ):
            raise InvalidInputError(f"group thrust outside [0, {thrust_group_max:.2f}] N: {self}")
        if abs(self.T5) > thrust_tail_max * (1 + tol):
            raise InvalidInputError(f"tail thrust outside +-{thrust_tail_max:.2f} N: {self.T5}")
        if abs(self.alpha0) > tilt_max + tol or abs(self.alpha1) > tilt_max + tol:
            raise InvalidInputError(f"tilt outside +-{math.degrees(tilt_max):.1f} deg: {self}")
        return self


@dataclass(frozen=True, slots=True)
class PoseSetpoint:
    """Position + attitude setpoint for a flight controller that runs the pose loop itself
    (``setpoint`` mode): ``p_WB`` m (NED), ``pitch``/``yaw`` rad."""

    p_WB: V3
    pitch: float
    yaw: float

    def validated(self) -> PoseSetpoint:
        _finite("PoseSetpoint", (*self.p_WB, self.pitch, self.yaw))
        return self


@dataclass(frozen=True, slots=True)
class ServoStatus:
    """One arm servo: ``ok``; ``fault`` a readable fault ("" when none): overload, overheating,
    voltage, missing, timeout."""

    ok: bool = True
    fault: str = ""
    temperature_C: float = 25.0


class ArmState(NamedTuple):
    """The arm at ``t_s``: ``theta`` (3,) rad (measured hip angles, project convention), ``velocity``
    rad/s, ``torque_Nm`` (3,) the load each servo holds (from its current), ``torque_enabled``,
    ``servos`` the status of each, and ``cycle_hz`` the measured bus rate."""

    t_s: float
    theta: V3
    velocity: V3
    torque_Nm: V3
    torque_enabled: bool
    servos: tuple[ServoStatus, ...] = (ServoStatus(), ServoStatus(), ServoStatus())
    cycle_hz: float = 0.0

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.servos)


class FlightBackend(abc.ABC):
    """The flight controller side.

    ``command_mode`` says what the controller streams: ``actuator`` (pliant runs pose control and
    allocation, :meth:`send_actuators`) or ``setpoint`` (the flight controller runs the pose loop,
    :meth:`send_setpoint`)."""

    command_mode: str = "actuator"

    @abc.abstractmethod
    def read_state(self) -> VehicleState:
        """Latest state estimate (non-blocking)."""

    @abc.abstractmethod
    def send_actuators(self, cmd: ActuatorCommand) -> None:
        """Stream an actuator command (``actuator`` mode). ``cmd`` is already validated."""

    def send_setpoint(self, sp: PoseSetpoint) -> None:
        """Stream a pose setpoint (``setpoint`` mode). Backends that only take actuators refuse."""
        raise NotImplementedError(f"{type(self).__name__} does not accept pose setpoints")

    @abc.abstractmethod
    def arm(self) -> None:
        """Arm the motors. Raises :class:`BackendError` if the flight controller refuses or does not
        answer, :class:`LinkLost` without a link. May wait for the answer (a real link takes
        milliseconds to seconds): call it from a request thread, not the control loop."""

    @abc.abstractmethod
    def disarm(self) -> None:
        """Disarm (motors stop). Non-blocking: a driver retries in its own thread."""

    @abc.abstractmethod
    def kill(self) -> None:
        """Stop the motors now, whatever the state. Must not raise."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the link (threads, sockets)."""


class ArmBackend(abc.ABC):
    """The arm's servo bus side."""

    @abc.abstractmethod
    def read_state(self) -> ArmState:
        """Latest arm state (non-blocking)."""

    @abc.abstractmethod
    def send_joint_targets(self, theta: V3) -> None:
        """Command hip angles (rad). ``theta`` is already checked against the joint limits."""

    @abc.abstractmethod
    def set_torque(self, enabled: bool) -> None:
        """Torque on or off on every servo."""

    def limit_torque(self, fraction: float) -> None:  # noqa: B027 - optional capability
        """Limit every servo's torque to ``fraction`` of its maximum (safety retracts). Optional."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the bus."""


def validate_joint_targets(theta: V3, theta_min: float, theta_max: float) -> V3:
    """Check hip angle targets: three finite angles within the joint limits (1e-9 rad tolerance)."""
    if len(theta) != 3:
        raise InvalidInputError(f"joint targets need 3 angles, got {len(theta)}")
    _finite("joint targets", tuple(theta))
    for t in theta:
        if t < theta_min - 1e-9 or t > theta_max + 1e-9:
            raise InvalidInputError(
                f"joint target {math.degrees(t):.2f} deg outside "
                f"[{math.degrees(theta_min):.1f}, {math.degrees(theta_max):.1f}] deg"
            )
    return (float(theta[0]), float(theta[1]), float(theta[2]))
