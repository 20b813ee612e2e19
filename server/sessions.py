"""Principals, the operator lock and the control holder's deadman. Lives in the flight core.

Every command reaches the core with its *principal*: an open session of this registry (the command's
``session``). There is no command without one (:mod:`pliant.server.authority` refuses session 0):

* ``console``: an operator's console page (its ``/ws/teleop?client=console`` socket opens it; the
  page's 3D view and clicks join it by its key);
* ``teleop``: a ``/ws/teleop`` client (a script's teleop stream, a gamepad bridge);
* ``script``: the operator credential on HTTP (one per web process, opened when it starts): what a
  request carries when it names no session key;
* ``mission``: a running mission (opened for it, on behalf of the principal that started it);
* ``viewer``: a read-only page (never commands, never holds control).

**The lock.** One principal at a time *holds control*; only the holder moves the robot (the
exceptions that always pass, such as KILL and land, and the protections that outrank even the holder
are in :mod:`pliant.server.authority`). An interactive session (console, teleop) is granted control
when it opens and nobody holds it; anyone may take it over (:meth:`Sessions.take`); a script never
holds it implicitly: while nobody holds control a script's commands pass, and a script that wants the
lock takes it. A mission holds control while it runs (granted from the principal that started it,
which gets it back when the mission ends, if it is still there).

**The deadman** belongs to the holder's *stream* (teleop frames, ``stream`` commands): it is live
from the holder's first stream frame and trips when no fresh frame from the holder was *received*
for ``deadman_s`` (the age is measured from the time the frame entered the server process, carried in
the message), or when the holder's connection is lost while live (closed without a clean close).
A tripped deadman is a *teleop hold* (:mod:`pliant.server.safety`): it ends only when the holder
resumes (:meth:`Sessions.resume`: an explicit operator action, never a frame of the stream that was
already going), releases control (:meth:`Sessions.release`, a clean close), loses it (another takes
over), or the robot is on the ground (:meth:`Sessions.clear_trip`: landing, disarm, the kill reset).

**The resume gate.** When a protection starts (any hold, the fold retract, a landing, a kill), every
interactive session is *gated*: once the protection has ended, its stream frames are refused until it
resumes (keys released and pressed again, or ``{"resume": true}``): a key or a stream that was already
held when the protection began never moves the robot again by itself.

Each session belongs to a *peer*, the web process whose socket carries it (the front, or the teleop
gateway): when a peer goes away only its sessions end. A session may have a *key* (a console page's),
by which connections in any peer join it; the key ends with the session.

Thread-safe: the core's channel readers feed it, the control loop polls it and applies the lock.
"""

from __future__ import annotations

import itertools
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from pliant.server.messages import ControlView, TeleopView


class Kind(StrEnum):
    """What a principal is (see the module's docstring)."""

    CONSOLE = "console"
    TELEOP = "teleop"
    SCRIPT = "script"
    MISSION = "mission"
    VIEWER = "viewer"


#: principals that may command (a viewer never does)
COMMANDING = frozenset({Kind.CONSOLE, Kind.TELEOP, Kind.SCRIPT, Kind.MISSION})
#: principals granted control when they open and nobody holds it
INTERACTIVE = frozenset({Kind.CONSOLE, Kind.TELEOP})


class DeadmanState(StrEnum):
    IDLE = "idle"  # the holder has not teleoperated (or has just been granted control)
    LIVE = "live"
    TRIPPED = "tripped"


@dataclass(frozen=True)
class LockEvent:
    kind: str  # "granted", "taken_over", "released", "returned"
    session: int
    by: int | None
    t: float


@dataclass
class _Principal:
    kind: Kind
    label: str
    peer: int
    #: the protection that gated this session's stream ("" when not gated)
    gated: str = ""
    #: a mission's: who started it (and gets control back when it ends)
    on_behalf: int = 0


