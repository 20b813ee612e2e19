"""The web front's garbage-collection watch (``/api/diagnostics/front``): every collection's pause is
timed, the longest kept and those over 50 ms counted, until a reset."""

from __future__ import annotations

import pytest

from pliant.web.app import _GcPauses


def test_front_gc_watch_keeps_the_longest_pause_and_counts_the_long_ones():
    now = [100.0]  # a fake clock: the pauses are given, not measured
    g = _GcPauses(clock=lambda: now[0])
    for pause_s in (0.01, 0.08, 0.02, 0.06):
        g("start", {"generation": 2})
        now[0] += pause_s
        g("stop", {"generation": 2, "collected": 0})
    assert g.worst_s == pytest.approx(0.08)
    assert g.over_50ms == 2
