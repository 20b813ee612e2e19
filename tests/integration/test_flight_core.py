"""The flight core in its own process: nothing on the web side can stall, fool or outlive it.

Against `pliant serve` (core and web front in their own processes, as in production). Every check
waits for an event and then asserts behaviour; where a time matters (the deadman), it is the core's
own account in the flight record (the front's receive time of the holder's last message, and the
core's time of the safety transition, both CLOCK_MONOTONIC), not the test's stopwatch.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from fastapi.testclient import TestClient

from bench.core import chunked_flood
from bench.serve import ServeProcess
from pliant.server import messages as m
from pliant.server.recorder import read_record
from pliant.server.settings import Settings
from pliant.web.app import create_app
from tests.integration.conftest import TOKEN
from tests.polling import loop_stuck, wait_for

DEADMAN_S = 0.5
BOUND_S = 0.6  # the acceptance bound: the hold within 0.6 s of the holder's last message


def _fly(srv: ServeProcess) -> None:
    with srv.client() as c:
        assert c.post("/api/vehicle/arm").status_code == 200
        assert c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0}).status_code == 200
    srv.wait_state(lambda s: s["phase"] == "flying" and abs(s["p_WB"][2] + 1.0) < 0.1, 60)


class Holder:
    """A teleop client that takes control and streams arm targets at ``rate_hz`` until paused; the
    socket stays open while it is silent (the deadman, not a disconnect, must hold the robot). Each
    stream starts with a resume: the operator's fresh action that ends the last hold."""

    def __init__(self, srv: ServeProcess, rate_hz: float) -> None:
        from websockets.sync.client import connect

        self.ws = connect(srv.teleop_ws, additional_headers=srv.headers, max_size=None)  # the gateway
        self.ws.send(json.dumps({"takeover": True}))
        self.period = 1.0 / rate_hz
        self.sending = threading.Event()
        self.closed = threading.Event()
        self.sent = 0
        threading.Thread(target=self._send, daemon=True).start()
        threading.Thread(target=self._drain, daemon=True).start()

    def _send(self) -> None:
        i = 0
        fresh = True
        while not self.closed.is_set():
            if not self.sending.wait(0.05):
                fresh = True
                continue
            z = 0.13 + 0.02 * (i % 50) / 50.0
            msg: dict[str, object] = {"p_DE_m": [0.0, 0.0, z], "id": i}
            if fresh:
                msg["resume"] = True
                fresh = False
            try:
                self.ws.send(json.dumps(msg))
            except Exception:  # noqa: BLE001 - closed
                return
            self.sent += 1
            i += 1
            time.sleep(self.period)

    def _drain(self) -> None:
        while not self.closed.is_set():
            try:
                self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001
                return

    def close(self) -> None:
        self.closed.set()
        self.ws.close()


def _holds_after_silence(srv: ServeProcess, holder: Holder, stream_s: float = 2.0) -> float:
    """The holder streams for ``stream_s``, then goes silent until the core holds; the time
    (CLOCK_MONOTONIC, the record's clock) at which it went silent."""
    holder.sending.set()
    srv.wait_state(lambda s: s["teleop"]["active"] and not s["teleop"]["deadman_tripped"], 30)
    time.sleep(
        stream_s
    )  # pacing: the load and the stream run together for a while (nothing is asserted on it)
    holder.sending.clear()
    t_silent = time.monotonic()
    srv.wait_state(lambda s: s["safety"]["state"] == "teleop_hold", 30)
    return t_silent


def _deadman_delays(record_dir) -> list[tuple[float, float]]:
    """For every teleop hold in the record: (the core's trip time, that time minus the front's
    receive time of the holder's last valid teleop message before it); both CLOCK_MONOTONIC,
    ordered by them."""
    events = []
    for f in sorted(record_dir.glob("pliant-*.mcap")):
        for topic, _, d in read_record(f):
            if topic == "/command" and d["command"].get("origin") == "teleop" and d["ok"]:
                events.append((d["command"]["received"], "rx"))  # applied or superseded: from the holder
            elif topic == "/safety" and d["to"] == "teleop_hold":
                events.append((d["t_mono"], "hold"))
    events.sort()
    delays, last_rx = [], None
    for t, kind in events:
        if kind == "rx":
            last_rx = t
        elif last_rx is not None:
            delays.append((t, t - last_rx))
            last_rx = None
    return delays


