"""The operator console and its 3D view, headless: the page and its files, the console's session key
that joins the viser proxy to the page's teleop socket, the gizmo through viser's own websocket
protocol (per operator, none for viewers, on the target, a large jump asks first), the console's
clicks and the lock, mission validation, the alert log, and what the scene draws."""

import contextlib
import json
import time

import msgspec
import pytest
import viser
import zstandard
from starlette.websockets import WebSocketDisconnect

from pliant.control.params import default_params
from pliant.web.ui import GIZMO_MAX_STEP_M
from tests.integration.conftest import TOKEN
from tests.polling import wait_for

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


def collect_until(ws, pred, timeout=20.0):
    """Messages until one satisfies ``pred`` (AssertionError after ``timeout``)."""
    msgs = []
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        new = decode(ws.receive_bytes())
        msgs += new
        if any(pred(m) for m in new):
            return msgs
    raise AssertionError(f"no such message; saw {sorted({m['type'] for m in msgs})}")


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


def wait_state(client, pred, timeout=20.0):
    t_end = time.monotonic() + timeout
    s = None
    while time.monotonic() < t_end:
        r = client.get("/api/state")
        if r.status_code == 200:  # a 429 (test_roles' app limits 20 requests/s) is not the state
            s = r.json()
            if pred(s):
                return s
        time.sleep(0.05)
    raise AssertionError(
        f"state condition not met; last state: { {k: s[k] for k in ('phase', 'control', 'p_DE_ref')} if s else None }"
    )


def hello(t):
    """The console hello on a teleop socket opened with ?client=console."""
    return t.receive_json()["hello"]


def gizmo_of(msgs):
    """The operator's own gizmo (a client-scoped TransformControlsMessage)."""
    for m in msgs:
        if m["type"] == "TransformControlsMessage" and m.get("name") == "/ned/ee_target":
            return m
    return None


def gizmo_position(msgs):
    pos = [
        m["position"] for m in msgs if m["type"] == "SetPositionMessage" and m.get("name") == "/ned/ee_target"
    ]
    return pos[-1] if pos else None


def drag(ws, gizmo, position):
    owner = gizmo.get("owner", "")
    send(ws, type="TransformControlsDragStartMessage", name="/ned/ee_target", owner=owner)
    send(ws, type="TransformControlsUpdateMessage", name="/ned/ee_target", wxyz=(1.0, 0.0, 0.0, 0.0),
         position=tuple(position), owner=owner)  # fmt: skip
    send(ws, type="TransformControlsDragEndMessage", name="/ned/ee_target", owner=owner)


@contextlib.contextmanager
def console_view(c, key, session=0):
    """The 3D view of a console page: the proxy joined to the page's session; (ws, first messages).
    With ``session``, as the console page does it: the key in that session's cookie, not the URL."""
    url, hdr = f"/viser?session_key={key}", {}
    if session:
        url, hdr = f"/viser?session={session}", {"cookie": f"pliant_view_{session}={key}"}
    with c.websocket_connect(url, subprotocols=[PROTO], headers=hdr) as ws:
        send(ws, **CAMERA)  # viser connects a client (and builds its per-client view) on its first camera
        msgs = collect_until(
            ws, lambda m: m["type"] == "TransformControlsMessage" and m.get("name") == "/ned/ee_target"
        )
        yield ws, msgs


# --- the page -----------------------------------------------------------------------------------


def test_console_page_and_files_come_from_the_package_with_a_strict_policy(ui_client):
    anon = {"Authorization": ""}
    r = ui_client.get(f"/?token={TOKEN}", follow_redirects=False, headers=anon)
    assert r.status_code == 303 and r.headers["location"] == "/"
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie and TOKEN not in cookie
    page = ui_client.get("/", headers=anon)  # the TestClient keeps the cookie
    assert page.status_code == 200 and TOKEN not in page.text
    csp = page.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "script-src 'self'" in csp and "connect-src 'self'" in csp
    for needle in ('id="statusbar"', 'id="kill"', 'id="viser"', "data-command", "/console/console.js"):
        assert needle in page.text, needle
    assert "http://" not in page.text and "https://" not in page.text  # nothing fetched from outside
    cfg = json.loads(page.text.split('type="application/json">', 1)[1].split("</script>", 1)[0])
    assert cfg["role"] == "operator" and cfg["max_step_m"] == GIZMO_MAX_STEP_M
    for name, kind in (
        ("console.js", "javascript"),
        ("teleop-worker.js", "javascript"),
        ("console.css", "css"),
    ):
        f = ui_client.get(f"/console/{name}", headers=anon)
        assert f.status_code == 200 and kind in f.headers["content-type"], name
        assert "http://" not in f.text and "https://" not in f.text, name
    js = ui_client.get("/console/console.js", headers=anon).text
    assert "location.origin" in js  # websocket addresses come from the browser, never from Host
    assert (
        ui_client.get("/console/console.js", headers={"Authorization": "", "Cookie": ""}).status_code == 401
    )
    ui_page = ui_client.get("/ui", headers=anon)
    assert ui_page.status_code == 200 and "<html" in ui_page.text.lower()


