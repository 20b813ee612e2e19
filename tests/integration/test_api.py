"""The HTTP and WebSocket API, in-process on the simulator (real FastAPI app, real control loop)."""

import json
import math
import time

import pytest
from starlette.websockets import WebSocketDisconnect

from pliant.control.params import default_params
from tests.integration.conftest import TOKEN, robot
from tests.polling import wait_for as poll_until


def wait_for(client, pred, timeout=15.0, poll=0.05):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = client.get("/api/state").json()
        if pred(s):
            return s
        time.sleep(poll)
    raise AssertionError(f"condition not met in {timeout} s; last state phase={s['phase']} p={s['p_WB']}")


def fly(client, alt=1.0):
    assert client.post("/api/vehicle/arm").status_code == 200
    r = client.post("/api/vehicle/takeoff", json={"altitude_m": alt})
    assert r.status_code == 200, r.text
    return wait_for(client, lambda s: s["phase"] == "flying" and abs(s["p_WB"][2] + alt) < 0.05)


def test_api_health_is_open_and_everything_else_needs_the_token(client):
    anon = {"Authorization": ""}
    assert client.get("/api/health", headers=anon).json()["ok"] is True
    for method, path in [
        ("get", "/api/state"),
        ("get", "/api/params"),
        ("post", "/api/vehicle/arm"),
        ("post", "/api/missions"),
        ("get", "/api/missions/m1"),
    ]:
        assert getattr(client, method)(path, headers=anon).status_code == 401, path
        assert getattr(client, method)(path, headers={"Authorization": "Bearer wrong"}).status_code == 401, (
            path
        )
    assert client.get("/", headers=anon).status_code == 401
    assert client.get("/ui", headers=anon).status_code == 401
    assert client.get("/docs", headers=anon).status_code == 401
    assert client.get("/openapi.json", headers=anon).status_code == 401
    assert client.get("/openapi.json").status_code == 200  # with the token
    assert client.get(f"/docs?token={TOKEN}", headers=anon).status_code == 200
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect("/ws/state", headers=anon) as ws:
            ws.receive_text()
    assert exc.value.code == 4401


def test_api_state_and_params(client):
    s = client.get("/api/state").json()
    assert s["phase"] == "idle" and s["landed"] and not s["armed"]
    assert s["loop"]["rate_hz"] == 250.0
    p = client.get("/api/params").json()
    assert p["vehicle"]["mass"] == 2.0 and "vehicle.mass" in p["sources"]


def test_api_take_off_move_and_change_stiffness(client):
    fly(client)
    # move the end effector in the world: within reach, the arm moves
    s = client.get("/api/state").json()
    target = [s["ee_ref_W"][0] + 0.02, s["ee_ref_W"][1] - 0.01, s["ee_ref_W"][2]]
    r = client.post("/api/ee/target", json={"p_WE_m": target}).json()
    assert r["ok"] and r["applied"]["moved"] == "arm"
    s = wait_for(client, lambda s: s["ee_W"] is not None and math.dist(s["ee_W"], target) < 0.01)
    # stiffness -> arm height through the stiffness model
    r = client.post("/api/arm/stiffness", json={"k_N_per_m": 250}).json()
    h = default_params().stiffness.height_for(250) * 1e3
    assert r["applied"]["height_mm"] == pytest.approx(h, abs=0.01)
    s = wait_for(client, lambda s: s["p_DE_meas"] and abs(s["p_DE_meas"][2] * 1e3 - h) < 2.0)
    assert s["stiffness_N_per_m"] == pytest.approx(250, abs=5)
    # far target: the body moves, the arm keeps its reference
    r = client.post("/api/ee/target", json={"p_WE_m": [0.0, 0.5, -1.0]}).json()
    assert r["applied"]["moved"] == "body"
    # land
    assert client.post("/api/vehicle/land").status_code == 200
    wait_for(client, lambda s: s["landed"] and s["phase"] == "idle", timeout=20)


def test_api_unreachable_arm_target_is_clamped_with_a_warning(client):
    r = client.post("/api/arm/target", json={"p_DE_m": [0.0, 0.0, 0.5]}).json()
    assert r["ok"] and r["applied"]["clamped"]
    assert "outside the workspace" in r["warnings"][0]
    assert r["applied"]["p_DE"][2] < 0.2


