"""The telemetry topics through `pliant serve`, in both Python clients: each topic typed, new records at
most at the requested rate, a bad topic or rate refused before anything is sent (and by the server
for a raw socket), and the documented lifetime: a stream ends when the client is closed. (A restart
in a topic stream: tests/integration/test_missions.py, with the state stream's.)"""

from __future__ import annotations

import asyncio
import threading

import msgspec
import pytest

from bench.serve import ServeProcess
from pliant.server.messages import Snapshot
from pliant.server.topics import TOPICS, ArmTopic, PoseTopic, SafetyTopic
from pliant.web.client import AsyncClient, Client, InvalidRequest, NotFound
from tests.polling import wait_for

TOKEN = "streams-token-1234"
_POSE = msgspec.json.Decoder(PoseTopic)


@pytest.fixture(scope="module")
def srv():
    with ServeProcess(token=TOKEN) as s:
        yield s


def test_client_streams_every_topic_typed_from_this_start_in_both_clients(srv):
    with Client(srv.url, TOKEN) as c:
        boot = c.health().boot_id
        for topic in TOPICS.values():
            it = c.stream(topic, rate_hz=20)
            recs = [next(it) for _ in range(3)]
            it.close()
            assert all(type(r) is topic and r.boot_id == boot for r in recs), topic
            assert [r.seq for r in recs] == sorted({r.seq for r in recs}), topic
        s = c.state()
        p = next(c.stream(PoseTopic, rate_hz=20))
        assert p.phase == s.phase and p.p_WB_target == s.p_WB_target  # idle: nothing moves them

    async def run() -> list[type]:
        async with AsyncClient(srv.url, TOKEN) as ac:
            got = []
            for topic in TOPICS.values():
                async for r in ac.stream(topic, rate_hz=20):
                    assert r.boot_id == boot
                    got.append(type(r))
                    break
            return got

    assert asyncio.run(run()) == list(TOPICS.values())


def test_client_streams_new_records_at_most_at_the_requested_rate(srv):
    with Client(srv.url, TOKEN) as c:
        it = c.stream(ArmTopic, rate_hz=20)
        seqs = [next(it).seq for _ in range(10)]
        it.close()
    # as for /ws/state: every record from a newer snapshot, and not one per tick (250 Hz loop, 20 Hz
    # asked: 12.5 ticks a record; a stalled process can bunch two, not all ten)
    assert seqs == sorted(set(seqs)) and seqs[-1] - seqs[0] >= 2 * 9, seqs


def test_client_streams_a_bad_topic_or_rate_is_refused_before_sending(srv):
    with Client(srv.url, TOKEN) as c:
        for topic, rate, field in ((Snapshot, 10, "topic"), ("pose", 10, "topic"), (PoseTopic, 1000, "rate_hz"),
                                   (PoseTopic, float("nan"), "rate_hz"), (PoseTopic, "5", "rate_hz")):  # fmt: skip
            with pytest.raises(InvalidRequest) as exc:
                next(c.stream(topic, rate_hz=rate))  # type: ignore[arg-type]
            assert exc.value.fields[0]["loc"][-1] == field, (topic, rate)
        with pytest.raises(InvalidRequest):
            next(c.stream_state(rate_hz=0.01))

    async def run() -> None:
        async with AsyncClient(srv.url, TOKEN) as ac:
            with pytest.raises(InvalidRequest):
                await anext(ac.stream(Snapshot, rate_hz=10))  # type: ignore[arg-type]
            with pytest.raises(InvalidRequest):
                await anext(ac.stream(PoseTopic, rate_hz=0))

    asyncio.run(run())


def test_client_streams_the_servers_refusal_of_a_topic_is_typed_not_retried(srv):
    """A socket the server closes at its start with a refusal (here no such topic, a path the public
    methods never build) raises at once, in both clients, instead of reconnecting for ever."""
    with Client(srv.url, TOKEN) as c:
        with pytest.raises(NotFound, match="one of pose, arm"):
            next(c._stream_from(srv.url.replace("http", "ws") + "/ws/telemetry/nope?rate_hz=5", "nope stream",
                                _POSE, True, None))  # fmt: skip

    async def run() -> None:
        async with AsyncClient(srv.url, TOKEN) as ac:
            url = srv.url.replace("http", "ws") + "/ws/telemetry/nope?rate_hz=5"
            with pytest.raises(NotFound, match="one of pose, arm"):
                await anext(ac._stream_from(url, "nope stream", _POSE, True, None))

    asyncio.run(run())


def test_client_streams_end_when_the_client_is_closed_in_both_clients(srv):
    c = Client(srv.url, TOKEN)
    got: list[int] = []
    ended = threading.Event()

    def read() -> None:
        for r in c.stream(SafetyTopic, rate_hz=5):
            got.append(r.seq)
        ended.set()  # the for loop ended by itself: no exception, no reconnection

    th = threading.Thread(target=read, daemon=True)
    th.start()
    assert wait_for(lambda: got, 30), "no record"
    c.close()
    assert ended.wait(30), "the stream went on after the client was closed"

    async def run() -> bool:
        ac = AsyncClient(srv.url, TOKEN)
        first = asyncio.Event()

        async def consume() -> None:
            async for _ in ac.stream(SafetyTopic, rate_hz=5):
                first.set()

        task = asyncio.create_task(consume())
        await asyncio.wait_for(first.wait(), 30)
        await ac.aclose()
        await asyncio.wait_for(task, 30)  # ends by itself
        return task.done() and task.exception() is None

    assert asyncio.run(run())