def test_core_deadman_holds_within_bound_under_each_load(tmp_path):
    """(1) 20 /ws/state + 20 viser viewers + 200 req/s, (2) 50 MB chunked bodies without a token,
    (3) teleop at 1000 msg/s, (4) two CPU-bound processes: each time the holder goes silent, the
    core holds within 0.6 s of the last message it received. On a busy machine the test's own
    sender can stall past the deadman too; that hold is the deadman working, and it is held to the
    same bound."""
    with ServeProcess(
        token="core-token-1", record_dir=tmp_path, env={"PLIANT_DEADMAN_S": str(DEADMAN_S)}
    ) as srv:
        _fly(srv)
        cases = []
        # (1) viewers and API load from a second process
        slow = Holder(srv, 50.0)
        env = dict(os.environ, PYTHONPATH=os.getcwd())
        load = subprocess.Popen([sys.executable, "-m", "bench.load_clients", "--port", str(srv.port), "--token",
                                 srv.token, "--seconds", "12", "--viewers", "20", "--rps", "200"],
                                stdout=subprocess.DEVNULL, env=env)  # fmt: skip
        try:
            time.sleep(
                3.0
            )  # pacing, not a wait for a result: the viewers connect (their browsers may take control: the holder takes it back)
            slow.ws.send(json.dumps({"takeover": True}))
            cases.append(("viewers + API load", _holds_after_silence(srv, slow)))
        finally:
            load.kill()
            load.wait()
        # (2) 50 MB chunked bodies without a token, back to back
        t_end = time.monotonic() + 6.0
        flood = chunked_flood(srv.port, t_end)
        cases.append(("50 MB chunked bodies", _holds_after_silence(srv, slow)))
        flood.join(15)
        slow.close()
        # (3) the holder itself at 1000 msg/s
        fast = Holder(srv, 1000.0)
        cases.append(("teleop 1000 msg/s", _holds_after_silence(srv, fast)))
        # (4) two CPU-bound processes at normal priority
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
        try:
            cases.append(("two CPU-bound processes", _holds_after_silence(srv, fast)))
        finally:
            for h in hogs:
                h.kill()
                h.wait()
        fast.close()
    holds = _deadman_delays(tmp_path)
    for case, t_silent in cases:  # each silence made its hold: the first one after it
        after = [d for t, d in holds if t > t_silent]
        assert after, f"{case}: no hold in the record after the holder went silent"
        assert DEADMAN_S <= after[0] <= BOUND_S, (
            f"{case}: hold {after[0]:.3f} s after the holder's last message"
        )
    for t, d in holds:  # and every other hold (a stalled sender) kept the bound too
        assert DEADMAN_S <= d <= BOUND_S, f"hold at {t:.3f}: {d:.3f} s after the holder's last message"


def test_core_timed_out_command_is_never_applied():
    """The core stalls past a command's deadline: the caller gets 503 saying so, and the command is
    answered "not applied" by the core and never applied, even after the core resumes."""
    app = create_app(Settings(port=0, token=TOKEN, ui=False, record_dir=""), TOKEN)
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        core = app.state.core
        answers: list[tuple[m.Command, m.Outcome]] = []
        answer = core.loop.out.answer
        core.loop.out.answer = lambda cmd, o: (answers.append((cmd, o)), answer(cmd, o))
        before = c.get("/api/state").json()["p_DE_ref"]
        with loop_stuck(core.controller):
            r = c.post("/api/arm/target", json={"p_DE_m": [0.01, 0.0, 0.15]})
            assert r.status_code == 503
            assert "never applied after its deadline" in r.json()["detail"]
        seq = c.get("/api/state").json()["seq"]
        core.loop.wait_snapshot(seq + 5, 10)  # the core has taken what its inbox held
        assert wait_for(lambda: any(isinstance(cmd, m.ArmTarget) for cmd, _ in answers), 10)
        cmd, o = next((cmd, o) for cmd, o in answers if isinstance(cmd, m.ArmTarget))
        assert not o.ok and o.status == 503 and "never be applied" in o.message
        assert c.get("/api/state").json()["p_DE_ref"] == before
        assert core.controller.targets.p_DE == tuple(before)


