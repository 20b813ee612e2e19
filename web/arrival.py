"""When a frame entered this web process, conservatively: the teleop deadman's clock.

A frame's receive time is read when the websocket handler gets it, which can be long after its bytes
arrived: the process was stopped (SIGSTOP, a debugger), starved, or its event loop busy; the bytes
waited in the kernel's socket buffer meanwhile. Stamping such a frame "now" makes a stale input look
fresh: it would feed the deadman, and be applied, seconds late.

:class:`ArrivalClock` ticks on the event loop every ``period_s``. A frame read while the loop keeps
ticking is stamped at most ``period_s`` late; a frame read after the loop *stalled* (no tick for
longer than ``stall_s``) may have waited through the whole stall, so for ``drain_s`` after a stall
every frame is stamped at the stall's start: the backlog it arrived in is read within that time. A
stamp is never later than the truth (never makes a frame look fresher than it is), at the cost of
refusing, right after a stall, frames that were in fact fresh: the deadman has tripped by then anyway.
"""

from __future__ import annotations

import asyncio
import time


class ArrivalClock:
    def __init__(self, period_s: float = 0.01, stall_s: float = 0.1, drain_s: float = 0.25) -> None:
        self.period_s = period_s
        self.stall_s = stall_s
        self.drain_s = drain_s
        self._last = time.monotonic()
        self._stall_start = 0.0
        self._drain_until = 0.0
        self.stalls = 0
        self.worst_stall_s = 0.0

    def _tick(self, now: float) -> None:
        gap = now - self._last
        if gap > self.stall_s:
            self.stalls += 1
            self.worst_stall_s = max(self.worst_stall_s, gap)
            self._stall_start = self._last
            self._drain_until = now + self.drain_s
        self._last = now

    async def run(self) -> None:
        """Tick forever (a task on the event loop whose frames it stamps). Start it when the loop is
        serving: the time before (a start-up's slow set-up) is no stall of the frames' wait."""
        self._last = time.monotonic()
        while True:
            self._tick(time.monotonic())
            await asyncio.sleep(self.period_s)

    def stamp(self) -> float:
        """The earliest the frame read now can have arrived, as CLOCK_MONOTONIC (s)."""
        now = time.monotonic()
        if now - self._last > self.stall_s:
            self._tick(now)  # a stall the ticker has not seen yet (the handler ran first)
        if now < self._drain_until:
            return self._stall_start
        return min(now, self._last + self.period_s)
