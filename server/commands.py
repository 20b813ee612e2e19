"""The command semantics, in the flight core: one place where every command is checked and applied.

The web front only checks a command's shape (types, finiteness) and sends it; what a command
*means* and whether it is allowed now is decided here, on the control loop's thread, between two
ticks (device calls that may wait, such as arming a real flight controller, run on the core's device
worker thread and finish on the loop thread). Each command gets exactly one
:class:`~pliant.server.messages.Outcome`.

Unreachable arm targets are *clamped* into the workspace (towards its centre) and the outcome says
so and by how much: a teleoperator dragging a target to the edge wants the arm to go as far as it
can. Non-finite or malformed values are *rejected* (422): there is no sensible target to clamp them
to. Stiffness outside the characterised range is rejected with the range, since the model says
nothing there. Changing the stiffness or the arm height changes only the height: a lateral offset
of the arm target is kept (and said).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from pliant.control.coupling import body_keeping_end_effector
from pliant.control.delta import IK_OK, clamp_tuple, home_position, ik_tuple
from pliant.control.errors import InvalidInputError, OutOfRangeError
from pliant.control.params import Params
from pliant.control.pose import reference_rotation
from pliant.hardware.backend import BackendError, DeviceTimeout, LinkLost
from pliant.server import authority
from pliant.server import messages as m
from pliant.server.alerts import battery_critical
from pliant.server.controller import Controller, Phase
from pliant.server.sessions import Sessions
from pliant.server.settings import Settings

V3 = tuple[float, float, float]


class CommandError(Exception):
    """A command that cannot be carried out: ``status`` is the HTTP status to report, ``refusal``
    why as data (a 409's kind: the phase or the vehicle by default)."""

    def __init__(self, message: str, status: int = 422, refusal: m.Refusal | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.refusal = refusal or m.Refusal(kind="invalid" if status == 422 else "state")


@dataclass
class Result:
    message: str = ""
    warnings: list[str] = field(default_factory=list)
    applied: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Deferred:
    """A command whose device call may wait: ``call`` runs on the device worker thread, then
    ``then(result)`` on the loop thread; any BackendError of ``call`` becomes the outcome."""

    call: Callable[[], Any]
    then: Callable[[Any], Result]


def outcome_of(cmd: m.Command, res: Result) -> m.Outcome:
    return m.Outcome(
        id=cmd.id,
        ok=True,
        message=res.message,
        warnings=tuple(res.warnings),
        applied=msgspec.convert(res.applied, m.Applied),
    )


def refused(cmd: m.Command, exc: CommandError) -> m.Outcome:
    return m.Outcome(id=cmd.id, ok=False, status=exc.status, message=str(exc), refusal=exc.refusal)


def _vec3(v: Any, name: str) -> V3:
    if len(v) != 3:
        raise CommandError(f"{name} must have 3 components, got {len(v)}")
    out = tuple(float(a) for a in v)
    if not all(map(math.isfinite, out)):
        raise CommandError(f"{name} must be finite, got {list(out)}")
    return out  # type: ignore[return-value]


def _num(x: Any, name: str) -> float:
    v = float(x)
    if not math.isfinite(v):
        raise CommandError(f"{name} must be finite, got {v}")
    return v


_ORIGIN = {
    "teleop": "teleop",
    "console": "the console",
    "http": "the HTTP API",
    "ui": "the 3D view",
    "mission": "a mission",
}


def arm_change_text(cmd: m.Command) -> str:
    """Why command ``cmd`` changed the arm's reference, in a sentence for the operator."""
    who = _ORIGIN.get(cmd.origin, cmd.origin or "a client")
    if isinstance(cmd, m.Stiffness):
        return f"a stiffness command ({who}) set the arm's height, which sets its stiffness"
    if isinstance(cmd, m.ArmHeight):
        if cmd.origin == "teleop":
            return "R/F (teleop) set the arm's height, and the height sets its stiffness"
        return f"an arm-height command ({who}) set the arm's height, which sets its stiffness"
    if isinstance(cmd, m.EeTarget):
        return (
            f"an end-effector target in {cmd.mode} mode ({who}) moved the arm to reach it, and the "
            "arm's height sets its stiffness (body mode keeps it)"
        )
    return f"an arm target ({who}) moved the arm, and the arm's height sets its stiffness"


class CommandProcessor:
    """Applies commands to the controller, each admitted first by the one authority
    (:mod:`pliant.server.authority`: the principal, the lock, the protections, the resume gate).
    Call only from the loop thread."""

    def __init__(
        self,
        controller: Controller,
        params: Params,
        settings: Settings,
        sessions: Sessions | None = None,
        protection: Callable[[], str] = lambda: "",
        acknowledge: Callable[[int, int], int] = lambda seq, by: 0,
        protection_reason: Callable[[], str] = lambda: "",
        protection_by: Callable[[], str] = lambda: "",
        battery_level: Callable[[], str] = lambda: "ok",
    ) -> None:
        self.c = controller
        self.params = params
        self.settings = settings
        self.sessions = sessions if sessions is not None else Sessions(settings.deadman_s)
        #: the protection in force now ("" when none): the supervisor's, with the kill latch
        self.protection = protection
        self.protection_reason = protection_reason
        self.protection_by = protection_by
        self._acknowledge = acknowledge
        #: the battery's level now (the alerts'): a critical battery refuses arming and take-off
        self.battery_level = battery_level
        self.home: V3 = tuple(home_position(params.delta).tolist())
        self.arming = False

    def protection_now(self) -> str:
        """The protection in force: the supervisor's view, and the kill latch read now whatever
        the supervisor has seen (a kill from the channel reader is in force at once)."""
        return self.protection() or ("killed" if self.c.kill_switch.latched else "")

    # --- dispatch ---------------------------------------------------------------------------

    def apply(self, cmd: m.Command) -> Result | Deferred:
        """Apply one command now; raises :class:`CommandError` when it is refused."""
        try:
            handler = self._handlers[type(cmd)]
        except KeyError:
            raise CommandError(f"unknown command {type(cmd).__name__}") from None
        try:
            prot = self.protection_now()
            authority.check(
                cmd, self.sessions, prot, self.protection_reason() if prot else "", by=self.protection_by()
            )
        except authority.Refused as exc:
            raise CommandError(str(exc), exc.status, exc.refusal) from None
        before = self.c.targets.p_DE
        try:
            res = handler(self, cmd)
        except InvalidInputError as exc:
            raise CommandError(str(exc)) from None
        if self.c.targets.p_DE != before:
            self.c.note_arm_ref("command", arm_change_text(cmd), cmd.origin)
        if not isinstance(cmd, (m.TeleopBeat, m.AckAlert, m.ResetLoopStats)):
            self.sessions.note_applied(cmd.session)
        return res

    # --- arm --------------------------------------------------------------------------------

    def _clamp_arm(self, p: V3, res: Result, clamp: bool = True) -> V3:
        g = self.params.delta
        if ik_tuple(g, *p)[0] == IK_OK:
            return p
        q, _ = clamp_tuple(g, p, self.home)
        d = math.dist(p, q)
        if not clamp:
            raise CommandError(
                f"arm target ({', '.join(f'{v * 1e3:.1f}' for v in p)}) mm is outside the workspace by "
                f"{d * 1e3:.1f} mm (not clamped: clamp is false); the nearest reachable is "
                f"({', '.join(f'{v * 1e3:.1f}' for v in q)}) mm"
            )
        res.warnings.append(
            f"arm target ({', '.join(f'{v * 1e3:.1f}' for v in p)}) mm is outside the workspace; "
            f"clamped by {d * 1e3:.1f} mm to ({', '.join(f'{v * 1e3:.1f}' for v in q)}) mm"
        )
        return q

    def _arm_to(self, p: V3, res: Result, clamp: bool = True) -> Result:
        q = self._clamp_arm(p, res, clamp)
        self.c.set_targets(p_DE=q)
        res.applied.update({"p_DE": list(q), "clamped": q != p, "clamped_by_mm": math.dist(p, q) * 1e3})
        return res

    def arm_target(self, t: m.ArmTarget) -> Result:
        return self._arm_to(_vec3(t.p_DE, "p_DE"), Result(), t.clamp)

    def _keep_offset(self, z: float, res: Result, keep: str = "ee") -> Result:
        cur = self.c.targets.p_DE
        if abs(cur[0]) > 1e-6 or abs(cur[1]) > 1e-6:
            res.warnings.append(
                f"kept the arm's lateral offset ({cur[0] * 1e3:.1f}, {cur[1] * 1e3:.1f}) mm; the stiffness "
                "model is characterised on the arm's axis"
            )
        res = self._arm_to((cur[0], cur[1], z), res)
        return self._keep_end_effector(cur, res, keep)

    def _keep_end_effector(self, before: V3, res: Result, keep: str = "ee") -> Result:
        """After a change of the arm's height (its stiffness) in flight: the body moves so the end
        effector stays where it was (the kinematic coupling, ``body_keeping_end_effector``); the arm
        compensates the body's motion meanwhile. Where the body cannot move (on the ground, a force
        regulator's push holding the body's target, a target outside the geofence) the end effector
        moves along the arm, and the outcome says by how much."""
        c = self.c
        after = c.targets.p_DE
        moved_mm = math.dist(before, after) * 1e3
        res.applied["ee_moved_mm"] = 0.0
        res.applied["body_moved_mm"] = 0.0
        if moved_mm < 1e-6:
            return res
        why = ""
        if keep == "body":
            why = "the command keeps the body"
        elif c.phase != Phase.FLYING:
            why = f"not flying ({c.phase.value})"
        elif c.targets.force_hold:
            why = "a force-regulated push holds the body's target"
        else:
            R = np.array(reference_rotation(c.targets.pitch, c.targets.yaw)).reshape(3, 3)
            p: V3 = tuple(
                body_keeping_end_effector(c.targets.p_WB, R, self.params.mount.R_BD, before, after).tolist()
            )
            try:
                self._check_body(p)
            except CommandError as exc:
                why = f"the body cannot move there: {exc}"
            else:
                c.set_targets(p_WB=p)
                res.applied["p_WB"] = list(p)
                res.applied["body_moved_mm"] = moved_mm
                return res
        res.applied["ee_moved_mm"] = moved_mm
        res.warnings.append(
            f"the end effector moves {moved_mm:.0f} mm along the arm with this change (the body stays: {why})"
        )
        return res

    def arm_height(self, t: m.ArmHeight) -> Result:
        h = _num(t.height_mm, "height_mm") / 1e3
        res = self._keep_offset(h, Result(), t.keep)
        res.applied["stiffness_N_per_m"] = self.params.stiffness.stiffness_clamped(res.applied["p_DE"][2])
        return res

    def stiffness(self, t: m.Stiffness) -> Result:
        k = _num(t.k_N_per_m, "k_N_per_m")
        try:
            z = self.params.stiffness.height_for(k)
        except OutOfRangeError as exc:
            raise CommandError(str(exc)) from None
        res = self._keep_offset(z, Result(), t.keep)
        res.applied["height_mm"] = res.applied["p_DE"][2] * 1e3
        res.applied["k_N_per_m"] = k
        return res

    def arm_torque(self, t: m.ArmTorque) -> Result:
        if t.enabled:
            bad = [s.fault or "fault" for s in self.c.arm.read_state().servos if not s.ok]
            if bad:
                raise CommandError(f"servo fault ({', '.join(bad)}): clear it before torque on", 409)
        self.c.arm.set_torque(bool(t.enabled))
        return Result(
            message=f"arm torque {'on' if t.enabled else 'off'}", applied={"torque": bool(t.enabled)}
        )

    def compensation(self, t: m.Compensation) -> Result:
        self.c.set_targets(compensate=bool(t.enabled))
        return Result(applied={"compensate": bool(t.enabled)})

    # --- body -------------------------------------------------------------------------------

    def _check_body(self, p: V3) -> None:
        s = self.settings
        if abs(p[0]) > s.geofence_xy_m or abs(p[1]) > s.geofence_xy_m:
            raise CommandError(f"target outside the geofence |x|, |y| <= {s.geofence_xy_m} m")
        alt = -p[2]
        if not s.altitude_min_m <= alt <= s.altitude_max_m:
            raise CommandError(
                f"target altitude {alt:.2f} m outside [{s.altitude_min_m}, {s.altitude_max_m}] m (NED: z = -altitude)"
            )

    def _body_to(self, p: V3, force_hold: bool = False) -> Result:
        self._check_body(p)
        if self.c.phase != Phase.FLYING:
            raise CommandError(f"cannot go to a position while {self.c.phase.value}", 409)
        self.c.set_targets(p_WB=p, force_hold=force_hold)  # any other body move clears the hold
        return Result(applied={"p_WB": list(p)})

    def body_target(self, t: m.BodyTarget) -> Result:
        return self._body_to(_vec3(t.p_WB, "p_WB"), bool(t.force_hold))

    def pitch(self, t: m.Pitch) -> Result:
        pd = _num(t.pitch_deg, "pitch_deg")
        if abs(pd) > self.settings.pitch_max_deg:
            raise CommandError(f"pitch {pd:.1f} deg beyond +-{self.settings.pitch_max_deg:.0f} deg")
        self.c.set_targets(pitch=math.radians(pd))
        return Result(applied={"pitch_deg": pd})

    def yaw(self, t: m.Yaw) -> Result:
        yd = (_num(t.yaw_deg, "yaw_deg") + 180.0) % 360.0 - 180.0
        self.c.set_targets(yaw=math.radians(yd))
        return Result(applied={"yaw_deg": yd})

    def ee_target(self, t: m.EeTarget) -> Result:
        """End-effector target in W. ``mode``: "arm" moves only the arm (clamped), "body" moves the
        body and keeps the arm reference, "auto" uses the arm when it can reach, else the body."""
        e = np.asarray(_vec3(t.p_WE, "p_WE"))
        P = self.params
        tg = self.c.targets
        R = np.array(reference_rotation(tg.pitch, tg.yaw)).reshape(3, 3)
        ref = self.c.body_ref
        p_ref = np.asarray(ref if ref is not None else self.c.flight.read_state().p_WB)
        p_DE = P.mount.R_BD.T @ (R.T @ (e - p_ref) - P.mount.p_BD)
        p_t: V3 = tuple(p_DE.tolist())
        reach = ik_tuple(P.delta, *p_t)[0] == IK_OK
        if t.mode == "arm" or (t.mode == "auto" and reach):
            res = self._arm_to(p_t, Result(), t.clamp)
            res.applied["moved"] = "arm"
            return res
        body: V3 = tuple((e - R @ (P.mount.p_BD + P.mount.R_BD @ np.asarray(tg.p_DE))).tolist())
        res = self._body_to(body)
        res.applied["moved"] = "body"
        return res

    def teleop_beat(self, t: m.TeleopBeat) -> Result:
        return Result(message="heartbeat")

    # --- vehicle ----------------------------------------------------------------------------

    def arm_motors(self, t: m.ArmMotors) -> Deferred:
        c = self.c
        if c.phase == Phase.KILLED:
            raise CommandError("killed: reset the kill first (on the ground, disarmed), then arm", 409)
        if self.arming:
            raise CommandError("arming already in progress", 409)
        vs = c.flight.read_state()
        if vs.link.value == "lost":
            raise CommandError("flight controller link lost: cannot arm", 503)
        if not vs.landed:
            raise CommandError("arm only on the ground", 409)
        self._battery_check(vs, "arm")
        self.arming = True
        flight = c.flight

        def call() -> None:
            try:
                flight.arm()  # a real flight controller answers in milliseconds to seconds
            except (LinkLost, DeviceTimeout) as exc:  # not answering
                raise CommandError(str(exc), 503) from None
            except BackendError as exc:  # it answered, and refused
                raise CommandError(str(exc), 409) from None

        def then(_: Any) -> Result:
            if c.phase == Phase.KILLED:
                raise CommandError("killed while arming: the motors stay off", 409)
            c.phase = Phase.IDLE
            return Result(message="armed")

        return Deferred(call, then)

    def _battery_check(self, vs: Any, what: str) -> None:
        """A critical battery (the alerts' level: its fraction or its flight time left) refuses a
        flight's start while the battery failsafe lands at that level: the robot would take off only
        to land again at once, on a battery that may not hold it up that long."""
        if self.settings.battery_failsafe == "land" and battery_critical(self.battery_level(), vs.battery_V):
            raise CommandError(
                f"battery critical ({100 * vs.battery_remaining:.0f} %, {vs.battery_V:.1f} V): cannot "
                f"{what}; charge or replace it (or set battery_failsafe to warn)",
                409,
            )

    def disarm_motors(self, t: m.DisarmMotors) -> Result:
        c = self.c
        vs = c.flight.read_state()
        if not vs.landed:
            raise CommandError("disarm only on the ground (land first, or kill)", 409)
        c.flight.disarm()
        if c.phase != Phase.KILLED:
            c.phase = Phase.IDLE
        self.sessions.clear_trip()
        return Result(message="disarmed")

    def takeoff(self, t: m.Takeoff) -> Result:
        alt = _num(t.altitude_m, "altitude_m")
        s = self.settings
        if not s.altitude_min_m <= alt <= s.altitude_max_m:
            raise CommandError(
                f"take-off altitude {alt} m outside [{s.altitude_min_m}, {s.altitude_max_m}] m"
            )
        c = self.c
        if c.phase == Phase.KILLED:
            raise CommandError("killed: reset the kill first", 409)
        if not c.flight.read_state().armed:
            raise CommandError("arm first", 409)
        if c.phase != Phase.IDLE:
            raise CommandError(f"cannot take off while {c.phase.value}", 409)
        self._battery_check(c.flight.read_state(), "take off")
        c.takeoff(alt)
        return Result(message=f"taking off to {alt:.2f} m", applied={"altitude_m": alt})

    def land(self, t: m.Land) -> Result:
        if self.c.phase not in (Phase.FLYING, Phase.TAKEOFF):
            raise CommandError(f"cannot land while {self.c.phase.value}", 409)
        self.c.land(by=self.sessions.who(t.session))
        self.sessions.clear_trip()  # the landing supersedes a teleop hold: none survives it
        return Result(message="landing", applied={"by": self.sessions.who(t.session)})

    # --- principals -------------------------------------------------------------------------

    def ack_alert(self, t: m.AckAlert) -> Result:
        n = self._acknowledge(t.seq, t.session)
        return Result(message=f"{n} alert(s) acknowledged", applied={"acknowledged": n})

    def reset_kill(self, t: m.ResetKill) -> Result:
        c = self.c
        if c.phase != Phase.KILLED:
            raise CommandError("not killed: nothing to reset", 409)
        vs = c.flight.read_state()
        if not vs.landed or vs.armed:
            raise CommandError("reset the kill only on the ground with the motors disarmed", 409)
        c.reset_kill()
        self.sessions.clear_trip()
        return Result(message="kill reset: arming is allowed again")

    _handlers: dict[type, Callable[[Any, Any], Result | Deferred]] = {
        m.ArmTarget: arm_target,
        m.ArmHeight: arm_height,
        m.Stiffness: stiffness,
        m.EeTarget: ee_target,
        m.BodyTarget: body_target,
        m.Pitch: pitch,
        m.Yaw: yaw,
        m.TeleopBeat: teleop_beat,
        m.ArmMotors: arm_motors,
        m.DisarmMotors: disarm_motors,
        m.Takeoff: takeoff,
        m.Land: land,
        m.ArmTorque: arm_torque,
        m.Compensation: compensation,
        m.ResetKill: reset_kill,
        m.AckAlert: ack_alert,
    }
