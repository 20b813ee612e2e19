"""Missions through the API on the simulator: steps that express the task, one owner of the vehicle,
no hidden state, kept across restarts; and the Python client."""

import inspect
import json
import math
import re
import socket
import threading

import pytest
from fastapi.testclient import TestClient

from bench.serve import ServeProcess
from pliant.server.messages import Snapshot
from pliant.server.settings import Settings
from pliant.server.topics import PoseTopic
from pliant.web import client as client_mod
from pliant.web.app import create_app
from pliant.web.client import (
    AsyncClient,
    Client,
    Conflict,
    ConnectionLost,
    InvalidRequest,
    NotFound,
    RateLimited,
    Restarted,
    Unauthorized,
    Unavailable,
)
from tests.integration.conftest import TOKEN, core_of
from tests.polling import wait_for


@pytest.fixture
def api(client):
    return Client("http://testserver", TOKEN, http=client)


def test_mission_a_land_from_the_operator_ends_the_mission(api, client):
    m = api.start_mission(
        {"steps": [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 60}]}
    )
    api.wait_for(lambda s: s.mission is not None and s.mission.step_type == "hold", timeout_s=30)
    # while it runs, a target from elsewhere is refused, naming the mission
    with pytest.raises(Conflict) as e:
        api.set_body_target([0.0, 0.0, -1.5])
    assert m.id in e.value.message and "abort it first" in e.value.message
    with pytest.raises(Conflict):
        api.set_stiffness(150)
    api.land()  # allowed: it ends the mission
    done = api.wait_mission(m.id, timeout_s=30)
    assert done.state == "aborted" and "landed by the operator" in done.message
    s = api.wait_for(lambda s: s.landed and s.phase == "idle", timeout_s=30)
    assert s.mission is None
    api.set_stiffness(150)  # no mission: commands are accepted again


def test_mission_taking_control_ends_it_and_a_mission_never_starts_into_a_hold(api, client):
    m = api.start_mission(
        {"steps": [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 60}]}
    )
    api.wait_for(lambda s: s.mission is not None and s.mission.step_type == "hold", timeout_s=30)
    with client.websocket_connect(f"/ws/teleop?token={TOKEN}") as ws:
        # an operator takes control: the mission, which held it, ends, naming who took it
        ws.send_text(json.dumps({"takeover": True, "heartbeat": True}))
        ws.receive_json()
        done = api.wait_mission(m.id, timeout_s=30)
        assert done.state == "aborted" and "control taken by teleop" in done.message
        ws.send_text(json.dumps({"p_DE_m": [0.0, 0.0, 0.14]}))
        assert ws.receive_json()["ok"]
        # silence: the new holder's deadman trips; a mission is refused while the hold is on
        api.wait_for(lambda s: s.safety.state == "teleop_hold", timeout_s=30)
        with pytest.raises(Conflict) as e:
            api.start_mission({"steps": [{"type": "hold", "duration_s": 1}]})
        assert "teleop_hold" in e.value.message
        ws.send_text(json.dumps({"resume": True}))
        assert ws.receive_json()["ok"]
    # the teleop socket closed cleanly: nobody holds control, a script's mission runs to done
    api.wait_for(lambda s: s.control.holder == 0 and s.safety.state == "nominal", timeout_s=30)
    done = api.wait_mission(api.start_mission({"steps": [{"type": "hold", "duration_s": 1}]}).id, 30)
    assert done.state == "done", done


def test_mission_step_failure_is_reported_and_ends_safe(api):
    m = api.start_mission({"steps": [{"type": "land"}]})  # cannot land on the ground
    done = api.wait_mission(m.id, timeout_s=10)
    assert done.state == "failed" and "cannot land" in done.message
    assert done.result.startswith("failed at step 1 (land)")