def test_core_front_killed_in_flight_holds_then_lands_and_a_new_front_reattaches(tmp_path):
    env = {"PLIANT_OPERATOR_HOLD_S": "0.5", "PLIANT_OPERATOR_LAND_S": "1.0", "PLIANT_FRONT_RESTART_S": "8"}
    with ServeProcess(token="core-token-2", record_dir=tmp_path, env=env) as srv:
        _fly(srv)
        old_front = srv.front_pid
        n = len(srv.lines)
        os.kill(old_front, signal.SIGKILL)
        srv.wait_line(r"web front exited", 30, after=n)
        srv.wait_line(r"web front back", 60, after=n)
        s = srv.wait_state(lambda s: s["landed"] and s["phase"] == "idle", 60)
        assert s["operator_link"]["up"] and s["operator_link"]["restarts"] == 1
        assert not s["armed"]
        # the new front serves the API and commands reach the core again
        with srv.client() as c:
            assert c.post("/api/vehicle/arm").status_code == 200
            assert c.post("/api/vehicle/disarm").status_code == 200
    msgs = []
    for f in sorted(tmp_path.glob("pliant-*.mcap")):
        msgs += read_record(f)
    moves = [(d["from"], d["to"]) for topic, _, d in msgs if topic == "/safety"]
    assert ("nominal", "operator_hold") in moves, moves
    assert ("operator_hold", "operator_landing") in moves, moves
    # the record is intact across the front's death: states kept coming while it was gone
    hold_t = next(t for topic, t, d in msgs if topic == "/safety" and d["to"] == "operator_hold")
    during = [d for topic, t, d in msgs if topic == "/state" and t > hold_t and not d["operator_link"]["up"]]
    assert len(during) > 10 and during[-1]["landed"]


def test_core_sigterm_in_flight_lands_and_disarms_before_exit(tmp_path):
    with ServeProcess(token="core-token-3", record_dir=tmp_path) as srv:
        _fly(srv)
        n = len(srv.lines)
        srv.signal(signal.SIGTERM)
        assert srv.wait_exit(90) == 0
        srv.wait_line(r"landed and disarmed", 5, after=n)
        srv.wait_line(r"stopped cleanly", 5, after=n)
    msgs = read_record(next(tmp_path.glob("pliant-*.mcap")))
    moves = [(d["from"], d["to"]) for topic, _, d in msgs if topic == "/safety"]
    assert ("nominal", "shutdown_landing") in moves, moves
    last = [d for topic, _, d in msgs if topic == "/state"][-1]
    assert last["landed"] and not last["armed"] and last["phase"] == "idle"


def test_core_sigterm_on_the_ground_exits_at_once(tmp_path):
    with ServeProcess(token="core-token-4") as srv:
        # (and each web process runs at its own priority, as its start-up line says: the front above
        # ordinary processes, the gateway above the front; the line says so where the OS refused)
        front_line = next(x for x in srv.lines if "web front pid" in x)
        gw_line = next(x for x in srv.lines if "on port" in x and "/ws/teleop" in x)
        if "refused" not in front_line + gw_line:
            assert os.getpriority(os.PRIO_PROCESS, srv.front_pid) == -3 and front_line.endswith("nice -3")
            assert os.getpriority(os.PRIO_PROCESS, srv.gateway_pid) == -5 and gw_line.endswith("nice -5")
        n = len(srv.lines)
        srv.signal(signal.SIGTERM)
        assert srv.wait_exit(30) == 0
        assert not any("landing" in line for line in srv.lines[n:])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_core_second_signal_exits_without_waiting_for_the_landing(tmp_path, sig):
    with ServeProcess(token="core-token-5", record_dir=tmp_path) as srv:
        _fly(srv)
        n = len(srv.lines)
        srv.signal(sig)
        srv.wait_line(r"landing before exit", 30, after=n)
        srv.signal(sig)
        assert srv.wait_exit(30) == 0
        srv.wait_line(r"exiting without a completed landing", 5, after=n)
