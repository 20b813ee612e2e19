"""The operator console: the page at ``/``, its files, and the routes only it uses.

The page (``web/console/index.html``, ``console.js``, ``console.css``, shipped in the package and
served from it: no CDN, nothing fetched from outside, a Content-Security-Policy that says so) draws
the status bar, alerts, controls, teleop, missions and plots itself from ``/ws/state`` and the HTTP
API, and embeds viser's client (``/ui``, an iframe) for the 3D view.

**One page, one operator.** An operator's page opens ``/ws/teleop?client=console``: that socket is
the page's operator session in the flight core (label ``console``; the first one to open takes
control, the lock is the core's, server/sessions.py). Its first message is a hello with the session
id and a *session key* (256 random bits, issued by the flight core with the session, known only to
that socket's page, valid while the socket is open; :mod:`pliant.web.pages`). The page passes the
key to its 3D view in a cookie of that session (``/viser?session=N``: never in the URL, which
viser's panel shows) and with every click (``POST /console/command``): the proxy and the routes map it back to the same
session, so the iframe, the teleop socket and the clicks act as one operator, and the lock is not
weakened: a key is honoured only with the operator credential (a viewer never gets a session, a
key or control), a guessed key cannot be, and a closed socket ends the session and its key.

How the clicks keep the lock: every click goes to the core *with* the page's session as its principal
(they are single commands, not a stream: they feed no deadman and wait for no resume), and the core
alone decides (the lock, the protections: pliant.server.authority), atomically with the state it
applies them in. A refusal is an HTTP error whose detail (and ``refusal``) the page shows: never a
silent drop.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any, Literal

import msgspec
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pliant.web.api import (
    AttitudeIn,
    BodyTargetIn,
    CompensationIn,
    EeTargetIn,
    HeightIn,
    StiffnessIn,
    TakeoffIn,
    TorqueIn,
    refusal_error,
)
from pliant.web.auth import Role
from pliant.web.commands import CommandError, CommandResult, Commands

FILES = {
    "console.js": "text/javascript; charset=utf-8",
    "teleop-worker.js": "text/javascript; charset=utf-8",
    "console.css": "text/css; charset=utf-8",
}

#: the console page may load nothing but its own files and connect nowhere but here
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; frame-src 'self'; frame-ancestors 'self'; base-uri 'none'; form-action 'self'"
)

_HOST_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789.-:[]")


def console_csp(request: Request, teleop_port: int) -> str:
    """:data:`CSP`, and with a teleop gateway (its own port) the page may also connect there: the
    same host the page came from (the edge has checked it), the gateway's port."""
    if not teleop_port:
        return CSP
    host = request.headers.get("host", "")
    if host.rfind(":") > host.rfind("]"):
        host = host[: host.rfind(":")]
    if not host or not set(host) <= _HOST_CHARS:
        return CSP
    scheme = "wss" if request.url.scheme == "https" else "ws"
    return CSP.replace("connect-src 'self'", f"connect-src 'self' {scheme}://{host}:{int(teleop_port)}")


#: teleop at full scale (the page's speed slider scales it): end-effector speed, arm height speed,
#: send rate, gamepad dead zone, and how old the page's last input may be before the sender stops
#: (a page whose main thread hangs stops teleoperating; software WebGL stalls it up to ~0.8 s)
TELEOP = {"speed_m_s": 0.15, "height_mm_s": 40.0, "rate_hz": 20.0, "deadzone": 0.15, "input_stale_ms": 1000}


def read_file(name: str) -> bytes:
    return (resources.files("pliant.web") / "console" / name).read_bytes()


# --- the page ----------------------------------------------------------------------------------


