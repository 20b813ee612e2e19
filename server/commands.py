"""The operator's command API: one place where every command is validated, used alike by HTTP, the
websockets and the viser GUI. Commands run on the control loop's thread between two ticks.

Unreachable arm targets are *clamped* into the workspace (towards its centre) and the result carries a
warning saying so and by how much: a teleoperator dragging a target to the edge wants the arm to go as
far as it can, not to stop. Non-finite or malformed values are *rejected* (HTTP 422): there is no
sensible target to clamp them to. Stiffness outside the characterised range is rejected with the
range, since the model says nothing there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pliant.control.delta import IK_OK, clamp_tuple, home_position, ik_tuple
from pliant.control.errors import InvalidInputError, OutOfRangeError
from pliant.control.params import Params
from pliant.control.pose import reference_rotation
from pliant.hardware.backend import BackendError, DeviceTimeout, LinkLost
from pliant.server.controller import Controller, Phase
from pliant.server.jsonsafe import json_safe
from pliant.server.loop import ControlLoop
from pliant.server.settings import Settings

V3 = tuple[float, float, float]


class CommandError(Exception):
    """A command that cannot be carried out: ``status`` is the HTTP status to report."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


@dataclass
class CommandResult:
    ok: bool = True
    message: str = ""
    warnings: list[str] = field(default_factory=list)
    applied: dict[str, Any] = field(default_factory=dict)


def _vec3(x: Any, name: str) -> V3:
    try:
        v = tuple(float(a) for a in x)
    except (TypeError, ValueError):
        raise CommandError(f"{name} must be three numbers") from None
    if len(v) != 3:
        raise CommandError(f"{name} must have 3 components, got {len(v)}")
    if not all(map(math.isfinite, v)):
        raise CommandError(f"{name} must be finite, got {list(v)}")
    return v  # type: ignore[return-value]


