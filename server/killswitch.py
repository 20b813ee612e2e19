"""The motors-off latch of the flight core (the kill switch).

:meth:`KillSwitch.kill` cuts the flight backend at once, from any thread, and latches;
:meth:`KillSwitch.guarded` sends a command only while not latched, under the same lock, so no command
sent by a tick that was already running can follow a kill. Only :meth:`KillSwitch.reset` clears it
(the kill reset, on the ground with the motors disarmed: pliant.server.commands).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from pliant.hardware.backend import FlightBackend


class KillSwitch:
    """The motors-off latch. :meth:`kill` cuts the flight backend at once, from any thread, and
    latches; :meth:`guarded` sends a command only while not latched, under the same lock, so no
    command sent by a tick that was already running can follow a kill."""

    def __init__(self, flight: FlightBackend) -> None:
        self._flight = flight
        self._lock = threading.Lock()
        self._latched = False
        self.reason = ""

    @property
    def latched(self) -> bool:
        return self._latched

    def kill(self, reason: str = "") -> bool:
        """Motors off (again, if latched already: a kill is idempotent). True when this one latched;
        the reason kept is the first kill's (who killed)."""
        with self._lock:
            first = not self._latched
            if first:
                self.reason = reason or "kill"  # before the latch: a reader sees both
            self._latched = True
            self._flight.kill()
            return first

    def guarded(self, send: Callable[..., Any], *args: Any) -> bool:
        with self._lock:
            if self._latched:
                return False
            send(*args)
            return True

    def reset(self) -> None:
        with self._lock:
            self._latched = False
            self.reason = ""
