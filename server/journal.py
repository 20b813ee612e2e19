"""The flight core's journal: the warnings every client sees, and the record of every event."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pliant.server.recorder import FlightRecorder

log = logging.getLogger("pliant.core")


class Journal:
    """Thread-safe. ``warn`` (``info``, ``say`` with a severity) shows a line to every client (the
    last 20 in the snapshot's ``warnings``; every one as an alert of its severity, through
    ``on_line``) and records it; ``record`` writes to the flight record when there is one."""

    def __init__(self, recorder: FlightRecorder | None = None, keep: int = 20) -> None:
        self.recorder = recorder
        self._warnings: deque[str] = deque(maxlen=keep)
        self._lock = threading.Lock()
        self._tuple: tuple[str, ...] = ()
        #: called with (severity, text, wall time) for every line (the core's alert list)
        self.on_line: list[Callable[[str, str, float], None]] = []

    def say(self, severity: str, text: str) -> None:
        t = time.time()
        line = f"{time.strftime('%H:%M:%S', time.localtime(t))} {text}"
        with self._lock:
            self._warnings.append(line)
            self._tuple = tuple(self._warnings)
        if severity == "info":
            log.info(text)
        else:
            log.warning(text)
        self.record("/warning", {"text": text, "severity": severity})
        for cb in list(self.on_line):
            cb(severity, text, t)

    def warn(self, text: str) -> None:
        self.say("warning", text)

    def info(self, text: str) -> None:
        self.say("info", text)

    def warnings(self) -> tuple[str, ...]:
        return self._tuple

    def record(self, topic: str, data: Any) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, data)
