"""HTTP and WebSocket API of the web front. pydantic schemas (units in field names) at the edge;
every command goes through :class:`pliant.web.commands.Commands` to the flight core, which applies it
and answers. Every route but ``/api/health`` needs the token."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import Callable
from typing import Annotated, Any, Literal

import msgspec
from fastapi import APIRouter, Depends, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse, Response
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictBool, StrictInt, ValidationError

from pliant.server import messages as m
from pliant.server.jsonsafe import strict_dumps
from pliant.server.topics import TOPICS, Topic, topic_json
from pliant.web import models
from pliant.web.arrival import ArrivalClock
from pliant.web.auth import Role, Tokens
from pliant.web.commands import CommandError, CommandResult, Commands
from pliant.web.edge import StrictJSONResponse
from pliant.web.link import CoreLink
from pliant.web.missions import MissionRunner, MissionSpec
from pliant.web.pages import PageSessions

# Strict: numbers are numbers ("1" and true are refused), finite ones, and no larger than any command
# needs (m, mm, deg, N/m: the largest sensible is a few hundred), so that nothing the core computes
# from one (a clamp distance, a squared norm) overflows to infinity: -1e308 is a 422 naming the bound.
MAX_MAGNITUDE = 1e6
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE)]
Vec3 = tuple[Finite, Finite, Finite]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ArmTargetIn(_In):
    p_DE_m: Vec3 = Field(description="arm (end-effector) target in the delta frame D, m")
    clamp: StrictBool = Field(True, description="unreachable: clamp into the workspace (true) or refuse, 422")


class EeTargetIn(_In):
    p_WE_m: Vec3 = Field(description="end-effector target in the world frame (NED), m")
    mode: Literal["auto", "arm", "body"] = Field("auto", description="what moves to reach it")
    clamp: StrictBool = Field(True, description="unreachable by the arm: clamp (true) or refuse, 422")


class StiffnessIn(_In):
    k_N_per_m: Finite = Field(description="arm stiffness, N/m (within the characterised range)")


class HeightIn(_In):
    height_mm: Finite = Field(description="arm height along z_D, mm")


class BodyTargetIn(_In):
    p_WB_m: Vec3 = Field(description="body position target, NED, m")


class AttitudeIn(_In):
    pitch_deg: Finite | None = Field(None, description="body pitch reference, deg (null: unchanged)")
    yaw_deg: Finite | None = Field(None, description="body yaw reference, deg (null: unchanged)")


class CompensationIn(_In):
    enabled: StrictBool = Field(description="the arm compensates the body's motion (true) or not")


class TorqueIn(_In):
    enabled: StrictBool = Field(description="arm servo torque on (true) or off (false)")


class AckIn(_In):
    seq: StrictInt = Field(0, ge=0, description="the latched alert to acknowledge (0: every one)")


class TakeoffIn(_In):
    altitude_m: Finite = Field(1.0, description="take-off altitude above the ground, m")


def _must_be_true(v: bool) -> bool:
    if v is not True:
        raise ValueError("must be true: never a stray request")
    return v


class KillIn(_In):
    confirm: Annotated[StrictBool, AfterValidator(_must_be_true)] = Field(
        description="must be true (a JSON boolean): never a stray request"
    )


#: the header by which an HTTP request acts as an open session (its key, from a teleop hello)
SESSION_KEY_HEADER = "X-Pliant-Session-Key"


class RefusedError(HTTPException):
    """An HTTP error carrying the core's :class:`~pliant.server.messages.Refusal`."""

    def __init__(self, status: int, detail: str, refusal: m.Refusal | None, field: str = "") -> None:
        super().__init__(status, detail)
        self.refusal = refusal
        self.field = field


def refusal_error(exc: CommandError, field: str = "") -> RefusedError:
    """The HTTP error of a refused command; an invalid value (422) names ``field``, the request's."""
    return RefusedError(exc.status, str(exc), exc.refusal, field if exc.status == 422 else "")


async def refused_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RefusedError)
    body: dict[str, Any] = {"detail": exc.detail}
    if exc.refusal is not None:
        body["refusal"] = msgspec.to_builtins(exc.refusal)
    if exc.status_code == 422:  # out of range: the field, as a validation error names it
        loc = ["body", exc.field] if exc.field else ["body"]
        body["errors"] = [{"loc": loc, "msg": exc.detail, "type": "value_error"}]
    return JSONResponse(body, status_code=exc.status_code, headers=exc.headers)


