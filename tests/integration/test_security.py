"""Every way in, tried as an attacker on the same machine would, against `pliant serve` (flight core +
web front) on the simulator and on the SITL through the real drivers.

The listening sockets are enumerated from /proc for the server's processes (not a hand-kept list),
the routes and websockets from the running app (``/api/routes``). Each attack must be refused, and
the robot's state must show that nothing changed; a record made during the attacks must not contain
either token.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from pathlib import Path

import httpx
import msgspec
import pytest
import viser
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from bench.serve import ServeProcess
from pliant.server.topics import TOPICS
from tests.integration.conftest import robot
from tests.polling import wait_closed, wait_for

OP = "sec-operator-token-0123456789"
VIEW = "sec-viewer-token-9876543210"
PROTO = f"viser-v{viser.__version__}"


# --- what is listening --------------------------------------------------------------------------


def _socket_inodes(pid: int) -> set[int]:
    out = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def _addr(hexaddr: str) -> tuple[str, int]:
    ip_hex, port_hex = hexaddr.split(":")
    raw = bytes.fromhex(ip_hex)
    if len(raw) == 4:
        ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:
        ip = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4)))
    return ip, int(port_hex, 16)


def listening(pids: list[int]) -> list[tuple[str, str, int, int]]:
    """(protocol, ip, port, pid) of every listening TCP socket and every unconnected bound UDP socket
    of these processes, and every listening Unix socket (path or abstract name, port 0)."""
    inodes = {i: pid for pid in pids for i in _socket_inodes(pid)}
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{proto}") as f:
            next(f)
            for line in f:
                parts = line.split()
                local, remote, state, inode = parts[1], parts[2], parts[3], int(parts[9])
                if inode not in inodes:
                    continue
                if proto.startswith("tcp") and state != "0A":  # LISTEN
                    continue
                if proto.startswith("udp") and _addr(remote)[1] != 0:  # connected: not listening
                    continue
                ip, port = _addr(local)
                found.append((proto, ip, port, inodes[inode]))
    with open("/proc/net/unix") as f:
        next(f)
        for line in f:
            parts = line.split()
            flags, inode = int(parts[3], 16), int(parts[6])
            if inode in inodes and flags & 0x10000:  # __SO_ACCEPTCON: listening
                found.append(("unix", parts[7] if len(parts) > 7 else "", 0, inodes[inode]))
    return found


# --- the server ---------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["sim", "sitl"])
def srv(request, tmp_path_factory):
    rec = tmp_path_factory.mktemp(f"records-{request.param}")
    env = {"PLIANT_VIEWER_TOKEN": VIEW, "PLIANT_ANON_RATE_LIMIT_PER_S": "20"}
    if request.param == "sim":
        with ServeProcess(token=OP, env=env, record_dir=rec) as s:
            s.record_dir = rec  # type: ignore[attr-defined]
            yield s
        return
    from pliant.hardware.sitl.process import SitlProcess
    from tests.integration.test_sitl import patient_serve_args

    # The SITL tests' margins (tests/integration/test_sitl.py): with the drivers' defaults, a starved
    # emulator's 0.5 s of missed reads became a servo fault whose torque-off the robot-unchanged check
    # below saw, on a slow machine. Fault detection is tested in tests/interop, not here.
    with SitlProcess() as rig:
        args = patient_serve_args(rig)
        with ServeProcess(token=OP, env=env, record_dir=rec, args=args) as s:
            s.record_dir = rec  # type: ignore[attr-defined]
            yield s


def _robot(s: ServeProcess) -> dict:
    return robot(s.state())


def _routes(s: ServeProcess) -> list[dict]:
    r = httpx.get(f"{s.url}/api/routes", headers=s.headers)
    assert r.status_code == 200
    return r.json()


H_OP = {"Authorization": f"Bearer {OP}"}
H_VIEW = {"Authorization": f"Bearer {VIEW}"}


def _concrete(path: str) -> str:
    return path.replace("{mid}", "m1")


# --- the attacks ---------------------------------------------------------------------------------


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (the front's: its 3D view's process)."""
    kids: list[int] = []
    for tid in os.listdir(f"/proc/{pid}/task"):  # each thread's own children (one spawned it)
        with contextlib.suppress(FileNotFoundError), open(f"/proc/{pid}/task/{tid}/children") as f:
            kids += [int(x) for x in f.read().split()]
    return sorted(kids)


