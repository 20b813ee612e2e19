"""HTTP and WebSocket API. pydantic schemas (units in field names) at the edge; everything goes
through :class:`pliant.server.commands.Commands`. Every route but ``/api/health`` needs the token."""

from __future__ import annotations

import asyncio
import json
import math
import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError

from pliant.server.auth import Role, Tokens, bearer
from pliant.server.commands import CommandError, CommandResult, Commands
from pliant.server.missions import MissionRunner, MissionSpec

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ArmTargetIn(_In):
    p_DE_m: Vec3 = Field(description="arm (end-effector) target in the delta frame D, m")


class EeTargetIn(_In):
    p_WE_m: Vec3 = Field(description="end-effector target in the world frame (NED), m")
    mode: Literal["auto", "arm", "body"] = Field("auto", description="what moves to reach it")


class StiffnessIn(_In):
    k_N_per_m: Finite = Field(description="arm stiffness, N/m (within the characterised range)")


class HeightIn(_In):
    height_mm: Finite = Field(description="arm height along z_D, mm")


class BodyTargetIn(_In):
    p_WB_m: Vec3 = Field(description="body position target, NED, m")


class AttitudeIn(_In):
    pitch_deg: Finite | None = None
    yaw_deg: Finite | None = None


class CompensationIn(_In):
    enabled: StrictBool


class TorqueIn(_In):
    enabled: StrictBool = Field(description="arm servo torque on (true) or off (false)")


class TakeoffIn(_In):
    altitude_m: Finite = Field(1.0, description="take-off altitude above the ground, m")


class KillIn(_In):
    confirm: Literal[True] = Field(description="must be true: a kill is never a stray request")


class CommandOut(BaseModel):
    ok: bool
    message: str = ""
    warnings: list[str] = []
    applied: dict[str, Any] = {}


def _out(r: CommandResult) -> CommandOut:
    return CommandOut(ok=r.ok, message=r.message, warnings=r.warnings, applied=r.applied)


