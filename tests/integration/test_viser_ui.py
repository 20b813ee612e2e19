"""The viser UI, headless, through the authenticating proxy and viser's own websocket protocol."""

import time

import msgspec
import pytest
import viser
import zstandard
from starlette.websockets import WebSocketDisconnect

from pliant.control.params import default_params
from tests.integration.conftest import TOKEN

PROTO = f"viser-v{viser.__version__}"


def decode(frame: bytes) -> list[dict]:
    n_raw = int.from_bytes(frame[:8], "little")
    n_c = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_c], max_output_size=n_raw)
    return msgspec.msgpack.decode(inner)["messages"]


def collect(ws, seconds=1.5):
    msgs = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        msgs += decode(ws.receive_bytes())
    return msgs


def send(ws, **msg):
    ws.send_bytes(msgspec.msgpack.encode(msg))


CAMERA = dict(
    type="ViewerCameraMessage",
    wxyz=(1.0, 0.0, 0.0, 0.0),
    position=(2.0, 2.0, 2.0),
    fov=1.0,
    near=0.01,
    far=100.0,
    image_height=600,
    image_width=800,
    look_at=(0.0, 0.0, 0.0),
    up_direction=(0.0, 0.0, 1.0),
)


def gui_uuid(msgs, label):
    for m in msgs:
        props = m.get("props") or {}
        if props.get("label") == label and "uuid" in m:
            return m["uuid"]
    raise AssertionError(f"no GUI element {label!r}; saw {sorted({m['type'] for m in msgs})}")


def wait_state(client, pred, timeout=5.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = client.get("/api/state").json()
        if pred(s):
            return s
        time.sleep(0.05)
    raise AssertionError("state condition not met")


def test_viser_proxy_needs_the_token(ui_client):
    anon = {"Authorization": ""}
    with pytest.raises(WebSocketDisconnect) as exc:
        with ui_client.websocket_connect("/viser?token=wrong", subprotocols=[PROTO], headers=anon) as ws:
            ws.receive_bytes()
    assert exc.value.code == 4401
    assert ui_client.get("/ui?token=wrong", headers=anon).status_code == 401
    # the token in the address once: a cookie, and the token leaves the address bar
    r = ui_client.get(f"/?token={TOKEN}", follow_redirects=False, headers=anon)
    assert r.status_code == 303 and r.headers["location"] == "/"
    assert r.headers["referrer-policy"] == "no-referrer"
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie and TOKEN not in cookie
    page = ui_client.get("/", headers=anon)  # the TestClient keeps the cookie
    assert page.status_code == 200 and "websocket" in page.text and TOKEN not in page.text
    assert "location.origin" in page.text  # the websocket address comes from the browser, not from Host
    ui_page = ui_client.get("/ui", headers=anon)
    assert ui_page.status_code == 200 and "<html" in ui_page.text.lower()


def test_viser_gui_exists_and_slider_and_gizmo_reach_the_loop(ui_client):
    with ui_client.websocket_connect(f"/viser?token={TOKEN}", subprotocols=[PROTO]) as ws:
        msgs = collect(ws)
        labels = {(m.get("props") or {}).get("label") for m in msgs}
        for label in (
            "Arm",
            "Take off",
            "Land",
            "KILL motors...",
            "Arm height (mm)",
            "Stiffness (N/m)",
            "Pitch (deg)",
            "Yaw (deg)",
            "Compensate body motion",
            "Run mission",
            "Abort mission",
        ):
            assert label in labels, label
        types = {m["type"] for m in msgs}
        assert "TransformControlsMessage" in types and "GuiUplotMessage" in types
        send(ws, **CAMERA)
        # the stiffness slider moves the arm to the height of that stiffness
        send(ws, type="GuiUpdateMessage", uuid=gui_uuid(msgs, "Stiffness (N/m)"), updates={"value": 250.0})
        h = default_params().stiffness.height_for(250.0)
        wait_state(ui_client, lambda s: abs(s["p_DE_ref"][2] - h) < 1e-6)
        # the gizmo: a drag moves the end-effector target (the arm, as it is within reach)
        s0 = ui_client.get("/api/state").json()
        target = (s0["ee_ref_W"][0] - 0.02, s0["ee_ref_W"][1], s0["ee_ref_W"][2])
        send(ws, type="TransformControlsDragStartMessage", name="/ned/ee_target", owner="")
        send(
            ws,
            type="TransformControlsUpdateMessage",
            name="/ned/ee_target",
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=target,
            owner="",
        )
        send(ws, type="TransformControlsDragEndMessage", name="/ned/ee_target", owner="")
        # z_D points forward (x_W): 2 cm back is 2 cm less arm height (to the estimate's noise on the ground)
        wait_state(ui_client, lambda s: abs(s["p_DE_ref"][2] - (h - 0.02)) < 0.003)
