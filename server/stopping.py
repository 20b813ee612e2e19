"""SIGTERM and SIGINT for ``pliant serve``: caught from the first moment, never lost, never a deadlock.

``pliant serve`` is often the child of a supervisor that forwards signals: ``timeout``, a shell, a
container runtime. A stop to the process group then arrives twice within microseconds (the group's
and the one ``timeout`` forwards). The handler used to set a :class:`threading.Event`; a Python
signal handler runs in the main thread between two bytecodes, and may run *inside another handler*
(or inside the main thread's own ``Event.wait``), so the second signal's ``Event.set()`` waited for
the event's lock, held by the first one's ``Event.set()`` on the same thread: the server never began
to stop (1 of 3 trials in the issue, still running 9 minutes later).

So the handler here takes no lock: it appends to a list (one C call, so a nested handler cannot lose
a count) and writes one byte to a non-blocking pipe, whose read end the main thread waits on with
``select``. It is installed first thing in ``pliant serve`` (before the settings, the backends or a
child exist), so a signal at any moment of start-up is kept and acted on once the core runs: on the
ground it exits, in flight it lands first; a second signal exits at once. "Second" means sent after
the landing began: the copies that arrive with the first (a supervisor's forwarded one) are the same
request, so the core lets ``shutdown_signal_settle_s`` pass, landing already, before it listens for
another (``pliant serve`` under ``timeout`` would otherwise never land: its two copies of one
SIGTERM read as "exit at once").
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
from typing import Any

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopSignals:
    """The stop requests received so far. Install once, from the main thread."""

    def __init__(self) -> None:
        self._got: list[int] = []
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)

    def install(self) -> StopSignals:
        for sig in SIGNALS:
            signal.signal(sig, self._handler)
        return self

    def _handler(self, signum: int, _frame: Any) -> None:
        # No lock, no allocation that could block, nothing that can raise: see the module docstring.
        self._got.append(signum)
        with contextlib.suppress(OSError):  # the pipe full (many signals): one byte is enough
            os.write(self._w, b"\0")

    @property
    def count(self) -> int:
        return len(self._got)

    @property
    def requested(self) -> bool:
        return bool(self._got)

    def is_set(self) -> bool:
        return self.requested

    def wait(self, timeout_s: float, at_least: int = 1) -> bool:
        """Wait up to ``timeout_s`` until ``at_least`` signals have come; True if they have."""
        if self.count >= at_least:
            return True
        # select() is retried after a handler runs (PEP 475); the handler's byte then wakes it.
        readable, _, _ = select.select([self._r], [], [], max(0.0, timeout_s))
        if readable:
            with contextlib.suppress(OSError):
                os.read(self._r, 4096)
        return self.count >= at_least

    def after(self, mark: int) -> _After:
        """Whether a signal came after the first ``mark`` (``count`` at the moment that matters)."""
        return _After(self, mark)

    def close(self) -> None:
        """Back to the default handlers; the pipe closed."""
        for sig in SIGNALS:
            with contextlib.suppress(ValueError, OSError):
                signal.signal(sig, signal.SIG_DFL)
        for fd in (self._r, self._w):
            with contextlib.suppress(OSError):
                os.close(fd)


class _After:
    """Event-like: a signal came after the first ``mark`` ones (the one that exits at once)."""

    def __init__(self, stop: StopSignals, mark: int) -> None:
        self._stop, self._mark = stop, mark

    def is_set(self) -> bool:
        return self._stop.count > self._mark

    def wait(self, timeout_s: float) -> bool:
        return self._stop.wait(timeout_s, at_least=self._mark + 1)
