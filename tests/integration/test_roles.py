"""Viewers watch, operators command; a viewer's crafted viser frames cannot move the robot."""

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from pliant.server.settings import Settings
from pliant.web.app import create_app
from tests.integration.test_viser_ui import (
    CAMERA,
    PROTO,
    collect,
    console_view,
    drag,
    gizmo_of,
    hello,
    send,
    wait_state,
)

OP, VIEW = "operator-token", "viewer-token"


@pytest.fixture
def app_client():
    app = create_app(Settings(port=0, ui=True, record_dir="", rate_limit_per_s=20), OP, VIEW)
    with TestClient(app) as c:
        yield c


def test_roles_viewer_reads_but_cannot_command(app_client):
    c = app_client
    v = {"Authorization": f"Bearer {VIEW}"}
    o = {"Authorization": f"Bearer {OP}"}
    assert c.get("/api/state", headers=v).status_code == 200
    assert c.get("/api/params", headers=v).status_code == 200
    r = c.post("/api/arm/stiffness", headers=v, json={"k_N_per_m": 200})
    assert r.status_code == 403 and "viewers" in r.json()["detail"]
    assert c.post("/api/vehicle/kill", headers=v, json={"confirm": True}).status_code == 403
    assert c.post("/api/arm/stiffness", headers=o, json={"k_N_per_m": 200}).status_code == 200
    with c.websocket_connect(f"/ws/state?token={VIEW}") as ws:
        assert "seq" in ws.receive_text()
    with pytest.raises(WebSocketDisconnect) as exc:
        with c.websocket_connect(f"/ws/teleop?token={VIEW}") as ws:
            ws.send_text('{"p_DE_m": [0, 0, 0.12]}')
            ws.receive_json()
    assert exc.value.code == 4403
    assert c.get(f"/ui?token={VIEW}").status_code == 200


def test_roles_viewer_viser_frames_are_dropped_by_the_proxy(app_client):
    c = app_client
    o = {"Authorization": f"Bearer {OP}"}
    before = c.get("/api/state", headers=o).json()["p_DE_ref"]
    with c.websocket_connect(f"/viser?token={VIEW}", subprotocols=[PROTO]) as ws:
        send(ws, **CAMERA)
        msgs = collect(ws, 1.0)
        assert gizmo_of(msgs) is None  # a viewer's 3D view has no gizmo at all
        uuids = {m["uuid"] for m in msgs if "uuid" in m} | {"x"}
        for uuid in uuids:  # crafted clicks on anything it was sent, and made-up ones
            send(ws, type="GuiUpdateMessage", uuid=uuid, updates={"value": 280.0})
        drag(ws, {"owner": ""}, (0.0, 0.0, -0.5))
        ws.send_bytes(b"\xff\x00garbage")
        collect(ws, 1.0)  # the viewer still receives the scene
    assert c.get("/api/state", headers=o).json()["p_DE_ref"] == before
    # the same drag from an operator's console does move the arm
    c.headers.update(o)
    with c.websocket_connect("/ws/teleop?client=console") as t:
        h = hello(t)
        with console_view(c, h["key"]) as (ws, msgs):
            s = c.get("/api/state").json()
            drag(ws, gizmo_of(msgs), (s["ee_ref_W"][0] + 0.02, s["ee_ref_W"][1], s["ee_ref_W"][2]))
            wait_state(c, lambda s: s["p_DE_ref"] != before)


def test_roles_api_rate_limit():
    # 1 request/s sustained, a burst of 2: the client outruns it however slow the machine is (at
    # 20/s, 150 requests taking more than 5.5 s on a loaded machine never met the limit).
    app = create_app(Settings(port=0, ui=False, record_dir="", rate_limit_per_s=1.0), OP, VIEW)
    o = {"Authorization": f"Bearer {OP}"}
    with TestClient(app) as c:
        codes = []
        while 429 not in codes and len(codes) < 200:
            codes.append(c.get("/api/missions", headers=o).status_code)
        assert codes[0] == 200 and codes[-1] == 429, codes
        assert c.get("/api/health").status_code == 200  # the health check is never limited


def test_roles_tokens_must_differ():
    with pytest.raises(ValueError):
        create_app(Settings(record_dir=""), "same", "same")