_ERROR = {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorOut"}}}}
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {**_ERROR, "description": "no credential, or a wrong one"},
    403: {**_ERROR, "description": "the viewer token cannot command"},
    404: {**_ERROR, "description": "no such mission"},
    409: {
        **_ERROR,
        "description": "not now: a protection in force, control held by another, the phase, a mission running",
    },
    413: {**_ERROR, "description": "body over the size limit"},
    422: {**_ERROR, "description": "invalid: not numbers, not finite, out of range, unknown fields"},
    429: {**_ERROR, "description": "rate limit"},
    503: {**_ERROR, "description": "a device or the flight core did not answer; not applied"},
}


_json = msgspec.json.Encoder()


def ok_response(name: str, description: str = "applied") -> dict[int | str, dict[str, Any]]:
    """A 200 answer whose schema is struct ``name`` (pliant.web.models, published in the document)."""
    return {200: {"description": description,
                  "content": {"application/json": {"schema": {"$ref": f"#/components/schemas/{name}"}}}}}  # fmt: skip


def list_response(name: str, description: str) -> dict[int | str, dict[str, Any]]:
    """A 200 answer: a list of struct ``name``."""
    schema = {"type": "array", "items": {"$ref": f"#/components/schemas/{name}"}}
    return {200: {"description": description, "content": {"application/json": {"schema": schema}}}}


def _struct(obj: Any, status: int = 200) -> Response:
    """A struct (or a list of them) as strict JSON (a non-finite float is null, never NaN)."""
    return Response(_json.encode(obj), status_code=status, media_type="application/json")


def outcome_response(r: CommandResult) -> Response:
    applied = msgspec.convert(r.applied, m.Applied)
    return _struct(
        models.CommandOutcome(ok=r.ok, message=r.message, warnings=list(r.warnings), applied=applied)
    )


def _mission(st: Any, status: int = 200) -> Response:
    return _struct(msgspec.convert(st.as_dict(), models.MissionStatus), status)


