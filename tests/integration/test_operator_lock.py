"""One controlling connection at a time; a second operator takes over; the first becomes a viewer.

"Nothing happened" is never asserted after a sleep: each dropped frame is followed, on the same socket,
by a frame whose effect we can wait for (frames on one socket are handled in order), and only then is
the dropped frame's absence checked."""

from tests.integration.conftest import TOKEN
from tests.integration.test_viser_ui import CAMERA, PROTO, collect, gui_uuid, send, wait_state


def _stiffness(ws, msgs, k):
    send(ws, type="GuiUpdateMessage", uuid=gui_uuid(msgs, "Stiffness (N/m)"), updates={"value": float(k)})


def _take(ws, msgs):
    send(ws, type="GuiUpdateMessage", uuid=gui_uuid(msgs, "Take control"), updates={"value": True})


def _holder(c):
    return c.get("/api/state").json()["control"]["holder"]


def test_lock_second_operator_takes_over_and_the_first_becomes_a_viewer(ui_client):
    c = ui_client
    with c.websocket_connect(f"/viser?token={TOKEN}", subprotocols=[PROTO]) as a:
        ma = collect(a, 1.0)
        send(a, **CAMERA)
        s = wait_state(c, lambda s: s["control"]["holder"] != 0)
        holder_a = s["control"]["holder"]
        assert s["control"]["label"] == "browser"
        with c.websocket_connect(f"/viser?token={TOKEN}", subprotocols=[PROTO]) as b:
            mb = collect(b, 1.0)
            send(b, **CAMERA)
            assert _holder(c) == holder_a  # B waits as a viewer
            before = c.get("/api/state").json()["p_DE_ref"]
            _stiffness(b, mb, 280)  # B does not hold control: dropped by the proxy
            _take(b, mb)  # handled after the stiffness frame (same socket)
            s = wait_state(c, lambda s: s["control"]["holder"] not in (0, holder_a))
            holder_b = s["control"]["holder"]
            assert s["p_DE_ref"] == before  # B's earlier frame was dropped
            _stiffness(b, mb, 280)  # B now commands
            after_b = wait_state(c, lambda s: s["p_DE_ref"] != before)["p_DE_ref"]
            _stiffness(a, ma, 100)  # A was demoted: dropped
            _take(a, ma)
            s = wait_state(c, lambda s: s["control"]["holder"] == holder_a)
            assert s["p_DE_ref"] == after_b
            assert holder_b != holder_a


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
