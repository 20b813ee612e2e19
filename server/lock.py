"""The operator lock: one controlling interactive connection at a time.

Interactive connections with the operator token (a browser UI through the viser proxy, a
``/ws/teleop`` client) register here. The first one holds control; others are treated as viewers
until they ask to take over. A take-over takes effect at once: the previous holder is told and
becomes a viewer immediately (its GUI and gizmo frames are dropped from then on). Every UI shows who
holds control. HTTP requests (scripts, missions) are not connections and are not locked: a script
with the operator token acts like the operator.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class LockEvent:
    kind: str  # "granted", "taken_over", "released"
    conn: int
    by: int | None
    t: float


class OperatorLock:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._labels: dict[int, str] = {}
        self.holder: int | None = None
        self.since: float | None = None
        self.listeners: list[Callable[[LockEvent], None]] = []
        self.events: list[LockEvent] = []

    def register(self, label: str) -> int:
        """A new operator connection; returns its id. It takes control if nobody holds it."""
        with self._lock:
            cid = next(self._ids)
            self._labels[cid] = label
            granted = self.holder is None
            if granted:
                self.holder, self.since = cid, time.time()
        if granted:
            self._emit(LockEvent("granted", cid, None, time.time()))
        return cid

    def unregister(self, cid: int) -> None:
        with self._lock:
            self._labels.pop(cid, None)
            released = self.holder == cid
            if released:
                self.holder, self.since = None, None
        if released:
            self._emit(LockEvent("released", cid, None, time.time()))

    def take_over(self, cid: int) -> None:
        """``cid`` takes control now; the previous holder becomes a viewer."""
        with self._lock:
            if cid not in self._labels:
                raise KeyError(cid)
            prev = self.holder
            if prev == cid:
                return
            self.holder, self.since = cid, time.time()
        self._emit(LockEvent("taken_over" if prev is not None else "granted", cid, prev, time.time()))

    def holds(self, cid: int) -> bool:
        return self.holder == cid

    def describe(self) -> str:
        with self._lock:
            if self.holder is None:
                return "nobody holds control"
            label = self._labels.get(self.holder, "?")
            return f"control held by {label} #{self.holder} since {time.strftime('%H:%M:%S', time.localtime(self.since))}"

    def _emit(self, ev: LockEvent) -> None:
        self.events.append(ev)
        for cb in list(self.listeners):
            try:
                cb(ev)
            except Exception:  # noqa: BLE001 - a listener must not break the lock
                pass