def view_pid(srv) -> int:
    kids = children(srv.front_pid)
    assert len(kids) == 1, f"the front has one child, its 3D view's process: {kids}"
    return kids[0]


def test_security_every_listening_socket_is_known_and_guarded(srv):
    assert srv.gateway_pid and srv.teleop_port, "pliant serve starts the teleop gateway"
    socks = listening([srv.core_pid, srv.front_pid, srv.gateway_pid, view_pid(srv)])
    tcp = [(ip, port) for proto, ip, port, _ in socks if proto.startswith("tcp")]
    assert ("127.0.0.1", srv.port) in tcp
    assert ("127.0.0.1", srv.teleop_port) in tcp  # probed in the gateway's own test below
    others = [(ip, port) for ip, port in tcp if port not in (srv.port, srv.teleop_port)]
    assert others, "viser's loopback port should be listed too"
    for ip, port in others:
        assert ip == "127.0.0.1", f"{ip}:{port} listens beyond loopback"
        # No token, then even both tokens: viser's port answers nobody but the proxy.
        for q in ("", f"?token={OP}"):
            r = httpx.get(f"http://127.0.0.1:{port}/{q}")
            assert r.status_code == 403, (port, r.status_code, r.text[:80])
            with pytest.raises(InvalidStatus) as e:
                connect(f"ws://127.0.0.1:{port}/{q}", subprotocols=[PROTO], origin="https://evil.example",
                        additional_headers=H_OP, open_timeout=5)  # fmt: skip
            assert e.value.response.status_code == 403
    # no Unix socket listens; UDP only for a flight-controller link the operator configured
    assert not [x for x in socks if x[0] == "unix"], socks
    for proto, ip, port, pid in socks:
        if proto.startswith("udp"):
            assert pid == srv.core_pid, (proto, ip, port)


def test_security_each_process_holds_only_its_own_listening_sockets(srv):
    """The front holds its port, the gateway its own, the 3D view's process viser's loopback port;
    none holds another's (a front that held the gateway's listener kept it open when the gateway
    died). The core binds the front's and the gateway's, to hand them to a restarted child."""
    view = view_pid(srv)
    ports = {pid: {port for proto, _, port, _ in listening([pid]) if proto.startswith("tcp")}
             for pid in (srv.core_pid, srv.front_pid, srv.gateway_pid, view)}  # fmt: skip
    assert ports[srv.gateway_pid] == {srv.teleop_port}, ports
    assert ports[srv.front_pid] == {srv.port}, ports
    assert len(ports[view]) == 1 and not ports[view] & {srv.port, srv.teleop_port}, ports  # viser's
    assert {srv.port, srv.teleop_port} <= ports[srv.core_pid], ports


MALFORMED_HOSTS = ("localhost:x", "127.0.0.1:1@evil.example", "127.0.0.1:99999", "[::1]x", "127.0.0.1:0",
                   "127.0.0.1:", "[localhost]", "::1", "user@127.0.0.1", "127.0.0.1 evil", "[::1]:8000x",
                   "127.0.0.1:+80", "127.0.0.1:８０")  # fmt: skip


def test_security_host_is_parsed_strictly_on_every_port(srv):
    for port in (srv.port, srv.teleop_port):
        for host in MALFORMED_HOSTS:
            r = httpx.get(f"http://127.0.0.1:{port}/api/health", headers={"Host": host.encode()})
            assert r.status_code == 400, (port, host, r.status_code)
            code = _ws_refused(f"ws://127.0.0.1:{port}/ws/teleop", additional_headers={**H_OP, "Host": host})
            assert code is not None, (port, host)
        for host in (f"127.0.0.1:{port}", "localhost", "[::1]:65535", "LOCALHOST:1"):
            r = httpx.get(f"http://127.0.0.1:{port}/api/health", headers={"Host": host})
            assert r.status_code == 200, (port, host, r.status_code)