def make_router(tokens: Tokens) -> APIRouter:
    # Dependencies and routes that never block are ``async def``: FastAPI runs a plain ``def`` in its
    # thread pool, a hop per call whose threads then contend for the interpreter lock with the event
    # loop (and the teleop messages waiting on it).
    def _role(request: Request) -> Role:
        role = request.scope.get("state", {}).get("pliant_role")
        if role is None:
            raise HTTPException(
                401,
                "missing or wrong token (send 'Authorization: Bearer <token>')",
                headers={"WWW-Authenticate": "Bearer"},
            )
        return role

    async def role_of(request: Request) -> Role:
        """The role the edge (pliant.web.edge) found for this request's credential."""
        return _role(request)

    async def require_operator(request: Request) -> None:
        if _role(request) != Role.OPERATOR:
            raise HTTPException(403, "viewers can watch but not command: use the operator token")

    async def principal(request: Request) -> None:
        """The request's principal: the console session whose key it carries (header
        ``X-Pliant-Session-Key``, so a page's or a script's own teleop session and its HTTP calls act
        as one), else this web process's script principal. An unknown key is refused: never
        silently another principal."""
        base: Commands = request.app.state.commands
        key = request.headers.get(SESSION_KEY_HEADER, "")
        if not key:
            request.state.pliant_commands = base
            return
        sid = await request.app.state.pages.resolve(key)
        if not sid:
            raise HTTPException(
                409, "the session of this session key has ended (or never was): open a new one"
            )
        request.state.pliant_commands = base.as_principal(sid)

    r = APIRouter(prefix="/api", responses=ERROR_RESPONSES)
    view = [Depends(role_of)]
    auth = [Depends(require_operator), Depends(principal)]

    def cmds(request: Request) -> Commands:
        """The commands of this request's principal (resolved by :func:`principal`)."""
        return request.state.pliant_commands

    async def run(coro: Any, field: str = "") -> Response:
        try:
            return outcome_response(await coro)
        except CommandError as exc:
            raise refusal_error(exc, field) from None

    @r.get("/health", responses=ok_response("Health", "alive, and which start of the flight core answers"))
    async def health(request: Request) -> Response:
        """Alive: the flight core answers and its state is fresh; ``boot_id`` changes when the server
        restarts."""
        lk: CoreLink = request.app.state.link
        boot = ""
        try:
            snap = lk.snapshot()
            age: float | None = time.monotonic() - snap.mono_time
            boot = snap.boot_id
        except Exception:  # noqa: BLE001 - no state yet
            age = None
        ok = lk.up and age is not None and age < 1.0
        # teleop_port: the teleop gateway's (0: none); clients open /ws/teleop there
        return _struct(models.Health(ok=ok, backend=request.app.state.settings.backend, state_age_s=age,
                                     teleop_port=request.app.state.teleop_port, boot_id=boot))  # fmt: skip

    @r.get(
        "/state",
        dependencies=view,
        responses={200: {"description": "the latest snapshot",
                         "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Snapshot"}}}}},
    )  # fmt: skip
    async def state(request: Request) -> Response:
        """The latest snapshot of the flight core (pliant.server.messages.Snapshot: every field, its
        unit and frame, in the schema)."""
        try:
            data = request.app.state.link.snapshot_json()
        except Exception:  # noqa: BLE001
            raise HTTPException(503, "no state from the flight core") from None
        return Response(data, media_type="application/json")

    @r.get("/params", dependencies=view, responses=ok_response("Params", "the parameters"))
    def params(request: Request) -> Response:
        from dataclasses import asdict

        P = request.app.state.params
        out: dict[str, Any] = {}
        for name in ("vehicle", "delta", "stiffness", "folding", "battery", "control", "arm_servo"):
            d = asdict(getattr(P, name))
            out[name] = {k: v for k, v in d.items() if not k.startswith("_")}
        out["mount"] = {"p_BD_m": P.mount.p_BD.tolist(), "R_BD": P.mount.R_BD.tolist()}
        out["sources"] = P.sources
        return _struct(msgspec.convert(json.loads(json.dumps(out, default=float)), models.Params))

    @r.post("/arm/target", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def arm_target(body: ArmTargetIn, request: Request) -> Response:
        return await run(cmds(request).set_arm_target(body.p_DE_m, body.clamp), "p_DE_m")

    @r.post("/arm/height", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def arm_height(body: HeightIn, request: Request) -> Response:
        return await run(cmds(request).set_arm_height(body.height_mm), "height_mm")

    @r.post("/arm/stiffness", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def arm_stiffness(body: StiffnessIn, request: Request) -> Response:
        return await run(cmds(request).set_stiffness(body.k_N_per_m), "k_N_per_m")

    @r.post("/arm/compensation", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def compensation(body: CompensationIn, request: Request) -> Response:
        return await run(cmds(request).set_compensation(body.enabled))

    @r.post("/arm/torque", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def arm_torque(body: TorqueIn, request: Request) -> Response:
        return await run(cmds(request).set_arm_torque(body.enabled))

    @r.post("/ee/target", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def ee_target(body: EeTargetIn, request: Request) -> Response:
        return await run(cmds(request).set_ee_target(body.p_WE_m, body.mode, body.clamp), "p_WE_m")

    @r.post("/body/target", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def body_target(body: BodyTargetIn, request: Request) -> Response:
        return await run(cmds(request).set_body_target(body.p_WB_m), "p_WB_m")

    @r.post("/body/attitude", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def attitude(body: AttitudeIn, request: Request) -> Response:
        return await run(cmds(request).set_attitude(body.pitch_deg, body.yaw_deg))

    @r.post("/vehicle/arm", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def arm(request: Request) -> Response:
        return await run(cmds(request).arm())

    @r.post("/vehicle/disarm", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def disarm(request: Request) -> Response:
        return await run(cmds(request).disarm())

    @r.post("/vehicle/takeoff", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def takeoff(request: Request, body: TakeoffIn | None = None) -> Response:
        return await run(cmds(request).takeoff((body or TakeoffIn()).altitude_m), "altitude_m")

    @r.post("/vehicle/land", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def land(request: Request) -> Response:
        return await run(cmds(request).land())

    @r.post(
        "/vehicle/kill", dependencies=[Depends(require_operator)], responses=ok_response("CommandOutcome")
    )
    async def kill(body: KillIn, request: Request) -> Response:
        """Motors off now. It waits for nothing: not even for its principal to be resolved (the core
        does that itself, from the session key the request carries, for the record)."""
        c: Commands = request.app.state.commands
        return await run(c.kill("operator (HTTP)", key=request.headers.get(SESSION_KEY_HEADER, "")[:100]))

    @r.post("/vehicle/reset", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def reset_kill(body: KillIn, request: Request) -> Response:
        """After a kill, once landed with the motors disarmed: allow arming again (needs confirm)."""
        return await run(cmds(request).reset_kill())

    @r.post("/diagnostics/loop/reset", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def reset_loop_stats(request: Request) -> Response:
        """Start the control loop's statistics (jitter, tick cost, rate) afresh, e.g. before a measurement."""
        o = await request.app.state.link.call(m.ResetLoopStats, session=cmds(request).session, origin="http")
        if not o.ok:
            raise refusal_error(CommandError(o.message, o.status, o.refusal))
        return _struct(models.CommandOutcome(ok=True, message=o.message))

    @r.post("/control/take", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def take_control(request: Request) -> Response:
        """This principal (the script, or the session of the key it carries) takes control from
        whoever holds it: the holder's commands are refused from then on (a mission ends)."""
        return await run(cmds(request).take_control())

    @r.post("/control/release", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def release_control(request: Request) -> Response:
        """Give control up: nobody holds it (scripts may then command, a console may take it)."""
        return await run(cmds(request).release_control())

    @r.post("/control/resume", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def resume(request: Request) -> Response:
        """After a protection: this principal's stream acts again; ends a teleop hold (the holder's,
        or one nobody holds control over). Refused while another protection is in force."""
        return await run(cmds(request).resume())

    @r.get("/alerts", dependencies=view)
    async def alerts(request: Request, after: int = Query(0, ge=0)) -> dict[str, Any]:
        """The core's alerts after ``after`` (their ``seq``), oldest first, with ``latched`` criticals
        (not yet acknowledged); the same list on every screen, kept across page reloads."""
        mirror = request.app.state.alerts
        return {
            "seq": mirror.seq,
            "alerts": [msgspec.to_builtins(a) for a in mirror.since(after)],
            "latched": [a.seq for a in mirror.latched()],
        }

    @r.post("/alerts/ack", dependencies=auth, responses=ok_response("CommandOutcome"))
    async def ack_alerts(body: AckIn, request: Request) -> Response:
        """Acknowledge latched critical alert ``seq`` (0: every one): for every screen."""
        return await run(cmds(request).ack_alert(body.seq))

    def missions(request: Request) -> MissionRunner:
        return request.app.state.missions

    @r.post("/missions", dependencies=auth, status_code=201,
            responses={201: ok_response("MissionStatus", "started")[200]})  # fmt: skip
    async def start_mission(spec: MissionSpec, request: Request) -> Response:
        """Start a mission: it runs as a principal of its own that holds control until it ends (the
        starter, this request's principal, must hold control or find it free; never into a hold)."""
        try:
            return _mission(await missions(request).start(spec, cmds(request).session), 201)
        except CommandError as exc:
            raise refusal_error(exc) from None

    @r.get("/missions", dependencies=view, responses=list_response("MissionStatus", "every mission kept"))
    async def list_missions(request: Request) -> Response:
        """Every mission kept (the last 200), newest last; they survive restarts."""
        sts = [
            msgspec.convert(st.as_dict(), models.MissionStatus) for st in missions(request).missions.values()
        ]
        return _struct(sts)

    @r.get(
        "/missions/{mid}", dependencies=view, responses=ok_response("MissionStatus", "the mission's status")
    )
    async def get_mission(mid: str, request: Request) -> Response:
        """A mission's status: its state, step, progress, message, result, journal and steps."""
        st = missions(request).missions.get(mid)
        if st is None:
            raise HTTPException(404, f"no mission {mid}")
        return _mission(st)

    @r.get(
        "/missions/{mid}/log",
        dependencies=view,
        responses=list_response("MissionLogRow", "the log's rows (json)"),
    )
    def mission_log(mid: str, request: Request, format: Literal["json", "csv"] = "json") -> Response:
        """The samples a mission with ``log_rate_hz`` took (force, end-effector error, stiffness, ...)."""
        runner = missions(request)
        if mid not in runner.missions:
            raise HTTPException(404, f"no mission {mid}")
        rows = runner.store.load_log(mid)
        if format == "json":
            return StrictJSONResponse(rows)
        import csv
        import io

        buf = io.StringIO()
        if rows:
            w = csv.DictWriter(buf, fieldnames=list(rows[0]))
            w.writeheader()
            for row in rows:
                w.writerow({k: json.dumps(v) if isinstance(v, list) else v for k, v in row.items()})
        return Response(buf.getvalue(), media_type="text/csv")

    @r.post("/missions/{mid}/abort", dependencies=auth, responses=ok_response("MissionStatus", "ended"))
    async def abort_mission(mid: str, request: Request) -> Response:
        """Abort a mission; answers once it has ended in its safe state (at most 15 s later)."""
        runner = missions(request)
        try:
            st = runner.abort(mid)
        except CommandError as exc:
            raise HTTPException(exc.status, str(exc)) from None
        if st.state not in st.ENDED:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(runner.wait_ended(mid), 15.0)
        return _mission(runner.missions[mid])

    return r


_CUTS: dict[type[Topic], Callable[[m.Snapshot], bytes]] = {}


def _shared_cut(topic: type[Topic]) -> Callable[[m.Snapshot], bytes]:
    """The topic's JSON of a snapshot, encoded once per snapshot for every stream of the topic."""
    enc = _CUTS.get(topic)
    if enc is None:
        last: list[Any] = [None, b""]

        def enc(s: m.Snapshot) -> bytes:
            if last[0] is not s:  # the very snapshot object: exact, whichever app it came from
                last[0], last[1] = s, topic_json(topic, s)
            return last[1]

        _CUTS[topic] = enc
    return enc


def make_ws_router(tokens: Tokens) -> APIRouter:
    r = APIRouter()

    def ws_role(ws: WebSocket) -> Role | None:
        """The role the edge found at the handshake (it closed the socket when there was none)."""
        return ws.scope.get("state", {}).get("pliant_role")

    async def serve_stream(ws: WebSocket, rate_hz: str, encode: Callable[[m.Snapshot], bytes] | None) -> None:
        """One stream's life: checked, then every new snapshot (``encode``d; None: the whole
        snapshot's shared JSON) at most ``rate_hz`` times a second until the client leaves, sends a
        frame, or the flight core's link closes (1012)."""
        if ws_role(ws) is None:
            await ws.close(code=4401, reason="missing or wrong token")
            return
        try:
            rate = float(rate_hz)
        except ValueError:
            rate = math.nan
        if not (math.isfinite(rate) and 0.1 <= rate <= 250.0):
            await ws.accept()
            await ws.close(code=4422, reason=f"rate_hz must be a number within 0.1-250, got {rate_hz[:20]!r}")
            return
        await ws.accept()
        bad = asyncio.get_running_loop().create_task(_close_on_frames(ws))
        lk: CoreLink = ws.app.state.link
        period = 1.0 / rate
        last = -1
        try:
            while not bad.done():
                t0 = time.perf_counter()
                if lk.closed.is_set():
                    await ws.close(code=1012, reason="flight core link closed")
                    return
                try:
                    snap = lk.snapshot()
                except Exception:  # noqa: BLE001 - no state yet
                    snap = None
                if snap is not None and snap.seq != last:
                    last = snap.seq
                    data = lk.snapshot_json() if encode is None else encode(snap)
                    await ws.send_text(data.decode())
                await asyncio.sleep(max(0.0, period - (time.perf_counter() - t0)))
        except (WebSocketDisconnect, RuntimeError):
            return
        finally:
            bad.cancel()

    @r.websocket("/ws/state")
    async def ws_state(ws: WebSocket, rate_hz: str = Query("30")) -> None:
        """Snapshots at ``rate_hz`` (0.1-250). The stream takes no messages: a binary or malformed
        frame closes it (1003/1007)."""
        await serve_stream(ws, rate_hz, None)

    @r.websocket("/ws/telemetry/{topic}")
    async def ws_telemetry(ws: WebSocket, topic: str, rate_hz: str = Query("10")) -> None:
        """One telemetry topic (pliant.server.topics: pose, arm, contact, safety, mission, battery)
        at ``rate_hz`` (0.1-250): each message one record cut from a new snapshot. An unknown topic
        closes with 4404 (the reason lists the topics); like ``/ws/state`` it takes no messages."""
        t = TOPICS.get(topic)
        if t is None:
            if ws_role(ws) is None:
                await ws.close(code=4401, reason="missing or wrong token")
                return
            await ws.accept()
            await ws.close(code=4404, reason=f"no topic {topic[:20]!r}: one of {', '.join(TOPICS)}")
            return
        await serve_stream(ws, rate_hz, _shared_cut(t))

    return r


def make_teleop_router() -> APIRouter:
    """``/ws/teleop``: served by the teleop gateway (its own process and port, pliant.web.gateway)
    and by the front (for clients that know only the main port)."""
    r = APIRouter()

    def ws_role(ws: WebSocket) -> Role | None:
        return ws.scope.get("state", {}).get("pliant_role")

    @r.websocket("/ws/teleop")
    async def ws_teleop(ws: WebSocket) -> None:
        """Messages: ``{"p_DE_m": [x, y, z]}`` or ``{"p_WE_m": [..], "mode": ..}`` or
        ``{"height_mm": h}`` or ``{"heartbeat": true}``; ``{"takeover": true}``, ``{"release":
        true}``, ``{"resume": true}`` (may come with a target), ``{"kill": true}``, ``{"land": true}``,
        ``{"disarm": true}`` (the safety commands, on the socket the operator already has; ``"id"`` is
        echoed). Each gets exactly one answer ``{"ok": .., "seq": .., "id": .., ...}`` with the
        flight core's outcome (``superseded`` when a newer target took its place first;
        ``t_received``/``t_applied``: CLOCK_MONOTONIC when the frame entered this process, at the
        earliest, and when the tick that used it sent the actuator commands; a refusal has
        ``status``, ``error`` and ``refusal``: its kind, the protection's name, who holds control).

        The connection is an operator session and a *stream*: only the control holder's frames are
        applied and feed the deadman; no fresh frame from the holder for the deadman time, or the
        holder's connection lost (not closed cleanly), holds the robot until the holder resumes,
        releases control or loses it. After any protection the stream resumes only with
        ``{"resume": true}`` (the safety contract, docs/safety.md). A frame older than the deadman
        time when the core sees it is refused (``stale``). Operator only.

        ``?client=console`` (the operator console, web/operator_console.py) or ``?key=1``: the first
        message the socket sends is ``{"hello": {"session", "key", ...}}``, the key by which the
        page's 3D view and clicks (or a script's HTTP requests, header ``X-Pliant-Session-Key``) act
        as this session; the socket also carries ``{"notice": {...}}`` messages to the page."""
        role = ws_role(ws)
        if role is None:
            await ws.close(code=4401, reason="missing or wrong token")
            return
        if role != Role.OPERATOR:
            await ws.close(code=4403, reason="viewers cannot teleoperate")
            return
        await ws.accept()
        lk: CoreLink = ws.app.state.link
        s = ws.app.state.settings
        clock: ArrivalClock = ws.app.state.arrival
        limit = s.max_message_bytes
        console = ws.query_params.get("client") == "console"
        want_key = console or ws.query_params.get("key") in ("1", "true")
        o = await lk.call(
            m.OpenSession, label="console" if console else "teleop", role="console" if console else "teleop",
            key=want_key,
        )  # fmt: skip
        if not o.ok:
            await ws.close(code=1011, reason=o.message[:120])
            return
        sid = int(o.applied.session or 0)
        aloop = asyncio.get_running_loop()
        out: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=4096)

        def reply(d: dict[str, Any]) -> None:
            try:
                out.put_nowait(d)
            except asyncio.QueueFull:
                pass  # the client does not read its answers

        pages: PageSessions = ws.app.state.pages
        pages.register(sid, reply)  # notices for this page, from whichever process made them
        if want_key:
            reply({"hello": {"session": sid, "key": o.applied.key or "", "label": "console" if console else "teleop",
                             "holder": o.applied.holder or 0, "deadman_s": s.deadman_s}})  # fmt: skip

        async def writer() -> None:
            while True:  # strict JSON (never NaN or Infinity, which send_json would write)
                await ws.send_text(strict_dumps(await out.get()))

        def answer_later(fut: Any, seq: int, mid: int | None, rx: float) -> None:
            def done(f: Any) -> None:
                res: m.Outcome = f.result()
                d: dict[str, Any] = {"ok": res.ok, "seq": seq, "id": mid}
                if res.ok:
                    d.update(warnings=list(res.warnings), applied=res.applied.as_dict(), superseded=res.superseded,
                             t_received=rx, t_applied=res.t_applied)  # fmt: skip
                    if res.message:
                        d["message"] = res.message
                else:
                    err = res.message
                    if res.status == 409 and "take control first" in err:
                        err += ': send {"takeover": true} to take it'
                    d.update(status=res.status, error=err)
                    if res.refusal is not None:
                        d["refusal"] = msgspec.to_builtins(res.refusal)
                aloop.call_soon_threadsafe(reply, d)

            fut.add_done_callback(done)

        wtask = aloop.create_task(writer())
        seq = 0
        release = False
        try:
            while True:
                frame = await ws.receive()
                rx = clock.stamp()  # the earliest it can have arrived (web/arrival.py)
                if frame["type"] == "websocket.disconnect":
                    # a clean close (normal, or going away: a page closed or reloaded) releases
                    # control; a lost connection of a teleoperating holder is a hold
                    release = frame.get("code") in (1000, 1001)
                    break
                text = frame.get("text")
                if text is None:
                    await ws.close(code=1003, reason="binary frames are not accepted: send JSON text")
                    break
                seq += 1
                if len(text) > limit:
                    reply({"ok": False, "seq": seq, "status": 413, "error": f"message over {limit} bytes"})
                    continue
                try:
                    msg = TeleopIn.model_validate_json(text)
                except ValidationError as exc:
                    if any(e.get("type") == "json_invalid" for e in exc.errors()):
                        await ws.close(code=1007, reason="malformed frame: not JSON")
                        break
                    reply({"ok": False, "seq": seq, "id": _frame_id(text), "status": 422, "error": _first_error(exc),
                           "errors": _field_errors(exc)})  # fmt: skip
                    continue
                if msg.kill:  # ahead of everything, on the socket the operator already has
                    _, fut = lk.submit(
                        m.Kill, 2.0, reason="operator (teleop socket)", session=sid, origin="teleop"
                    )
                    answer_later(fut, seq, msg.id, rx)
                    continue
                if msg.land or msg.disarm:  # the safety commands too ride the socket already open
                    _, fut = lk.submit(
                        m.Land if msg.land else m.DisarmMotors, 2.0, session=sid, origin="teleop"
                    )
                    answer_later(fut, seq, msg.id, rx)
                    continue
                if msg.takeover:
                    o = await lk.call(m.TakeControl, session=sid)
                    if not o.ok or (
                        msg.p_DE_m is None
                        and msg.p_WE_m is None
                        and msg.height_mm is None
                        and not msg.heartbeat
                        and not msg.resume
                    ):
                        reply(
                            {"ok": o.ok, "seq": seq, "id": msg.id, "status": o.status, "message": o.message}
                        )
                        continue
                if msg.release:
                    _, fut = lk.submit(m.ReleaseControl, 2.0, session=sid, origin="teleop")
                    answer_later(fut, seq, msg.id, rx)
                    continue
                if msg.resume:
                    # an explicit operator action: sent first, then the frame's target (if any)
                    _, fut = lk.submit(
                        m.Resume, s.deadman_s, session=sid, stream=True, received=rx, origin="teleop"
                    )
                    if (
                        msg.p_DE_m is None
                        and msg.p_WE_m is None
                        and msg.height_mm is None
                        and not msg.heartbeat
                    ):
                        answer_later(fut, seq, msg.id, rx)
                        continue
                cls: type[m.Command]
                fields: dict[str, Any]
                if msg.p_DE_m is not None:
                    cls, fields = m.ArmTarget, {"p_DE": tuple(msg.p_DE_m)}
                elif msg.p_WE_m is not None:
                    cls, fields = m.EeTarget, {"p_WE": tuple(msg.p_WE_m), "mode": msg.mode}
                elif msg.height_mm is not None:
                    cls, fields = m.ArmHeight, {"height_mm": msg.height_mm}
                else:
                    cls, fields = m.TeleopBeat, {}
                # A teleop frame older than the deadman time is stale: its deadline.
                _, fut = lk.submit(cls, s.deadman_s, session=sid, stream=True, received=rx, origin="teleop",
                                   **fields)  # fmt: skip
                answer_later(fut, seq, msg.id, rx)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            pages.unregister(sid)
            # closing the session ends its key, and with it the page's 3D view and clicks
            lk.send(
                m.CloseSession(id=lk.next_id(), deadline=time.monotonic() + 5.0, session=sid, release=release)
            )
            wtask.cancel()

    return r


async def _close_on_frames(ws: WebSocket) -> None:
    """A server-to-client stream: a client frame that is binary or not JSON closes it cleanly."""
    import json as _json

    while True:
        msg = await ws.receive()
        if msg["type"] == "websocket.disconnect":
            return
        text = msg.get("text")
        if text is None:
            await ws.close(code=1003, reason="binary frames are not accepted on this stream")
            return
        try:
            _json.loads(text)
        except ValueError:
            await ws.close(code=1007, reason="malformed frame: not JSON")
            return


class TeleopIn(_In):
    """One frame of ``/ws/teleop`` (a JSON text message); every frame gets one answer."""

    p_DE_m: Vec3 | None = Field(None, description="arm (end-effector) target in the delta frame D, m")
    p_WE_m: Vec3 | None = Field(None, description="end-effector target in the world frame (NED), m")
    mode: Literal["auto", "arm", "body"] = Field("auto", description="with p_WE_m: what moves to reach it")
    height_mm: Finite | None = Field(
        None, description="arm height along z_D, mm (the lateral offset is kept)"
    )
    heartbeat: StrictBool | None = Field(None, description="feeds the deadman, moves nothing")
    takeover: StrictBool | None = Field(None, description="take control from the operator who holds it")
    release: StrictBool | None = Field(None, description="give control up (nobody holds it then)")
    resume: StrictBool | None = Field(
        None, description="after a protection: this stream acts again (ends its teleop hold); a fresh action"
    )
    kill: StrictBool | None = Field(None, description="motors off now (latched until a reset)")
    land: StrictBool | None = Field(None, description="land where it is (the robot's own landing)")
    disarm: StrictBool | None = Field(None, description="disarm the motors (refused in flight)")
    id: StrictInt | None = Field(None, description="echoed back in the answer (to match it, or for latency)")


def _frame_id(text: str) -> int | None:
    """The ``id`` of a frame that failed validation (echoed in its answer), when it has one."""
    try:
        i = json.loads(text).get("id")
    except (ValueError, AttributeError):
        return None
    return i if isinstance(i, int) and not isinstance(i, bool) else None


def _field_errors(exc: ValidationError) -> list[dict[str, Any]]:
    return [
        {"loc": list(e.get("loc", ())), "msg": e.get("msg"), "type": e.get("type")} for e in exc.errors()[:20]
    ]


def _first_error(exc: ValidationError) -> str:
    e = exc.errors()[0]
    loc = ".".join(str(x) for x in e.get("loc", ()))
    return f"{loc}: {e.get('msg', 'invalid')}" if loc else str(e.get("msg", "invalid"))


async def validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    from fastapi.exceptions import RequestValidationError

    assert isinstance(exc, RequestValidationError)
    errs = exc.errors()
    msgs = []
    for e in errs[:5]:
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
        msgs.append(f"{loc}: {e.get('msg')}" if loc else str(e.get("msg")))
    return JSONResponse(
        status_code=422,
        content={
            "detail": "; ".join(msgs) or "invalid request",
            "errors": [
                {"loc": list(e.get("loc", ())), "msg": e.get("msg"), "type": e.get("type")} for e in errs[:20]
            ],
        },
    )
