"""Typed refusals in both Python clients, through `pliant serve` (the flight core in its own process):
a teleop session that does not get control raises at entry, naming who holds it; a refused teleop
target raises (at once with ``wait=True``, else from the session's next call); a landing commanded by
another principal is named in every refusal it causes; NaN, infinity and non-numbers raise
:class:`InvalidRequest` naming the field before anything is sent; out-of-range answers name their
field. And the two clients have the same methods."""

from __future__ import annotations

import asyncio
import inspect
import math

import httpx
import pytest

from bench.serve import ServeProcess
from pliant.web import client as cm
from pliant.web.client import AsyncClient, Client, Conflict, InvalidRequest
from tests.polling import wait_for

TOKEN = "refusals-token-1234"


@pytest.fixture(scope="module")
def srv():
    with ServeProcess(token=TOKEN) as s:
        yield s


def _public(cls: type) -> set[str]:
    return {n for n, _ in inspect.getmembers(cls) if not n.startswith("_")}


def test_client_async_and_blocking_clients_have_the_same_methods():
    assert _public(Client) - {"close"} == _public(AsyncClient) - {"aclose"}
    assert _public(cm.Teleop) - {"close", "client"} == _public(cm.AsyncTeleop) - {"aclose", "client"}
    for name in _public(Client) - {"close", "safety_lane_open"}:
        a, b = getattr(Client, name), getattr(AsyncClient, name)
        assert list(inspect.signature(a).parameters) == list(inspect.signature(b).parameters), name


def test_client_bad_numbers_raise_invalid_request_naming_the_field_before_sending():
    sent: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        sent.append(request)
        return httpx.Response(500)

    c = Client(
        "http://x", TOKEN, http=httpx.Client(base_url="http://x", transport=httpx.MockTransport(handler))
    )
    cases = [
        (lambda: c.set_body_target([math.nan, 0.0, -1.0]), "p_WB_m[0]"),
        (lambda: c.set_arm_target([0.0, math.inf, 0.14]), "p_DE_m[1]"),
        (lambda: c.set_stiffness("0"), "k_N_per_m"),  # type: ignore[arg-type]
        (lambda: c.set_arm_height(True), "height_mm"),
        (lambda: c.set_attitude(pitch_deg=-math.inf), "pitch_deg"),
        (lambda: c.takeoff(math.nan), "altitude_m"),
        (lambda: c.set_ee_target([0.0, 0.0], mode="arm"), "p_WE_m"),
        (lambda: c.set_ee_target([0.3, 0.0, -1.0], mode="fly"), "mode"),  # type: ignore[arg-type]
    ]
    for call, field in cases:
        with pytest.raises(InvalidRequest) as e:
            call()
        assert e.value.status == 422 and e.value.fields[0]["loc"] == ["body", field], (field, e.value.fields)
        assert field in e.value.message
    ac = AsyncClient(
        "http://x", TOKEN, http=httpx.AsyncClient(base_url="http://x", transport=httpx.MockTransport(handler))
    )

    async def go() -> None:
        with pytest.raises(InvalidRequest) as e:
            await ac.set_body_target([math.nan, 0.0, -1.0])
        assert e.value.fields[0]["loc"] == ["body", "p_WB_m[0]"]
        with pytest.raises(InvalidRequest, match="k_N_per_m"):
            await ac.set_stiffness("0")  # type: ignore[arg-type]

    asyncio.run(go())
    assert sent == []  # nothing reached the server


