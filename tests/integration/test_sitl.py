"""The server flying the SITL through the real drivers: the server in this process and the SITL in its
own (with the simulator's truth and fault injection through :class:`SitlProcess`), and end to end,
`pliant sitl` + `pliant serve` as two processes, as a user runs them.

No test here measures time: each waits (with a deadline far above what a quiet machine needs) for a
state that proves the system acted, then asserts values. Rates are in ``make bench``."""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from pliant.control.params import default_params
from pliant.hardware.sitl.process import SitlProcess
from pliant.server.settings import Settings
from pliant.web.app import create_app
from pliant.web.embedded import free_port
from tests.polling import wait_for as _wait_for

P = default_params()


def wait_for(pred, timeout=30.0, dt=0.05):  # noqa: ANN001, ANN201
    return _wait_for(pred, timeout, dt)


def near(p, q, tol: float) -> bool:  # noqa: ANN001
    return math.dist(p, q) < tol


def settled(truth, seconds: float = 1.0) -> bool:  # noqa: ANN001
    """Wait until the simulator's clock (``truth()["t_s"]``) has run ``seconds`` more."""
    t0 = truth()["t_s"]
    return wait_for(lambda: truth()["t_s"] >= t0 + seconds)


TOKEN = "sitl-token"
# Margins for a busy machine: the SITL is a process competing for the CPUs with everything else,
# and stalls far longer than a flight controller or a servo would answer late. A heartbeat timeout
# well above the autopilot's 1 s period, a 202 ms servo timeout and 5 s of failing reads before a
# servo fault (the URI's maxima; the defaults, 1.5 s and 34 ms / 500 ms, suit a machine with a core
# to spare). No test here is about how fast a fault is noticed: tests/interop and make bench are.
HEARTBEAT_TIMEOUT_S = 5.0


def patient(arm_uri: str) -> str:
    """The SITL's arm URI with the margins above."""
    return re.sub(
        r"fault_ms=[0-9.]+", "fault_ms=5000", re.sub(r"latency_ms=[0-9.]+", "latency_ms=100", arm_uri)
    )


def patient_serve_args(rig: SitlProcess) -> list[str]:
    """`pliant serve` arguments for the rig's devices with the margins above."""
    return [
        "--fc",
        rig.fc_uri,
        "--arm",
        patient(rig.arm_uri),
        "--fc-heartbeat-timeout",
        str(HEARTBEAT_TIMEOUT_S),
    ]


@pytest.fixture
def rig():
    """A SITL of its own per test (about a second to start): a test that fails in flight leaves
    the next one a robot on the ground, not its own flight (a shared rig turned one failure into a
    cascade of 409s, "arm only on the ground")."""
    with SitlProcess() as p:
        yield p


def serve(rig: SitlProcess, tmp_path: Path, **kw) -> TestClient:
    kw.setdefault("fc_heartbeat_timeout_s", HEARTBEAT_TIMEOUT_S)
    s = Settings(
        port=0, token=TOKEN, ui=False, record_dir=str(tmp_path), fc=rig.fc_uri, arm=patient(rig.arm_uri), **kw
    )
    c = TestClient(create_app(s, TOKEN))
    c.headers["Authorization"] = f"Bearer {TOKEN}"
    return c


def fly(c: TestClient, rig: SitlProcess, altitude=1.0) -> None:
    """Arm, take off and wait until the body hovers at ``altitude`` above the origin (3 cm)."""
    assert wait_for(lambda: c.get("/api/state").json()["link"] == "ok")
    r = c.post("/api/vehicle/arm")
    assert r.status_code == 200, r.text
    r = c.post("/api/vehicle/takeoff", json={"altitude_m": altitude})
    assert r.status_code == 200, r.text
    assert wait_for(lambda: c.get("/api/state").json()["phase"] == "flying")
    assert wait_for(lambda: near(rig.truth()["p_WB"], (0.0, 0.0, -altitude), 0.03)), rig.truth()["p_WB"]


