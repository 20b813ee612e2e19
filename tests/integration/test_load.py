"""A short, bounded load on loopback from a second process against `pliant serve`: nothing fails,
every viewer keeps receiving, the core never fails a tick, memory does not grow. Speed and rate
figures are measured by `make bench` (docs/benchmarks.md), not asserted here."""

from bench.load import run_load


def test_load_nothing_fails_and_nothing_leaks():
    r = run_load(seconds=8.0, viewers=5, rps=50.0, unloaded_s=2.0)
    ld = r["loaded"]
    assert set(ld["codes"]) == {"200"}, ld["codes"]  # JSON keys are strings
    assert ld["state_messages_min_per_viewer"] > 0  # every viewer kept receiving
    assert not any("control tick failed" in w for w in r["warnings"]), r["warnings"]
    for proc in ("core_mb", "front_mb"):
        assert r["mem_after_settle"][proc] - r["unloaded"][proc] < 60.0, (proc, r)
        assert abs(r["mem_after_settle"][proc] - r["mem_after"][proc]) < 5.0, (proc, r)  # flat after the load
