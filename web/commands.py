"""The web front's command API, used alike by HTTP, the websockets, the viser GUI and missions.

It checks a command's shape (numbers are finite numbers, vectors have three of them) so a bad value
gets a clear error at once, then sends the command to the flight core, which decides what it means
and whether it is allowed now (:mod:`pliant.server.commands`), and returns the core's outcome as a
:class:`CommandResult` or raises :class:`CommandError` with the status and the core's reason.
Every method has a blocking twin for threads (``commands.sync.set_stiffness(...)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from pliant.control.delta import home_position
from pliant.control.params import Params
from pliant.server import messages as m
from pliant.server.settings import Settings
from pliant.web.link import CoreLink

V3 = tuple[float, float, float]


class CommandError(Exception):
    """A command that cannot be carried out: ``status`` is the HTTP status to report; ``refusal``
    the core's reason as data (None for a shape error found here)."""

    def __init__(self, message: str, status: int = 422, refusal: m.Refusal | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.refusal = refusal


@dataclass
class CommandResult:
    ok: bool = True
    message: str = ""
    warnings: list[str] = field(default_factory=list)
    applied: dict[str, Any] = field(default_factory=dict)
    superseded: bool = False


def _vec3(x: Any, name: str) -> V3:
    try:
        if isinstance(x, str | bytes):
            raise TypeError
        v = tuple(x)
    except TypeError:
        raise CommandError(f"{name} must be three numbers") from None
    if len(v) != 3:
        raise CommandError(f"{name} must have 3 components, got {len(v)}")
    return tuple(_num(a, f"{name}[{i}]") for i, a in enumerate(v))  # type: ignore[return-value]


def _num(x: Any, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise CommandError(f"{name} must be a number, got {type(x).__name__}")
    v = float(x)
    if not math.isfinite(v):
        raise CommandError(f"{name} must be finite, got {v}")
    return v


def result_of(o: m.Outcome) -> CommandResult:
    if not o.ok:
        raise CommandError(o.message, o.status, o.refusal)
    return CommandResult(
        ok=True,
        message=o.message,
        warnings=list(o.warnings),
        applied=o.applied.as_dict(),
        superseded=o.superseded,
    )


class Commands:
    """Commands of one principal: ``session`` (the core's session they carry; a call may name
    another), ``origin`` the path, for the flight record (http, console, ui, teleop, mission)."""

    def __init__(
        self,
        link: CoreLink,
        settings: Settings,
        params: Params,
        origin: str = "http",
        timeout_s: float = 2.0,
        session: int = 0,
    ) -> None:
        self.link = link
        self.settings = settings
        self.params = params
        self.origin = origin
        self.timeout_s = timeout_s
        self.session = session
        self.home: V3 = tuple(home_position(params.delta).tolist())
        self.sync = _Sync(self)

    def with_origin(self, origin: str) -> Commands:
        return Commands(self.link, self.settings, self.params, origin, self.timeout_s, self.session)

    def as_principal(self, session: int, origin: str | None = None) -> Commands:
        """The same commands, carrying principal ``session``."""
        return Commands(self.link, self.settings, self.params, origin or self.origin, self.timeout_s, session)

    async def send(
        self, cls: type[m.Command], session: int = 0, received: float = 0.0, **fields: Any
    ) -> CommandResult:
        o = await self.link.call(
            cls,
            self.timeout_s,
            session=session or self.session,
            received=received,
            origin=self.origin,
            **fields,
        )
        return result_of(o)

    def send_sync(
        self, cls: type[m.Command], session: int = 0, received: float = 0.0, **fields: Any
    ) -> CommandResult:
        o = self.link.call_sync(
            cls,
            self.timeout_s,
            session=session or self.session,
            received=received,
            origin=self.origin,
            **fields,
        )
        return result_of(o)

    # --- the commands (each builds one message; the core applies it) -----------------------

    @staticmethod
    def message(name: str, *args: Any, **kw: Any) -> list[tuple[type[m.Command], dict[str, Any]]]:
        """The message(s) a named command sends, with its arguments checked."""
        return _BUILD[name](*args, **kw)

    async def run(
        self, name: str, *args: Any, session: int = 0, received: float = 0.0, **kw: Any
    ) -> CommandResult:
        res = CommandResult()
        for cls, fields in self.message(name, *args, **kw):
            r = await self.send(cls, session=session, received=received, **fields)
            res.message = r.message or res.message
            res.warnings += r.warnings
            res.applied.update(r.applied)
            res.superseded = res.superseded or r.superseded
        return res

    def run_sync(self, name: str, *args: Any, session: int = 0, **kw: Any) -> CommandResult:
        res = CommandResult()
        for cls, fields in self.message(name, *args, **kw):
            r = self.send_sync(cls, session=session, **fields)
            res.message = r.message or res.message
            res.warnings += r.warnings
            res.applied.update(r.applied)
        return res

    async def set_arm_target(self, p_DE: Any, clamp: bool = True, **kw: Any) -> CommandResult:
        """Arm reference in D (m). Clamped into the workspace with a warning when unreachable (or
        refused with ``clamp`` false)."""
        return await self.run("set_arm_target", p_DE, clamp, **kw)

    async def set_arm_height(self, height_mm: Any, keep: str = "ee", **kw: Any) -> CommandResult:
        """Arm height along z_D (mm); the lateral offset is kept. In flight ``keep`` "ee" keeps the
        end effector where it is (the body moves), "body" keeps the body (the end effector moves)."""
        return await self.run("set_arm_height", height_mm, keep, **kw)

    async def set_stiffness(self, k_N_per_m: Any, keep: str = "ee", **kw: Any) -> CommandResult:
        """Arm stiffness (N/m): the arm moves to the height with that stiffness; the offset is kept;
        ``keep`` as :meth:`set_arm_height`'s."""
        return await self.run("set_stiffness", k_N_per_m, keep, **kw)

    async def set_arm_torque(self, enabled: bool, **kw: Any) -> CommandResult:
        return await self.run("set_arm_torque", enabled, **kw)

    async def set_compensation(self, enabled: bool, **kw: Any) -> CommandResult:
        return await self.run("set_compensation", enabled, **kw)

    async def set_body_target(self, p_WB: Any, force_hold: bool = False, **kw: Any) -> CommandResult:
        """Body position target (W, m). ``force_hold``: the caller regulates a contact force with it
        (the missions' approach and push): in contact the flight core's position integral then holds
        its force along the arm's axis (pliant.control.pose), so the force answers the target as a
        spring with known dynamics. Any other body target clears it."""
        return await self.run("set_body_target", p_WB, force_hold, **kw)

    async def set_attitude(self, pitch_deg: Any = None, yaw_deg: Any = None, **kw: Any) -> CommandResult:
        return await self.run("set_attitude", pitch_deg, yaw_deg, **kw)

    async def set_ee_target(
        self, p_WE: Any, mode: str = "auto", clamp: bool = True, **kw: Any
    ) -> CommandResult:
        return await self.run("set_ee_target", p_WE, mode, clamp, **kw)

    async def arm(self, **kw: Any) -> CommandResult:
        return await self.run("arm", **kw)

    async def disarm(self, **kw: Any) -> CommandResult:
        return await self.run("disarm", **kw)

    async def takeoff(self, altitude_m: Any = 1.0, **kw: Any) -> CommandResult:
        return await self.run("takeoff", altitude_m, **kw)

    async def land(self, **kw: Any) -> CommandResult:
        return await self.run("land", **kw)

    async def kill(self, reason: str = "operator", key: str = "", **kw: Any) -> CommandResult:
        """Motors off now (the core handles it ahead of everything else); ``key``: the session key
        the request came with (the core names who killed from it)."""
        return await self.run("kill", reason, key, **kw)

    async def reset_kill(self, **kw: Any) -> CommandResult:
        return await self.run("reset_kill", **kw)

    async def take_control(self, **kw: Any) -> CommandResult:
        """This principal takes control from whoever holds it (a mission that loses it ends)."""
        return await self.run("take_control", **kw)

    async def release_control(self, **kw: Any) -> CommandResult:
        return await self.run("release_control", **kw)

    async def resume(self, **kw: Any) -> CommandResult:
        """After a protection: this principal's stream may act again; ends its teleop hold."""
        return await self.run("resume", **kw)

    async def ack_alert(self, seq: int = 0, **kw: Any) -> CommandResult:
        """Acknowledge latched critical alert ``seq`` (0: every one)."""
        return await self.run("ack_alert", seq, **kw)


def _one(cls: type[m.Command], **fields: Any) -> list[tuple[type[m.Command], dict[str, Any]]]:
    return [(cls, fields)]


def _attitude(pitch_deg: Any = None, yaw_deg: Any = None) -> list[tuple[type[m.Command], dict[str, Any]]]:
    out: list[tuple[type[m.Command], dict[str, Any]]] = []
    if pitch_deg is not None:
        out.append((m.Pitch, {"pitch_deg": _num(pitch_deg, "pitch_deg")}))
    if yaw_deg is not None:
        out.append((m.Yaw, {"yaw_deg": _num(yaw_deg, "yaw_deg")}))
    if not out:
        raise CommandError("give pitch_deg, yaw_deg or both")
    return out


def _keep(keep: Any) -> str:
    if keep not in ("ee", "body"):
        raise CommandError(f"keep must be 'ee' or 'body', got {keep!r}")
    return str(keep)


def _mode(mode: Any) -> str:
    if mode not in ("auto", "arm", "body"):
        raise CommandError("mode must be 'auto', 'arm' or 'body'")
    return str(mode)


def _bool(x: Any, name: str) -> bool:
    if not isinstance(x, bool):
        raise CommandError(f"{name} must be true or false, got {type(x).__name__}")
    return x


_BUILD: dict[str, Any] = {
    "set_arm_target": lambda p, clamp=True: _one(
        m.ArmTarget, p_DE=_vec3(p, "p_DE"), clamp=_bool(clamp, "clamp")
    ),
    "set_arm_height": lambda h, keep="ee": _one(
        m.ArmHeight, height_mm=_num(h, "height_mm"), keep=_keep(keep)
    ),
    "set_stiffness": lambda k, keep="ee": _one(m.Stiffness, k_N_per_m=_num(k, "k_N_per_m"), keep=_keep(keep)),
    "set_arm_torque": lambda on: _one(m.ArmTorque, enabled=_bool(on, "enabled")),
    "set_compensation": lambda on: _one(m.Compensation, enabled=_bool(on, "enabled")),
    "set_body_target": lambda p, force_hold=False: _one(
        m.BodyTarget, p_WB=_vec3(p, "p_WB"), force_hold=_bool(force_hold, "force_hold")
    ),
    "set_attitude": _attitude,
    "set_ee_target": lambda p, mode="auto", clamp=True: _one(
        m.EeTarget, p_WE=_vec3(p, "p_WE"), mode=_mode(mode), clamp=_bool(clamp, "clamp")
    ),
    "teleop_beat": lambda: _one(m.TeleopBeat),
    "arm": lambda: _one(m.ArmMotors),
    "disarm": lambda: _one(m.DisarmMotors),
    "takeoff": lambda alt=1.0: _one(m.Takeoff, altitude_m=_num(alt, "altitude_m")),
    "land": lambda: _one(m.Land),
    "kill": lambda reason="operator", key="": _one(m.Kill, reason=str(reason)[:200], key=str(key)[:100]),
    "reset_kill": lambda: _one(m.ResetKill),
    "take_control": lambda: _one(m.TakeControl),
    "release_control": lambda: _one(m.ReleaseControl),
    "resume": lambda: _one(m.Resume),
    "ack_alert": lambda seq=0: _one(m.AckAlert, seq=_int(seq, "seq")),
}


def _int(x: Any, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or x < 0:
        raise CommandError(f"{name} must be a non-negative integer")
    return x


class _Sync:
    """Blocking twins of :class:`Commands`' methods, for threads (viser callbacks)."""

    def __init__(self, c: Commands) -> None:
        self._c = c

    def __getattr__(self, name: str) -> Any:
        if name not in _BUILD:
            raise AttributeError(name)

        def call(*args: Any, session: int = 0, **kw: Any) -> CommandResult:
            return self._c.run_sync(name, *args, session=session, **kw)

        call.__name__ = name
        return call
