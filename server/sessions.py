"""Operator sessions, the operator lock and the control holder's deadman. Lives in the flight core.

An interactive operator connection (a browser UI, a ``/ws/teleop`` client) opens a *session*. One
session at a time holds control: the first one, or the one that last took it over. Only the holder's
targets are accepted from sessions (others get 409); HTTP scripts and missions are not sessions.

The deadman belongs to the holder: it is *live* from the holder's first teleop message (a target or
a heartbeat) and trips when

* no valid message from the holder was *received* for ``deadman_s`` (the age is measured from the
  front's receive time, carried in the message, not from when the core processed it), or
* the holder's connection closes while live (an immediate hold).

Nobody else's messages, connections or disconnects change it (a script's HTTP commands included).
Once tripped it stays tripped until the holder sends a valid message again, or another session takes
control (or is granted it, the holder having left): the new holder starts with an idle deadman.

Each session belongs to a *peer*, the web process whose socket carries it (the front, or the teleop
gateway): when a peer goes away only its sessions end. A session may have a *key* (a console page's),
by which connections in any peer join it; the key ends with the session.

Thread-safe: the core's channel readers feed it, the control loop polls it.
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


class DeadmanState(StrEnum):
    IDLE = "idle"  # the holder has not teleoperated (or has just been granted control)
    LIVE = "live"
    TRIPPED = "tripped"


@dataclass(frozen=True)
class LockEvent:
    kind: str  # "granted", "taken_over", "released"
    session: int
    by: int | None
    t: float


class Sessions:
    def __init__(self, deadman_s: float, max_events: int = 100) -> None:
        self.deadman_s = float(deadman_s)
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._labels: dict[int, str] = {}
        self._roles: dict[int, str] = {}
        self._peers: dict[int, int] = {}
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
        self._dm_trip_t = 0.0

    # --- sessions and the lock --------------------------------------------------------------

    def open(self, label: str, role: str = "operator", peer: int = 0) -> int:
        """A new connection of ``peer``; returns its id. An operator session takes control if nobody
        holds it."""
        with self._lock:
            sid = next(self._ids)
            self._labels[sid] = label[:60]
            self._roles[sid] = role
            self._peers[sid] = peer
            if role == "operator" and not self.holder:
                self._grant(sid, None)
        return sid

    def issue_key(self, sid: int) -> str:
        """A new unguessable key for open session ``sid`` (it ends with the session)."""
        key = secrets.token_urlsafe(32)
        with self._lock:
            if sid not in self._labels:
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
        return self._peers.get(sid)

    def close(self, sid: int) -> None:
        """The connection ``sid`` closed. The holder closing while its deadman is live trips it."""
        with self._lock:
            known = self._labels.pop(sid, None) is not None
            self._roles.pop(sid, None)
            self._peers.pop(sid, None)
            key = self._key_of.pop(sid, None)
            if key is not None:
                self._keys.pop(key, None)
            if sid == self.holder:
                if self._dm == DeadmanState.LIVE:
                    self._dm = DeadmanState.TRIPPED
                    self._dm_trip_t = time.monotonic()
                    self._dm_reason = f"teleop deadman: the control holder (session {sid}) disconnected"
                self.holder, self.since = 0, None
                self.events.append(LockEvent("released", sid, None, time.time()))
        if known:
            for cb in list(self.on_closed):
                cb(sid)

    def close_all(self) -> None:
        """Every session is gone (the holder's deadman trips if live)."""
        for sid in list(self._labels):
            self.close(sid)

    def close_peer(self, peer: int) -> None:
        """Web process ``peer`` went away: its sessions are gone (the holder's deadman trips if live)."""
        for sid, p in list(self._peers.items()):
            if p == peer:
                self.close(sid)

    def take(self, sid: int) -> None:
        """``sid`` takes control now; the previous holder's targets are refused from now on."""
        with self._lock:
            if sid not in self._labels:
                raise KeyError(f"no session {sid}")
            if self._roles.get(sid) != "operator":
                raise PermissionError("a viewer cannot take control")
            if sid == self.holder:
                return
            self._grant(sid, self.holder or None)

    def _grant(self, sid: int, prev: int | None) -> None:
        self.holder, self.since = sid, time.time()
        # The new holder's deadman starts with its first message; taking control ends a hold.
        self._dm = DeadmanState.IDLE
        self._dm_reason = ""
        self.events.append(LockEvent("taken_over" if prev else "granted", sid, prev, time.time()))

    def holds(self, sid: int) -> bool:
        return sid != 0 and sid == self.holder

    def exists(self, sid: int) -> bool:
        return sid in self._labels

    def label(self, sid: int) -> str:
        return self._labels.get(sid, "?")

    def describe(self) -> str:
        with self._lock:
            if not self.holder:
                return "nobody holds control"
            since = time.strftime("%H:%M:%S", time.localtime(self.since)) if self.since else "?"
            return f"control held by {self._labels.get(self.holder, '?')} #{self.holder} since {since}"

    def control_view(self) -> ControlView:
        with self._lock:
            return ControlView(
                holder=self.holder,
                label=self._labels.get(self.holder, "") if self.holder else "",
                since=self.since,
                sessions=len(self._labels),
            )

    # --- the deadman ------------------------------------------------------------------------

    def feed(self, sid: int, received: float) -> bool:
        """A valid teleop message from ``sid``, received at ``received`` (monotonic). Only the holder's
        feed the deadman; returns whether ``sid`` holds control."""
        with self._lock:
            if sid == 0 or sid != self.holder:
                return False
            if self._dm == DeadmanState.TRIPPED and received <= self._dm_trip_t:
                return True  # sent before the hold: it does not resume
            self._dm_last_rx = max(self._dm_last_rx, received) if self._dm == DeadmanState.LIVE else received
            self._dm = DeadmanState.LIVE
            self._dm_reason = ""
            return True

    def poll(self, now: float) -> tuple[bool, str]:
        """(tripped, reason) at monotonic time ``now``; trips a live deadman that went silent."""
        with self._lock:
            if self._dm == DeadmanState.LIVE and now - self._dm_last_rx > self.deadman_s:
                self._dm = DeadmanState.TRIPPED
                self._dm_trip_t = now
                self._dm_reason = (
                    f"teleop deadman: no message from the control holder for {self.deadman_s:.1f} s; holding"
                )
            return self._dm == DeadmanState.TRIPPED, self._dm_reason

    def teleop_view(self, now: float) -> TeleopView:
        with self._lock:
            live = self._dm != DeadmanState.IDLE
            return TeleopView(
                active=live,
                deadman_tripped=self._dm == DeadmanState.TRIPPED,
                session=self.holder,
                age_s=(now - self._dm_last_rx) if self._dm == DeadmanState.LIVE else None,
            )