def test_security_every_http_route_refuses_what_it_should(srv):
    before = _robot(srv)
    routes = [r for r in _routes(srv) if r["kind"] == "http"]
    paths = {r["path"] for r in routes}
    assert {"/api/state", "/api/vehicle/kill", "/api/arm/target", "/viser"} - paths == {"/viser"}
    for r in routes:
        path = _concrete(r["path"])
        for method in r["methods"]:
            if method == "HEAD":
                continue
            url = f"{srv.url}{path}"
            public = r["needs"] == "nothing"
            for headers in ({}, {"Authorization": "Bearer wrong"}, {"Cookie": "pliant_auth=forged"}):
                resp = httpx.request(method, url, headers=headers, content=b"{}")
                if public:
                    assert resp.status_code in (200, 401), (method, path, resp.status_code)
                else:
                    assert resp.status_code == 401, (method, path, headers, resp.status_code)
            if method == "POST" and not public:
                resp = httpx.post(url, headers=H_VIEW, json={})
                assert resp.status_code == 403, (path, resp.status_code, resp.text)
            # a forged Host never gets an answer that would build a URL from it
            resp = httpx.request(method, url, headers={**H_OP, "Host": "evil.example"}, content=b"{}")
            assert resp.status_code == 400, (method, path, resp.status_code)
            assert resp.headers["referrer-policy"] == "no-referrer"
    assert _robot(srv) == before


COERCED = [
    ("/api/arm/target", {"p_DE_m": ["0", 0, 0.12]}),
    ("/api/arm/target", {"p_DE_m": [True, 0, 0.12]}),
    ("/api/arm/height", {"height_mm": "150"}),
    ("/api/arm/stiffness", {"k_N_per_m": "200"}),
    ("/api/arm/stiffness", {"k_N_per_m": True}),
    ("/api/arm/compensation", {"enabled": 1}),
    ("/api/arm/compensation", {"enabled": "false"}),
    ("/api/arm/torque", {"enabled": "true"}),
    ("/api/ee/target", {"p_WE_m": [0, 0, "-1"]}),
    ("/api/body/target", {"p_WB_m": [0, 0, "-1"]}),
    ("/api/body/attitude", {"pitch_deg": "1"}),
    ("/api/body/attitude", {"yaw_deg": True}),
    ("/api/vehicle/takeoff", {"altitude_m": "1"}),
    ("/api/vehicle/kill", {"confirm": 1}),
    ("/api/vehicle/kill", {"confirm": "true"}),
    ("/api/vehicle/reset", {"confirm": "yes"}),
]


def test_security_numbers_are_numbers_and_booleans_are_booleans(srv):
    before = _robot(srv)
    for path, body in COERCED:
        r = httpx.post(f"{srv.url}{path}", headers=H_OP, json=body)
        assert r.status_code == 422, (path, body, r.status_code, r.text)
    assert _robot(srv) == before


