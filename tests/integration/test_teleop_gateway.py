"""The teleop gateway: ``/ws/teleop`` in a process and on a port of its own (``pliant serve``).

One operator across two processes: a console page's session socket is in the gateway while its 3D
view and clicks arrive at the front; the key the core issued joins them, a refusal made by the
front's proxy reaches the page's socket in the gateway, and the session ending ends both. The
gateway dying ends its sessions (an immediate hold for the holder) and nothing else: the front, the
operator link and the flight go on, and the core restarts it.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
import time

import httpx
import pytest
from websockets.sync.client import connect

from bench.serve import ServeProcess
from tests.integration.test_viser_ui import CAMERA, PROTO, collect_until, drag, gizmo_of, send
from tests.polling import wait_closed, wait_for

TOKEN = "gateway-token"


class Sock:
    """A websockets client with the TestClient methods the 3D-view helpers use."""

    def __init__(self, ws) -> None:  # noqa: ANN001
        self.ws = ws

    def send_bytes(self, b: bytes) -> None:
        self.ws.send(b)

    def send_text(self, t: str) -> None:
        self.ws.send(t)

    def receive_bytes(self, timeout: float = 20.0) -> bytes:
        while True:
            f = self.ws.recv(timeout=timeout)
            if isinstance(f, bytes):
                return f

    def receive_json(self, timeout: float = 20.0) -> dict:
        return json.loads(self.ws.recv(timeout=timeout))

    def until(self, pred, timeout: float = 20.0) -> dict:  # noqa: ANN001
        """The first JSON message satisfying ``pred`` (replies in between are skipped)."""

        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            try:
                m = self.receive_json(timeout=max(0.1, t_end - time.monotonic()))
            except TimeoutError:
                break
            if pred(m):
                return m
        raise AssertionError("no such message on the teleop socket")


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    env = {"PLIANT_FRONT_RESTART_S": "0.5"}
    with ServeProcess(token=TOKEN, env=env, record_dir=tmp_path_factory.mktemp("gw-records")) as s:
        yield s


def _page(srv: ServeProcess) -> tuple[Sock, dict]:
    """A console page's operator session, opened at the gateway; (socket, hello)."""
    ws = connect(f"{srv.teleop_ws}?client=console", additional_headers=srv.headers,
                 origin=f"http://127.0.0.1:{srv.port}", open_timeout=20)  # fmt: skip
    s = Sock(ws)
    return s, s.receive_json()["hello"]


def test_gateway_one_operator_across_two_processes(srv):
    assert srv.teleop_port and srv.teleop_port != srv.port and srv.gateway_pid not in (0, srv.front_pid)
    ta, a = _page(srv)
    tb, b = _page(srv)
    try:
        srv.wait_state(lambda s: s["control"]["holder"] == a["session"], 30)
        with srv.client() as c:
            # a click at the front with the key the core issued to the gateway's socket
            r = c.post(
                "/console/command",
                json={"key": a["key"], "name": "set_stiffness", "args": {"k_N_per_m": 250}},
            )
            assert r.status_code == 200 and r.json()["applied"]["k_N_per_m"] == 250, r.text
            r = c.post("/console/command", json={"key": b["key"], "name": "arm", "args": {}})
            assert r.status_code == 409 and "take control first" in r.json()["detail"]
            r = c.post("/console/command", json={"key": "not-a-key", "name": "arm", "args": {}})
            assert r.status_code == 409 and "reload" in r.json()["detail"]
            # B's 3D view (the front's proxy) joins B's session; its drag is refused, and B's page
            # socket, in the gateway, is told why
            before = c.get("/api/state").json()
        with connect(f"ws://127.0.0.1:{srv.port}/viser?session_key={b['key']}", subprotocols=[PROTO],
                     additional_headers=srv.headers, max_size=None, open_timeout=20) as raw:  # fmt: skip
            v = Sock(raw)
            send(v, **CAMERA)
            msgs = collect_until(
                v, lambda m: m["type"] == "TransformControlsMessage" and m.get("name") == "/ned/ee_target"
            )
            g = gizmo_of(msgs)
            drag(v, g, (before["ee_ref_W"][0] - 0.02, before["ee_ref_W"][1], before["ee_ref_W"][2]))
            notice = tb.until(lambda m: "notice" in m)
            assert "take control first" in notice["notice"]["text"], notice
            assert f"console #{a['session']}" in notice["notice"]["text"]
            assert srv.state()["p_DE_ref"] == before["p_DE_ref"]
            # B's page closes: its session and key end, and so does its 3D view at the front
            tb.ws.close()

            wait_closed(raw, 20)
            assert raw.close_code == 4409, (raw.close_code, raw.close_reason)
        with srv.client() as c:
            r = c.post("/console/command", json={"key": b["key"], "name": "arm", "args": {}})
            assert r.status_code == 409 and "reload" in r.json()["detail"]
    finally:
        ta.ws.close()
        tb.ws.close()