def test_mission_takeoff_is_skipped_in_the_air(api):
    api.arm()
    api.takeoff(1.0, wait=True)
    m = api.start_mission(
        {"steps": [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 0.2}]}
    )
    done = api.wait_mission(m.id, timeout_s=30)
    assert done.state == "done" and done.steps[0].outcome == "skipped"
    assert "already flying" in done.steps[0].result and done.progress == 1.0


def test_mission_abort_answers_once_it_has_ended(api):
    m = api.start_mission(
        {"steps": [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 60}]}
    )
    api.wait_for(lambda s: s.phase == "flying", timeout_s=30)
    r = api.abort_mission(m.id)
    assert r.state == "aborted" and "operator" in r.message and "retracted" in r.log
    with pytest.raises(NotFound):
        api.mission("m999")


def test_mission_stiffness_and_height_keep_a_lateral_offset(api):
    api.set_arm_target([0.02, -0.01, 0.14])
    r = api.set_stiffness(200)
    assert r.applied.p_DE is not None and r.applied.p_DE[:2] == pytest.approx([0.02, -0.01])
    assert any("kept the arm's lateral offset" in w for w in r.warnings)
    r = api.set_arm_height(150)
    assert r.applied.p_DE == pytest.approx([0.02, -0.01, 0.150])


def test_mission_ids_survive_a_restart_and_are_never_reused(tmp_path):
    s = Settings(port=0, token=TOKEN, ui=False, record_dir="", state_dir=str(tmp_path))

    def run_one() -> str:
        with TestClient(create_app(s, TOKEN)) as c:
            c.headers["Authorization"] = f"Bearer {TOKEN}"
            api = Client("http://testserver", TOKEN, http=c)
            m = api.start_mission({"steps": [{"type": "hold", "duration_s": 0.1}]})
            assert api.wait_mission(m.id, 10).state == "done"
            return m.id

    first = run_one()
    second = run_one()
    assert first != second
    with TestClient(create_app(s, TOKEN)) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        api = Client("http://testserver", TOKEN, http=c)
        assert api.mission(first).state == "done" and api.mission(second).state == "done"