def test_console_viewer_page_has_no_command_controls():
    from fastapi.testclient import TestClient

    from pliant.server.settings import Settings
    from pliant.web.app import create_app

    app = create_app(Settings(port=0, ui=False, record_dir=""), "op-token", "view-token")
    with TestClient(app) as c:
        page = c.get("/", headers={"Authorization": "Bearer view-token"})
        assert page.status_code == 200
        for gone in (
            "data-command",
            'id="kill"',
            'id="takeover"',
            'id="arm"',
            "mission-run",
            'id="tp-enable"',
        ):
            assert gone not in page.text, gone
        assert 'id="viewonly"' in page.text and '"role": "viewer"' in page.text


def test_viser_proxy_needs_the_token(ui_client):
    anon = {"Authorization": ""}
    with pytest.raises(WebSocketDisconnect) as exc:
        with ui_client.websocket_connect("/viser?token=wrong", subprotocols=[PROTO], headers=anon) as ws:
            ws.receive_bytes()
    assert exc.value.code == 4401
    assert ui_client.get("/ui?token=wrong", headers=anon).status_code == 401


# --- one page, one session ------------------------------------------------------------------------


@pytest.mark.parametrize("via", ["cookie", "query"])
def test_console_key_joins_the_3d_view_to_the_pages_session(ui_client, via):
    """The console page's way (``via="cookie"``: the key in the session's cookie, viser's URL naming
    only the session) and a script's (``?session_key=``) join the same session alike."""
    c = ui_client
    with c.websocket_connect("/ws/teleop?client=console") as t:
        h = hello(t)
        assert h["session"] > 0 and len(h["key"]) >= 40 and h["label"] == "console"
        s = wait_state(c, lambda s: s["control"]["holder"] == h["session"])
        # two principals: this console and the web front's script principal (HTTP)
        assert s["control"]["label"] == "console" and s["control"]["sessions"] == 2
        sid = h["session"] if via == "cookie" else 0
        with console_view(c, h["key"], sid) as (ws, msgs):
            assert c.get("/api/state").json()["control"]["sessions"] == 2  # the 3D view is no other session
            # the gizmo sits on the target, and a drag moves the target by the drag. On the ground the
            # target follows the measured body position (mocap noise 0.5 mm per axis): the gizmo and s0
            # are two samples of it, and 4 mm is 5.6 sigma of their difference (the drag is 20 mm)
            s0 = c.get("/api/state").json()
            g = gizmo_of(msgs)
            assert g is not None and gizmo_position(msgs) == pytest.approx(s0["ee_ref_W"], abs=4e-3)
            target = (s0["ee_ref_W"][0] - 0.02, s0["ee_ref_W"][1], s0["ee_ref_W"][2])
            drag(ws, g, target)
            h0 = s0["p_DE_ref"][2]  # z_D points forward (x_W): 2 cm back is 2 cm less arm height
            wait_state(c, lambda s: abs(s["p_DE_ref"][2] - (h0 - 0.02)) < 0.003)
        # the page's teleop socket closes: its key is gone and the 3D view with it
        with pytest.raises(WebSocketDisconnect) as exc:
            with console_view(c, h["key"], sid) as (ws, _):
                t.close()
                while True:
                    ws.receive_bytes()
        assert exc.value.code == 4409
    with pytest.raises(WebSocketDisconnect) as exc:
        with c.websocket_connect(f"/viser?session_key={h['key']}", subprotocols=[PROTO]) as ws:
            ws.receive_bytes()
    assert exc.value.code == 4409  # a key outlives nothing