class Sessions:
    def __init__(self, deadman_s: float, max_events: int = 100) -> None:
        self.deadman_s = float(deadman_s)
        self._lock = threading.RLock()
        self._ids = itertools.count(1)
        self._p: dict[int, _Principal] = {}
        self._keys: dict[str, int] = {}
        self._key_of: dict[int, str] = {}
        #: called with the session id after a session ends (outside the lock)
        self.on_closed: list[Callable[[int], None]] = []
        self.holder: int = 0
        self.since: float | None = None
        self.events: deque[LockEvent] = deque(maxlen=max_events)
        self._dm = DeadmanState.IDLE
        self._dm_last_rx = 0.0
        self._dm_reason = ""
        #: the principal whose command the core applied last (who moved the robot last)
        self.last_by = 0
        self._last_by_label = ""

    # --- principals and the lock ------------------------------------------------------------

    def open(self, label: str, kind: Kind | str = Kind.TELEOP, peer: int = 0, on_behalf: int = 0) -> int:
        """A new principal of ``peer``; returns its id. An interactive one takes control if nobody
        holds it; a mission takes it from the principal it runs for (see :meth:`open_mission`)."""
        k = Kind(kind)
        with self._lock:
            sid = next(self._ids)
            self._p[sid] = _Principal(k, label[:60], peer, on_behalf=on_behalf)
            if k in INTERACTIVE and not self.holder:
                self._grant(sid, None)
            elif k == Kind.MISSION:
                self._grant(sid, self.holder or None)
        return sid

    def issue_key(self, sid: int) -> str:
        """A new unguessable key for open session ``sid`` (it ends with the session)."""
        key = secrets.token_urlsafe(32)
        with self._lock:
            if sid not in self._p:
                raise KeyError(f"no session {sid}")
            old = self._key_of.pop(sid, None)
            if old is not None:
                self._keys.pop(old, None)
            self._keys[key] = sid
            self._key_of[sid] = key
        return key

    def resolve(self, key: str) -> int:
        """The open session ``key`` belongs to (0: none, or it has ended)."""
        return self._keys.get(key, 0) if key else 0

    def peer_of(self, sid: int) -> int | None:
        p = self._p.get(sid)
        return p.peer if p is not None else None

    def kind_of(self, sid: int) -> Kind | None:
        p = self._p.get(sid)
        return p.kind if p is not None else None

    def close(self, sid: int, release: bool = False) -> None:
        """The connection ``sid`` closed; ``release``: cleanly (the client said goodbye). The holder's
        connection *lost* while its deadman is live trips it (a hold; a hold already on stays on); a
        clean close releases control and ends its hold. A mission ending hands control back to the
        principal it ran for, if that one is still open."""
        with self._lock:
            p = self._p.pop(sid, None)
            key = self._key_of.pop(sid, None)
            if key is not None:
                self._keys.pop(key, None)
            if p is not None and sid == self.holder:
                if p.kind == Kind.MISSION:
                    back = p.on_behalf if p.on_behalf in self._p else 0
                    self.holder, self.since = back, (time.time() if back else None)
                    self._dm = DeadmanState.IDLE
                    self._dm_reason = ""
                    self.events.append(LockEvent("returned", back, sid, time.time()))
                else:
                    if release:  # a clean close releases control: its hold ends with it
                        self._dm, self._dm_reason = DeadmanState.IDLE, ""
                    elif self._dm == DeadmanState.LIVE:  # lost while teleoperating: a hold
                        self._trip(
                            time.monotonic(),
                            f"teleop deadman: the control holder ({p.label} #{sid}) disconnected; holding",
                        )
                    self.holder, self.since = 0, None
                    self.events.append(LockEvent("released", sid, None, time.time()))
            # (a mission whose starter left hands control to nobody: ids are never reused, so the
            # starter's absence at the mission's end says it)
        if p is not None:
            for cb in list(self.on_closed):
                cb(sid)

    def close_peer(self, peer: int) -> None:
        """Web process ``peer`` went away: its sessions are gone (the holder's deadman trips if live)."""
        for sid, p in list(self._p.items()):
            if p.peer == peer:
                self.close(sid)

    def take(self, sid: int) -> None:
        """``sid`` takes control now; the previous holder's commands are refused from now on (a
        mission that loses control ends). Taking control ends a teleop hold."""
        with self._lock:
            p = self._p.get(sid)
            if p is None:
                raise KeyError(f"no session {sid}")
            if p.kind not in COMMANDING or p.kind == Kind.MISSION:
                raise PermissionError(f"a {p.kind.value} cannot take control")
            if sid == self.holder:
                if self._dm == DeadmanState.TRIPPED:
                    self._dm, self._dm_reason = DeadmanState.IDLE, ""
                return
            self._grant(sid, self.holder or None)

    def release(self, sid: int) -> bool:
        """``sid`` gives control up (nobody holds it then); ends its teleop hold. False if it did
        not hold control."""
        with self._lock:
            if sid == 0 or sid != self.holder:
                return False
            self.holder, self.since = 0, None
            self._dm, self._dm_reason = DeadmanState.IDLE, ""
            self.events.append(LockEvent("released", sid, None, time.time()))
            return True

    def _grant(self, sid: int, prev: int | None) -> None:
        self.holder, self.since = sid, time.time()
        # The new holder's deadman starts with its first stream frame; taking control ends a hold.
        self._dm = DeadmanState.IDLE
        self._dm_reason = ""
        self.events.append(LockEvent("taken_over" if prev else "granted", sid, prev, time.time()))

    def holds(self, sid: int) -> bool:
        return sid != 0 and sid == self.holder

    def exists(self, sid: int) -> bool:
        return sid in self._p

    def label(self, sid: int) -> str:
        p = self._p.get(sid)
        return p.label if p is not None else "?"

    def who(self, sid: int) -> str:
        """``label #id`` of a principal (for refusals: who holds control, who landed)."""
        return f"{self.label(sid)} #{sid}" if sid else "nobody"

    def may_command(self, sid: int) -> str | None:
        """Why principal ``sid`` may not command now, or None: it holds control, or nobody holds it
        and it is one that may command."""
        with self._lock:
            p = self._p.get(sid)
            if p is None:
                return f"session {sid} is not open" if sid else "no principal: every command needs one"
            if p.kind not in COMMANDING:
                return f"a {p.kind.value} can watch but not command"
            if sid == self.holder or (not self.holder and p.kind != Kind.MISSION):
                return None
            h = self._p.get(self.holder)
            if h is not None and h.kind == Kind.MISSION:
                return (
                    f"{self.describe()}: it owns the vehicle; abort it first (POST /api/missions/<id>/abort), "
                    "take control, or land, disarm or kill"
                )
            return f"{self.describe()}: take control first"

    def describe(self) -> str:
        with self._lock:
            if not self.holder:
                return "nobody holds control"
            since = time.strftime("%H:%M:%S", time.localtime(self.since)) if self.since else "?"
            return f"control is held by {self.who(self.holder)} since {since}"

    def note_applied(self, sid: int) -> None:
        """The core applied a command of ``sid`` (the snapshot says who moved the robot last)."""
        if sid != self.last_by:
            self.last_by = sid
            self._last_by_label = self.label(sid) if sid else ""

    def control_view(self) -> ControlView:
        with self._lock:
            h = self._p.get(self.holder)
            return ControlView(
                holder=self.holder,
                label=h.label if h is not None else "",
                kind=h.kind.value if h is not None else "",
                since=self.since,
                sessions=len(self._p),
                last_by=self.last_by,
                last_by_label=self._last_by_label,
            )

    # --- the resume gate --------------------------------------------------------------------

    def gate_all(self, protection: str) -> None:
        """A protection began: every interactive session must resume before its stream acts again,
        and a live deadman rests (the protection holds the robot; the stream's frames are refused
        until it resumes, and then its deadman starts again)."""
        with self._lock:
            for p in self._p.values():
                if p.kind in INTERACTIVE:
                    p.gated = protection
            if self._dm == DeadmanState.LIVE:
                self._dm = DeadmanState.IDLE

    def gated(self, sid: int) -> str:
        """The protection ``sid``'s stream waits to resume after ("" when not gated)."""
        p = self._p.get(sid)
        return p.gated if p is not None else ""

    def resume(self, sid: int) -> None:
        """An explicit operator action of ``sid``: its stream may act again, and, when it may
        command, a teleop hold ends (the holder's own, or one nobody holds control over)."""
        with self._lock:
            p = self._p.get(sid)
            if p is None:
                return
            p.gated = ""
            if self._dm == DeadmanState.TRIPPED and (sid == self.holder or not self.holder):
                self._dm, self._dm_reason = DeadmanState.IDLE, ""

    # --- the deadman ------------------------------------------------------------------------

    def feed(self, sid: int, received: float) -> bool:
        """A fresh, valid stream frame from ``sid``, received at ``received`` (monotonic). Only the
        holder's feed the deadman, and a tripped one stays tripped (it ends with a resume); returns
        whether ``sid`` holds control."""
        with self._lock:
            if sid == 0 or sid != self.holder:
                return False
            if self._dm == DeadmanState.TRIPPED:
                return True
            self._dm_last_rx = max(self._dm_last_rx, received) if self._dm == DeadmanState.LIVE else received
            self._dm = DeadmanState.LIVE
            return True

    def _trip(self, now: float, reason: str) -> None:
        self._dm = DeadmanState.TRIPPED
        self._dm_reason = reason

    def poll(self, now: float) -> tuple[bool, str]:
        """(tripped, reason) at monotonic time ``now``; trips a live deadman that went silent."""
        with self._lock:
            if self._dm == DeadmanState.LIVE and now - self._dm_last_rx > self.deadman_s:
                self._trip(
                    now,
                    f"teleop deadman: no message from the control holder for {self.deadman_s:.1f} s; holding",
                )
            return self._dm == DeadmanState.TRIPPED, self._dm_reason

    @property
    def tripped(self) -> bool:
        """Whether the holder's deadman is tripped now (a teleop hold is due, or in force)."""
        return self._dm == DeadmanState.TRIPPED

    def clear_trip(self) -> None:
        """The robot is on the ground (landed, disarmed, the kill reset): no hold survives it, and the
        holder's deadman starts again with its next stream frame."""
        with self._lock:
            if self._dm == DeadmanState.TRIPPED:
                self._dm, self._dm_reason = DeadmanState.IDLE, ""

    def teleop_view(self, now: float) -> TeleopView:
        with self._lock:
            live = self._dm != DeadmanState.IDLE
            return TeleopView(
                active=live,
                deadman_tripped=self._dm == DeadmanState.TRIPPED,
                session=self.holder,
                age_s=(now - self._dm_last_rx) if self._dm == DeadmanState.LIVE else None,
            )