def test_client_out_of_range_answers_name_their_field_in_both_clients(srv):
    with Client(srv.url, TOKEN) as c:
        with pytest.raises(InvalidRequest) as e:
            c.set_stiffness(5000.0)  # finite, but beyond the characterised range: the core refuses
        assert e.value.fields and e.value.fields[0]["loc"] == ["body", "k_N_per_m"], e.value.body
        assert e.value.refusal is not None and e.value.refusal.kind == "invalid"
        with pytest.raises(InvalidRequest) as e:
            c.set_body_target([math.nan, 0.0, -1.0])
        with c.teleop() as t:
            with pytest.raises(InvalidRequest) as e:
                t.arm_target([0.0, 0.0, 2e6], wait=True)  # beyond any command's bound: the socket's 422
            assert e.value.fields[0]["loc"] == ["body", "p_DE_m", 2], e.value.fields
            with pytest.raises(InvalidRequest, match=r"p_DE_m\[2\]"):
                t.arm_target([0.0, 0.0, math.nan])  # never sent

    async def go() -> None:
        async with AsyncClient(srv.url, TOKEN) as ac:
            with pytest.raises(InvalidRequest) as e:
                await ac.set_stiffness(5000.0)
            assert e.value.fields[0]["loc"] == ["body", "k_N_per_m"], e.value.body
            async with ac.teleop() as t:
                with pytest.raises(InvalidRequest) as e:
                    await t.arm_height(-2e6, wait=True)
                assert e.value.fields[0]["loc"] == ["body", "height_mm"], e.value.fields

    asyncio.run(go())


def test_client_teleop_without_control_raises_at_entry_naming_the_holder(srv):
    a, b = Client(srv.url, TOKEN), Client(srv.url, TOKEN)
    try:
        with a.teleop() as ta:
            # the session has control once entered; a snapshot published before the take shows it
            # a tick later
            assert wait_for(lambda: a.state().control.holder == ta.session, 30.0, 0.05), a.state().control
            with pytest.raises(Conflict) as e:
                with b.teleop(takeover=False):
                    raise AssertionError("entered without control")
            ref = e.value.refusal
            assert (
                ref is not None
                and ref.kind == "control"
                and ref.by == ta.session
                and ref.by_label == "teleop"
            )
            assert f"teleop #{ta.session}" in e.value.message

            async def go() -> None:
                async with AsyncClient(srv.url, TOKEN) as ac:
                    with pytest.raises(Conflict) as e:
                        async with ac.teleop(takeover=False):
                            raise AssertionError("entered without control")
                    assert e.value.refusal is not None and e.value.refusal.by == ta.session

            asyncio.run(go())
            assert a.state().control.holder == ta.session  # still A's
    finally:
        a.close()
        b.close()


def test_client_a_landing_by_another_principal_is_named_in_the_refusals_it_causes(srv):
    """Client A teleoperates in flight; client B lands. A's next target raises :class:`Conflict`
    (the landing in force, and who commanded it), at once with ``wait=True`` or from A's next call;
    the async client's commands and teleop targets meanwhile say the same."""
    a, b = Client(srv.url, TOKEN), Client(srv.url, TOKEN)
    try:
        if a.state().phase != "flying":
            a.arm()
            a.takeoff(3.0, wait=True, timeout_s=60)  # high: the landing lasts a while
        with a.teleop() as t:
            t.resume()
            t.arm_target([0.0, 0.0, 0.14], wait=True)
            lander = b.land().applied.by  # "label #session"
            assert lander and lander.startswith("script")
            label, sid = lander.rsplit(" #", 1)

            async def go() -> None:
                async with AsyncClient(srv.url, TOKEN) as ac:
                    with pytest.raises(Conflict) as e:
                        await ac.set_body_target([0.0, 0.0, -2.0])
                    assert e.value.refusal is not None and e.value.refusal.name == "landing"
                    assert (e.value.refusal.by, e.value.refusal.by_label) == (int(sid), label)

            asyncio.run(go())  # first: the landing from 3 m lasts some seconds
            with pytest.raises(Conflict) as e:
                t.arm_target([0.0, 0.0, 0.15], wait=True)
            ref = e.value.refusal
            assert ref is not None and (ref.kind, ref.name, ref.by, ref.by_label) == (
                "protection",
                "landing",
                int(sid),
                label,
            )
            assert lander in e.value.message
            t.arm_target([0.0, 0.0, 0.15])  # not waited for: its refusal is kept ...
            assert wait_for(lambda: t.refused, 20, 0.02)
            with pytest.raises(Conflict) as e:  # ... and raised by the session's next call
                t.arm_target([0.0, 0.0, 0.15])
            assert e.value.refusal is not None and e.value.refusal.by == int(sid)
            t.refused.clear()

        s = a.wait_for(lambda s: s.landed and s.phase == "idle", timeout_s=90)
        assert (s.control.last_by, s.control.last_by_label) == (int(sid), label)
    finally:
        a.close()
        b.close()
