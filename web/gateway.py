"""The teleop gateway: ``python -m pliant.web.gateway --channel-fd N --listen-fd M``.

A web process of its own that serves only ``/ws/teleop``, ``/api/health`` and the three safety
commands (kill, land, disarm: the Python client's kept connection), on its own port
(``--teleop-port``; by default the main port + 1), behind the same edge as the front (Host,
credential, Origin, rate and size checks; TLS when the front has it). It exists for latency: in
the front, an operator's teleop message waits behind HTTP requests, 3D-view frames and state streams
on one event loop and one interpreter lock; here it waits for nothing but the core. The console
page opens its operator session here (the page's origin, the front's port, is accepted).

Started and restarted by the flight core (``pliant serve``), like the front: it inherits its end of
its own channel and its bound listening socket. Its command ids lie in their own range, so the core
routes outcomes back here; the sessions it opens are its own, so when it dies they end (an immediate
hold when one of them held control) and nothing else changes. When the core's channel closes it exits.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import socket
import sys
from collections.abc import AsyncIterator, Sequence
from typing import Any

import uvicorn
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request, Response

from pliant.control.params import default_params, load_params
from pliant.server import messages as m
from pliant.server.channel import Channel
from pliant.server.realtime import normal_priority, raise_nice
from pliant.server.settings import Settings
from pliant.web.api import (
    ERROR_RESPONSES,
    SESSION_KEY_HEADER,
    KillIn,
    make_teleop_router,
    ok_response,
    outcome_response,
    refusal_error,
)
from pliant.web.app import install_log_redaction
from pliant.web.arrival import ArrivalClock
from pliant.web.auth import Role, Tokens
from pliant.web.commands import CommandError, Commands
from pliant.web.edge import StrictJSONResponse, install_edge
from pliant.web.link import CoreLink
from pliant.web.pages import PageSessions
from pliant.web.protocol import Admission, limits_of, uvicorn_options

log = logging.getLogger("pliant.gateway")


def make_safety_router() -> APIRouter:
    """``POST /api/vehicle/{kill,land,disarm}`` here too, the same routes as the front's (operator
    only, never rate-limited by the edge): the Python client keeps its connection for these three on
    this port (web/client.py), in this lighter process above the front's priority, so a kill waits
    neither for a free slot nor behind the front's viewers and scripts. Each carries its principal:
    the session of the key the request carries (``X-Pliant-Session-Key``), else this process's
    script principal; a kill waits for nothing (the core names who killed from the key)."""
    r = APIRouter(prefix="/api/vehicle", responses=ERROR_RESPONSES)

    async def operator(request: Request) -> None:
        role = request.scope.get("state", {}).get("pliant_role")
        if role is None:
            raise HTTPException(401, "missing or wrong token (send 'Authorization: Bearer <token>')")
        if role != Role.OPERATOR:
            raise HTTPException(403, "viewers can watch but not command: use the operator token")

    async def principal(request: Request) -> Commands:
        base: Commands = request.app.state.commands
        key = request.headers.get(SESSION_KEY_HEADER, "")
        if not key:
            return base
        sid = await request.app.state.pages.resolve(key)
        if not sid:
            raise HTTPException(
                409, "the session of this session key has ended (or never was): open a new one"
            )
        return base.as_principal(sid)

    async def run(coro: Any) -> Response:
        try:
            res = await coro
        except CommandError as exc:
            raise refusal_error(exc) from None
        return outcome_response(res)

    @r.post("/kill", dependencies=[Depends(operator)], responses=ok_response("CommandOutcome"))
    async def kill(body: KillIn, request: Request) -> Response:
        c: Commands = request.app.state.commands
        key = request.headers.get(SESSION_KEY_HEADER, "")[:100]
        return await run(c.kill("operator (HTTP, teleop gateway)", key=key))

    @r.post("/land", dependencies=[Depends(operator)], responses=ok_response("CommandOutcome"))
    async def land(request: Request) -> Response:
        return await run((await principal(request)).land())

    @r.post("/disarm", dependencies=[Depends(operator)], responses=ok_response("CommandOutcome"))
    async def disarm(request: Request) -> Response:
        return await run((await principal(request)).disarm())

    return r


def create_gateway_app(settings: Settings, link: CoreLink) -> FastAPI:
    """The gateway's app: ``/ws/teleop``, ``/api/health`` and the three safety commands, behind the
    edge."""
    assert link.welcome is not None, "start the link first"
    w = link.welcome
    tokens = Tokens(w.operator_token, w.viewer_token)
    params = load_params(settings.params) if settings.params else default_params()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.pages = PageSessions(link, asyncio.get_running_loop())
        # this process's script principal: what its safety routes carry without a session key
        o = await link.call(m.OpenSession, label="script (HTTP, teleop gateway)", role="script")
        if not o.ok:
            raise RuntimeError(f"the flight core refused the gateway's script principal: {o.message}")
        app.state.commands = Commands(link, settings, params, session=int(o.applied.session or 0))
        app.state.arrival = ArrivalClock()
        ticking = asyncio.get_running_loop().create_task(app.state.arrival.run())
        beat = asyncio.get_running_loop().create_task(link.beat_forever())
        link.ready()
        try:
            yield
        finally:
            beat.cancel()
            ticking.cancel()

    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None, title="pliant teleop gateway",
                  lifespan=lifespan, default_response_class=StrictJSONResponse)  # fmt: skip
    app.state.settings = settings
    app.state.link = link
    app.state.admission = Admission(limits_of(settings), tokens)
    app.include_router(make_teleop_router())
    app.include_router(make_safety_router())

    @app.get("/api/health")
    async def health() -> StrictJSONResponse:
        """Unauthenticated liveness: this process serves and its channel to the core is up."""
        return StrictJSONResponse(
            {"ok": link.up, "service": "teleop gateway"}, status_code=200 if link.up else 503
        )

    install_edge(
        app, settings, tokens, hsts=settings.tls, sibling_ports=(w.front_port,) if w.front_port else ()
    )
    return app


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="pliant.web.gateway", description=__doc__)
    ap.add_argument("--channel-fd", type=int, required=True)
    ap.add_argument("--listen-fd", type=int, required=True)
    args = ap.parse_args(argv)
    normal_priority()
    link = CoreLink(Channel.from_fd(args.channel_fd))
    welcome = link.start()
    settings = Settings.model_validate_json(welcome.settings_json)
    # Above the front and every ordinary process (an operator's message is read as it arrives,
    # whatever the viewers and scripts load), below every thread of the flight core.
    link.priority = raise_nice(settings.gateway_nice)  # told to the core with Ready (it prints it)
    sock = socket.socket(fileno=args.listen_fd)
    app = create_gateway_app(settings, link)
    install_log_redaction()
    server = uvicorn.Server(
        uvicorn.Config(app, lifespan="on", **uvicorn_options(settings, app.state.admission))
    )
    link.on_close.append(lambda: setattr(server, "should_exit", True))
    server.run(sockets=[sock])
    return 0


if __name__ == "__main__":
    sys.exit(main())
