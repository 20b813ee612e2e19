"""The recorder's cost on the control loop, measured inside one flight core: recording switched off and
on in alternating windows of the same process, in flight.

Separate servers started one after the other differ by as much as the effect (±10–35 % in tick
cost on this shared machine: where the loop thread lands, what the other processes do meanwhile),
so a comparison between servers cannot resolve 10 %. Here one :class:`~pliant.server.core.FlightCore`
(the ``pliant serve`` core, with its sender thread and a process draining its channel as the front
would) records to disk in every other window: the journal's recorder is detached between windows,
which is exactly "recording off" for the loop (it then hands nothing over and shows no recorder).

``python -m bench.recorder_toggle [window_s] [windows]`` prints JSON.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import threading
import time
from typing import Any


def _drain(chan: Any, stop: threading.Event) -> None:
    """The front's part: read every snapshot and outcome off the channel (and drop them)."""
    from pliant.server.channel import ChannelClosed

    while not stop.is_set():
        try:
            chan.recv()
        except ChannelClosed:
            return


def measure(window_s: float = 3.0, windows: int = 12) -> dict[str, Any]:
    from pliant.control.params import default_params
    from pliant.server.channel import Channel
    from pliant.server.core import FlightCore
    from pliant.server.realtime import raise_process_priority
    from pliant.server.settings import Settings

    rec_dir = tempfile.mkdtemp(prefix="pliant-bench-toggle-")
    s = Settings(port=0, token="bench", ui=False, record_dir=rec_dir, state_dir="", sim_start_landed=False)
    got = raise_process_priority(s.rt_priority - 1)
    core = FlightCore(s, default_params(), "bench", "bench-viewer", supervise_front=False)
    core_end, front_end = Channel.pair()
    core.attach(core_end)
    stop = threading.Event()
    threading.Thread(target=_drain, args=(front_end, stop), daemon=True).start()
    core.start(rt_priority=s.rt_priority)
    rec = core.journal.recorder
    assert rec is not None
    try:
        time.sleep(2.0)  # settle in flight
        assert core.flying, "the simulator should start in flight"
        per: dict[str, list[float]] = {"off": [], "on": []}
        for i in range(windows):
            name = ("off", "on")[i % 2]
            core.journal.recorder = rec if name == "on" else None
            time.sleep(0.3)  # the recorder thread catches up with the switch
            core.loop.ticker.reset()
            time.sleep(window_s)
            costs = sorted(core.loop.ticker.cost_samples())
            per[name].append(costs[len(costs) // 2])
        core.journal.recorder = rec
        off, on = statistics.median(per["off"]), statistics.median(per["on"])
        ratios = [b / a for a, b in zip(per["off"], per["on"], strict=False) if a > 0]
        return {
            "priority": got,
            "window_s": window_s,
            "windows": windows,
            "off_p50_ms": per["off"],
            "on_p50_ms": per["on"],
            "off_median_ms": off,
            "on_median_ms": on,
            "ratio": on / off if off else float("nan"),
            "ratio_of_adjacent_windows": statistics.median(ratios) if ratios else float("nan"),
            "written": rec.written,
            "dropped": rec.dropped,
        }
    finally:
        stop.set()
        core.stop()
        front_end.close()
        for f in os.listdir(rec_dir):
            os.remove(os.path.join(rec_dir, f))
        os.rmdir(rec_dir)


if __name__ == "__main__":
    a = sys.argv[1:]
    print(json.dumps(measure(float(a[0]) if a else 3.0, int(a[1]) if len(a) > 1 else 12)))