@pytest.mark.parametrize(
    "path, body",
    [
        ("/api/arm/target", '{"p_DE_m": [0, 0, NaN]}'),
        ("/api/arm/target", '{"p_DE_m": [0, 0, Infinity]}'),
        ("/api/arm/target", '{"p_DE_m": [0, 0]}'),
        ("/api/arm/target", '{"p_DE_m": "up"}'),
        ("/api/arm/target", '{"p_DE_m": [0, 0, 0.1], "extra": 1}'),
        ("/api/arm/target", '{"p_DE_m": [0, 0, 0.1'),
        ("/api/arm/stiffness", '{"k_N_per_m": 1000}'),
        ("/api/arm/stiffness", '{"k_N_per_m": -1e309}'),
        ("/api/ee/target", '{"p_WE_m": [1, 2, 3], "mode": "fly"}'),
        ("/api/vehicle/kill", "{}"),
        ("/api/vehicle/kill", '{"confirm": false}'),
        ("/api/missions", '{"steps": []}'),
        ("/api/missions", '{"steps": [{"type": "teleport"}]}'),
        ("/api/body/attitude", '{"pitch_deg": 80}'),
        # not UTF-8 JSON text: a NUL byte (the framework would guess UTF-16), invalid UTF-8
        ("/api/arm/target", "0\x00\x800"),
        ("/api/arm/target", b'{"p_DE_m": [0, 0, 0.1]}\xff'),
        ("/api/vehicle/kill", b'{"confirm": true}\x00'),
    ],
)
def test_api_bad_input_gets_422_with_a_message(client, path, body):
    before = robot(client.get("/api/state").json())
    r = client.post(path, content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422, (path, body, r.text)
    assert r.json()["detail"]
    assert robot(client.get("/api/state").json()) == before  # nothing a command can change changed


def test_api_oversize_body_is_rejected(client):
    r = client.post(
        "/api/arm/target", content=b"{" + b" " * 100_000 + b"}", headers={"content-type": "application/json"}
    )
    assert r.status_code == 413


def test_api_commands_in_the_wrong_phase_get_409(client):
    assert client.post("/api/vehicle/takeoff", json={"altitude_m": 1}).status_code == 409  # not armed
    assert client.post("/api/vehicle/land").status_code == 409
    assert client.post("/api/body/target", json={"p_WB_m": [0, 0, -1]}).status_code == 409


def test_api_kill_needs_confirmation_and_stops_the_motors(client):
    fly(client)
    assert client.post("/api/vehicle/kill", json={}).status_code == 422
    r = client.post("/api/vehicle/kill", json={"confirm": True})
    assert r.status_code == 200
    # the latch is the phase at once; `armed` (the vehicle's own report, read at the start of a tick)
    # and the safety state follow at the next tick: a snapshot between can show phase killed, armed
    wait_for(client, lambda s: s["phase"] == "killed" and not s["armed"] and s["safety"]["state"] == "killed",
             timeout=30)  # fmt: skip
    assert client.post("/api/vehicle/arm").status_code == 409
    # a second copy (the console sends a kill two ways at once) kills again and records nothing new
    r2 = client.post("/api/vehicle/kill", json={"confirm": True}).json()
    assert r2["ok"] and "already" in r2["message"]
    kills = [a for a in client.get("/api/alerts").json()["alerts"] if a["text"].startswith("KILL")]
    assert len(kills) == 1 and kills[0]["count"] == 1, kills


def test_api_ws_state_streams_new_snapshots_at_most_at_the_requested_rate(client):
    with client.websocket_connect(f"/ws/state?token={TOKEN}&rate_hz=20") as ws:
        seqs = [json.loads(ws.receive_text())["seq"] for _ in range(10)]
    # every message a newer snapshot, and not every tick: at 20 Hz of a 250 Hz loop a message is
    # 12.5 ticks after the last one. A stalled process (the loop is a thread of this one here) can
    # bring two messages within a tick of each other, not all ten: at least 2 ticks a message on the
    # whole. (The rate itself is measured by `make bench`, not asserted here.)
    assert seqs == sorted(seqs) and len(set(seqs)) == 10
    assert seqs[-1] - seqs[0] >= 2 * 9, seqs
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect(f"/ws/state?token={TOKEN}&rate_hz=1e9") as ws:
            ws.receive_text()
    assert exc.value.code == 4422


def test_api_ws_telemetry_streams_each_topic_cut_from_new_snapshots(client):
    import msgspec

    from pliant.server.topics import TOPICS

    boot = client.get("/api/health").json()["boot_id"]
    for name, topic in TOPICS.items():
        with client.websocket_connect(f"/ws/telemetry/{name}?token={TOKEN}&rate_hz=20") as ws:
            recs = [msgspec.json.decode(ws.receive_text(), type=topic) for _ in range(3)]
        assert all(type(r) is topic and r.boot_id == boot for r in recs), name
        assert [r.seq for r in recs] == sorted({r.seq for r in recs}), name  # each one newer
    with client.websocket_connect(f"/ws/telemetry/battery?token={TOKEN}&rate_hz=20") as ws:
        b = msgspec.json.decode(ws.receive_text(), type=TOPICS["battery"])
    assert b.battery.voltage_V == pytest.approx(
        client.get("/api/state").json()["battery"]["voltage_V"], abs=0.2
    )
    for path, code, said in (
        (f"/ws/telemetry/nope?token={TOKEN}", 4404, "pose, arm, contact, safety, mission, battery"),
        (f"/ws/telemetry/pose?token={TOKEN}&rate_hz=1e9", 4422, "rate_hz"),
        (f"/ws/telemetry/pose?token={TOKEN}&rate_hz=nan", 4422, "rate_hz"),
        ("/ws/telemetry/pose", 4401, "token"),
        ("/ws/telemetry/nope", 4401, "token"),  # the token first: no topic list for strangers
    ):
        with pytest.raises(WebSocketDisconnect) as exc:
            with client.websocket_connect(path, headers={"Authorization": ""}) as ws:
                ws.receive_text()
        assert exc.value.code == code and said in (exc.value.reason or ""), (path, exc.value)


def test_api_ws_teleop_carries_land_and_disarm_on_the_open_socket(client):
    """The safety commands ride the operator's socket (the console's kept connection): disarm in
    flight is the core's refusal, land lands, disarm on the ground disarms; each answered once."""
    fly(client)
    with client.websocket_connect("/ws/teleop", headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
        ws.send_text(json.dumps({"disarm": True, "id": 1}))
        r = ws.receive_json()
        assert r["id"] == 1 and not r["ok"] and r["status"] == 409 and "ground" in r["error"]
        ws.send_text(json.dumps({"land": True, "id": 2}))
        r = ws.receive_json()
        assert r["id"] == 2 and r["ok"], r
        wait_for(client, lambda s: s["landed"] and s["phase"] in ("idle", "landing"), timeout=60.0)
        ws.send_text(json.dumps({"disarm": True, "id": 3}))
        r = ws.receive_json()
        assert r["id"] == 3 and r["ok"], r
    wait_for(client, lambda s: not s["armed"], timeout=30.0)


def test_api_ws_teleop_moves_the_arm_validates_and_has_a_deadman(client):
    fly(client)
    with client.websocket_connect("/ws/teleop", headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
        ws.send_text(json.dumps({"p_DE_m": [0.01, 0.0, 0.15], "id": 7}))
        r = ws.receive_json()
        assert r["ok"] and r["id"] == 7
        ws.send_text('{"p_DE_m": [0, NaN, 0.1]}')
        assert ws.receive_json()["status"] == 422
        ws.send_text('{"p_DE_m": ["0", 0, 0.1]}')  # strings are not numbers
        assert ws.receive_json()["status"] == 422
        ws.send_text('{"p_DE_m": [0, 0, 0.1], "x": ' + "1" * 70000 + "}")
        assert ws.receive_json()["status"] == 413
        wait_for(client, lambda s: s["p_DE_meas"] and abs(s["p_DE_meas"][2] - 0.15) < 0.003)
        # now go silent: the deadman holds the robot
        s = wait_for(client, lambda s: s["teleop"]["deadman_tripped"], timeout=10.0)
        assert any("deadman" in w for w in s["warnings"])
        wait_for(client, lambda s: s["safety"]["state"] == "teleop_hold", timeout=10.0)
        # the stream coming back does not end the hold: its target is refused, with the protection
        ws.send_text('{"p_DE_m": [0.0, 0.0, 0.12], "id": 8}')
        r = ws.receive_json()
        assert r["status"] == 409 and r["refusal"] == {"kind": "protection", "name": "teleop_hold", "by": 0,
                                                       "by_label": ""}  # fmt: skip
        # a body target from a script is refused as well: the hold holds, from every path
        b = client.post("/api/body/target", json={"p_WB_m": [0.5, 0.0, -1.0]})
        assert b.status_code == 409 and b.json()["refusal"]["name"] == "teleop_hold"
        # an explicit resume (a fresh action) ends it
        ws.send_text('{"resume": true, "id": 9}')
        assert ws.receive_json()["ok"]
        wait_for(client, lambda s: not s["teleop"]["deadman_tripped"] and s["safety"]["state"] == "nominal",
                 timeout=10.0)  # fmt: skip
        ws.send_text('{"p_DE_m": [0.0, 0.0, 0.12], "id": 10}')
        assert ws.receive_json()["ok"]
        ws.send_text("not json")  # a malformed frame closes the socket cleanly, with a reason
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == 1007
    with client.websocket_connect("/ws/teleop", headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
        ws.send_bytes(b"\x00\x01binary")
        with pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == 1003 and "binary" in e.value.reason


def _strict(text: str):
    """Parse as RFC 8259 JSON: Python's json reads NaN and Infinity, which are not JSON."""

    def refuse(name):
        raise AssertionError(f"not JSON: {name} in {text[:200]}")

    return json.loads(text, parse_constant=refuse)


EXTREME = (-1e308, 1e308, 1.7e308, -1.7e308, 5e-324)


def test_api_every_answer_is_strict_json_and_huge_numbers_are_refused_by_name(client):
    before = robot(client.get("/api/state").json())
    for x in EXTREME:
        if x == EXTREME[-1]:  # the huge ones were refused and changed nothing (the tiny one applies)
            assert robot(client.get("/api/state").json()) == before
        for path, body in (
            ("/api/arm/target", {"p_DE_m": [x, 0.0, 0.12]}),
            ("/api/ee/target", {"p_WE_m": [x, x, -1.0]}),
            ("/api/body/target", {"p_WB_m": [x, 0.0, -1.0]}),
            ("/api/arm/height", {"height_mm": x}),
            ("/api/arm/stiffness", {"k_N_per_m": x}),
            ("/api/body/attitude", {"pitch_deg": x, "yaw_deg": x}),
            ("/api/vehicle/takeoff", {"altitude_m": x}),
        ):
            r = client.post(path, json=body)
            d = _strict(r.text)
            if abs(x) > 1e6:  # beyond any command's magnitude: refused, naming the bound
                assert r.status_code == 422, (path, x, r.text)
                assert "1000000" in d["detail"], d
    with client.websocket_connect("/ws/teleop", headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
        for i, x in enumerate(EXTREME):
            ws.send_text(json.dumps({"p_DE_m": [x, 0.0, 0.12], "id": i}))
            d = _strict(ws.receive_text())
            if abs(x) > 1e6:
                assert d["status"] == 422 and "1000000" in d["error"], d
            else:
                assert d["ok"] and d["id"] == i, d
            ws.send_text(json.dumps({"height_mm": x, "id": i}))
            _strict(ws.receive_text())
    _strict(client.get("/api/state").text)


def test_api_strict_json_writes_non_finite_numbers_as_null():
    from pliant.server.jsonsafe import strict_dumps
    from pliant.web.edge import StrictJSONResponse

    doc = {"clamped_by_mm": math.inf, "x": [math.nan, -math.inf, 1.5], "ok": True}
    assert _strict(strict_dumps(doc)) == {"clamped_by_mm": None, "x": [None, None, 1.5], "ok": True}
    assert _strict(StrictJSONResponse(doc).body.decode())["clamped_by_mm"] is None


def test_api_loop_reset_never_touches_the_simulated_clock(client):
    """Resetting the loop's statistics must not move the simulator's time base: it once froze the
    simulated world for as long as the loop had run (15 s in flight), then a target set meanwhile
    overshot on resume."""
    core = client.app.state.core
    sim, loop = core.sim, core.loop
    # the loop has run a while: a reset would freeze it ~1 s
    assert poll_until(lambda: sim.t > 1.0, 15.0, 0.02)
    ticks_before = loop.ticker.ticks
    assert client.post("/api/diagnostics/loop/reset").status_code == 200  # applied by a tick
    seq = loop.snapshot().seq
    t_before = sim.t  # the simulated time after the reset was applied
    loop.wait_snapshot(seq + 25, 5.0)  # 25 ticks later (0.1 s of a 250 Hz loop)
    assert loop.ticker.ticks < ticks_before  # the statistics were reset ...
    assert sim.t > t_before  # ... and the simulated world went on


def _little_room_client(tmp_path, refuse):
    from fastapi.testclient import TestClient

    from pliant.server.settings import Settings
    from pliant.web.app import create_app

    # A 1 MB cap on the records directory: room for seconds of flight record, not 10 minutes.
    s = Settings(port=0, token=TOKEN, ui=False, record_dir=str(tmp_path), record_max_mb=1.0, state_dir="",
                 record_space_min_minutes=10.0, record_space_refuse_takeoff=refuse)  # fmt: skip
    c = TestClient(create_app(s, TOKEN))
    c.headers["Authorization"] = f"Bearer {TOKEN}"
    return c


def test_api_take_off_with_little_room_for_the_record_warns(tmp_path):
    with _little_room_client(tmp_path, refuse=False) as c:
        assert c.post("/api/vehicle/arm").status_code == 200
        r = c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0})
        assert r.status_code == 200, r.text
        (w,) = [w for w in r.json()["warnings"] if w.startswith("records: room for")]
        assert str(tmp_path) in w and "record_space_min_minutes" in w
        s = wait_for(c, lambda s: any("records: room for" in x for x in s["warnings"]))
        assert s["phase"] in ("takeoff", "flying")


def test_api_take_off_with_little_room_for_the_record_is_refused_when_asked(tmp_path):
    with _little_room_client(tmp_path, refuse=True) as c:
        assert c.post("/api/vehicle/arm").status_code == 200
        r = c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0})
        assert r.status_code == 409 and "record_space_refuse_takeoff" in r.json()["detail"], r.text
        assert c.get("/api/state").json()["phase"] == "idle"
