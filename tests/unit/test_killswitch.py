"""The kill switch (server/killswitch.py): once latched, nothing is sent, from any thread, until the
reset; the kill reaches the flight backend at once."""

from __future__ import annotations

import threading

from pliant.server.killswitch import KillSwitch


class Flight:
    def __init__(self) -> None:
        self.killed = 0
        self.sent: list[object] = []

    def kill(self) -> None:
        self.killed += 1

    def send(self, x: object) -> None:
        self.sent.append(x)


def test_killswitch_latched_sends_nothing_until_reset():
    f = Flight()
    ks = KillSwitch(f)  # type: ignore[arg-type]
    assert not ks.latched and ks.guarded(f.send, 1) and f.sent == [1]
    assert ks.kill("operator; by console #3") is True  # this one latched
    assert ks.latched and f.killed == 1 and ks.reason == "operator; by console #3"
    for i in range(5):
        assert ks.guarded(f.send, i) is False
    assert f.sent == [1]  # nothing after the kill
    # a second kill (another copy, or another principal's) kills again, says it latched nothing and
    # keeps the first reason: who killed
    assert ks.kill("operator; by script #5") is False
    assert f.killed == 2 and ks.reason == "operator; by console #3"
    ks.reset()
    assert not ks.latched and ks.reason == "" and ks.guarded(f.send, 9) and f.sent == [1, 9]


def test_killswitch_a_send_under_way_finishes_before_the_kill_and_none_follows_it():
    f = Flight()
    ks = KillSwitch(f)  # type: ignore[arg-type]
    inside, go = threading.Event(), threading.Event()

    def slow(x: object) -> None:
        inside.set()
        go.wait(5)
        f.sent.append(x)

    t = threading.Thread(target=ks.guarded, args=(slow, "during"))
    t.start()
    assert inside.wait(5)
    killer = threading.Thread(target=ks.kill, args=("now",))
    killer.start()
    killer.join(0.2)
    assert killer.is_alive() and f.killed == 0  # the kill waits for the send under way...
    go.set()
    t.join(5)
    killer.join(5)
    assert f.killed == 1 and f.sent == ["during"]  # ...and then nothing more is sent
    assert ks.guarded(f.send, "after") is False and f.sent == ["during"]