def _heartbeats(t):  # noqa: ANN001, ANN202
    """Teleop heartbeats on ``t`` at 20 Hz from a thread until the returned function is called (or
    the socket fails: its gateway is gone)."""
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(0.05):
            try:
                t.send_text(json.dumps({"heartbeat": True}))
            except Exception:  # noqa: BLE001 - the gateway is gone
                return

    feeder = threading.Thread(target=beat, daemon=True)
    feeder.start()

    def done() -> None:
        stop.set()
        feeder.join(5)

    return done


def test_gateway_killed_while_holding_holds_at_once_and_only_its_sessions_end(srv):
    with srv.client() as c:
        assert c.post("/api/vehicle/arm").status_code == 200
        assert c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0}).status_code == 200
    srv.wait_state(lambda s: s["phase"] == "flying" and abs(s["p_WB"][2] + 1.0) < 0.1, 60)
    t, h = _page(srv)
    t.send_text(json.dumps({"takeover": True, "p_DE_m": [0.0, 0.0, 0.14], "id": 1}))
    assert t.until(lambda m: m.get("id") == 1)["ok"]
    # The holder keeps feeding the deadman (heartbeats at 20 Hz) up to and through the kill, so the
    # hold that follows is the disconnect's, not a silence's, however busy this machine is.
    beating = _heartbeats(t)
    srv.wait_state(lambda s: s["control"]["holder"] == h["session"] and s["teleop"]["active"], 30)
    n = len(srv.lines)
    old = srv.gateway_pid
    os.kill(old, signal.SIGKILL)
    s = srv.wait_state(lambda s: s["safety"]["state"] == "teleop_hold", 30)
    beating()
    assert "disconnected" in s["safety"]["reason"], s["safety"]
    assert s["phase"] == "flying" and s["operator_link"]["up"], "the front and the flight go on"
    assert s["control"]["holder"] == 0
    srv.wait_line(r"teleop gateway exited", 30, after=n)
    back = srv.wait_line(r"teleop gateway back \(pid (\d+)\)", 60, after=n)
    assert str(old) not in back
    # the new gateway serves on the same port; a new session takes control and the hold ends
    t2, h2 = _page(srv)
    stop2 = None
    try:
        assert h2["session"] > h["session"]
        t2.send_text(json.dumps({"takeover": True, "p_DE_m": [0.0, 0.0, 0.14], "id": 2}))
        assert t2.until(lambda m: m.get("id") == 2)["ok"]
        # The new holder feeds the deadman too: otherwise its 0.5 s runs out before a poll of the
        # state on a busy machine sees the nominal window (a loaded run saw only the next hold).
        stop2 = _heartbeats(t2)
        srv.wait_state(
            lambda s: s["safety"]["state"] == "nominal" and s["control"]["holder"] == h2["session"], 30
        )
        assert httpx.get(f"http://127.0.0.1:{srv.teleop_port}/api/health").json()["ok"] is True
    finally:
        if stop2 is not None:
            stop2()
        t2.ws.close()
        t.ws.close()
    with srv.client() as c:
        assert c.post("/api/vehicle/land").status_code == 200
    srv.wait_state(lambda s: s["landed"] and s["phase"] == "idle", 60)


def test_gateway_python_client_teleop_uses_it_and_its_targets_apply(srv):
    from pliant.web.client import Client

    c = Client(srv.url, TOKEN)
    assert c.health().teleop_port == srv.teleop_port
    with c.teleop(rate_hz=20.0) as t:
        assert t.url.split("?")[0] == srv.teleop_ws  # the gateway, not the main port
        i = t.arm_target((0.0, 0.0, 0.15))
        s = srv.wait_state(lambda s: abs(s["p_DE_ref"][2] - 0.15) < 1e-9, 30)
        assert s["control"]["label"] == "teleop"
        assert wait_for(lambda: any(r.get("id") == i for r in t.replies), 20)
        r = next(r for r in t.replies if r.get("id") == i)
        assert r["ok"] and r["t_applied"] >= r["t_received"] > 0


