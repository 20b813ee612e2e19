"""The web front's mirror of the flight core's alerts (:mod:`pliant.server.alerts`).

The core keeps the alerts, their severities, the latched criticals and the folding level every
screen shows; it sends each new or changed alert (:class:`~pliant.server.messages.AlertMsg`) and,
when this process says hello, the whole list. This mirror only keeps what it was told, for
``GET /console/alerts`` and ``GET /api/alerts``: nothing here computes a level or a severity.

Thread-safe: the link's reader thread writes, the routes read.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

from pliant.server.messages import AlertView


class AlertMirror:
    def __init__(self, keep: int = 500) -> None:
        self._lock = threading.Lock()
        self._alerts: OrderedDict[int, AlertView] = OrderedDict()
        self._keep = keep
        self._seq = 0

    @property
    def seq(self) -> int:
        return self._seq

    def put(self, a: AlertView) -> None:
        """A new or changed alert from the core (a change names the alert it ``replaces``)."""
        with self._lock:
            if a.replaces:
                self._alerts.pop(a.replaces, None)
            self._alerts.pop(a.seq, None)
            self._alerts[a.seq] = a
            while len(self._alerts) > self._keep:
                self._alerts.popitem(last=False)
            self._seq = max(self._seq, a.seq)

    def since(self, after: int, limit: int = 200) -> list[AlertView]:
        """Alerts with ``seq > after`` (oldest first), at most ``limit`` of the newest."""
        with self._lock:
            out = [a for s, a in self._alerts.items() if s > after]
        out.sort(key=lambda a: a.seq)
        return out[-limit:]

    def latched(self) -> list[AlertView]:
        """The critical alerts not yet acknowledged."""
        with self._lock:
            return [a for a in self._alerts.values() if a.latched]