def make_router(tokens: Tokens) -> APIRouter:
    def role_of(request: Request) -> Role:
        role = tokens.role(bearer(request.headers.get("authorization", "")))
        if role is None:
            raise HTTPException(
                401,
                "missing or wrong token (send 'Authorization: Bearer <token>')",
                headers={"WWW-Authenticate": "Bearer"},
            )
        return role

    def require_operator(request: Request) -> None:
        if role_of(request) != Role.OPERATOR:
            raise HTTPException(403, "viewers can watch but not command: use the operator token")

    r = APIRouter(prefix="/api")
    view = [Depends(role_of)]
    auth = [Depends(require_operator)]

    def cmds(request: Request) -> Commands:
        return request.app.state.commands

    def run(fn: Any, *args: Any) -> CommandOut:
        try:
            return _out(fn(*args))
        except CommandError as exc:
            raise HTTPException(exc.status, str(exc)) from None

    @r.get("/health")
    def health(request: Request) -> dict[str, Any]:
        loop = request.app.state.loop
        return {"ok": loop.running, "backend": request.app.state.settings.backend}

    @r.get("/state", dependencies=view)
    def state(request: Request) -> Response:
        """The latest snapshot (see server/loop.py Snapshot for the fields)."""
        return Response(request.app.state.loop.snapshot().as_json(), media_type="application/json")

    @r.get("/params", dependencies=view)
    def params(request: Request) -> dict[str, Any]:
        from dataclasses import asdict

        P = request.app.state.params
        out: dict[str, Any] = {}
        for name in ("vehicle", "delta", "stiffness", "folding", "battery", "control", "arm_servo"):
            d = asdict(getattr(P, name))
            out[name] = {k: v for k, v in d.items() if not k.startswith("_")}
        out["mount"] = {"p_BD_m": P.mount.p_BD.tolist(), "R_BD": P.mount.R_BD.tolist()}
        out["sources"] = P.sources
        return json.loads(json.dumps(out, default=float))

    @r.post("/arm/target", dependencies=auth)
    def arm_target(body: ArmTargetIn, request: Request) -> CommandOut:
        return run(cmds(request).set_arm_target, body.p_DE_m)

    @r.post("/arm/height", dependencies=auth)
    def arm_height(body: HeightIn, request: Request) -> CommandOut:
        return run(cmds(request).set_arm_height, body.height_mm)

    @r.post("/arm/stiffness", dependencies=auth)
    def arm_stiffness(body: StiffnessIn, request: Request) -> CommandOut:
        return run(cmds(request).set_stiffness, body.k_N_per_m)

    @r.post("/arm/compensation", dependencies=auth)
    def compensation(body: CompensationIn, request: Request) -> CommandOut:
        return run(cmds(request).set_compensation, body.enabled)

    @r.post("/arm/torque", dependencies=auth)
    def arm_torque(body: TorqueIn, request: Request) -> CommandOut:
        return run(cmds(request).set_arm_torque, body.enabled)

    @r.post("/ee/target", dependencies=auth)
    def ee_target(body: EeTargetIn, request: Request) -> CommandOut:
        return run(cmds(request).set_ee_target, body.p_WE_m, body.mode)

    @r.post("/body/target", dependencies=auth)
    def body_target(body: BodyTargetIn, request: Request) -> CommandOut:
        return run(cmds(request).set_body_target, body.p_WB_m)

    @r.post("/body/attitude", dependencies=auth)
    def attitude(body: AttitudeIn, request: Request) -> CommandOut:
        return run(cmds(request).set_attitude, body.pitch_deg, body.yaw_deg)

    @r.post("/vehicle/arm", dependencies=auth)
    def arm(request: Request) -> CommandOut:
        return run(cmds(request).arm)

    @r.post("/vehicle/disarm", dependencies=auth)
    def disarm(request: Request) -> CommandOut:
        return run(cmds(request).disarm)

    @r.post("/vehicle/takeoff", dependencies=auth)
    def takeoff(request: Request, body: TakeoffIn | None = None) -> CommandOut:
        return run(cmds(request).takeoff, (body or TakeoffIn()).altitude_m)

    @r.post("/vehicle/land", dependencies=auth)
    def land(request: Request) -> CommandOut:
        return run(cmds(request).land)

    @r.post("/vehicle/kill", dependencies=auth)
    def kill(body: KillIn, request: Request) -> CommandOut:
        return run(cmds(request).kill)

    def missions(request: Request) -> MissionRunner:
        return request.app.state.missions

    @r.post("/missions", dependencies=auth, status_code=201)
    async def start_mission(spec: MissionSpec, request: Request) -> dict[str, Any]:
        try:
            return missions(request).start(spec).as_dict()
        except CommandError as exc:
            raise HTTPException(exc.status, str(exc)) from None

    @r.get("/missions", dependencies=view)
    def list_missions(request: Request) -> list[dict[str, Any]]:
        return [m.as_dict() for m in missions(request).missions.values()]

    @r.get("/missions/{mid}", dependencies=view)
    def get_mission(mid: str, request: Request) -> dict[str, Any]:
        m = missions(request).missions.get(mid)
        if m is None:
            raise HTTPException(404, f"no mission {mid}")
        return m.as_dict()

    @r.post("/missions/{mid}/abort", dependencies=auth)
    def abort_mission(mid: str, request: Request) -> dict[str, Any]:
        try:
            return missions(request).abort(mid).as_dict()
        except CommandError as exc:
            raise HTTPException(exc.status, str(exc)) from None

    return r