def console_page(role: Role, config: dict[str, Any]) -> str:
    """``index.html`` for ``role``, with its configuration. A viewer's page is read-only: the
    operator-only blocks (``<!--operator-->…<!--/operator-->``) are not in it at all."""
    html = read_file("index.html").decode("utf-8")
    if role != Role.OPERATOR:
        out, rest = [], html
        while "<!--operator-->" in rest:
            a, _, b = rest.partition("<!--operator-->")
            out.append(a)
            _, _, rest = b.partition("<!--/operator-->")
        html = "".join(out) + rest
    cfg = json.dumps({**config, "role": role.value}).replace("</", "<\\/")
    return html.replace("{{config}}", cfg).replace("{{role}}", role.value)


def console_config(settings: Any, params: Any) -> dict[str, Any]:
    """What the page needs to know (no secret: the page is served to viewers too)."""
    from pliant import __version__
    from pliant.web.ui import EXAMPLE_MISSIONS, GIZMO_MAX_STEP_M

    st = params.stiffness  # every level the page shows is the core's (Snapshot.alerts, .safety)
    return {
        "version": __version__,
        "backend": settings.backend,
        "fc_mode": settings.fc_mode,
        "deadman_s": settings.deadman_s,
        "control_rate_hz": settings.control_rate_hz,
        "max_step_m": GIZMO_MAX_STEP_M,
        "pitch_max_deg": settings.pitch_max_deg,
        "altitude_m": [settings.altitude_min_m, settings.altitude_max_m],
        "arm": {
            "z_mm": [st.z_min * 1e3, st.z_max * 1e3],
            "k_N_per_m": list(st.k_range),
            "c": [st.c0, st.c1, st.c2],
        },
        "teleop": TELEOP,
        "missions": EXAMPLE_MISSIONS,
    }


# --- the routes --------------------------------------------------------------------------------

Name = Literal[
    "arm",
    "disarm",
    "takeoff",
    "land",
    "set_compensation",
    "set_arm_torque",
    "set_arm_height",
    "set_stiffness",
    "set_ee_target",
    "set_body_target",
    "set_attitude",
    "mission_start",
    "mission_abort",
    "ack_alert",
]


class ConsoleCommandIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    key: str = Field(max_length=100, description="this page's session key (from its teleop hello)")
    name: Name
    args: dict[str, Any] = Field(default_factory=dict)


class _MissionAbortIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: str = Field(max_length=40)


class _MissionStartIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    spec: dict[str, Any]


class _AckIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    seq: int = Field(0, ge=0)


#: every click: sent with the page's session, the core decides
_DISCRETE: dict[str, Any] = {
    "arm": (None, lambda c, a, s: c.arm(session=s)),
    "disarm": (None, lambda c, a, s: c.disarm(session=s)),
    "land": (None, lambda c, a, s: c.land(session=s)),
    "takeoff": (TakeoffIn, lambda c, a, s: c.takeoff(a.altitude_m, session=s)),
    "set_compensation": (CompensationIn, lambda c, a, s: c.set_compensation(a.enabled, session=s)),
    "set_arm_torque": (TorqueIn, lambda c, a, s: c.set_arm_torque(a.enabled, session=s)),
    "set_arm_height": (HeightIn, lambda c, a, s: c.set_arm_height(a.height_mm, session=s)),
    "set_stiffness": (StiffnessIn, lambda c, a, s: c.set_stiffness(a.k_N_per_m, session=s)),
    "set_ee_target": (EeTargetIn, lambda c, a, s: c.set_ee_target(a.p_WE_m, a.mode, session=s)),
    "set_body_target": (BodyTargetIn, lambda c, a, s: c.set_body_target(a.p_WB_m, session=s)),
    "set_attitude": (AttitudeIn, lambda c, a, s: c.set_attitude(a.pitch_deg, a.yaw_deg, session=s)),
    "ack_alert": (_AckIn, lambda c, a, s: c.ack_alert(a.seq, session=s)),
}


def _first_error(exc: ValidationError, prefix: str = "") -> str:
    errs = []
    for e in exc.errors()[:5]:
        loc = ".".join(str(x) for x in e.get("loc", ()))
        errs.append(f"{prefix}{loc}: {e.get('msg')}" if loc else f"{prefix}{e.get('msg')}")
    return "; ".join(errs) or "invalid"