def _chunked(port: int, path: str, headers: dict[str, str], mb: float) -> tuple[int, int]:
    """POST a chunked body of ``mb`` MB; returns (status, bytes sent before the answer came)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    head = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
    s.sendall(f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n{head}"
              f"Transfer-Encoding: chunked\r\n\r\n".encode())  # fmt: skip
    chunk = b'{"p_DE_m": [0, 0, 0.1], "pad": "' + b"x" * 65000
    sent = 0
    s.setblocking(False)
    answer = b""
    try:
        while sent < mb * 1e6:
            try:
                answer += s.recv(4096)
            except BlockingIOError:
                pass
            if b"\r\n\r\n" in answer:
                break
            try:
                s.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
                sent += len(chunk)
            except BlockingIOError:
                time.sleep(0.001)
            except (BrokenPipeError, ConnectionResetError):
                break
        s.setblocking(True)
        s.settimeout(10)
        while b"\r\n\r\n" not in answer:
            more = s.recv(4096)
            if not more:
                break
            answer += more
    except (ConnectionResetError, BrokenPipeError):
        pass
    finally:
        s.close()
    status = int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/1.1") else 0
    return status, sent


def test_security_chunked_oversize_bodies_are_cut_and_unauthenticated_ones_never_read(srv):
    before = _robot(srv)
    status, sent = _chunked(srv.port, "/api/arm/target", {}, mb=300)
    assert status == 401 and sent < 20e6, (status, sent)  # answered long before the 300 MB were sent
    status, sent = _chunked(srv.port, "/api/arm/target", {"Authorization": f"Bearer {OP}"}, mb=10)
    assert status == 413, status
    assert _robot(srv) == before


def _ws_refused(url: str, **kw) -> int | None:
    """The close code (or HTTP status) with which the server refuses a websocket."""
    try:
        with connect(url, open_timeout=5, **kw) as ws:
            ws.recv(timeout=5)
    except InvalidStatus as e:
        return e.response.status_code
    except Exception as e:  # noqa: BLE001 - closed by the server
        rcvd = getattr(e, "rcvd", None)
        return rcvd.code if rcvd is not None else -1
    return None


def test_security_every_websocket_refuses_foreign_origins_forged_hosts_and_bad_tokens(srv):
    before = _robot(srv)
    ws_paths = [r["path"] for r in _routes(srv) if r["kind"] == "websocket"]
    assert set(ws_paths) == {"/viser", "/ws/state", "/ws/teleop", "/ws/foxglove", "/ws/telemetry/{topic}"}
    base = f"ws://127.0.0.1:{srv.port}"
    # every telemetry topic, and one that is not (no topic list before the credential)
    probe = [p for p in ws_paths if "{" not in p] + [f"/ws/telemetry/{t}" for t in (*TOPICS, "nope")]
    for path in probe:
        kw = {"subprotocols": [PROTO]} if path == "/viser" else {}
        if path == "/ws/foxglove":
            kw = {"subprotocols": ["foxglove.sdk.v1"]}
        assert _ws_refused(f"{base}{path}", **kw) is not None
        assert _ws_refused(f"{base}{path}?token=wrong", **kw) is not None
        assert (
            _ws_refused(f"{base}{path}", additional_headers={"Cookie": "pliant_auth=forged"}, **kw)
            is not None
        )
        # a valid token from a foreign page: refused
        assert _ws_refused(f"{base}{path}?token={OP}", origin="https://evil.example", **kw) is not None
        assert (
            _ws_refused(f"{base}{path}", additional_headers={**H_OP, "Host": "evil.example"}, **kw)
            is not None
        )
    assert _ws_refused(f"{base}/ws/teleop?token={VIEW}") is not None  # viewers cannot teleoperate
    # binary and malformed frames get a clean close with a code and a reason
    for path in ("/ws/teleop", "/ws/state", "/ws/telemetry/pose"):
        for frame, code in ((b"\x00\x01\x02", 1003), ("not json {", 1007)):
            with connect(
                f"{base}{path}", additional_headers=H_OP, origin=f"http://127.0.0.1:{srv.port}"
            ) as ws:
                ws.send(frame)
                wait_closed(ws)
                assert ws.close_code == code, (path, frame, ws.close_code, ws.close_reason)
                assert ws.close_reason
    # the same-origin browser path works
    with connect(f"{base}/ws/state?token={VIEW}", origin=f"http://127.0.0.1:{srv.port}") as ws:
        assert json.loads(ws.recv(timeout=5))["seq"] > 0
    assert _robot(srv) == before


def test_security_the_teleop_gateway_serves_teleop_only_behind_the_same_edge(srv):
    """The gateway's port: /ws/teleop and /api/health, nothing else; the same credential, Origin,
    Host and frame checks as the front; the console page's own origin (the front's port) is
    accepted, no other."""
    before = _robot(srv)
    http = f"http://127.0.0.1:{srv.teleop_port}"
    assert httpx.get(f"{http}/api/health").json()["ok"] is True
    assert httpx.get(f"{http}/").status_code == 404  # no page here (the sign-in page is the front's)
    for path in ("/api/state", "/api/vehicle/arm", "/api/routes", "/docs", "/openapi.json", "/viser",
                 "/ws/state", "/console/command"):  # fmt: skip
        for method in ("GET", "POST"):
            assert httpx.request(method, f"{http}{path}", content=b"{}").status_code == 401, (method, path)
            r = httpx.request(method, f"{http}{path}", headers=H_OP, content=b"{}")
            assert r.status_code in (404, 405), (method, path, r.status_code)
    r = httpx.post(f"{http}/api/health", headers=H_OP, content=b"x" * (2 << 20))
    assert r.status_code == 413
    # the three safety commands (the Python client's kept connection): the operator's only
    for path in ("/api/vehicle/kill", "/api/vehicle/land", "/api/vehicle/disarm"):
        assert httpx.post(f"{http}{path}", json={"confirm": True}).status_code == 401, path
        assert httpx.post(f"{http}{path}", headers=H_VIEW, json={"confirm": True}).status_code == 403, path
    assert httpx.post(f"{http}/api/vehicle/kill", headers=H_OP, json={"confirm": 1}).status_code == 422
    base = f"ws://127.0.0.1:{srv.teleop_port}"
    assert _ws_refused(f"{base}/ws/teleop") is not None
    assert _ws_refused(f"{base}/ws/teleop?token=wrong") is not None
    assert _ws_refused(f"{base}/ws/teleop", additional_headers={"Cookie": "pliant_auth=forged"}) is not None
    assert _ws_refused(f"{base}/ws/teleop?token={VIEW}") is not None  # viewers cannot teleoperate
    for origin in (
        "https://evil.example",
        f"http://evil.example:{srv.port}",
        f"http://127.0.0.1:{srv.port + 7}",
    ):
        assert _ws_refused(f"{base}/ws/teleop?token={OP}", origin=origin) is not None, origin
    assert _ws_refused(f"{base}/ws/teleop", additional_headers={**H_OP, "Host": "evil.example"}) is not None
    for frame, code in ((b"\x00\x01\x02", 1003), ("not json {", 1007)):
        with connect(
            f"{base}/ws/teleop", additional_headers=H_OP, origin=f"http://127.0.0.1:{srv.port}"
        ) as ws:
            ws.send(frame)
            wait_closed(ws)
            assert ws.close_code == code, (frame, ws.close_code, ws.close_reason)
    # the console page's origin (the front's port) is this gateway's sibling: accepted, and the
    # socket answers; a NaN is refused with a reason, an oversize frame closes the socket (1009)
    with connect(f"{base}/ws/teleop", additional_headers=H_OP, origin=f"http://127.0.0.1:{srv.port}") as ws:
        ws.send(json.dumps({"p_DE_m": [0.0, 0.0, "NaN"], "id": 1}))
        r1 = json.loads(ws.recv(timeout=10))
        assert (r1["ok"], r1["status"]) == (False, 422), r1
        ws.send(json.dumps({"p_DE_m": [0.0, 0.0, 0.12], "pad": "x" * 70000, "id": 2}))
        with pytest.raises(ConnectionClosed):
            ws.recv(timeout=10)
        assert ws.close_code == 1009, (ws.close_code, ws.close_reason)
    # nothing applied; the sessions these sockets opened end once the core has read their close
    srv.wait_state(lambda s: robot(s) == before, 30)


def test_security_a_viewer_through_the_ui_cannot_command(srv):
    before = _robot(srv)
    with connect(f"ws://127.0.0.1:{srv.port}/viser?token={VIEW}", subprotocols=[PROTO], max_size=None) as ws:
        ws.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", "wxyz": (1.0, 0, 0, 0), "position": (2.0, 2, 2),
                                        "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 600,
                                        "image_width": 800, "look_at": (0.0, 0, 0), "up_direction": (0.0, 0, 1)}))  # fmt: skip
        for uuid in ("x",):  # crafted GUI and gizmo frames: dropped by the proxy
            ws.send(
                msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": 1}})
            )
        ws.send(msgspec.msgpack.encode({"type": "TransformControlsUpdateMessage", "name": "/ned/ee_target",
                                        "wxyz": (1.0, 0, 0, 0), "position": (1.0, 1.0, -1.0)}))  # fmt: skip
    assert _robot(srv) == before


def test_security_idle_and_slowloris_connections_are_closed(srv):
    socks = []
    for _ in range(20):
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
        socks.append(s)
    slow = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
    slow.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never finishes its headers

    def closed(s: socket.socket) -> bool:
        s.settimeout(30)
        try:
            while s.recv(1024):
                pass
            return True
        except (ConnectionResetError, TimeoutError):
            return False

    results = []
    threads = [threading.Thread(target=lambda s=s: results.append(closed(s))) for s in [*socks, slow]]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert results.count(True) == len(socks) + 1, results  # every one closed by the server
    # and the server still answers
    assert httpx.get(f"{srv.url}/api/health").status_code == 200


def test_security_a_flood_without_a_token_never_refuses_the_operators_kill_and_land(srv):
    stop = threading.Event()
    sent = [0]

    def flood() -> None:
        with httpx.Client(base_url=srv.url, timeout=10) as c:
            while not stop.is_set():
                try:
                    c.post("/api/vehicle/kill", json={"confirm": True})
                    sent[0] += 1
                except httpx.HTTPError:
                    pass

    floods = [threading.Thread(target=flood, daemon=True) for _ in range(6)]
    for t in floods:
        t.start()
    assert wait_for(lambda: sent[0] > 100, 60, 0.05), "the flood did not start"
    codes = []
    try:
        with httpx.Client(base_url=srv.url, headers=H_OP, timeout=10) as c:
            for i in range(30):
                r = (
                    c.post("/api/vehicle/land")
                    if i % 2
                    else c.post("/api/vehicle/kill", json={"confirm": True})
                )
                codes.append(r.status_code)
    finally:
        stop.set()
        for t in floods:
            t.join(15)
    assert 429 not in codes and all(c in (200, 409) for c in codes), codes
    with httpx.Client(base_url=srv.url, headers=H_OP) as c:  # put the robot back for the next tests
        assert c.post("/api/vehicle/reset", json={"confirm": True}).status_code == 200


def test_security_no_anonymous_client_and_no_viewer_crowds_the_operator_out(srv):
    """Slowloris from six other loopback addresses on both ports and viewer streams beyond their caps
    from the operator's own address, both at once (bench/attack.py, in processes of their own, the
    figures of issue 32 in `make bench`): the operator's new connections are answered, KILL among
    them, and the pools show why (anonymous connections closed to make room or timed out, viewers
    refused over their caps, none of them in the operator's lane)."""
    from bench.attack import ATTACKERS, Attacking, admission, probe

    with (
        Attacking("slowloris", ports=[srv.port, srv.teleop_port], addrs=ATTACKERS, per_addr=30, max_s=60),
        Attacking("viewers", port=srv.port, n=60, token=VIEW, max_s=60),
    ):
        assert wait_for(lambda: admission(srv)["refused_viewer"] > 0, 30, 0.2), admission(srv)
        pr = probe(srv, n=21, within_s=30.0, pause_s=0.0)  # within_s: answered at all (no timing here)
        adm = admission(srv)
    assert pr.ok == pr.tries, pr.failures  # every one answered: state, kill, a teleop session
    assert adm["evicted"] + adm["timed_out"] > 0, adm  # slowloris pushed out only its own kind
    assert adm["open"].get("viewer", 0) <= 16 and adm["refused_viewer"] > 0, adm
    assert adm["refused_operator"] == 0 and adm["admitted"]["operator"] >= 2 * pr.tries // 3, (
        adm
    )  # (a third: the gateway)
    with httpx.Client(base_url=srv.url, headers=H_OP) as c:  # put the robot back for the next tests
        assert c.post("/api/vehicle/reset", json={"confirm": True}).status_code == 200


