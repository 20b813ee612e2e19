"""The core-front channel: message boundaries, typed round trips, a full buffer never blocks."""

import threading

import pytest

from pliant.server import messages as m
from pliant.server.channel import Channel, ChannelClosed


def test_channel_round_trips_typed_messages():
    a, b = Channel.pair()
    cmds = [
        m.ArmTarget(id=1, deadline=2.0, p_DE=(0.0, 0.01, 0.15), session=3, received=1.5, origin="teleop"),
        m.Takeoff(id=2, deadline=3.0, altitude_m=1.2),
        m.Kill(id=3, deadline=4.0, reason="test"),
        m.Beat(t=1.0),
    ]
    for c in cmds:
        a.send(m.encode(c))
    got = [m.decode_front(b.recv(timeout_s=1.0)) for _ in cmds]
    assert got == cmds
    o = m.Outcome(
        id=1,
        ok=False,
        status=409,
        message="no",
        warnings=("w",),
        applied=m.Applied(p_DE=(1.0, 2.0, 3.0), clamped=True),
    )
    b.send(m.encode(o))
    assert m.decode_core(a.recv(timeout_s=1.0)) == o


def test_channel_rejects_malformed_and_wrongly_typed_messages():
    import msgspec

    with pytest.raises(msgspec.ValidationError):
        m.decode_front(msgspec.msgpack.encode({"kind": "ArmTarget", "id": 1, "deadline": 1.0, "p_DE": "abc"}))
    with pytest.raises(msgspec.ValidationError):
        m.decode_front(msgspec.msgpack.encode({"kind": "Snapshot"}))  # not a front message
    with pytest.raises(msgspec.DecodeError):
        m.decode_front(b"\xc1\xc1")


def test_channel_full_buffer_does_not_block_a_nonblocking_send():
    a, b = Channel.pair()
    data = b"x" * 4000
    sent = 0
    while a.send(data, timeout_s=0.0):  # nobody reads b
        sent += 1
        assert sent < 100000
    assert sent > 0 and a.dropped == 1  # the refused one is counted
    assert not a.send(data, timeout_s=0.01)  # a bounded wait gives up
    assert a.dropped == 2
    b.recv(timeout_s=1.0)
    assert a.send(data, timeout_s=1.0)


def test_channel_peer_closing_is_seen_by_both_ends():
    a, b = Channel.pair()
    got = []

    def reader():
        try:
            b.recv()
        except ChannelClosed:
            got.append("closed")

    t = threading.Thread(target=reader)
    t.start()
    a.close()
    t.join(5)
    assert got == ["closed"]
    with pytest.raises(ChannelClosed):
        b.send(b"x", timeout_s=None)