def make_ws_router(tokens: Tokens) -> APIRouter:
    r = APIRouter()

    def ws_role(ws: WebSocket, query_token: str | None) -> Role | None:
        return tokens.role(bearer(ws.headers.get("authorization", "")) or query_token)

    def ok_token(ws: WebSocket, query_token: str | None) -> bool:
        return ws_role(ws, query_token) is not None

    @r.websocket("/ws/state")
    async def ws_state(
        ws: WebSocket, token_q: str | None = Query(None, alias="token"), rate_hz: float = Query(30.0)
    ) -> None:
        if not ok_token(ws, token_q):
            await ws.close(code=4401, reason="missing or wrong token")
            return
        if not (math.isfinite(rate_hz) and 0.1 <= rate_hz <= 250.0):
            await ws.close(code=4422, reason="rate_hz must be within 0.1-250")
            return
        await ws.accept()
        loop = ws.app.state.loop
        period = 1.0 / rate_hz
        last = -1
        try:
            while True:
                t0 = time.perf_counter()
                snap = loop.snapshot()
                if snap.seq != last:
                    last = snap.seq
                    await ws.send_text(snap.as_json())
                await asyncio.sleep(max(0.0, period - (time.perf_counter() - t0)))
        except (WebSocketDisconnect, RuntimeError):
            return

    @r.websocket("/ws/teleop")
    async def ws_teleop(ws: WebSocket, token_q: str | None = Query(None, alias="token")) -> None:
        """Messages: ``{"p_DE_m": [x, y, z]}`` or ``{"p_WE_m": [..], "mode": ..}`` or
        ``{"heartbeat": true}``. Each answers ``{"ok": .., "seq": .., ...}``. No message for the
        deadman time -> the robot holds. Operator only."""
        role = ws_role(ws, token_q)
        if role is None:
            await ws.close(code=4401, reason="missing or wrong token")
            return
        if role != Role.OPERATOR:
            await ws.close(code=4403, reason="viewers cannot teleoperate")
            return
        await ws.accept()
        lock = ws.app.state.lock
        cid = lock.register("teleop")
        c: Commands = ws.app.state.commands
        limit = ws.app.state.settings.max_message_bytes
        seq = 0
        try:
            while True:
                text = await ws.receive_text()
                seq += 1
                c.teleop_heartbeat(time.perf_counter())
                if len(text) > limit:
                    await ws.send_json(
                        {"ok": False, "seq": seq, "status": 413, "error": f"message over {limit} bytes"}
                    )
                    continue
                try:
                    msg = TeleopIn.model_validate_json(text)
                except ValidationError as exc:
                    await ws.send_json({"ok": False, "seq": seq, "status": 422, "error": _first_error(exc)})
                    continue
                if not lock.holds(cid):
                    if msg.takeover:
                        lock.take_over(cid)
                    else:
                        await ws.send_json({"ok": False, "seq": seq, "id": msg.id, "status": 409,
                                            "error": f"{lock.describe()}: send {{\"takeover\": true}} to take it"})  # fmt: skip
                        continue
                try:
                    if msg.p_DE_m is not None:
                        res = await asyncio.to_thread(c.set_arm_target, msg.p_DE_m)
                    elif msg.p_WE_m is not None:
                        res = await asyncio.to_thread(c.set_ee_target, msg.p_WE_m, msg.mode)
                    else:
                        res = CommandResult(message="heartbeat")
                    await ws.send_json(
                        {
                            "ok": True,
                            "seq": seq,
                            "id": msg.id,
                            "warnings": res.warnings,
                            "applied": res.applied,
                        }
                    )
                except CommandError as exc:
                    await ws.send_json(
                        {"ok": False, "seq": seq, "id": msg.id, "status": exc.status, "error": str(exc)}
                    )
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            lock.unregister(cid)
            c.teleop_end()

    return r


class TeleopIn(_In):
    p_DE_m: Vec3 | None = None
    p_WE_m: Vec3 | None = None
    mode: Literal["auto", "arm", "body"] = "auto"
    heartbeat: bool | None = None
    takeover: bool | None = Field(None, description="take control from the operator who holds it")
    id: int | None = Field(None, description="echoed back, for latency measurement")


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