def test_gateway_frames_queued_while_it_was_stopped_are_never_applied(srv):
    """The gateway is stopped (SIGSTOP) for 2 s while the operator's page keeps sending: the frames
    wait in the kernel's socket buffer. Read after SIGCONT, they are stamped at the stall's start
    (web/arrival.py): stale, they neither end the hold the silence caused nor move the robot."""
    with srv.client() as c:
        if srv.state()["phase"] != "flying":
            assert c.post("/api/vehicle/arm").status_code == 200
            assert c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0}).status_code == 200
    srv.wait_state(lambda s: s["phase"] == "flying" and abs(s["p_WB"][2] + 1.0) < 0.1, 60)
    t, h = _page(srv)
    try:
        t.send_text(json.dumps({"takeover": True, "resume": True, "p_DE_m": [0.0, 0.0, 0.13], "id": 1}))
        assert t.until(lambda m: m.get("id") == 1)["ok"]
        srv.wait_state(lambda s: abs(s["p_DE_ref"][2] - 0.13) < 1e-9, 30)
        pid = srv.gateway_pid  # the gateway now (an earlier test may have had it restarted)
        for line in srv.lines:
            back = re.search(r"teleop gateway back \(pid (\d+)\)", line)
            if back:
                pid = int(back.group(1))
        os.kill(pid, signal.SIGSTOP)
        try:
            for i in range(40):  # 2 s of the page's frames into the stopped gateway (a new height)
                t.send_text(json.dumps({"p_DE_m": [0.0, 0.0, 0.17], "id": 100 + i}))
                time.sleep(0.05)  # pacing: the page's 20 Hz
        finally:
            os.kill(pid, signal.SIGCONT)
        answers = {}
        t_end = time.monotonic() + 60
        while len(answers) < 40 and time.monotonic() < t_end:
            m = t.receive_json(timeout=30)
            if isinstance(m.get("id"), int) and m["id"] >= 100:
                answers[m["id"]] = m
        assert len(answers) == 40
        assert not [a for a in answers.values() if a["ok"]], [a for a in answers.values() if a["ok"]][:2]
        kinds = {a["refusal"]["kind"] for a in answers.values()}
        assert "stale" in kinds and kinds <= {"stale", "protection", "resume"}, kinds
        s = srv.wait_state(lambda s: s["safety"]["state"] == "teleop_hold", 30)  # the silence's hold
        assert s["p_DE_ref"][2] == pytest.approx(0.13) and s["teleop"]["deadman_tripped"]
        # a fresh action (resume) from the operator ends it, and only then do targets act again. (Sent
        # after the gateway's drain window: for 0.25 s after a stall every frame read is stamped at the
        # stall's start, a fresh one too; web/arrival.py.)
        time.sleep(0.5)  # pacing: past the drain window, as an operator's next action is
        t.send_text(json.dumps({"resume": True, "p_DE_m": [0.0, 0.0, 0.15], "id": 2}))
        r = t.until(lambda m: m.get("id") == 2)
        assert r["ok"], (r.get("error"), r.get("refusal"))
        srv.wait_state(lambda s: abs(s["p_DE_ref"][2] - 0.15) < 1e-9, 30)
    finally:
        t.ws.close()


def test_gateway_outcomes_go_to_the_process_that_sent_the_command():
    """A gateway target that supersedes the front's target in its slot: the front's command is
    answered (superseded) on the front's channel, not the gateway's, so its caller never times out."""
    from pliant.control.params import default_params
    from pliant.server import messages as msgs
    from pliant.server.channel import Channel
    from pliant.server.core import FlightCore
    from pliant.server.settings import Settings
    from tests.polling import loop_stuck

    s = Settings(port=0, token="t", ui=False, record_dir="", state_dir="")
    core = FlightCore(s, default_params(), "t", "v", supervise_front=False)
    ends = {}
    for name, attach in (("front", core.attach), ("gateway", core.attach_gateway)):
        core_end, peer_end = Channel.pair()
        attach(core_end)
        ends[name] = peer_end
    core.start()

    def first(name: str, kind: type, pred=lambda x: True):  # noqa: ANN001
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end:
            data = ends[name].recv(timeout_s=0.5)
            if data is None:
                continue
            x = msgs.decode_core(data)
            if isinstance(x, kind) and pred(x):
                return x
        raise AssertionError(f"no {kind.__name__} on the {name}'s channel")

    try:
        base = {}
        for name in ("front", "gateway"):
            ends[name].send(msgs.encode(msgs.Hello(pid=os.getpid(), version="test")), timeout_s=5)
            base[name] = first(name, msgs.Welcome).id_base
        assert base["front"] != base["gateway"]
        f_id, g_id = base["front"] + 2, base["gateway"] + 1
        dl = time.monotonic() + 10
        # every command has a principal: a script's, opened by the front (nobody holds control)
        ends["front"].send(msgs.encode(msgs.OpenSession(id=base["front"] + 1, deadline=dl, label="script",
                                                        role="script")), timeout_s=5)  # fmt: skip
        sid = int(first("front", msgs.Outcome, lambda x: x.id == base["front"] + 1).applied.session)
        with loop_stuck(core.controller):  # no tick applies the first target before the second lands
            ends["front"].send(
                msgs.encode(msgs.ArmTarget(id=f_id, deadline=dl, session=sid, p_DE=(0.0, 0.0, 0.12))),
                timeout_s=5,
            )
            # the core's reader has put the front's target in its slot (each link has its own reader)
            assert wait_for(lambda: getattr(core.inbox._slots.get("arm"), "id", None) == f_id, 10)
            ends["gateway"].send(
                msgs.encode(msgs.ArmTarget(id=g_id, deadline=dl, session=sid, p_DE=(0.0, 0.0, 0.14))),
                timeout_s=5,
            )
            o = first("front", msgs.Outcome, lambda x: x.id == f_id)
        assert o.ok and o.superseded, o
        og = first("gateway", msgs.Outcome, lambda x: x.id == g_id)
        assert og.ok and not og.superseded and og.t_applied > 0, og
    finally:
        core.stop()
        for e in ends.values():
            e.close()