def test_console_keys_cannot_be_guessed_or_used_by_a_viewer():
    from fastapi.testclient import TestClient

    from pliant.server.settings import Settings
    from pliant.web.app import create_app

    app = create_app(Settings(port=0, ui=True, record_dir="", sim_surface_x_m=0.5), "op-token", "view-token")
    with TestClient(app) as c:
        op, view = {"Authorization": "Bearer op-token"}, {"Authorization": "Bearer view-token"}
        with c.websocket_connect("/ws/teleop?client=console", headers=op) as t:
            h = hello(t)
            for bad in ("1", str(h["session"]), h["key"][:-1] + ("A" if h["key"][-1] != "A" else "B")):
                with pytest.raises(WebSocketDisconnect) as exc:
                    with c.websocket_connect(
                        f"/viser?session_key={bad}", subprotocols=[PROTO], headers=op
                    ) as ws:
                        ws.receive_bytes()
                assert exc.value.code == 4409, bad
                with pytest.raises(WebSocketDisconnect) as exc:  # the same in the session's cookie
                    with c.websocket_connect(f"/viser?session={h['session']}", subprotocols=[PROTO],
                                             headers={**op, "cookie": f"pliant_view_{h['session']}={bad}"}) as ws:  # fmt: skip
                        ws.receive_bytes()
                assert exc.value.code == 4409, bad
            # a viewer holding the operator's key is still a viewer: no gizmo, its frames dropped
            before = c.get("/api/state", headers=op).json()
            with c.websocket_connect(
                f"/viser?session_key={h['key']}", subprotocols=[PROTO], headers=view
            ) as ws:
                send(ws, **CAMERA)
                msgs = collect(ws, 2.0)
                assert gizmo_of(msgs) is None
                drag(ws, {"owner": ""}, (0.0, 0.0, -0.5))
                send(ws, type="GuiUpdateMessage", uuid="x", updates={"value": 1})
            r = c.post("/console/command", headers=view, json={"key": h["key"], "name": "arm", "args": {}})
            assert r.status_code == 403
            assert c.get("/api/state", headers=op).json()["p_DE_ref"] == before["p_DE_ref"]
            assert c.get("/api/state", headers=op).json()["armed"] is False


# --- the gizmo ------------------------------------------------------------------------------------


def test_gizmo_follows_the_target_and_a_large_jump_asks_first(ui_client):
    c = ui_client
    with c.websocket_connect("/ws/teleop?client=console") as t:
        h = hello(t)
        with console_view(c, h["key"]) as (ws, msgs):
            g = gizmo_of(msgs)
            # an API command moves the target: the gizmo follows it
            # (with the console's key: the console holds control, so its principal commands)
            r = c.post(
                "/api/arm/height", json={"height_mm": 170.0}, headers={"X-Pliant-Session-Key": h["key"]}
            )
            assert r.status_code == 200
            s = wait_state(c, lambda s: abs(s["p_DE_ref"][2] - 0.170) < 1e-6)

            def gizmo_at(m, p=s["ee_ref_W"]):
                return (m["type"] == "SetPositionMessage" and m.get("name") == "/ned/ee_target"
                        and m["position"] == pytest.approx(p, abs=1e-3))  # fmt: skip

            collect_until(ws, gizmo_at)
            # a drag beyond one step: nothing moves until the operator says so
            far = (s["ee_ref_W"][0] - (GIZMO_MAX_STEP_M + 0.2), s["ee_ref_W"][1], s["ee_ref_W"][2])
            drag(ws, g, far)
            got = collect_until(ws, lambda m: m["type"] == "GuiModalMessage")
            assert c.get("/api/state").json()["p_DE_ref"] == s["p_DE_ref"]
            cancel = gui_uuid(got + collect(ws, 0.5), "Cancel")
            send(ws, type="GuiUpdateMessage", uuid=cancel, updates={"value": True})
            collect_until(ws, gizmo_at)  # back on the target
            drag(ws, g, far)
            got = collect_until(ws, lambda m: m["type"] == "GuiModalMessage")
            yes = gui_uuid(got + collect(ws, 0.5), "Move there")
            send(ws, type="GuiUpdateMessage", uuid=yes, updates={"value": True})
            # in auto mode the arm cannot reach that far back: the body moves instead
            wait_state(c, lambda s: s["p_WB_target"] != [0.0, 0.0, 0.0] or s["p_DE_ref"] != [0.0, 0.0, 0.17],
                       timeout=20)  # fmt: skip


