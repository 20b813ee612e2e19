"""The flight core's device worker: runs device calls that may wait (arming a real flight controller
takes milliseconds to seconds) off the control loop, and hands their results back to it."""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

from pliant.server.commands import CommandError, Deferred
from pliant.server.messages import Command


class DeviceWorker:
    def __init__(self) -> None:
        self._todo: queue.Queue[tuple[Command, Deferred] | None] = queue.Queue(maxsize=16)
        self._done: queue.SimpleQueue[tuple[Command, Deferred, Any, CommandError | None]] = (
            queue.SimpleQueue()
        )
        self._t = threading.Thread(target=self._run, name="pliant-device-worker", daemon=True)
        self._t.start()

    def submit(self, cmd: Command, d: Deferred) -> bool:
        try:
            self._todo.put_nowait((cmd, d))
            return True
        except queue.Full:
            return False

    def completed(self) -> list[tuple[Command, Deferred, Any, CommandError | None]]:
        """Calls finished since the last time: (command, deferred, result, error)."""
        out = []
        while True:
            try:
                out.append(self._done.get_nowait())
            except queue.Empty:
                return out

    def _run(self) -> None:
        while True:
            item = self._todo.get()
            if item is None:
                return
            cmd, d = item
            if time.monotonic() > cmd.deadline:
                self._done.put(
                    (
                        cmd,
                        d,
                        None,
                        CommandError("not applied: its deadline passed before the device call", 503),
                    )
                )
                continue
            try:
                self._done.put((cmd, d, d.call(), None))
            except CommandError as exc:
                self._done.put((cmd, d, None, exc))
            except Exception as exc:  # a driver bug must not kill the worker
                self._done.put((cmd, d, None, CommandError(f"device call failed: {exc}", 503)))

    def stop(self) -> None:
        try:
            self._todo.put(None, timeout=1.0)
        except queue.Full:
            pass
        self._t.join(3.0)
