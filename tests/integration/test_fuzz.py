"""Property-based fuzzing of every HTTP endpoint (from the OpenAPI schema) and of the websockets:
no 500, no 503 (the core is alive: a 503 here would be a bug passing as "unavailable"), no crash,
nothing non-finite or out of range reaching an actuator, the loop never fails a tick."""

import json
import math

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pliant.server.settings import Settings
from pliant.web.app import create_app

TOKEN = "fuzz-token"

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**12), 10**12)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=10), c, max_size=4),
    max_leaves=12,
)


@pytest.fixture(scope="module")
def fuzz_app():
    app = create_app(
        Settings(port=0, ui=False, record_dir="", sim_start_landed=False, rate_limit_per_s=1e6), TOKEN
    )
    with TestClient(app, raise_server_exceptions=False) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        sim = app.state.core.sim
        v = app.state.params.vehicle
        g = app.state.params.delta
        bad: list[str] = []
        orig_act, orig_arm = sim.command_actuators, sim.command_arm

        def spy_act(T12, T34, T5, a0, a1):
            vals = (T12, T34, T5, a0, a1)
            if (
                not all(map(math.isfinite, vals))
                or max(T12, T34) > v.group_thrust_max * 1.001
                or abs(T5) > v.tail_thrust_max * 1.001
            ):
                bad.append(f"actuators {vals}")
            orig_act(T12, T34, T5, a0, a1)

        def spy_arm(theta):
            if (
                not all(map(math.isfinite, theta))
                or min(theta) < g.theta_min - 1e-9
                or max(theta) > g.theta_max + 1e-9
            ):
                bad.append(f"arm {theta}")
            orig_arm(theta)

        # The spy sits where the backends hand commands to the simulator (the simulator is a
        # compiled class: its methods cannot be replaced on the instance).
        spy = _CommandSpy(sim, spy_act, spy_arm)
        ctl = app.state.core.controller
        assert ctl.flight.sim is sim and ctl.arm.sim is sim
        ctl.flight.sim = ctl.arm.sim = spy
        schema = c.get("/openapi.json").json()
        yield c, app, schema, bad


class _CommandSpy:
    """The simulator, as the backend adapters see it, with its two command entry points observed."""

    def __init__(self, sim, on_actuators, on_arm):
        object.__setattr__(self, "_sim", sim)
        object.__setattr__(self, "seen", {"actuators": 0, "arm": 0})

        def act(*a):
            self.seen["actuators"] += 1
            on_actuators(*a)

        def arm(theta):
            self.seen["arm"] += 1
            on_arm(theta)

        object.__setattr__(self, "command_actuators", act)
        object.__setattr__(self, "command_arm", arm)

    def __getattr__(self, name):
        return getattr(self._sim, name)

    def __setattr__(self, name, value):
        setattr(self._sim, name, value)


def _operations(schema):
    for path, item in schema["paths"].items():
        for method, op in item.items():
            yield path, method, op


def _body_strategy(schema, op):
    ref = (((op.get("requestBody") or {}).get("content") or {}).get("application/json") or {}).get("schema")
    if not ref:
        return json_values
    name = ref.get("$ref", "").split("/")[-1]
    props = schema["components"]["schemas"].get(name, {}).get("properties", {})
    shaped = st.fixed_dictionaries({k: json_values for k in props}) if props else json_values
    return st.one_of(json_values, shaped)


def test_fuzz_schema_lists_the_endpoints(fuzz_app):
    _, _, schema, _ = fuzz_app
    paths = {p for p, _, _ in _operations(schema)}
    assert {
        "/api/arm/target",
        "/api/ee/target",
        "/api/arm/stiffness",
        "/api/vehicle/kill",
        "/api/missions",
    } <= paths


@settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzz_every_http_endpoint(fuzz_app, data):
    c, app, schema, bad = fuzz_app
    ops = [(p, m, op) for p, m, op in _operations(schema) if "{" not in p]
    path, method, op = data.draw(st.sampled_from(ops))
    body = data.draw(_body_strategy(schema, op))
    text = json.dumps(body, allow_nan=True) if data.draw(st.booleans()) else data.draw(st.text(max_size=40))
    r = c.request(method.upper(), path, content=text, headers={"content-type": "application/json"})
    assert r.status_code in (200, 201, 401, 403, 404, 409, 413, 422), (path, text, r.status_code, r.text)
    assert not bad, bad


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    frames=st.lists(
        st.one_of(json_values.map(lambda v: json.dumps(v, allow_nan=True)), st.text(max_size=50)),
        min_size=1,
        max_size=5,
    )
)
def test_fuzz_teleop_websocket(fuzz_app, frames):
    c, app, _, bad = fuzz_app
    from starlette.websockets import WebSocketDisconnect

    with c.websocket_connect(f"/ws/teleop?token={TOKEN}") as ws:
        for f in frames:
            ws.send_text(f)
            try:
                r = ws.receive_json()
            except WebSocketDisconnect as exc:  # not JSON: a clean close with its reason
                assert exc.code == 1007 and exc.reason, exc
                break
            assert "ok" in r
    assert not bad, bad


def test_fuzz_the_loop_never_failed_a_tick(fuzz_app):
    c, app, _, bad = fuzz_app
    core = app.state.core
    s0 = c.get("/api/state").json()["seq"]
    assert core.loop.wait_snapshot(s0 + 10, timeout=10).seq > s0 + 10  # still ticking
    assert core.loop.running and core.loop.failed_ticks == 0
    assert not any("control tick failed" in w for w in core.journal.warnings())
    assert not bad
    seen = core.controller.flight.sim.seen  # the spy did see the commands it vouches for
    assert seen["actuators"] > 10 and seen["arm"] > 10, seen