def test_gizmo_of_a_console_without_control_is_refused_visibly(ui_client):
    c = ui_client
    with c.websocket_connect("/ws/teleop?client=console") as ta:
        a = hello(ta)
        wait_state(c, lambda s: s["control"]["holder"] == a["session"])
        with c.websocket_connect("/ws/teleop?client=console") as tb:
            b = hello(tb)
            with console_view(c, b["key"]) as (ws, msgs):
                before = c.get("/api/state").json()
                g = gizmo_of(msgs)
                drag(ws, g, (before["ee_ref_W"][0] - 0.02, before["ee_ref_W"][1], before["ee_ref_W"][2]))
                notice = tb.receive_json()  # the page of B is told why
                assert "notice" in notice and "take control first" in notice["notice"]["text"]
                assert f"console #{a['session']}" in notice["notice"]["text"]
                got = collect_until(ws, lambda m: m["type"] == "NotificationShowMessage")  # and its 3D view
                assert any(
                    "take control" in str(m.get("props", m))
                    for m in got
                    if m["type"] == "NotificationShowMessage"
                )
                assert c.get("/api/state").json()["p_DE_ref"] == before["p_DE_ref"]
                # B takes control (from its page's session socket); now its drag moves the arm
                tb.send_text('{"takeover": true, "id": 7}')
                r = tb.receive_json()
                assert r["ok"] and r["id"] == 7
                wait_state(c, lambda s: s["control"]["holder"] == b["session"])
                drag(ws, g, (before["ee_ref_W"][0] - 0.02, before["ee_ref_W"][1], before["ee_ref_W"][2]))
                wait_state(c, lambda s: s["p_DE_ref"] != before["p_DE_ref"])


# --- the console's clicks -----------------------------------------------------------------------------


def test_console_commands_hold_the_lock_and_say_why(ui_client):
    c = ui_client
    with (
        c.websocket_connect("/ws/teleop?client=console") as ta,
        c.websocket_connect("/ws/teleop?client=console") as tb,
    ):
        a, b = hello(ta), hello(tb)
        wait_state(c, lambda s: s["control"]["holder"] == a["session"])
        before = c.get("/api/state").json()
        for name, args in (
            ("set_stiffness", {"k_N_per_m": 250}),
            ("arm", {}),
            ("set_attitude", {"yaw_deg": 10}),
        ):
            r = c.post("/console/command", json={"key": b["key"], "name": name, "args": args})
            assert r.status_code == 409 and "take control first" in r.json()["detail"], (name, r.text)
        assert c.get("/api/state").json()["p_DE_ref"] == before["p_DE_ref"]
        r = c.post(
            "/console/command", json={"key": a["key"], "name": "set_stiffness", "args": {"k_N_per_m": 250}}
        )
        assert r.status_code == 200 and r.json()["applied"]["k_N_per_m"] == 250
        h = default_params().stiffness.height_for(250.0)
        wait_state(c, lambda s: abs(s["p_DE_ref"][2] - h) < 1e-6)
        # bad input: a clear message, nothing applied
        for body in ({"key": a["key"], "name": "set_stiffness", "args": {"k_N_per_m": "250"}},
                     {"key": a["key"], "name": "takeoff", "args": {"altitude_m": True}},
                     {"key": a["key"], "name": "launch_rockets", "args": {}},
                     {"key": a["key"], "name": "arm", "args": {"now": True}}):  # fmt: skip
            r = c.post("/console/command", json=body)
            assert r.status_code == 422 and r.json()["detail"], body
        r = c.post("/console/command", json={"key": "not-a-key", "name": "arm", "args": {}})
        assert r.status_code == 409 and "reload" in r.json()["detail"]
        r = c.post("/console/command", json={"key": a["key"], "name": "arm", "args": {}})
        assert r.status_code == 200 and r.json()["message"] == "armed"
        r = c.post(
            "/console/command", json={"key": a["key"], "name": "set_stiffness", "args": {"k_N_per_m": 999}}
        )
        assert r.status_code == 422 and "N/m" in r.json()["detail"]


