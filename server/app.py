"""FastAPI app factory and lifespan: backend, control loop, command API, missions, operator UI.

The UI is viser, which runs its own HTTP/websocket server; it listens on loopback only and is reached
through this app: ``/`` checks the token and redirects to ``/ui``, which serves viser's bundled client
pointed (``?websocket=``) at ``/viser``, a websocket proxy that checks the token before it connects
upstream. Nothing but ``/api/health`` answers without the token.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import time
import urllib.parse
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import anyio
from fastapi import FastAPI, Query, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

from pliant.control.params import Params, default_params, load_params
from pliant.server.api import make_router, make_ws_router, validation_error_handler
from pliant.server.auth import Role, Tokens, bearer, is_gui_click, viewer_may_send
from pliant.server.backends import Backends, build_backends, build_simulator  # noqa: F401 - re-exported
from pliant.server.commands import Commands
from pliant.server.controller import Controller, Phase, Targets
from pliant.server.lock import OperatorLock
from pliant.server.loop import ControlLoop
from pliant.server.missions import MissionRunner
from pliant.server.safety import SafetyConfig
from pliant.server.settings import Settings

log = logging.getLogger("pliant")


class _RedactToken(logging.Filter):
    """Tokens never reach a log line (uvicorn's access log prints query strings)."""

    _re = re.compile(r"(token=)[^&\s\"']+", re.IGNORECASE)
    _bearer = re.compile(r"(bearer\s+)\S+", re.IGNORECASE)

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = (
                tuple(self._scrub(a) for a in record.args) if isinstance(record.args, tuple) else record.args
            )
        record.msg = self._scrub(record.msg)
        return True

    def _scrub(self, x: Any) -> Any:
        if isinstance(x, str):
            return self._bearer.sub(r"\1<redacted>", self._re.sub(r"\1<redacted>", x))
        return x


def install_log_redaction() -> None:
    f = _RedactToken()
    for name in ("uvicorn", "uvicorn.access", "uvicorn.error", "pliant", ""):
        lg = logging.getLogger(name)
        if not any(isinstance(x, _RedactToken) for x in lg.filters):
            lg.addFilter(f)
        for h in lg.handlers:
            if not any(isinstance(x, _RedactToken) for x in h.filters):
                h.addFilter(f)


def create_app(
    settings: Settings | None = None,
    token: str | None = None,
    viewer_token: str | None = None,
    backends: Backends | None = None,
) -> FastAPI:
    """The app. ``token`` (operator) and ``viewer_token`` override the settings' (tests); otherwise
    they are read from the settings or generated. ``backends`` already opened (the CLI opens them
    first for clear errors); otherwise the lifespan opens them from the settings."""
    s = settings or Settings()
    tok = token or s.resolved_token()[0]
    tokens = Tokens(tok, viewer_token or s.viewer_token)
    params = load_params(s.params) if s.params else default_params()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        install_log_redaction()
        be = backends or build_backends(params, s)
        sim = be.sim
        controller = Controller(params, be.flight, be.arm, Targets())
        if s.sim_start_landed or not be.sim_flies:
            controller.phase = Phase.IDLE
        safety = SafetyConfig(
            deadman_s=s.deadman_s, link_hold_s=s.link_hold_s, fold_auto_retract=s.fold_auto_retract
        )
        loop = ControlLoop(
            params,
            controller,
            s.control_rate_hz,
            sim=sim,
            deadman_s=s.deadman_s,
            safety_config=safety,
            sim_truth=be.sim_flies,
            devices=be.devices,
        )
        recorder = _start_recorder(s, params, loop)
        loop.start()
        commands = Commands(loop, params, s, recorder=recorder)
        app.state.recorder = recorder
        app.state.loop = loop
        app.state.sim = sim
        app.state.backends = be
        app.state.commands = commands
        app.state.missions = MissionRunner(commands)
        app.state.ui = None
        if s.ui:
            from pliant.web.ui import OperatorUI

            app.state.ui = OperatorUI(
                commands,
                loop,
                params,
                app.state.missions,
                asyncio.get_running_loop(),
                port=s.viser_port,
                lock=app.state.lock,
            )
        try:
            yield
        finally:
            await app.state.missions.stop()
            if app.state.ui is not None:
                app.state.ui.stop()
            loop.stop()
            be.close()
            if recorder is not None:
                recorder.close()
            log.info("stopped: control loop, UI and missions shut down")
            if s.announce_stop:
                print("pliant: stopped cleanly", flush=True)

    app = FastAPI(
        docs_url=None,
        openapi_url=None,
        title="pliant",
        version="0.1.0",
        lifespan=lifespan,
        description="Ground control for the overactuated aerial manipulator with an origami delta arm. "
        "All routes except /api/health need `Authorization: Bearer <token>`.",
    )
    app.state.settings = s
    app.state.params = params
    app.state.token = tok
    app.add_exception_handler(RequestValidationError, validation_error_handler)

    buckets: dict[str, list[float]] = {}

    @app.middleware("http")
    async def rate_limit(request: Request, call_next: Any) -> Response:
        """Token bucket per client address on /api: ``rate_limit_per_s`` sustained, twice that in a burst."""
        if request.url.path.startswith("/api/") and request.url.path != "/api/health":
            key = request.client.host if request.client else "?"
            now = time.monotonic()
            cap = 2.0 * s.rate_limit_per_s
            b = buckets.setdefault(key, [cap, now])
            b[0] = min(cap, b[0] + (now - b[1]) * s.rate_limit_per_s)
            b[1] = now
            if b[0] < 1.0:
                return JSONResponse(
                    {"detail": f"rate limit: over {s.rate_limit_per_s:.0f} requests/s"}, status_code=429
                )
            b[0] -= 1.0
        return await call_next(request)

    @app.middleware("http")
    async def limit_body(request: Request, call_next: Any) -> Response:
        cl = request.headers.get("content-length")
        if cl is not None and cl.isdigit() and int(cl) > s.max_message_bytes:
            return JSONResponse({"detail": f"request body over {s.max_message_bytes} bytes"}, status_code=413)
        return await call_next(request)

    app.state.tokens = tokens
    app.state.lock = OperatorLock()
    app.include_router(make_router(tokens))
    app.include_router(make_ws_router(tokens))

    def _ok(t: str | None) -> bool:
        return tokens.role(t) is not None

    def _token_of(request: Request, token: str | None) -> str | None:
        return bearer(request.headers.get("authorization", "")) or token

    @app.get("/openapi.json", include_in_schema=False)
    def openapi(request: Request, token: str | None = Query(None)) -> Response:
        if not _ok(_token_of(request, token)):
            return JSONResponse({"detail": "missing or wrong token"}, status_code=401)
        return JSONResponse(app.openapi())

    @app.get("/docs", include_in_schema=False)
    def docs(request: Request, token: str | None = Query(None)) -> Response:
        from fastapi.openapi.docs import get_swagger_ui_html

        t = _token_of(request, token)
        if not _ok(t):
            return HTMLResponse("missing or wrong token: open /docs?token=<token>", status_code=401)
        return get_swagger_ui_html(
            openapi_url=f"/openapi.json?token={urllib.parse.quote(t or '')}", title="pliant API"
        )

    @app.get("/", include_in_schema=False)
    def root(request: Request, token: str | None = Query(None)) -> Response:
        if not _ok(token):
            return HTMLResponse(
                "<h1>pliant</h1><p>Open the URL printed at start-up (it carries the token).</p>",
                status_code=401,
            )
        host = request.headers.get("host", f"{s.host}:{s.port}")
        scheme = "wss" if request.url.scheme == "https" else "ws"
        ws_url = f"{scheme}://{host}/viser?token={urllib.parse.quote(token or '')}"
        q = urllib.parse.urlencode({"token": token, "websocket": ws_url})
        return RedirectResponse(f"/ui?{q}", status_code=307)

    @app.get("/ui", include_in_schema=False)
    def ui(token: str | None = Query(None)) -> Response:
        if not _ok(token):
            return HTMLResponse("missing or wrong token", status_code=401)
        return HTMLResponse(_viser_index(), headers={"Cache-Control": "no-store"})

    @app.websocket("/viser")
    async def viser_proxy(ws: WebSocket, token: str | None = Query(None)) -> None:
        role = tokens.role(token)
        if role is None:
            await ws.close(code=4401, reason="missing or wrong token")
            return
        ui_ = ws.app.state.ui
        if ui_ is None:
            await ws.close(code=4404, reason="UI disabled")
            return
        lock: OperatorLock = ws.app.state.lock
        cid = lock.register("browser") if role == Role.OPERATOR else None
        try:
            await proxy_websocket(ws, ui_.port, s.max_message_bytes, viewer=role == Role.VIEWER, lock=lock, cid=cid,
                                  takeover_uuid=ui_.takeover_uuid)  # fmt: skip
        finally:
            if cid is not None:
                lock.unregister(cid)

    return app


def _start_recorder(s: Settings, params: Params, loop: ControlLoop) -> Any:
    """Open this run's flight record and hook it to the loop (snapshots, warnings, safety)."""
    if not s.record_dir:
        return None
    import time as _time
    from dataclasses import asdict

    from pliant.server.recorder import FlightRecorder

    path = Path(s.record_dir) / f"pliant-{_time.strftime('%Y%m%d-%H%M%S')}.mcap"
    rec = FlightRecorder(path)
    p = {name: asdict(getattr(params, name)) for name in ("vehicle", "delta", "stiffness", "folding", "battery",
                                                         "control", "arm_servo")}  # fmt: skip
    p["mount"] = {"p_BD": params.mount.p_BD.tolist(), "R_BD": params.mount.R_BD.tolist()}
    p["sources"] = params.sources
    p["settings"] = s.model_dump(exclude={"token"})
    rec.record("/params", p)
    every = max(1, round(s.control_rate_hz / s.record_rate_hz))

    def on_tick(snap: Any) -> None:
        if snap.seq % every == 0:
            rec.record("/state", snap.as_dict())

    loop.on_tick.append(on_tick)
    loop.recorder = rec
    log.info("recording to %s", path)
    return rec


def _viser_index() -> str:
    import viser

    return (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text(encoding="utf-8")


async def proxy_websocket(
    ws: WebSocket,
    port: int,
    max_bytes: int,
    viewer: bool = False,
    lock: OperatorLock | None = None,
    cid: int | None = None,
    takeover_uuid: str = "",
) -> None:
    """Relay a browser websocket to viser on loopback, frame for frame, keeping the subprotocol.
    For a viewer, and for an operator who does not hold control, only camera messages go upstream
    (GUI and gizmo frames are dropped); an operator's click on "Take control" takes it over."""
    import websockets

    protos = list(ws.scope.get("subprotocols") or [])
    try:
        up = await websockets.connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=protos or None,  # type: ignore[arg-type]
            max_size=None,
            compression=None,
            open_timeout=5,
            close_timeout=1,  # a browser that went away must not hold the proxy's cleanup for 10 s
        )
    except Exception as exc:  # noqa: BLE001
        await ws.close(code=1011, reason=f"UI backend unavailable: {type(exc).__name__}")
        return
    await ws.accept(subprotocol=up.subprotocol)

    async def client_to_viser() -> None:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            if data is None:
                data = msg.get("text")
            if data is None:
                continue
            if len(data) > max_bytes:  # oversize: drop it (viser's client messages are small)
                continue
            if viewer or (lock is not None and cid is not None and not lock.holds(cid)):
                if not viewer and lock is not None and cid is not None and is_gui_click(data, takeover_uuid):
                    lock.take_over(cid)
                    continue
                if not viewer_may_send(data):
                    continue
            await up.send(data)

    async def viser_to_client() -> None:
        async for m in up:
            if isinstance(m, bytes):
                await ws.send_bytes(m)
            else:
                await ws.send_text(m)

    tasks = [asyncio.create_task(client_to_viser()), asyncio.create_task(viser_to_client())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        # Shielded: when the server (or a test client) cancels this handler, the cancellation is
        # re-delivered at every await; the cleanup must still finish (bounded by close_timeout).
        with anyio.CancelScope(shield=True):
            await asyncio.gather(*tasks, return_exceptions=True)
            with contextlib.suppress(Exception):
                await up.close()
            with contextlib.suppress(Exception):
                await ws.close()
