"""The control tick: read the backends, run the pure control step, write validated commands.

One :class:`Controller` is owned by one loop (the flight core's fixed-rate loop, or an experiment
stepping the simulator); nothing else computes control. The operator's intent lives in
:class:`Targets`; the flight phase (idle, take-off, flying, landing) shapes the body reference the
pose controller sees.

The kill is a latch (:class:`KillSwitch`), not a phase a tick writes: :meth:`Controller.kill` may be
called from any thread, at any moment of a tick; once it returns, no actuator command reaches the
flight backend and :attr:`Controller.phase` reads ``killed`` until :meth:`Controller.reset_kill`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

from pliant.control.errors import InvalidInputError
from pliant.control.params import Params
from pliant.control.step import ControllerMemory, StepInput, StepOutput, control_step
from pliant.hardware.backend import (
    ActuatorCommand,
    ArmBackend,
    ArmState,
    FlightBackend,
    PoseSetpoint,
    VehicleState,
    validate_joint_targets,
)
from pliant.server.killswitch import KillSwitch

V3 = tuple[float, float, float]


class Phase(StrEnum):
    IDLE = "idle"  # on the ground, motors off
    TAKEOFF = "takeoff"
    FLYING = "flying"
    LANDING = "landing"
    KILLED = "killed"


@dataclass(frozen=True)
class Targets:
    """What the operator asked for. ``p_WB`` body position (W, m), ``pitch``/``yaw`` rad, ``p_DE`` arm
    reference (D, m), ``compensate`` whether the arm compensates body motion, ``force_hold`` whether
    the body target is a force regulator's (in contact the position integral then holds its force
    along the arm's axis: pliant.control.step)."""

    p_WB: V3 = (0.0, 0.0, -1.0)
    pitch: float = 0.0
    yaw: float = 0.0
    p_DE: V3 = (0.0, 0.0, 0.1375)
    compensate: bool = True
    force_hold: bool = False


@dataclass(frozen=True)
class ArmRefChange:
    """What changed the arm's reference last: ``seq`` counts the changes, ``by`` the kind ("start",
    "command", "safety", "landing"), ``origin`` the command's path (teleop, console, http, mission,
    ui; empty otherwise), ``text`` the cause in a sentence."""

    seq: int
    by: str
    origin: str
    text: str


@dataclass
class TickResult:
    """Everything one tick saw and did."""

    t_s: float
    vehicle: VehicleState
    arm: ArmState
    out: StepOutput | None
    phase: Phase
    body_ref: V3
    sent_actuators: ActuatorCommand | None
    sent_theta: V3 | None
    error: str = ""


