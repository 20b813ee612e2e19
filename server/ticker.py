"""The fixed-rate schedule of the control loop, and its statistics.

A thread rather than an asyncio task: asyncio's timers have millisecond granularity, and the loop's
period jitter is a product figure (measured and shown in every snapshot). The thread sleeps to just
before its deadline, then spins the last ~0.3 ms. A tick that starts more than three periods late
restarts the schedule and counts an overrun (a busy machine), rather than bursting to catch up.
"""

from __future__ import annotations

import time

from pliant.server.messages import LoopStats

SPIN_S = 0.0003


class RollingQuantiles:
    """Quantiles of the last ``window`` samples (ms) from a fixed histogram: O(1) per sample and no
    sort, so the loop never holds the interpreter lock for a long C call (a ``sorted()`` of 5000
    floats holds it ~0.5 ms). Resolution ``bin_ms``; samples above ``top_ms`` share one bin and the
    exact maximum of those is kept."""

    def __init__(self, window: int = 2500, bin_ms: float = 0.01, top_ms: float = 20.0) -> None:
        self.bin_ms = bin_ms
        self.n_bins = int(top_ms / bin_ms) + 1
        self._counts = [0] * self.n_bins
        self._ring = [0] * window
        self._vals = [0.0] * window
        self._i = 0
        self._n = 0
        self.window = window

    def add(self, x_ms: float) -> None:
        b = min(int(x_ms / self.bin_ms), self.n_bins - 1)
        i = self._i
        if self._n == self.window:
            self._counts[self._ring[i]] -= 1
        else:
            self._n += 1
        self._ring[i] = b
        self._vals[i] = x_ms
        self._counts[b] += 1
        self._i = (i + 1) % self.window

    def __len__(self) -> int:
        return self._n

    def quantile(self, f: float) -> float:
        if not self._n:
            return 0.0
        rank = min(self._n - 1, int(f * self._n))
        acc = 0
        for b, c in enumerate(self._counts):
            acc += c
            if acc > rank:
                return (b + 0.5) * self.bin_ms if b < self.n_bins - 1 else self.max()
        return self.max()

    def max(self) -> float:
        if not self._n:
            return 0.0
        for b in range(self.n_bins - 1, -1, -1):
            if self._counts[b]:
                if b == self.n_bins - 1:
                    top = self._ring
                    return max(v for v, bb in zip(self._vals, top, strict=True) if bb == b)
                return (b + 1) * self.bin_ms
        return 0.0

    def samples(self) -> list[float]:
        """The raw samples in the window, oldest first (for benchmarks)."""
        if self._n < self.window:
            return self._vals[: self._n]
        return self._vals[self._i :] + self._vals[: self._i]


class Ticker:
    def __init__(self, rate_hz: float, window: int = 15000) -> None:
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self._jitter = RollingQuantiles(window)  # ms
        self._cost = RollingQuantiles(window)  # ms
        self.overruns = 0
        self.ticks = 0
        self.t_start = 0.0  # when the statistics began (reset() moves it)
        self.t_origin = 0.0  # when the schedule began (nothing moves it: the simulator's time base)
        self._t0 = 0.0
        self._k = 0
        self._last = 0.0
        self._stats: LoopStats | None = None
        self.priority = ""

    def reset(self) -> None:
        """Statistics afresh. The schedule itself goes on, and so does ``t_origin``: the loop times the
        simulator from it, so a reset in flight must not move it (moving it froze the simulated world
        for as long as it had run, and a target set meanwhile overshot on resume)."""
        self._jitter = RollingQuantiles(self._jitter.window)
        self._cost = RollingQuantiles(self._cost.window)
        self.overruns = 0
        self.ticks = 0
        self.t_start = time.perf_counter()
        self._stats = None

    def start(self, now: float | None = None) -> None:
        self.t_start = self.t_origin = self._t0 = self._last = time.perf_counter() if now is None else now
        self._k = 1

    def wait(self) -> tuple[float, float]:
        """Sleep until the next deadline; returns (start time, dt since the previous tick)."""
        clock = time.perf_counter
        T = self.period_s
        deadline = self._t0 + self._k * T
        now = clock()
        if deadline - now > SPIN_S + 0.0001:
            time.sleep(deadline - now - SPIN_S)
        while clock() < deadline:
            pass
        start = clock()
        self._jitter.add(abs(start - deadline) * 1e3)
        if start - deadline > 3 * T:  # fell behind (machine busy): restart the schedule, count it
            self.overruns += 1
            self._t0 = start - self._k * T
        dt = start - self._last
        self._last = start
        self._k += 1
        return start, dt

    def done(self, start: float) -> None:
        """The tick that started at ``start`` is over: record its cost."""
        self._cost.add((time.perf_counter() - start) * 1e3)
        self.ticks += 1

    def jitter_samples(self) -> list[float]:
        """The recent period-jitter samples (ms), oldest first."""
        return list(self._jitter.samples())

    def cost_samples(self) -> list[float]:
        """The recent tick costs (ms), oldest first."""
        return list(self._cost.samples())

    def stats(self) -> LoopStats:
        j, c = self._jitter, self._cost
        elapsed = time.perf_counter() - self.t_start if self.ticks else 0.0
        return LoopStats(
            rate_hz=self.rate_hz,
            ticks=self.ticks,
            period_mean_ms=1e3 * elapsed / self.ticks if self.ticks else 0.0,
            jitter_p50_ms=j.quantile(0.5),
            jitter_p99_ms=j.quantile(0.99),
            jitter_max_ms=j.max(),
            overruns=self.overruns,
            tick_cost_p50_ms=c.quantile(0.5),
            priority=self.priority,
        )

    def cached_stats(self) -> LoopStats:
        """:meth:`stats`, refreshed ten times a second (sorting the window costs ~1 ms)."""
        if self._stats is None or self.ticks % max(1, int(self.rate_hz / 10)) == 0:
            self._stats = self.stats()
        return self._stats