@pytest.mark.parametrize("mode", ["actuator", "setpoint"])
def test_server_flies_the_sitl_through_the_drivers(rig, tmp_path, mode):
    ap0 = rig.call("autopilot")["counters"]
    with serve(rig, tmp_path, fc_mode=mode) as c:
        st = c.get("/api/state").json()
        assert st["devices"]["flight"] == "MavlinkFlight" and st["devices"]["arm"] == "DynamixelArm"
        assert st["sim"] is None  # no simulator truth in the state: the flight is the drivers'
        fly(c, rig)
        assert settled(rig.truth)
        # A second of flight later it is (still, or back) within 3 cm. Waited for, not sampled once:
        # a SITL starved past the heartbeat timeout on a busy machine trips the link hold, which
        # held it 3.04 cm off for a moment in one loaded run; a vehicle that flies off never returns.
        assert wait_for(lambda: near(rig.truth()["p_WB"], (0.0, 0.0, -1.0), 0.03)), rig.truth()["p_WB"]
        # Arm target through the API: the emulated servos (the simulator's arm) follow. Compensation
        # off, so the commanded angles hold still and can be compared with the servos' own.
        assert c.post("/api/arm/compensation", json={"enabled": False}).status_code == 200
        target = (0.02, -0.01, 0.15)
        r = c.post("/api/arm/target", json={"p_DE_m": list(target)})
        assert r.status_code == 200

        def arm_there() -> bool:
            st, tr = c.get("/api/state").json(), rig.truth()
            return (
                max(abs(a - b) for a, b in zip(tr["theta"], st["theta_cmd"], strict=True)) < 0.01
                and near(tr["p_DE_kin"], target, 0.002)
                and near(st["p_DE_meas"], target, 0.002)
            )

        assert wait_for(arm_there), (c.get("/api/state").json()["p_DE_meas"], rig.truth()["p_DE_kin"])
        assert c.get("/api/state").json()["devices"]["arm_bus_hz"] > 0  # published (its value: make bench)
        # The autopilot follows the mode's own stream, and only that one.
        ap = rig.call("autopilot")
        sent = {k: ap["counters"][k] - ap0[k] for k in ("actuators", "setpoints")}
        if mode == "actuator":
            assert ap["mode"] == "actuator" and sent["actuators"] > 0 and sent["setpoints"] == 0, sent
        else:
            assert ap["mode"] == "setpoint" and sent["setpoints"] > 0 and sent["actuators"] == 0, sent
        assert c.post("/api/vehicle/land").status_code == 200
        assert wait_for(lambda: not rig.truth()["armed"])
        assert wait_for(lambda: c.get("/api/state").json()["phase"] == "idle")
    assert list(tmp_path.glob("*.tlog")) and list(tmp_path.glob("*.mcap"))


def test_servo_overload_reaches_the_safety_logic_and_the_ui_state(rig, tmp_path):
    with serve(rig, tmp_path) as c:
        fly(c, rig)
        rig.call("servo_alarm", 2, "overload")
        try:
            assert wait_for(lambda: c.get("/api/state").json()["servos"][1]["fault"] == "overload")
            st = c.get("/api/state").json()
            # An overloaded servo cannot move the arm: the safety logic turns the arm's torque off,
            # through the driver, on every servo. (Its reason names the fault as first reported: a
            # plain "hardware error" when the driver's read of the alarm bits was lost on a busy
            # machine, the decoded alarm coming a cycle later.)
            assert st["safety"]["state"] == "arm_torque_off", st["safety"]
            assert "arm servo fault" in st["safety"]["reason"], st["safety"]
            assert wait_for(lambda: all(rig.call("servo_get", i, "torque_enable") == 0 for i in (1, 2, 3)))
            # The vehicle keeps flying (the arm fault does not drop it).
            assert settled(rig.truth)
            assert abs(rig.truth()["p_WB"][2] + 1.0) < 0.05
        finally:
            rig.call("servo_reboot", 2)  # clear the alarm: the rig is shared with the next tests
        assert wait_for(lambda: c.get("/api/state").json()["safety"]["state"] == "nominal")
        assert c.post("/api/arm/torque", json={"enabled": True}).status_code == 200
        assert c.post("/api/vehicle/land").status_code == 200
        assert wait_for(lambda: not rig.truth()["armed"])


def test_link_loss_reaches_the_safety_logic(rig, tmp_path):
    # A heartbeat timeout above the autopilot's 1 s heartbeat period, so the link stays up until the
    # autopilot goes silent (0.5 s, as this test had, made it flap between heartbeats, silent or not).
    with serve(rig, tmp_path) as c:
        fly(c, rig)
        assert c.get("/api/state").json()["safety"]["state"] == "nominal"
        rig.call("silent", True)
        assert wait_for(lambda: c.get("/api/state").json()["link"] == "lost")
        assert wait_for(lambda: c.get("/api/state").json()["safety"]["state"] == "link_hold")
        rig.call("silent", False)
        assert wait_for(lambda: c.get("/api/state").json()["link"] == "ok")
        assert c.post("/api/vehicle/land").status_code == 200
        assert wait_for(lambda: not rig.truth()["armed"])


