"""Rolling quantiles of the loop's jitter without sorting (server/ticker.py)."""

import random

from hypothesis import given
from hypothesis import strategies as st

from pliant.server.ticker import RollingQuantiles


@given(st.lists(st.floats(0.0, 19.0), min_size=1, max_size=400), st.integers(10, 200))
def test_ticker_quantiles_match_a_sorted_window_within_one_bin(xs, window):
    r = RollingQuantiles(window=window, bin_ms=0.01, top_ms=20.0)
    for x in xs:
        r.add(x)
    w = sorted(xs[-window:])
    assert len(r) == len(w)
    for f in (0.0, 0.5, 0.99):
        exact = w[min(len(w) - 1, int(f * len(w)))]
        assert abs(r.quantile(f) - exact) <= 0.01 + 1e-9
    assert abs(r.max() - w[-1]) <= 0.01 + 1e-9
    assert r.samples() == xs[-window:]


def test_ticker_samples_above_the_top_keep_their_exact_maximum():
    r = RollingQuantiles(window=100, top_ms=20.0)
    for _ in range(99):
        r.add(random.random())
    r.add(137.25)
    assert r.max() == 137.25
    assert r.quantile(1.0) == 137.25


def test_ticker_reset_restarts_the_statistics_but_never_the_time_base():
    from pliant.server.ticker import Ticker

    tk = Ticker(1000.0)
    tk.start(now=5.0)
    for _ in range(3):
        tk.done(tk.wait()[0])
    origin = tk.t_origin
    tk.reset()
    assert tk.ticks == 0 and tk.t_start > origin  # the statistics begin afresh
    assert tk.t_origin == origin == 5.0  # the simulator's time base does not move