def test_console_mission_check_and_start_from_the_holder_only(ui_client):
    from pliant.web.ui import EXAMPLE_MISSIONS

    c = ui_client
    doc = EXAMPLE_MISSIONS["hover at 15 deg pitch"]
    r = c.post("/console/missions/check", json=doc).json()
    assert r["ok"] and r["takes_off"] and r["steps"][0] == "takeoff"
    bad = {"name": "x", "steps": [{"type": "takeoff", "altitude_m": "high"}, {"type": "teleport"}]}
    r = c.post("/console/missions/check", json=bad).json()
    assert not r["ok"] and "steps" in r["errors"][0]
    r = c.post("/console/missions/check", content=b"{not json")
    assert not r.json()["ok"] and "JSON" in r.json()["errors"][0]
    with (
        c.websocket_connect("/ws/teleop?client=console") as ta,
        c.websocket_connect("/ws/teleop?client=console") as tb,
    ):
        a, b = hello(ta), hello(tb)
        wait_state(c, lambda s: s["control"]["holder"] == a["session"])
        r = c.post("/console/command", json={"key": b["key"], "name": "mission_start", "args": {"spec": doc}})
        assert r.status_code == 409
        r = c.post("/console/command", json={"key": a["key"], "name": "mission_start", "args": {"spec": bad}})
        assert r.status_code == 422
        r = c.post("/console/command", json={"key": a["key"], "name": "mission_start", "args": {"spec": doc}})
        assert r.status_code == 200, r.text
        mid = r.json()["mission"]["id"]
        assert c.get(f"/api/missions/{mid}").json()["state"] in ("pending", "running")
        r = c.post("/console/command", json={"key": b["key"], "name": "mission_abort", "args": {"id": mid}})
        assert r.status_code == 200  # any operator may abort
        assert wait_for(lambda: c.get(f"/api/missions/{mid}").json()["state"] in ("aborted", "failed"), 30)


# --- alerts and the scene ---------------------------------------------------------------------------


def test_alerts_route_reports_the_kill_and_the_scene_draws_no_thrust_while_disarmed(ui_client):
    c = ui_client
    with c.websocket_connect("/ws/teleop?client=console") as t:
        h = hello(t)
        with console_view(c, h["key"]) as (ws, msgs):

            def thrust_visible(m, v):
                return (
                    m["type"] == "SetSceneNodeVisibilityMessage"
                    and m["name"] == "/ned/body/thrust"
                    and m["visible"] is v
                )

            shown = [m["visible"] for m in msgs if m["type"] == "SetSceneNodeVisibilityMessage"
                     and m["name"] == "/ned/body/thrust"]  # fmt: skip
            assert shown and shown[-1] is False  # disarmed: no thrust drawn
            key = {"X-Pliant-Session-Key": h["key"]}  # this console holds control: act as it
            assert c.post("/api/vehicle/arm", headers=key).status_code == 200
            assert c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0}, headers=key).status_code == 200
            collect_until(ws, lambda m: thrust_visible(m, True))
            assert c.post("/api/vehicle/kill", json={"confirm": True}).status_code == 200
            collect_until(ws, lambda m: thrust_visible(m, False))
    after = 0

    def killed_alert():
        nonlocal after
        d = c.get(f"/console/alerts?after={after}").json()
        return any(a["severity"] == "critical" and "KILL" in a["text"] for a in d["alerts"])

    assert wait_for(killed_alert, 20)
    d = c.get("/console/alerts").json()
    assert {"seq", "alerts"} <= set(d)
    kills = [a for a in d["alerts"] if a["severity"] == "critical" and "KILL" in a["text"]]
    assert len(kills) == 1 and kills[0]["latched"]  # one kill, one critical, latched until acknowledged
    s = c.get("/api/state").json()
    assert s["alerts"]["folding"]["level"] in ("ok", "caution", "critical") and s["alerts"]["latched"] >= 1
    assert c.get("/console/alerts?after=-1").status_code == 422


def test_the_3d_view_runs_in_a_process_of_its_own_started_again_when_it_dies():
    """viser's per-browser work is off the front's interpreter: in a child process, which the front
    starts again if it dies (a new browser connection then reaches the new one), and which exits
    with the front."""
    import os
    import signal

    from fastapi.testclient import TestClient

    from pliant.server.settings import Settings
    from pliant.web.app import create_app

    app = create_app(Settings(port=0, token=TOKEN, ui=True, record_dir="", state_dir=""), TOKEN)
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        d = c.get("/api/diagnostics/front").json()
        first = d["view_pid"]
        assert first and first != os.getpid() and d["view_restarts"] == 0
        os.kill(first, signal.SIGKILL)
        assert wait_for(lambda: c.get("/api/diagnostics/front").json()["view_restarts"] >= 1, timeout=60)
        assert wait_for(lambda: _listening_viser(c), timeout=60)
        d = c.get("/api/diagnostics/front").json()
        assert d["view_pid"] not in (0, first) and not _alive(first)
        with c.websocket_connect("/ws/teleop?client=console") as t:  # the new view draws the scene
            h = hello(t)
            with console_view(c, h["key"]) as (_, msgs):
                assert gizmo_of(msgs) is not None
    assert wait_for(lambda: not _alive(d["view_pid"]), timeout=30)  # gone with the front's lifespan


def _listening_viser(c) -> bool:
    return bool(c.app.state.ui.port) and c.app.state.ui.proxy_secret != ""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False