def make_console_router() -> APIRouter:
    r = APIRouter(include_in_schema=False)

    def role_of(request: Request) -> Role | None:
        return request.scope.get("state", {}).get("pliant_role")

    def require_operator(request: Request) -> None:
        if role_of(request) != Role.OPERATOR:
            raise HTTPException(403, "viewers can watch but not command: use the operator token")

    async def operator(request: Request) -> None:  # the dependency; async: no thread-pool hop (web/api.py)
        require_operator(request)

    for name, media in FILES.items():

        def serve(request: Request, _n: str = name, _m: str = media) -> Response:
            return Response(read_file(_n), media_type=_m, headers={"Cache-Control": "no-cache"})

        r.add_api_route(f"/console/{name}", serve, methods=["GET"])

    # the role is a dependency so that it is checked before the body is validated: a viewer gets
    # 403 whatever it sends, never a 422 that would tell it about the command's shape
    @r.post("/console/command", dependencies=[Depends(operator)])
    async def command(body: ConsoleCommandIn, request: Request) -> dict[str, Any]:
        """A click on the console: ``{key, name, args}``; answered with the core's outcome."""
        app = request.app
        sid = await app.state.pages.resolve(body.key)
        if not sid:
            raise HTTPException(409, "this console's operator session has ended: reload the page")
        cmds: Commands = app.state.commands.as_principal(sid, "console")
        try:
            if body.name in _DISCRETE:
                model, call = _DISCRETE[body.name]
                if model is None:
                    _no_args(body.args)
                a = model.model_validate(body.args) if model is not None else None
                res: CommandResult = await call(cmds, a, sid)
                return _result(res)
            missions = app.state.missions
            if body.name == "mission_abort":  # any operator may abort (it ends in a retract)
                return {
                    "ok": True,
                    "mission": missions.abort(_MissionAbortIn.model_validate(body.args).id).as_dict(),
                }
            from pliant.web.missions import MissionSpec

            spec = MissionSpec.model_validate(_MissionStartIn.model_validate(body.args).spec)
            return {"ok": True, "mission": (await missions.start(spec, sid)).as_dict()}
        except ValidationError as exc:
            raise HTTPException(422, _first_error(exc)) from None
        except CommandError as exc:
            raise refusal_error(exc) from None

    @r.post("/console/missions/check")
    async def check_mission(request: Request) -> dict[str, Any]:
        """Validate a mission document (the JSON of ``POST /api/missions``) without running it."""
        require_operator(request)
        from pliant.web.missions import MissionSpec

        try:
            doc = json.loads(await request.body() or b"null")
        except ValueError as exc:
            return {"ok": False, "errors": [f"not JSON: {exc}"]}
        try:
            spec = MissionSpec.model_validate(doc)
        except ValidationError as exc:
            return {"ok": False, "errors": [_first_error(exc)]}
        steps = [s.type for s in spec.steps]
        return {"ok": True, "name": spec.name, "steps": steps, "takes_off": "takeoff" in steps}

    @r.get("/console/alerts")
    async def alerts(request: Request, after: int = Query(0, ge=0)) -> dict[str, Any]:
        """The core's alerts after ``after`` (their ``seq``; a changed alert names the one it
        ``replaces``), mirrored here: nothing in the page or this front computes a level."""
        mirror = request.app.state.alerts
        return {"seq": mirror.seq, "alerts": [msgspec.to_builtins(a) for a in mirror.since(after)]}

    return r


def _no_args(args: dict[str, Any]) -> None:
    if args:
        raise HTTPException(422, f"takes no arguments, got {sorted(args)[:5]}")


def _result(res: CommandResult) -> dict[str, Any]:
    return {"ok": True, "message": res.message, "warnings": res.warnings, "applied": res.applied}
