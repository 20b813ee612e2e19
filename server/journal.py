"""The flight core's journal: the warnings every client sees, and the record of every event."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

from pliant.server.recorder import FlightRecorder

log = logging.getLogger("pliant.core")


class Journal:
    """Thread-safe. ``warn`` shows a line to every client (the last 20) and records it;
    ``record`` writes to the flight record when there is one."""

    def __init__(self, recorder: FlightRecorder | None = None, keep: int = 20) -> None:
        self.recorder = recorder
        self._warnings: deque[str] = deque(maxlen=keep)
        self._lock = threading.Lock()
        self._tuple: tuple[str, ...] = ()

    def warn(self, text: str) -> None:
        line = f"{time.strftime('%H:%M:%S')} {text}"
        with self._lock:
            self._warnings.append(line)
            self._tuple = tuple(self._warnings)
        log.warning(text)
        self.record("/warning", {"text": text})

    def warnings(self) -> tuple[str, ...]:
        return self._tuple

    def record(self, topic: str, data: Any) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, data)