def test_serve_refuses_a_missing_device_with_one_line(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "pliant", "serve", "--port", "0", "--arm", "dynamixel:///dev/nope?ids=1,2,3"],
        capture_output=True, text=True, timeout=60, env={**os.environ, "PLIANT_RECORD_DIR": ""},
    )  # fmt: skip
    assert out.returncode == 2
    assert "error: cannot open /dev/nope" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.slow
def test_end_to_end_sitl_and_serve_processes(tmp_path):
    port = free_port()
    env = {**os.environ, "PLIANT_TOKEN": TOKEN, "PLIANT_RECORD_DIR": str(tmp_path)}
    sitl = subprocess.Popen(
        [sys.executable, "-m", "pliant", "sitl", "--mavlink", f"127.0.0.1:{free_port()}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    srv = None
    try:
        lines = [sitl.stdout.readline() for _ in range(3)]  # type: ignore[union-attr]
        cmd = re.search(r"pliant serve --fc (\S+) --arm '(\S+)'", lines[2])
        assert cmd, lines
        srv = subprocess.Popen(
            [sys.executable, "-m", "pliant", "serve", "--port", str(port), "--fc", cmd[1],
             "--arm", patient(cmd[2]), "--fc-heartbeat-timeout", str(HEARTBEAT_TIMEOUT_S)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        out = []
        for _ in range(8):
            out.append(srv.stdout.readline())  # type: ignore[union-attr]
            if "open http" in out[-1]:
                break
        assert any("link up" in s for s in out), out
        h = {"Authorization": f"Bearer {TOKEN}"}
        base = f"http://127.0.0.1:{port}/api"
        with httpx.Client(headers=h, timeout=30) as c:
            state = lambda: c.get(f"{base}/state").json()  # noqa: E731
            assert c.post(f"{base}/vehicle/arm").status_code == 200
            assert c.post(f"{base}/vehicle/takeoff", json={"altitude_m": 0.8}).status_code == 200
            assert wait_for(lambda: state()["phase"] == "flying")
            # The driver's estimate reaches the hover point (what the server knows of the flight).
            assert wait_for(lambda: abs(state()["p_WB"][2] + 0.8) < 0.03), state()["p_WB"]
            assert c.post(f"{base}/arm/compensation", json={"enabled": False}).status_code == 200
            assert c.post(f"{base}/arm/target", json={"p_DE_m": [0.0, 0.02, 0.12]}).status_code == 200

            def arm_there() -> bool:
                st = state()
                return near(st["p_DE_meas"], (0.0, 0.02, 0.12), 0.002) and (
                    max(abs(a - b) for a, b in zip(st["theta_meas"], st["theta_cmd"], strict=True)) < 0.01
                )

            assert wait_for(arm_there), state()["p_DE_meas"]
            assert c.post(f"{base}/vehicle/land").status_code == 200
            assert wait_for(lambda: not state()["armed"])
        srv.send_signal(signal.SIGTERM)
        # uvicorn shuts down gracefully, then re-raises the signal so the exit status reports it
        assert srv.wait(60) in (0, -signal.SIGTERM)
        assert "stopped cleanly" in srv.stdout.read()  # type: ignore[union-attr]
    finally:
        for p in (srv, sitl):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    assert sitl.wait(10) == 0


@contextlib.contextmanager
def flight_only_client(p: SitlProcess) -> Iterator[TestClient]:
    """The server on the SITL's flight controller only (the arm simulated), once the link is up."""
    s = Settings(
        port=0, token=TOKEN, ui=False, record_dir="", fc=p.fc_uri, fc_heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S
    )
    with TestClient(create_app(s, TOKEN)) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        assert wait_for(lambda: c.get("/api/state").json()["link"] == "ok")
        yield c


def test_arm_refusal_is_409_and_no_answer_is_503(tmp_path):
    from pliant.hardware.sitl.rig import SitlConfig

    # The autopilot refuses (pre-arm check failed): 409 naming the MAV_RESULT.
    with SitlProcess() as p:
        p.call("prearm", False)
        with flight_only_client(p) as c:
            r = c.post("/api/vehicle/arm")
            assert r.status_code == 409 and "DENIED" in r.json()["detail"], r.text
    # The autopilot signs and drops unsigned packets: it is heard, but never answers: 503.
    with SitlProcess(SitlConfig(mavlink_bind=("127.0.0.1", 0), signing_key=bytes(range(32)))) as p:
        with flight_only_client(p) as c:
            r = c.post("/api/vehicle/arm")
            assert r.status_code == 503 and "no COMMAND_ACK" in r.json()["detail"], r.text
            assert not p.truth()["armed"]