def test_security_the_clients_kill_travels_on_the_connection_kept_since_sign_in(srv):
    """The Python client opens a connection for kill, land and disarm when it is made (to the teleop
    gateway) and keeps it alive; under both attacks every kill is answered on that very connection."""
    from bench.attack import ATTACKERS, Attacking
    from pliant.web.client import Client

    with Client(srv.url, OP, keepalive_s=0.5) as c:
        c.health()  # the sign-in: the client's first request opens the kept connection
        assert wait_for(lambda: c.safety_lane_open, 30, 0.05)
        time.sleep(6.0)  # longer than the server's idle close (5 s): the heartbeat kept it
        assert c._lane.where.url.endswith(f":{srv.teleop_port}")  # type: ignore[union-attr]  # the gateway's
        pool = c._lane.http._transport._pool  # type: ignore[union-attr]

        def to_gateway() -> list:
            return [x for x in pool.connections if x._origin.port == srv.teleop_port]

        (kept,) = to_gateway()
        with (
            Attacking("slowloris", ports=[srv.port, srv.teleop_port], addrs=ATTACKERS, per_addr=30, max_s=60),
            Attacking("viewers", port=srv.port, n=60, token=VIEW, max_s=60),
        ):
            time.sleep(2.0)
            answers = [c.kill(confirm=True).ok for _ in range(10)]
            answers.append(c.disarm().ok)  # on the ground, killed: disarming is allowed
            assert to_gateway() == [kept], pool.connections  # the same connection all along
        assert all(answers), answers
    with httpx.Client(base_url=srv.url, headers=H_OP) as h:  # put the robot back for the next tests
        assert h.post("/api/vehicle/reset", json={"confirm": True}).status_code == 200


def test_security_no_token_is_ever_written_to_a_record(srv):
    # Make sure something was recorded (commands with the tokens in their requests included).
    with httpx.Client(base_url=srv.url, headers=H_OP) as c:
        c.post("/api/arm/stiffness", json={"k_N_per_m": 200})
    srv.wait_state(lambda s: s["recorder"]["written"] > 10)
    srv.stop()
    files = [p for p in Path(srv.record_dir).iterdir() if p.is_file()]  # type: ignore[attr-defined]
    assert any(p.suffix == ".mcap" for p in files)
    for p in files:
        data = p.read_bytes()
        for token in (OP, VIEW):
            assert token.encode() not in data, (p.name, "contains a token")