def _num(x: Any, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise CommandError(f"{name} must be a number") from None
    if not math.isfinite(v):
        raise CommandError(f"{name} must be finite, got {v}")
    return v


def _recorded(fn: Any) -> Any:
    """Record a command, its arguments and its outcome in the flight record."""
    import functools

    @functools.wraps(fn)
    def wrapper(self: Commands, *args: Any, **kw: Any) -> Any:
        try:
            res = fn(self, *args, **kw)
        except CommandError as exc:
            if self.recorder is not None:
                self.recorder.record("/command", {"name": fn.__name__, "args": [json_safe(a) for a in args], "kw": json_safe(kw),
                                                  "ok": False, "status": exc.status, "error": str(exc)})  # fmt: skip
            raise
        if self.recorder is not None:
            self.recorder.record("/command", {"name": fn.__name__, "args": [json_safe(a) for a in args], "kw": json_safe(kw),
                                              "ok": True, "warnings": res.warnings, "applied": json_safe(res.applied)})  # fmt: skip
        return res

    return wrapper


class Commands:
    """The command API. Every method validates, then runs on the loop thread and returns a result."""

    def __init__(self, loop: ControlLoop, params: Params, settings: Settings, timeout_s: float = 2.0,
                 recorder: Any = None) -> None:  # fmt: skip
        self.loop = loop
        self.recorder = recorder
        self.params = params
        self.settings = settings
        self.timeout_s = timeout_s
        self._home = tuple(home_position(params.delta).tolist())

    def _run(self, fn: Any) -> Any:
        fut = self.loop.submit(fn)
        try:
            return fut.result(self.timeout_s)
        except CommandError:
            raise
        except InvalidInputError as exc:
            raise CommandError(str(exc)) from None
        except RuntimeError as exc:
            raise CommandError(str(exc), 503) from None
        except TimeoutError:
            raise CommandError("control loop did not answer in time", 503) from None

    # --- arm ---------------------------------------------------------------------------------

    def _clamp_arm(self, p: V3, res: CommandResult) -> V3:
        g = self.params.delta
        if ik_tuple(g, *p)[0] == IK_OK:
            return p
        q, _ = clamp_tuple(g, p, self._home)  # type: ignore[arg-type]
        d = math.dist(p, q)
        res.warnings.append(
            f"arm target ({', '.join(f'{v * 1e3:.1f}' for v in p)}) mm is outside the workspace; "
            f"clamped by {d * 1e3:.1f} mm to ({', '.join(f'{v * 1e3:.1f}' for v in q)}) mm"
        )
        return q

    @_recorded
    def set_arm_target(self, p_DE: Any) -> CommandResult:
        """Arm reference in D (m). Clamped into the workspace with a warning when unreachable."""
        p = _vec3(p_DE, "p_DE")
        res = CommandResult()
        q = self._clamp_arm(p, res)
        self._run(lambda c: c.set_targets(p_DE=q))
        res.applied = {"p_DE": list(q), "clamped": q != p}
        return res

    @_recorded
    def set_arm_height(self, height_mm: Any) -> CommandResult:
        """Arm height along z_D (mm), on the axis: the stiffness follows from the stiffness model."""
        h = _num(height_mm, "height_mm") / 1000.0
        cur = self.loop.snapshot().p_DE_ref
        res = self.set_arm_target((cur[0], cur[1], h))
        res.applied["stiffness_N_per_m"] = self.params.stiffness.stiffness_clamped(res.applied["p_DE"][2])
        return res

    @_recorded
    def set_stiffness(self, k_N_per_m: Any) -> CommandResult:
        """Arm stiffness (N/m): the arm moves to the height with that stiffness, centred."""
        k = _num(k_N_per_m, "k_N_per_m")
        try:
            z = self.params.stiffness.height_for(k)
        except OutOfRangeError as exc:
            raise CommandError(str(exc)) from None
        res = self.set_arm_target((0.0, 0.0, z))
        res.applied["height_mm"] = res.applied["p_DE"][2] * 1e3
        res.applied["k_N_per_m"] = k
        return res

    @_recorded
    @_recorded
    def set_arm_torque(self, enabled: bool) -> CommandResult:
        """Arm servo torque on or off. After a servo fault turned it off, the operator turns it back on
        here (the driver first holds the present position, so the arm does not jump)."""

        def apply(c: Controller) -> None:
            if enabled:
                bad = [s.fault or "fault" for s in c.arm.read_state().servos if not s.ok]
                if bad:
                    raise CommandError(f"servo fault ({', '.join(bad)}): clear it before torque on", 409)
            c.arm.set_torque(bool(enabled))

        self._run(apply)
        return CommandResult(
            message=f"arm torque {'on' if enabled else 'off'}", applied={"torque": bool(enabled)}
        )

    def set_compensation(self, enabled: bool) -> CommandResult:
        self._run(lambda c: c.set_targets(compensate=bool(enabled)))
        return CommandResult(applied={"compensate": bool(enabled)})

    # --- body --------------------------------------------------------------------------------

    def _check_body(self, p: V3) -> None:
        s = self.settings
        if abs(p[0]) > s.geofence_xy_m or abs(p[1]) > s.geofence_xy_m:
            raise CommandError(f"target outside the geofence |x|, |y| <= {s.geofence_xy_m} m")
        alt = -p[2]
        if not s.altitude_min_m <= alt <= s.altitude_max_m:
            raise CommandError(
                f"target altitude {alt:.2f} m outside [{s.altitude_min_m}, {s.altitude_max_m}] m (NED: z = -altitude)"
            )

    @_recorded
    def set_body_target(self, p_WB: Any) -> CommandResult:
        p = _vec3(p_WB, "p_WB")
        self._check_body(p)

        def apply(c: Controller) -> None:
            if c.phase not in (Phase.FLYING,):
                raise CommandError(f"cannot go to a position while {c.phase.value}", 409)
            c.set_targets(p_WB=p)

        self._run(apply)
        return CommandResult(applied={"p_WB": list(p)})

    @_recorded
    def set_attitude(self, pitch_deg: Any = None, yaw_deg: Any = None) -> CommandResult:
        changes: dict[str, float] = {}
        if pitch_deg is not None:
            pd = _num(pitch_deg, "pitch_deg")
            if abs(pd) > self.settings.pitch_max_deg:
                raise CommandError(f"pitch {pd:.1f} deg beyond +-{self.settings.pitch_max_deg:.0f} deg")
            changes["pitch"] = math.radians(pd)
        if yaw_deg is not None:
            yd = _num(yaw_deg, "yaw_deg")
            changes["yaw"] = math.radians((yd + 180.0) % 360.0 - 180.0)
        self._run(lambda c: c.set_targets(**changes))
        return CommandResult(applied={k + "_deg": math.degrees(v) for k, v in changes.items()})

    @_recorded
    def set_ee_target(self, p_WE: Any, mode: str = "auto") -> CommandResult:
        """End-effector target in W. ``mode``: "arm" moves only the arm (clamped), "body" moves the
        body and keeps the arm reference, "auto" uses the arm when it can reach, else the body."""
        e = _vec3(p_WE, "p_WE")
        if mode not in ("auto", "arm", "body"):
            raise CommandError("mode must be 'auto', 'arm' or 'body'")
        P = self.params
        snap = self.loop.snapshot()
        R = np.array(
            reference_rotation(math.radians(snap.pitch_ref_deg), math.radians(snap.yaw_ref_deg))
        ).reshape(3, 3)
        p_ref = np.asarray(
            snap.body_ref
        )  # the reference the controller holds (the body itself on the ground)
        p_DE = P.mount.R_BD.T @ (R.T @ (np.asarray(e) - p_ref) - P.mount.p_BD)
        p_t: V3 = tuple(p_DE.tolist())  # type: ignore[assignment]
        reach = ik_tuple(P.delta, *p_t)[0] == IK_OK
        if mode == "arm" or (mode == "auto" and reach):
            res = self.set_arm_target(p_t)
            res.applied["moved"] = "arm"
            return res
        arm_ref = np.asarray(snap.p_DE_ref)
        body = tuple((np.asarray(e) - R @ (P.mount.p_BD + P.mount.R_BD @ arm_ref)).tolist())
        res = self.set_body_target(body)
        res.applied["moved"] = "body"
        return res

    # --- vehicle -----------------------------------------------------------------------------

    @_recorded
    def arm(self) -> CommandResult:
        def check(c: Controller) -> Any:
            if c.phase == Phase.KILLED:
                raise CommandError("killed: restart the server (or reset the simulator) to fly again", 409)
            vs = c.flight.read_state()
            if vs.link.value == "lost":
                raise CommandError("flight controller link lost: cannot arm", 503)
            if not vs.landed:
                raise CommandError("arm only on the ground", 409)
            return c.flight

        flight = self._run(check)
        # A real flight controller answers in milliseconds to seconds: wait here, not on the loop.
        try:
            flight.arm()
        except (LinkLost, DeviceTimeout) as exc:  # the flight controller is not answering
            raise CommandError(str(exc), 503) from None
        except BackendError as exc:  # it answered, and refused
            raise CommandError(str(exc), 409) from None

        def done(c: Controller) -> None:
            if c.phase != Phase.KILLED:
                c.phase = Phase.IDLE

        self._run(done)
        return CommandResult(message="armed")

    @_recorded
    def disarm(self) -> CommandResult:
        def apply(c: Controller) -> None:
            vs = c.flight.read_state()
            if not vs.landed:
                raise CommandError("disarm only on the ground (land first, or kill)", 409)
            c.flight.disarm()
            c.phase = Phase.IDLE

        self._run(apply)
        return CommandResult(message="disarmed")

    @_recorded
    def takeoff(self, altitude_m: Any = 1.0) -> CommandResult:
        alt = _num(altitude_m, "altitude_m")
        s = self.settings
        if not s.altitude_min_m <= alt <= s.altitude_max_m:
            raise CommandError(
                f"take-off altitude {alt} m outside [{s.altitude_min_m}, {s.altitude_max_m}] m"
            )

        def apply(c: Controller) -> None:
            vs = c.flight.read_state()
            if not vs.armed:
                raise CommandError("arm first", 409)
            if c.phase not in (Phase.IDLE,):
                raise CommandError(f"cannot take off while {c.phase.value}", 409)
            c.takeoff(alt)

        self._run(apply)
        return CommandResult(message=f"taking off to {alt:.2f} m")

    @_recorded
    def land(self) -> CommandResult:
        def apply(c: Controller) -> None:
            if c.phase not in (Phase.FLYING, Phase.TAKEOFF):
                raise CommandError(f"cannot land while {c.phase.value}", 409)
            c.land()

        self._run(apply)
        return CommandResult(message="landing")

    @_recorded
    def kill(self) -> CommandResult:
        """Motors off now: the backend is cut directly from this thread (not queued behind the loop,
        which may be what is failing); the loop then sees the killed phase and stays there."""
        ctl = self.loop.controller
        ctl.phase = Phase.KILLED
        ctl.flight.kill()
        self.loop.warn("KILL: motors stopped by the operator")
        return CommandResult(message="killed: motors stopped")

    # --- teleop ------------------------------------------------------------------------------

    def teleop_heartbeat(self, now: float) -> None:
        """An operator message on /ws/teleop (perf_counter time): feeds the deadman."""
        self.loop.teleop_last = now

    def teleop_end(self) -> None:
        self.loop.teleop_last = None
