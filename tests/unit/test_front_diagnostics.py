"""The web front's garbage-collection watch (``/api/diagnostics/front``): every collection's pause is
timed, the longest kept and those over 50 ms counted, until a reset."""

from __future__ import annotations

import time

from pliant.web.app import _GcPauses


def test_front_gc_watch_keeps_the_longest_pause_and_counts_the_long_ones():
    g = _GcPauses()
    for pause_s in (0.01, 0.08, 0.02, 0.06):
        g("start", {"generation": 2})
        g._t0 = time.perf_counter() - pause_s  # a collection that took pause_s
        g("stop", {"generation": 2, "collected": 0})
    assert 0.08 <= g.worst_s < 0.5
    assert g.over_50ms == 2
