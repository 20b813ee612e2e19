"""A short, bounded load on loopback from a second process: the loop keeps its rate, nothing fails,
memory does not grow. (The full 60 s figures are in `make bench`, docs/benchmarks.md.)"""

from bench.load import run_load


def test_load_loop_keeps_its_rate_and_nothing_leaks():
    r = run_load(seconds=8.0, viewers=5, rps=50.0, unloaded_s=2.0)
    ld = r["loaded"]
    assert ld["loop_rate_hz"] > 0.95 * 250.0
    assert set(ld["codes"]) == {"200"}, ld["codes"]  # JSON keys are strings
    assert ld["state_messages"] > 5 * 8 * 20  # every viewer kept receiving (30 Hz requested)
    assert r["rss_after_settle_mb"] - r["unloaded"]["rss_mb"] < 60.0
    assert abs(r["rss_after_settle_mb"] - r["rss_after_mb"]) < 5.0  # flat once the load is gone