class _ClosesFirst:
    """A port that takes the first ``n`` connections and closes each before answering (a server
    starting or stopping there), then serves ``/ws/state`` with one snapshot per connection."""

    def __init__(self, n: int) -> None:
        from websockets.sync.server import serve

        self.n, self.closed = n, 0
        self.server = serve(self._handler, "127.0.0.1", 0, process_request=self._process)
        self.port = self.server.socket.getsockname()[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def _process(self, conn, request):  # noqa: ANN001
        if self.closed < self.n:
            self.closed += 1
            conn.socket.shutdown(socket.SHUT_RDWR)  # no HTTP response at all
            raise ConnectionError("closed before answering")
        return None

    def _handler(self, ws) -> None:  # noqa: ANN001
        from pliant.server.messages import snapshot_json
        from tests.unit.test_core_alerts import snap

        ws.send(snapshot_json(snap(1)).decode())

    def __enter__(self):  # noqa: ANN204
        return self

    def __exit__(self, *exc) -> None:  # noqa: ANN002
        self.server.shutdown()


def test_client_state_stream_rides_out_a_port_that_closes_before_answering():
    """A port that closes the connection before the HTTP answer (found on a busy machine, between
    one server stopping and the next starting): both clients' streams try again, and with
    ``reconnect=False`` say the stream was lost."""
    import asyncio

    with _ClosesFirst(2) as srv:
        c = Client(f"http://127.0.0.1:{srv.port}", TOKEN)
        assert next(c.stream_state(rate_hz=10)).seq == 1
        assert srv.closed == 2
    with _ClosesFirst(2) as srv:

        async def first() -> Snapshot:
            async with AsyncClient(f"http://127.0.0.1:{srv.port}", TOKEN) as ac:
                async for s in ac.stream_state(rate_hz=10):
                    return s
            raise AssertionError("the stream ended")

        assert asyncio.run(first()).seq == 1
        assert srv.closed == 2
    with _ClosesFirst(1) as srv:
        with pytest.raises(ConnectionLost, match="state stream lost"):
            next(Client(f"http://127.0.0.1:{srv.port}", TOKEN).stream_state(reconnect=False))


def test_client_state_stream_reconnects_across_a_server_restart():
    """The stream is an iterator that outlives the server: `pliant serve` stopped and started again on
    the same port, the same iterator goes on with the new server's snapshots, and says so: the new
    flight core has another ``boot_id`` (also in ``/api/health``), and ``on_restart`` is called once,
    before the new start's first snapshot, with both ids (never a silent gap); a topic stream (PoseTopic)
    the same."""
    import asyncio

    a = ServeProcess(token=TOKEN).start()
    port = a.port
    c = Client(a.url, TOKEN)
    events: list[Restarted] = []
    it = c.stream_state(rate_hz=20, on_restart=events.append)
    async_events: list[Restarted] = []
    async_boots: list[str] = []

    topic_events: list[Restarted] = []
    topic_boots: list[str] = []

    async def async_stream() -> None:  # the async client's streams (a topic too), across the same restart
        async with AsyncClient(a.url, TOKEN) as ac:

            async def state() -> None:
                async for s in ac.stream_state(rate_hz=20, on_restart=async_events.append):
                    async_boots.append(s.boot_id)
                    if async_events:
                        return

            async def topic() -> None:
                async for p in ac.stream(PoseTopic, rate_hz=5, on_restart=topic_events.append):
                    topic_boots.append(p.boot_id)
                    if topic_events:
                        return

            await asyncio.gather(state(), topic())

    async_reader = threading.Thread(target=lambda: asyncio.run(async_stream()), daemon=True)
    try:
        first = next(it)
        old_boot = first.boot_id
        assert old_boot and c.health().boot_id == old_boot
        async_reader.start()
        assert wait_for(lambda: async_boots and topic_boots, 60, 0.05), "the async streams did not start"
    except BaseException:
        a.stop()
        raise
    a.stop()
    b = ServeProcess(token=TOKEN)
    b.port = port
    seen: list[Snapshot] = []
    at_event: list[int] = []

    def read_on() -> None:  # the same iterator: the old stream's end, then the new server's
        for s in it:
            if events and not at_event:
                at_event.append(len(seen))  # how many snapshots had come before the event
            seen.append(s)
            if s.boot_id != old_boot:
                return

    reader = threading.Thread(target=read_on, daemon=True)
    try:
        b.start()  # inside: a server that fails to start is stopped too
        reader.start()
        reader.join(120)
        assert seen and seen[-1].boot_id != old_boot, "the stream did not come back with the new server"
        assert all(s.boot_id == old_boot for s in seen[:-1])  # the old start's, then the new one's
        assert len(events) == 1 and events[0].old_boot_id == old_boot
        assert events[0].new_boot_id == seen[-1].boot_id == c.health().boot_id
        assert at_event == [len(seen) - 1]  # the event came before the new start's first snapshot
        assert c.state().boot_id == seen[-1].boot_id
        async_reader.join(120)
        assert len(async_events) == 1 and async_events[0].old_boot_id == old_boot == async_boots[0]
        assert async_events[0].new_boot_id == async_boots[-1] == seen[-1].boot_id
        # the topic's stream: the same event, before the new start's first record
        assert len(topic_events) == 1 and topic_events[0].old_boot_id == old_boot == topic_boots[0]
        assert topic_events[0].new_boot_id == topic_boots[-1] == seen[-1].boot_id
        assert topic_boots.count(topic_boots[-1]) == 1
    finally:
        c.close()
        b.stop()


def test_mission_a_restart_mid_mission_reports_it_interrupted_in_both_clients():
    """SIGTERM to `pliant serve` while a mission flies: the flight core's shutdown landing begins,
    the mission ends ``interrupted`` (never aborted or failed by the landing it caused), and after
    the restart (the same state directory) both clients read it so, with the reason."""
    import asyncio
    import signal

    a = ServeProcess(token=TOKEN).start()
    try:
        with Client(a.url, TOKEN) as c:
            m = c.start_mission({"name": "long hold", "steps": [{"type": "takeoff", "altitude_m": 1.0},
                                                               {"type": "hold", "duration_s": 300}]})  # fmt: skip
            c.wait_for(lambda s: s.mission is not None and s.mission.step_type == "hold", timeout_s=60)
        a.signal(signal.SIGTERM)
        assert a.wait_exit(120) == 0
    finally:
        a.stop()
    b = ServeProcess(token=TOKEN)
    b.env["PLIANT_STATE_DIR"] = a.env["PLIANT_STATE_DIR"]  # the same state directory: a restart
    with b:
        with Client(b.url, TOKEN) as c:
            st = c.mission(m.id)
        assert st.state == "interrupted", (st.state, st.message, st.log)
        assert "stop" in st.message and st.ended_at is not None
        assert not any("aborted" in line or "failed" in line for line in st.log), st.log

        async def read() -> str:
            async with AsyncClient(b.url, TOKEN) as ac:
                return (await ac.mission(m.id)).state

        assert asyncio.run(read()) == "interrupted"


def test_client_every_public_method_has_a_signature_and_a_docstring():
    for cls in (Client, AsyncClient, client_mod.Teleop):
        for name, fn in inspect.getmembers(cls, callable):
            if name.startswith("_"):
                continue
            assert inspect.getdoc(fn), f"{cls.__name__}.{name} has no docstring"
            sig = inspect.signature(fn)
            assert "args" not in sig.parameters and "kw" not in sig.parameters, (cls.__name__, name, sig)
    assert set(n for n, _ in inspect.getmembers(Client, callable) if not n.startswith("_")) <= set(
        n for n, _ in inspect.getmembers(AsyncClient, callable) if not n.startswith("_")
    ) | {"teleop", "close"}  # AsyncClient closes with aclose()


def test_client_errors_are_typed(api, client):
    with pytest.raises(Unauthorized):
        Client("http://testserver", "wrong-token", http=client).state()
    client.headers["Authorization"] = f"Bearer {TOKEN}"
    with pytest.raises(NotFound):
        api.mission("m424242")
    with pytest.raises(Conflict):
        api.takeoff(1.0)  # not armed
    with pytest.raises(InvalidRequest) as e:
        api.set_attitude(pitch_deg="ten")  # not a number: the field says so
    assert e.value.fields and e.value.fields[0]["loc"][-1] == "pitch_deg"
    with pytest.raises(InvalidRequest):  # out of reach, and the caller refuses a clamp
        api.set_arm_target([0.0, 0.0, 0.5], allow_clamp=False)
    with pytest.raises(ValueError):
        api.kill()  # the caller must confirm
    with pytest.raises(ConnectionLost):
        Client("http://127.0.0.1:9", TOKEN, reconnect_s=0.0).state()
    # 503: the flight core stalls past the command's deadline
    core = core_of(client)
    stuck, release = threading.Event(), threading.Event()
    tick = core.controller.tick

    def stuck_tick(dt):
        stuck.set()
        release.wait(30)
        return tick(dt)

    core.controller.tick = stuck_tick
    try:
        assert stuck.wait(10)
        with pytest.raises(Unavailable):
            api.set_stiffness(150)
    finally:
        release.set()
        core.controller.tick = tick


def test_client_rate_limit_is_typed():
    s = Settings(port=0, token=TOKEN, ui=False, record_dir="", state_dir="", rate_limit_per_s=2.0)
    with TestClient(create_app(s, TOKEN)) as c:
        api = Client("http://testserver", TOKEN, http=c)
        with pytest.raises(RateLimited):
            for _ in range(50):
                api.state()


def test_client_flight_context_lands_on_error(api):
    with pytest.raises(RuntimeError, match="boom"):
        with api.flight(altitude_m=1.0):
            assert api.state().phase == "flying"
            raise RuntimeError("boom")
    s = api.state()
    assert s.landed and s.phase == "idle"


def test_client_async_variant(client):
    import asyncio

    import httpx

    async def go():
        transport = httpx.ASGITransport(app=client.app)
        http = httpx.AsyncClient(transport=transport, base_url="http://testserver")
        async with AsyncClient("http://testserver", TOKEN, http=http) as ac:
            s = await ac.state()
            r = await ac.set_stiffness(150)
            with pytest.raises(Conflict):
                await ac.takeoff(1.0)
            return s, r

    s, r = asyncio.run(go())
    assert s.phase == "idle" and r.ok


class _StalledRunner:
    """The runner's clock jumps ``stall_s`` between two checks (a starved front); the commands and the
    snapshot are recorded fakes: the runner's own arithmetic, with nothing else in the way."""

    def __init__(self, stall_s: float, force_N: float = 1.5) -> None:
        from types import SimpleNamespace as NS

        from pliant.control.params import default_params
        from pliant.web.missions import MissionRunner

        self.t = 100.0
        self.stall_s = stall_s
        self.stiffness: list[float] = []
        self.body: list[tuple[float, ...]] = []
        outer = self

        class Commands:
            params = default_params()

            async def set_stiffness(self, k: float, keep: str = "ee") -> None:
                assert keep == "body"  # the push's base stays: the arm extends into the wall
                outer.stiffness.append(k)

            async def set_body_target(self, p: tuple[float, ...], force_hold: bool = False) -> None:
                outer.body.append(p)

        self.snap = NS(contact=NS(estimate_N=force_N), folding=None, stiffness_target_N_per_m=200.0,
                       stiffness_N_per_m=200.0, p_WB_target=(0.0, 0.0, -1.0), killed=False, phase="flying",
                       safety=NS(state="nominal", reason=""), yaw_ref_deg=0.0,
                       control=NS(holder=0, label="", sessions=1))  # fmt: skip
        self.runner = MissionRunner(Commands())
        self.runner._snap = lambda: self.snap  # type: ignore[method-assign]

    def clock(self) -> float:
        self.t += self.stall_s
        return self.t

    def run(self, monkeypatch, step: dict):  # noqa: ANN001
        import asyncio

        from pliant.web import missions
        from pliant.web.missions import MissionStatus, PushStep

        async def no_sleep(_s: float) -> None:
            return None

        monkeypatch.setattr(missions.time, "monotonic", self.clock)
        monkeypatch.setattr(missions.asyncio, "sleep", no_sleep)
        st = MissionStatus.__new__(MissionStatus)
        st.id, st.step_index, st.n_steps, st.step_progress, st.progress = "m", 0, 1, 0.0, 0.0
        monkeypatch.setattr(self.runner, "_publish", lambda _st: None)
        spec = missions.MissionSpec.model_validate({"steps": [{"type": "takeoff"}]})
        push = PushStep.model_validate({"type": "push", **step})
        if push.force_N is None:
            return asyncio.run(self.runner._push_paper(spec, st, push))
        return asyncio.run(self.runner._push_force(spec, st, push))


def test_mission_push_advances_by_watched_time_not_by_a_stall(monkeypatch):
    """A runner stalled for 1 s between two checks (found under load: the ramp jumped past the
    folding monitor's caution and the push ended in the critical-folding failsafe): the paper's push
    advances its stiffness ramp and its base by at most two 50 ms periods per check, and a force
    hold counts at most two 20 ms periods per check, so a stall is never a hold nobody watched."""
    r = _StalledRunner(stall_s=1.0)
    out, _ = r.run(monkeypatch, {"stiffness_to_N_per_m": 290, "ramp_s": 20, "base_speed_m_s": 0.01,
                                 "duration_s": 30})  # fmt: skip
    assert out == "ok"
    dk = [b - a for a, b in zip(r.stiffness, r.stiffness[1:], strict=False)]
    assert max(dk) <= (290 - 200) / 20 * 0.1 + 1e-9, max(dk)  # 4.5 N/m s x 0.1 s, not x 1 s
    dx = [b[0] - a[0] for a, b in zip(r.body, r.body[1:], strict=False)]
    assert max(dx) <= 0.01 * 0.1 + 1e-12, max(dx)
    assert len(r.stiffness) >= 300  # 30 s of watched time at 0.1 s a check
    held = _StalledRunner(stall_s=1.0)
    out, result = held.run(monkeypatch, {"force_N": 1.5, "hold_s": 3.0, "timeout_s": 600})
    assert out == "ok" and "for 3.0 s" in result
    assert len(held.body) >= 3.0 / 0.04  # 75 checks in the band, not 3 one-second stalls


PUSH_HOLD = {
    "name": "push-hold",
    "log_rate_hz": 50,
    "steps": [
        {"type": "takeoff", "altitude_m": 1.2},
        {"type": "set_pitch", "pitch_deg": 10, "settle_s": 3},
        {"type": "set_arm", "k_N_per_m": 200, "settle_s": 1},
        {"type": "approach", "speed_m_s": 0.05, "contact_N": 0.3, "margin_N": 0.15, "max_distance_m": 1.5,
         "timeout_s": 60},
        {"type": "push", "force_N": 1.5, "hold_s": 5, "tolerance_N": 0.2, "timeout_s": 120},
        {"type": "retract"},
        {"type": "land"},
    ],
}  # fmt: skip


@pytest.mark.parametrize("k_N_per_m", [200, 290])
def test_mission_push_keeps_its_peak_within_tolerance_and_holds_for_watched_time(api, k_N_per_m):
    """A push to 1.5 +- 0.2 N held 5 s, through the real runner on the simulator: the push's peak
    stays within the tolerance (it was 1.84-1.90 N when the pose loop's integral wound up against the
    wall under the runner's force regulator), by the regulated estimate and by the simulator's true
    contact force along the arm, and the result states the hold's watched time."""
    doc = json.loads(json.dumps(PUSH_HOLD))
    doc["steps"][2]["k_N_per_m"] = k_N_per_m
    m = api.start_mission(doc)
    done = api.wait_mission(m.id, timeout_s=600)
    assert done.state == "done", (done.message, done.log)
    push = next(s for s in done.steps if s.type == "push")
    assert push.outcome == "ok", push.result
    peak = float(re.search(r"peak (\d+\.\d+) N", push.result).group(1))
    assert peak <= 1.5 + 0.2, push.result  # the runner's own peak: the estimate it regulates
    assert "for 5.0 s watched" in push.result, push.result
    held = float(re.search(r"held (\d+\.\d+) N", push.result).group(1))
    assert abs(held - 1.5) < 0.06, push.result  # measured 1.47-1.50 N (the hold counts from the band's edge)
    rows = [r for r in api.mission_log(m.id) if r.step_type == "push"]
    assert len(rows) > 100  # the push was seen at 50 Hz (at least 2 s of it)
    pitch = math.radians(10)
    axial_true = [(r.contact_true_N or 0.0) * math.cos(pitch) for r in rows]
    # The truth, sampled between the runner's checks: below the tolerance all through the push
    # (measured 1.54-1.59 N; the estimate reads up to 0.1 N off it at 200 N/m, 0.27 N at 290 N/m, which
    # the runner's mean of 5 checks halves: docs/missions.md), and within it over the hold's last 4 s.
    assert max(axial_true) <= 1.5 + 0.2, max(axial_true)
    late = [f for r, f in zip(rows, axial_true, strict=True) if r.t_s >= rows[-1].t_s - 4.0]
    assert len(late) > 50 and all(abs(f - 1.5) <= 0.2 for f in late), (min(late), max(late))
    s = api.state()
    assert s.landed and s.phase == "idle"