class Controller:
    """The product's controller around two backends. ``phase`` starts ``flying`` (a simulator that
    starts in the air) unless given."""

    def __init__(
        self,
        params: Params,
        flight: FlightBackend,
        arm: ArmBackend,
        targets: Targets | None = None,
        phase: Phase = Phase.FLYING,
        climb_rate_m_s: float = 0.5,
    ) -> None:
        self.params = params
        self.flight = flight
        self.arm = arm
        self.targets = targets or Targets()
        self._phase = phase
        self.climb_rate_m_s = climb_rate_m_s
        self.mem = ControllerMemory()
        self._ref: V3 | None = None  # shaped body reference (ramps in take-off and landing)
        self.kill_switch = KillSwitch(flight)
        from pliant.control.delta import home_position

        self._home: V3 = tuple(home_position(params.delta).tolist())
        self.landings = 0  # completed landings (each resets the references, see tick)
        #: what last changed the arm's reference (p_DE), as the core saw it: the snapshot's
        #: ``arm_ref_change`` (a screen names the cause of a stiffness change from it, not a guess)
        self.arm_ref_change = ArmRefChange(0, "start", "", "the arm's start reference (centred, mid-height)")
        self.landing_by = ""  # who commanded the landing under way (a principal, or a failsafe)

    @property
    def phase(self) -> Phase:
        return Phase.KILLED if self.kill_switch.latched else self._phase

    @phase.setter
    def phase(self, value: Phase) -> None:
        if value == Phase.KILLED:
            self.kill("phase set to killed")
        self._phase = value if value != Phase.KILLED else Phase.IDLE

    @property
    def body_ref(self) -> V3 | None:
        """The shaped body reference of the last tick (None before the first)."""
        return self._ref

    # --- operator intent --------------------------------------------------------------------

    def set_targets(self, **changes: object) -> Targets:
        """Replace some targets (validated: finite, arm target reachable or clamped by the step)."""
        if "p_WB" in changes and "force_hold" not in changes:
            changes["force_hold"] = False  # a body target of anyone but a force regulator clears it
        t = replace(self.targets, **changes)  # type: ignore[arg-type]
        for name in ("p_WB", "p_DE"):
            vals = getattr(t, name)
            if len(vals) != 3 or not all(map(math.isfinite, vals)):
                raise InvalidInputError(f"{name} must be three finite numbers, got {vals}")
        if not (math.isfinite(t.pitch) and math.isfinite(t.yaw)):
            raise InvalidInputError("pitch and yaw must be finite")
        self.targets = t
        return t

    def note_arm_ref(self, by: str, text: str, origin: str = "") -> None:
        """Record what just changed the arm's reference (see :attr:`arm_ref_change`)."""
        self.arm_ref_change = ArmRefChange(self.arm_ref_change.seq + 1, by, origin, text)

    def takeoff(self, altitude_m: float) -> None:
        vs = self.flight.read_state()
        self.set_targets(p_WB=(vs.p_WB[0], vs.p_WB[1], -abs(altitude_m)))
        self._ref = vs.p_WB
        self._phase = Phase.TAKEOFF

    def land(self, by: str = "") -> None:
        """Descend to the ground (``by``: who asked, for the record and the refusals it causes)."""
        self._phase = Phase.LANDING
        self.landing_by = by

    # --- the tick ----------------------------------------------------------------------------

    def _shaped_reference(self, vs: VehicleState, dt: float) -> V3:
        goal = self.targets.p_WB
        if self.phase in (Phase.TAKEOFF, Phase.LANDING) or self._ref is None:
            ref = self._ref if self._ref is not None else vs.p_WB
            if self.phase == Phase.LANDING:
                goal = (ref[0], ref[1], 1.0)  # below the ground: the gear stops it
            d = [goal[i] - ref[i] for i in range(3)]
            n = math.sqrt(sum(x * x for x in d))
            stepmax = self.climb_rate_m_s * dt
            if n > stepmax:
                d = [x * stepmax / n for x in d]
            ref = (ref[0] + d[0], ref[1] + d[1], ref[2] + d[2])
            if self.phase == Phase.TAKEOFF and n <= stepmax:
                self._phase = Phase.FLYING
            self._ref = ref
            return ref
        self._ref = goal
        return goal

    def tick(self, dt_s: float) -> TickResult:
        vs = self.flight.read_state()
        ast = self.arm.read_state()
        P = self.params
        v = P.vehicle
        if self.phase == Phase.KILLED:
            return TickResult(vs.t_s, vs, ast, None, Phase.KILLED, vs.p_WB, None, None, "killed")
        if self.phase == Phase.LANDING and vs.landed:
            self.flight.disarm()
            self._phase = Phase.IDLE
            # Landed: the next flight starts from plain references, not the last mission's (no hidden
            # state): level (pitch 0), the arm centred at mid-height, compensation on; the heading
            # is kept.
            if self.targets.p_DE != self._home:
                self.note_arm_ref(
                    "landing", "the landing reset the references (the arm centred at mid-height)"
                )
            self.targets = replace(
                self.targets, pitch=0.0, p_DE=self._home, compensate=True, force_hold=False
            )
            self.landings += 1
        ref = self._shaped_reference(vs, dt_s) if self.phase != Phase.IDLE else vs.p_WB
        tg = self.targets
        inp = StepInput(
            vs.p_WB,
            vs.v_WB,
            vs.q_WB,
            vs.w_B,
            ast.theta,
            (0.0, 0.0, 0.0),
            ref,
            tg.pitch,
            tg.yaw,
            tg.p_DE,
            compensate=tg.compensate and self.phase == Phase.FLYING,
            joint_torque_Nm=ast.torque_Nm,
            force_hold=tg.force_hold and self.phase == Phase.FLYING,
        )
        try:
            out, mem = control_step(inp, self.mem, P, dt_s)
        except InvalidInputError as exc:
            # A bad measurement: command nothing new this tick (the backends hold the last command).
            return TickResult(vs.t_s, vs, ast, None, self.phase, ref, None, None, str(exc))
        self.mem = mem
        sent = None
        try:
            if self.phase in (Phase.TAKEOFF, Phase.FLYING, Phase.LANDING) and vs.armed:
                if self.flight.command_mode == "setpoint":
                    # The flight controller runs the pose loop: it gets the shaped reference.
                    self.kill_switch.guarded(
                        self.flight.send_setpoint, PoseSetpoint(ref, tg.pitch, tg.yaw).validated()
                    )
                else:
                    cmd = ActuatorCommand(out.T12, out.T34, out.T5, out.alpha0, out.alpha1).validated(
                        v.group_thrust_max, v.tail_thrust_max, v.tilt_max
                    )
                    if self.kill_switch.guarded(self.flight.send_actuators, cmd):
                        sent = cmd
            theta = validate_joint_targets(out.theta_cmd, P.delta.theta_min, P.delta.theta_max)
        except InvalidInputError as exc:
            # A command that fails validation is never sent; the backends hold the last one.
            return TickResult(vs.t_s, vs, ast, out, self.phase, ref, sent, None, f"command not sent: {exc}")
        self.arm.send_joint_targets(theta)
        return TickResult(vs.t_s, vs, ast, out, self.phase, ref, sent, theta)

    def kill(self, reason: str = "") -> bool:
        """Motors off now, from any thread; latched (see :class:`KillSwitch`). True when this kill
        latched (False: it was latched already, by an earlier kill)."""
        return self.kill_switch.kill(reason)

    def reset_kill(self) -> None:
        """After a kill, on the ground and disarmed: the phase is idle again and arming is allowed."""
        self.kill_switch.reset()
        self._phase = Phase.IDLE
