"""One authority, closed loop on the simulator through the real server: the flight core's protections
outrank every input. A teleop stream into the wall at the stiffest arm never folds it; a kill shows
in every field of one snapshot; a command applied before a tick raised keeps its outcome."""

from __future__ import annotations

import json
import time

from pliant.control.params import default_params
from tests.integration.conftest import core_of
from tests.integration.test_api import fly, wait_for

P = default_params()
WALL_X_M = 0.5  # the fixture's simulated wall (tests/integration/conftest.py: sim_surface_x_m)


def test_authority_a_teleop_stream_into_the_wall_at_the_stiffest_arm_never_folds_it(client):
    fly(client)
    assert client.post("/api/arm/stiffness", json={"k_N_per_m": 290.0}).status_code == 200
    z = P.stiffness.height_for(290.0)
    s = wait_for(client, lambda s: s["p_DE_meas"] and abs(s["p_DE_meas"][2] - z) < 0.003, timeout=30)
    start = list(s["ee_ref_W"])
    sim = core_of(client).sim
    answers: list[dict] = []
    seen: set[str] = set()
    folded = ""
    # m/s towards the wall: a third of the console's full teleop speed. At the full speed (0.15 m/s,
    # the force rising about 43 N/s at 290 N/m) the knee folds within tens of ms of the critical
    # level, before the servo-current estimate reaches it: the monitor's lead time, not the authority.
    speed, rate = 0.05, 20.0
    with client.websocket_connect("/ws/teleop") as ws:  # this script's stream holds control
        t0 = time.monotonic()
        i = 0
        while time.monotonic() - t0 < 20.0:
            x = start[0] + speed * (time.monotonic() - t0)
            ws.send_text(json.dumps({"p_WE_m": [x, start[1], start[2]], "mode": "auto", "id": i}))
            answers.append(ws.receive_json())
            i += 1
            if i % 4 == 0:
                st = client.get("/api/state").json()
                seen.add(st["safety"]["state"])
            folded = folded or sim.truth().folded
            time.sleep(1.0 / rate)
    st = client.get("/api/state").json()
    assert not folded and not st["sim"]["folded"], "the arm folded"
    assert x > WALL_X_M + 0.3, "the stream went well past the wall"
    assert "fold_retract" in seen, seen
    # every frame after the first refusal by the protection is refused: the retract, then the
    # resume gate (this stream never resumed); never applied again
    first = next(k for k, a in enumerate(answers) if not a["ok"])
    assert answers[first]["refusal"]["kind"] == "protection"
    assert answers[first]["refusal"]["name"] == "fold_retract"
    later = answers[first:]
    assert not [a for a in later if a["ok"]], [a for a in later if a["ok"]][:3]
    assert {a["refusal"]["kind"] for a in later} <= {"protection", "resume"}
    assert later[-1]["refusal"]["kind"] == "resume"  # the retract has ended: waiting for a fresh action
    # the critical level, however brief, is latched as a CRITICAL alert until acknowledged
    al = client.get("/api/alerts").json()
    crit = [a for a in al["alerts"] if a["severity"] == "critical" and a["source"] == "folding"]
    assert crit and crit[0]["latched"] and crit[0]["seq"] in al["latched"]
    assert client.post("/api/alerts/ack", json={"seq": 0}).status_code == 200
    assert client.get("/api/alerts").json()["latched"] == []


def test_authority_a_kill_is_in_every_field_of_the_same_snapshot(client):
    fly(client)
    with client.websocket_connect("/ws/state?rate_hz=250") as ws:
        client.post("/api/vehicle/kill", json={"confirm": True})
        snaps = []
        for _ in range(60):
            snaps.append(json.loads(ws.receive_text()))
    for s in snaps:
        killed = s["killed"]
        assert killed == (s["phase"] == "killed") == (s["safety"]["state"] == "killed"), (
            s["killed"],
            s["phase"],
            s["safety"],
            s["armed"],
        )
        if killed:
            assert not s["armed"] and s["safety"]["severity"] == "critical"
    assert snaps[-1]["killed"]


def test_authority_a_command_applied_before_a_tick_raised_keeps_its_outcome(client):
    fly(client)
    ctl = core_of(client).controller
    real = ctl.tick
    failed = []

    def failing(dt):  # noqa: ANN001 - the tick that follows the command's application raises
        if not failed and abs(ctl.targets.p_DE[2] - 0.15) < 1e-9:
            failed.append(True)
            raise RuntimeError("a driver bug in one tick")
        return real(dt)

    ctl.tick = failing
    try:
        r = client.post("/api/arm/height", json={"height_mm": 150.0})
    finally:
        ctl.tick = real
    assert failed, "the tick that applied the command did not run"
    assert r.status_code == 200, r.text  # applied: never a 503 for a command the core applied
    out = r.json()
    assert out["applied"]["p_DE"][2] == 0.15
    assert any("tick that was to send it failed" in w for w in out["warnings"]), out
    wait_for(client, lambda s: abs(s["p_DE_ref"][2] - 0.15) < 1e-9)


def test_authority_who_killed_and_who_landed_are_named(client):
    fly(client)
    with client.websocket_connect("/ws/teleop?client=console") as t:
        hello = t.receive_json()["hello"]
        key = {"X-Pliant-Session-Key": hello["key"]}
        r = client.post("/api/vehicle/land", headers=key)
        assert r.status_code == 200 and r.json()["applied"]["by"] == f"console #{hello['session']}"
        wait_for(client, lambda s: s["phase"] == "idle", timeout=60)
        # KILL waits for nothing (not for the key to resolve); the core names the console from it
        assert client.post("/api/vehicle/kill", json={"confirm": True}, headers=key).status_code == 200
        s = wait_for(client, lambda s: s["safety"]["state"] == "killed", timeout=10)
        assert f"by console #{hello['session']}" in s["safety"]["reason"], s["safety"]
        # a stale key still kills (named then by its principal: the script)
        client.post("/api/vehicle/reset", json={"confirm": True})
    r = client.post("/api/vehicle/kill", json={"confirm": True}, headers={"X-Pliant-Session-Key": "gone"})
    assert r.status_code == 200
    assert wait_for(client, lambda s: s["killed"], timeout=10)["killed"]
