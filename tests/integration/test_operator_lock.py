"""One controlling console at a time; another takes over; the first is refused, and told why.

A console page is one operator session: its teleop socket (``?client=console``) opens it, its 3D view
joins it by key. "Nothing happened" is never asserted after a sleep: each dropped frame is followed,
on the same socket, by one whose effect we can wait for (frames on one socket are handled in order),
and only then is the dropped frame's absence checked."""

import json
import time

import pytest

from bench.serve import ServeProcess
from tests.integration.conftest import TOKEN
from tests.integration.test_viser_ui import console_view, drag, gizmo_of, hello, wait_state


def _cmd(c, key, name, **args):
    return c.post("/console/command", json={"key": key, "name": name, "args": args})


def test_lock_second_console_takes_over_and_the_first_is_refused(ui_client):
    c = ui_client
    with c.websocket_connect("/ws/teleop?client=console") as ta:
        a = hello(ta)
        s = wait_state(c, lambda s: s["control"]["holder"] == a["session"])
        assert s["control"]["label"] == "console"
        with c.websocket_connect("/ws/teleop?client=console") as tb, console_view(c, a["key"]) as (va, ma):
            b = hello(tb)
            assert c.get("/api/state").json()["control"]["holder"] == a["session"]  # B waits
            r = _cmd(c, b["key"], "set_stiffness", k_N_per_m=280)
            assert r.status_code == 409 and f"console #{a['session']}" in r.json()["detail"]
            tb.send_text('{"takeover": true, "id": 1}')
            assert tb.receive_json()["ok"]
            wait_state(c, lambda s: s["control"]["holder"] == b["session"])
            assert _cmd(c, b["key"], "set_stiffness", k_N_per_m=280).status_code == 200
            after_b = wait_state(c, lambda s: abs(s["p_DE_ref"][2] - 0.1906) < 0.002)["p_DE_ref"]
            # A was taken over: its clicks and its gizmo are refused, and A is told why
            r = _cmd(c, a["key"], "set_stiffness", k_N_per_m=100)
            assert r.status_code == 409 and f"console #{b['session']}" in r.json()["detail"]
            drag(va, gizmo_of(ma), (0.2, 0.0, -0.1))
            notice = ta.receive_json()
            assert "take control first" in notice["notice"]["text"]
            assert c.get("/api/state").json()["p_DE_ref"] == after_b
            ta.send_text('{"takeover": true, "id": 2}')
            assert ta.receive_json()["ok"]
            wait_state(c, lambda s: s["control"]["holder"] == a["session"])
            # B's teleop is refused now, with the way back in the message
            tb.send_text('{"p_DE_m": [0, 0, 0.12]}')
            r = tb.receive_json()
            assert r["status"] == 409 and "takeover" in r["error"]


def test_lock_teleop_needs_control(ui_client):
    c = ui_client
    with c.websocket_connect(f"/ws/teleop?token={TOKEN}") as t1:
        t1.send_text('{"p_DE_m": [0, 0, 0.12]}')
        assert t1.receive_json()["ok"]
        with c.websocket_connect(f"/ws/teleop?token={TOKEN}") as t2:
            t2.send_text('{"p_DE_m": [0, 0, 0.15]}')
            r = t2.receive_json()
            assert r["status"] == 409 and "takeover" in r["error"]
            t2.send_text('{"takeover": true, "p_DE_m": [0, 0, 0.15]}')
            r = t2.receive_json()
            assert r["ok"] and r["applied"]["p_DE"] == [0, 0, 0.15]
            t1.send_text('{"p_DE_m": [0, 0, 0.12]}')
            assert t1.receive_json()["status"] == 409  # t1 was taken over
            assert c.get("/api/state").json()["p_DE_ref"] == [0, 0, 0.15]
            t2.send_text('{"height_mm": 160.0, "id": 3}')  # the console's R/F keys: the arm height
            r = t2.receive_json()
            assert r["ok"] and r["id"] == 3 and r["applied"]["p_DE"] == pytest.approx([0, 0, 0.16])


def test_lock_a_plain_teleop_socket_gets_no_hello_and_no_key(ui_client):
    with ui_client.websocket_connect(f"/ws/teleop?token={TOKEN}") as t:
        t.send_text('{"heartbeat": true, "id": 5}')
        r = t.receive_json()
        assert r["id"] == 5 and "hello" not in r  # scripts see the protocol they always saw


def test_lock_console_session_outlives_the_header_timeout_and_sockets_are_not_leaked():
    """A console's session socket stays open for as long as the page does (the server's header
    timeout is for requests, not for upgraded websockets), and closed websockets no longer count
    against their pool's cap (the operator's lane)."""
    from websockets.sync.client import connect

    env = {"PLIANT_HEADER_TIMEOUT_S": "1", "PLIANT_OPERATOR_MAX_CONNECTIONS": "8"}
    with ServeProcess(token=TOKEN, env=env) as srv:
        base = f"ws://127.0.0.1:{srv.port}"
        hdr = {"Authorization": f"Bearer {TOKEN}"}
        with connect(f"{base}/ws/teleop?client=console", additional_headers=hdr, open_timeout=10) as ws:
            h = json.loads(ws.recv(timeout=10))["hello"]
            t_end = time.monotonic() + 3.0  # three header timeouts
            n = 0
            while time.monotonic() < t_end:
                n += 1
                ws.send(json.dumps({"heartbeat": True, "id": n}))
                assert json.loads(ws.recv(timeout=10))["id"] == n  # still answered
                time.sleep(0.2)  # pacing: a heartbeat every 0.2 s across three header timeouts of wall time
            assert srv.state()["control"]["holder"] == h["session"]
        for _ in range(12):  # more than the cap, one after another
            with connect(f"{base}/ws/state?rate_hz=1", additional_headers=hdr, open_timeout=10) as ws:
                assert json.loads(ws.recv(timeout=10))["seq"] > 0
        assert srv.state()["seq"] > 0  # this address is still served
