"""One controlling connection at a time; a second operator takes over; the first becomes a viewer."""

import time

from tests.integration.conftest import TOKEN
from tests.integration.test_viser_ui import CAMERA, PROTO, collect, gui_uuid, send, wait_state


def _stiffness(c, ws, msgs, k):
    send(ws, type="GuiUpdateMessage", uuid=gui_uuid(msgs, "Stiffness (N/m)"), updates={"value": float(k)})


def test_lock_second_operator_takes_over_and_the_first_becomes_a_viewer(ui_client):
    c = ui_client
    lock = c.app.state.lock
    with c.websocket_connect(f"/viser?token={TOKEN}", subprotocols=[PROTO]) as a:
        ma = collect(a, 1.0)
        send(a, **CAMERA)
        holder_a = lock.holder
        assert holder_a is not None
        with c.websocket_connect(f"/viser?token={TOKEN}", subprotocols=[PROTO]) as b:
            mb = collect(b, 1.0)
            send(b, **CAMERA)
            assert lock.holder == holder_a  # B waits as a viewer
            before = c.get("/api/state").json()["p_DE_ref"]
            _stiffness(c, b, mb, 280)
            time.sleep(0.5)
            assert c.get("/api/state").json()["p_DE_ref"] == before  # B's frames are dropped
            send(b, type="GuiUpdateMessage", uuid=gui_uuid(mb, "Take control"), updates={"value": True})
            wait_state(c, lambda s: lock.holder != holder_a)
            assert any(e.kind == "taken_over" and e.by == holder_a for e in lock.events)
            _stiffness(c, b, mb, 280)  # B now commands
            wait_state(c, lambda s: s["p_DE_ref"] != before)
            after_b = c.get("/api/state").json()["p_DE_ref"]
            _stiffness(c, a, ma, 100)  # A was demoted: dropped
            time.sleep(0.5)
            assert c.get("/api/state").json()["p_DE_ref"] == after_b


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
            assert t2.receive_json()["ok"]
            t1.send_text('{"p_DE_m": [0, 0, 0.12]}')
            assert t1.receive_json()["status"] == 409  # t1 was taken over
