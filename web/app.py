"""FastAPI app factory and lifespan of the web front: the API, the operator UI, missions.

The front holds no robot state: it talks to the flight core through one channel
(:class:`~pliant.web.link.CoreLink`). In ``pliant serve`` the core is another process; for tests,
notebooks and benchmarks (:func:`create_app` without a link) the lifespan starts a
:class:`~pliant.server.core.FlightCore` in this process, on the same channel.

The UI: ``/`` is the operator console (web/operator_console.py, files in web/console/), a page of
our own that draws the status bar, alerts, controls, teleop and plots from ``/ws/state`` and the
HTTP API, and embeds the 3D view: viser, which runs its own HTTP/websocket server on loopback only
and is reached through this app. ``/ui`` serves viser's bundled client pointed (``?websocket=``) at
``/viser``, a websocket proxy that checks the credential before it connects upstream, joins the
console page's operator session (``?session=N`` and that session's cookie, :data:`VIEW_COOKIE`, or
``?session_key=``) and holds the operator lock for the 3D view.
Nothing but ``/api/health`` and the sign-in page answers without the token.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import anyio
from fastapi import FastAPI, HTTPException, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

from pliant.control.params import default_params, load_params
from pliant.server import messages as m
from pliant.server.settings import Settings
from pliant.web.api import (
    RefusedError,
    make_router,
    make_teleop_router,
    make_ws_router,
    refused_handler,
    validation_error_handler,
)
from pliant.web.arrival import ArrivalClock
from pliant.web.auth import COOKIE, VIEWER_ALLOWED_VISER_MESSAGES, Role, Tokens
from pliant.web.commands import Commands
from pliant.web.edge import PUBLIC, StrictJSONResponse, install_edge
from pliant.web.foxglove_live import FoxgloveFeed, make_foxglove_router
from pliant.web.link import CoreLink
from pliant.web.missions import MissionRunner
from pliant.web.operator_console import (
    console_config,
    console_csp,
    console_page,
    make_console_router,
)
from pliant.web.pages import PageSessions
from pliant.web.protocol import Admission, limits_of
from pliant.web.viser_guard import HEADER

log = logging.getLogger("pliant")


class _RedactToken(logging.Filter):
    """Tokens never reach a log line (uvicorn's access log prints query strings)."""

    _re = re.compile(r"((?:session_key|token)=)[^&\s\"']+", re.IGNORECASE)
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
    backends: Any = None,
    link: CoreLink | None = None,
    tls: bool = False,
) -> FastAPI:
    """The web front's app.

    With ``link`` (``pliant serve``'s front process) it serves the flight core at the other end of
    the link, with the core's tokens. Without it, the lifespan starts a flight core in this process
    (tests, notebooks, benchmarks) from ``settings`` and ``backends`` (already opened, or built from
    the settings); ``token``/``viewer_token`` override the settings' (or are generated)."""
    s = settings or Settings()
    if link is not None:
        assert link.welcome is not None, "start the link first"
        tokens = Tokens(link.welcome.operator_token, link.welcome.viewer_token)
    else:
        tokens = Tokens(token or s.resolved_token()[0], viewer_token or s.viewer_token)
    params = load_params(s.params) if s.params else default_params()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        install_log_redaction()
        core = None
        lk = link
        if lk is None:
            from pliant.server.channel import Channel
            from pliant.server.core import FlightCore

            core = FlightCore(s, params, tokens.operator, tokens.viewer, backends, supervise_front=False)
            core_end, front_end = Channel.pair()
            core.attach(core_end)
            core.start()
            lk = CoreLink(front_end)
            await asyncio.to_thread(lk.start)
            await asyncio.to_thread(lk.wait_snapshot, 0, 5.0)
        app.state.core = core  # in-process only: tests may look inside
        app.state.link = lk
        app.state.pages = PageSessions(lk, asyncio.get_running_loop())
        assert lk.welcome is not None
        app.state.teleop_port = lk.welcome.teleop_port
        # The HTTP API's principal: the operator credential's script session (a request carrying a
        # console's session key acts as that console instead: web/api.py)
        o = await lk.call(m.OpenSession, label="script (HTTP)", role="script")
        if not o.ok:
            raise RuntimeError(f"the flight core refused the web front's script principal: {o.message}")
        commands = Commands(lk, s, params, session=int(o.applied.session or 0))
        app.state.commands = commands
        app.state.alerts = lk.alerts
        app.state.missions = MissionRunner(commands.with_origin("mission"), s.state_dir or None)
        beat = asyncio.get_running_loop().create_task(lk.beat_forever())
        app.state.arrival = ArrivalClock()
        app.state.foxglove = FoxgloveFeed(lk, params)  # the live feed in Foxglove (/ws/foxglove)
        app.state.ui = None
        if s.ui:
            # the 3D view in a process of its own (web/view_process.py): viser's per-browser
            # serialisation off this interpreter, the operator's requests never waiting on it
            from pliant.web.view_process import ViewProcess

            def latest_json(link: CoreLink = lk) -> tuple[int, bytes]:
                return link.snapshot().seq, link.snapshot_json()

            app.state.ui = await asyncio.to_thread(
                ViewProcess, commands.with_origin("ui"), latest_json, s.params or "", s.viser_port
            )
        ticking = asyncio.get_running_loop().create_task(app.state.arrival.run())  # serving from here
        lk.ready()
        try:
            yield
        finally:
            beat.cancel()
            ticking.cancel()
            await app.state.missions.stop()
            if app.state.ui is not None:
                app.state.ui.stop()
            if core is not None:
                lk.close()
                await asyncio.to_thread(core.stop)
            log.info("web front stopped: UI and missions shut down")
            if s.announce_stop and core is not None:
                print("pliant: stopped cleanly", flush=True)

    app = FastAPI(
        docs_url=None,
        openapi_url=None,
        title="pliant",
        version=__import__("pliant").__version__,
        lifespan=lifespan,
        default_response_class=StrictJSONResponse,
        description="Ground control for the overactuated aerial manipulator with an origami delta arm. "
        "All routes except /api/health need `Authorization: Bearer <token>`.",
    )
    app.state.settings = s
    app.state.params = params
    app.state.token = tokens.operator
    app.state.teleop_port = 0  # the teleop gateway's port, from the core's welcome (0: none)
    console_cfg = console_config(s, params)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(RefusedError, refused_handler)
    app.state.tokens = tokens
    app.state.admission = Admission(limits_of(s), tokens)  # the connection pools (web/protocol.py)
    app.include_router(make_router(tokens))
    app.include_router(make_ws_router(tokens))
    app.include_router(make_teleop_router())
    app.include_router(make_console_router())
    app.include_router(make_foxglove_router())
    # The edge (host, credential, Origin, rate and size checks) wraps everything, before any body.
    install_edge(app, s, tokens, hsts=tls)

    def role(request: Request) -> Role | None:
        return request.scope.get("state", {}).get("pliant_role")

    @app.get("/api/routes", tags=["diagnostics"])
    def routes(request: Request) -> list[dict[str, Any]]:
        """Every route this server answers, HTTP and websocket, with the role each needs."""
        out: list[dict[str, Any]] = []

        def walk(rts: Any, prefix: str) -> None:
            for rt in rts:
                sub = getattr(rt, "original_router", None)  # an included router (FastAPI >= 0.16x)
                if sub is not None:
                    ctx = getattr(rt, "include_context", None)
                    walk(sub.routes, prefix + (getattr(ctx, "prefix", "") or ""))
                    continue
                path = prefix + getattr(rt, "path", "")
                if "WebSocket" in type(rt).__name__:
                    out.append({"kind": "websocket", "path": path, "methods": []})
                else:
                    out.append(
                        {"kind": "http", "path": path, "methods": sorted(getattr(rt, "methods", None) or [])}
                    )

        walk(app.routes, "")
        for o in out:
            o["needs"] = "nothing" if o["path"] in PUBLIC else "a token"
        return out

    @app.get("/api/diagnostics/admission", tags=["diagnostics"])
    def admission(request: Request) -> dict[str, Any]:
        """The connection pools (web/protocol.py): open connections per pool, anonymous ones closed
        to make room, timed out, viewer and operator requests refused over their caps."""
        return request.app.state.admission.view()

    @app.get("/api/diagnostics/front", tags=["diagnostics"])
    def front_stats(request: Request) -> dict[str, Any]:
        """The web front's own figures since the last reset: its event loop's longest stall (the
        heartbeat's lateness: the core holds the robot after ``operator_hold_s`` of it), and the
        garbage collector's longest pause and pauses over 50 ms (every thread stops for them);
        the 3D view's process (its pid, 0 without one, and how often it was started again)."""
        ui_ = request.app.state.ui
        return {
            "loop_stall_max_ms": 1e3 * getattr(request.app.state.link, "worst_loop_lag_s", 0.0),
            "gc_pause_max_ms": 1e3 * _GC.worst_s,
            "gc_pauses_over_50ms": _GC.over_50ms,
            "view_pid": getattr(ui_, "pid", 0),
            "view_restarts": getattr(ui_, "restarts", 0),
        }

    @app.post("/api/diagnostics/front/reset", tags=["diagnostics"])
    def front_stats_reset(request: Request) -> dict[str, Any]:
        """The front's figures afresh (for a benchmark's next scenario). Operator only."""
        if role(request) != Role.OPERATOR:
            raise HTTPException(403, "viewers can watch but not command: use the operator token")
        request.app.state.link.worst_loop_lag_s = 0.0
        _GC.worst_s, _GC.over_50ms = 0.0, 0
        return {"ok": True}

    @app.get("/openapi.json", include_in_schema=False)
    def openapi(request: Request) -> Response:
        return JSONResponse(openapi_with_snapshot(app))

    @app.get("/docs", include_in_schema=False)
    def docs(request: Request) -> Response:
        from fastapi.openapi.docs import get_swagger_ui_html

        return get_swagger_ui_html(openapi_url="/openapi.json", title="pliant API")

    @app.get("/", include_in_schema=False)
    def root(request: Request) -> Response:
        """``/?token=…`` signs this browser in (a cookie) and sends it on without the token in the
        address bar; with the cookie, the operator page."""
        r = role(request)
        how = request.scope.get("state", {}).get("pliant_auth")
        if r is None:
            return HTMLResponse(_SIGN_IN_PAGE, status_code=401, headers={"Cache-Control": "no-store"})
        if how == "query":
            resp = RedirectResponse("/", status_code=303)
            resp.set_cookie(
                COOKIE, tokens.cookie_for(r), httponly=True, samesite="strict", secure=tls, path="/"
            )
            resp.headers["Cache-Control"] = "no-store"
            return resp
        port = request.app.state.teleop_port
        cfg = dict(console_cfg, teleop_port=port)
        return HTMLResponse(
            console_page(r, cfg),
            headers={"Cache-Control": "no-store", "Content-Security-Policy": console_csp(request, port)},
        )

    @app.post("/signin", include_in_schema=False)
    async def signin(request: Request) -> Response:
        """The sign-in form: the token in a request body, never in a URL; sets the cookie."""
        import urllib.parse as up

        form = up.parse_qs((await request.body()).decode("utf-8", "replace"))
        given = (form.get("token") or [""])[0].strip()
        r = tokens.role(given)
        if r is None:
            return HTMLResponse(
                _SIGN_IN_PAGE.replace("<!--msg-->", "<p><b>Wrong token.</b></p>"), status_code=401
            )
        resp = RedirectResponse("/", status_code=303)
        resp.set_cookie(COOKIE, tokens.cookie_for(r), httponly=True, samesite="strict", secure=tls, path="/")
        return resp

    @app.get("/ui", include_in_schema=False)
    def ui(request: Request) -> Response:
        return HTMLResponse(_viser_index(), headers={"Cache-Control": "no-store"})

    @app.websocket("/viser")
    async def viser_proxy(ws: WebSocket) -> None:
        """The 3D view. ``?session=N`` with the cookie ``pliant_view_N`` holding the session key
        (the console page's way: no key in the URL that viser's panel shows) or ``?session_key=``
        (a script's) joins that page's operator session; an operator without one opens a session
        of its own (label ``browser``); a viewer has none. The lock is held here: see :func:`proxy_websocket`."""
        r = ws.scope["state"]["pliant_role"]
        ui_ = ws.app.state.ui
        if ui_ is None:
            await ws.close(code=4404, reason="UI disabled")
            return
        lk: CoreLink = ws.app.state.link
        pages: PageSessions = ws.app.state.pages
        key = ws.query_params.get("session_key") or ""
        if not key and (n := ws.query_params.get("session", "")).isdigit():
            # the console page's way: the key in a cookie of this session's own name, never in the
            # URL (viser's panel shows its websocket URL on screen)
            key = ws.cookies.get(f"{VIEW_COOKIE}{int(n)}", "")
        sid, own, ended = 0, False, None
        if r == Role.OPERATOR and key:
            sid = await pages.resolve(key)
            if not sid:
                await ws.close(code=4409, reason="this console's session has ended: reload the page")
                return
            ended = pages.attach(sid)
        elif r == Role.OPERATOR:
            o = await lk.call(m.OpenSession, label="browser", role="console")
            sid, own = (int(o.applied.session or 0) if o.ok else 0), True
        try:
            await proxy_websocket(ws, ui_.port, s.max_message_bytes, viewer=r == Role.VIEWER, link=lk, sid=sid,
                                  secret=ui_.proxy_secret, ui=ui_, pages=pages, ended=ended)  # fmt: skip
        finally:
            if ended is not None:
                pages.detach(sid, ended)
            if own and sid:
                lk.send(m.CloseSession(id=lk.next_id(), deadline=time.monotonic() + 5.0, session=sid))

    return app


class _GcPauses:
    """The garbage collector's pauses in this process (every thread stops for them): the longest, and
    how many exceeded 50 ms, since the last reset (``/api/diagnostics/front``)."""

    def __init__(self, clock: Any = time.perf_counter) -> None:
        self.worst_s = 0.0
        self.over_50ms = 0
        self._t0 = 0.0
        self._clock = clock

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = self._clock()
            return
        dt = self._clock() - self._t0
        self.worst_s = max(self.worst_s, dt)
        self.over_50ms += dt > 0.05


_GC = _GcPauses()


def install_gc_watch() -> None:
    import gc

    if _GC not in gc.callbacks:
        gc.callbacks.append(_GC)


def openapi_with_snapshot(app: FastAPI) -> dict[str, Any]:
    """FastAPI's OpenAPI document plus the snapshot's schema (msgspec structs, not pydantic)."""
    if app.openapi_schema is None:
        import msgspec

        doc = app.openapi()
        from pliant.server.topics import TOPICS
        from pliant.web.models import SCHEMAS

        _, components = msgspec.json.schema_components(
            [m.Snapshot, *TOPICS.values(), *SCHEMAS], ref_template="#/components/schemas/{name}"
        )
        schemas = doc.setdefault("components", {}).setdefault("schemas", {})
        schemas.update(components)
        # the teleop socket's frames (a WebSocket route: not in FastAPI's document by itself)
        from pliant.web.api import TeleopIn

        schemas["TeleopIn"] = TeleopIn.model_json_schema(ref_template="#/components/schemas/{model}")
        app.openapi_schema = doc
    return app.openapi_schema


def _holds(link: CoreLink | None, sid: int) -> bool:
    """Whether session ``sid`` holds control, as of the latest snapshot."""
    if link is None or not sid:
        return False
    try:
        return link.snapshot().control.holder == sid
    except Exception:  # noqa: BLE001 - no snapshot: nobody holds anything
        return False


_SIGN_IN_PAGE = """<!doctype html><meta charset="utf-8"><meta name="referrer" content="no-referrer">
<title>pliant: sign in</title><h1>pliant</h1>
<p>Open the address printed at start-up (it carries the token once; this browser then remembers it),
or enter the token:</p><!--msg-->
<form method="post" action="/signin"><input name="token" type="password" autocomplete="off" size="40">
<button type="submit">Sign in</button></form>"""


#: the console page's session key for its 3D view travels in the cookie ``pliant_view_<session>``
#: (path ``/viser``), set by the page: never in the websocket URL, which viser's panel shows
VIEW_COOKIE = "pliant_view_"


def _viser_index() -> str:
    import viser

    return (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text(encoding="utf-8")


async def proxy_websocket(
    ws: WebSocket,
    port: int,
    max_bytes: int,
    viewer: bool = False,
    link: CoreLink | None = None,
    sid: int = 0,
    secret: str = "",
    ui: Any = None,
    pages: PageSessions | None = None,
    ended: asyncio.Event | None = None,
) -> None:
    """Relay a browser websocket to viser on loopback, frame for frame, keeping the subprotocol.

    The upstream request names the connection's role and session (:data:`~pliant.web.ui.ROLE_HEADER`,
    :data:`~pliant.web.ui.SESSION_HEADER`), so the 3D view knows which browser is an operator's.
    From a viewer, and from an operator whose session does not hold control, only camera messages
    and clicks on view settings (``ui.view_uuids``: camera follow, reset view) go upstream; their
    GUI and gizmo frames are dropped, and an operator is told why, in its 3D view and on its
    console page (at most once a second). ``ended`` set: the page's session closed, so does this."""
    import msgspec
    import websockets

    from pliant.web.ui import ROLE_HEADER, SESSION_HEADER

    protos = list(ws.scope.get("subprotocols") or [])
    headers = {ROLE_HEADER: "viewer" if viewer else "operator", SESSION_HEADER: str(0 if viewer else sid)}
    if secret:
        headers[HEADER] = secret
    try:
        up = await websockets.connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=protos or None,
            additional_headers=headers,
            max_size=None,
            compression=None,
            open_timeout=5,
            close_timeout=1,  # a browser that went away must not hold the proxy's cleanup for 10 s
        )
    except Exception as exc:  # noqa: BLE001
        await ws.close(code=1011, reason=f"UI backend unavailable: {type(exc).__name__}")
        return
    await ws.accept(subprotocol=up.subprotocol)
    last_notice = 0.0

    def refuse(kind: str) -> None:
        nonlocal last_notice
        if viewer or not sid or kind not in _COMMAND_FRAMES:
            return
        now = time.monotonic()
        if now - last_notice < 1.0:
            return
        last_notice = now
        why = _refusal(link, sid)
        if ui is not None:
            ui.refused(sid, why)
        if pages is not None:
            pages.push(sid, m.PageNote(severity="warning", source="3D view", text=f"Refused: {why}"))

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
            if viewer or not _holds(link, sid):
                kind, uuid = _frame_kind(data, msgspec)
                view_only = kind == "GuiUpdateMessage" and ui is not None and uuid in ui.view_uuids
                if kind not in VIEWER_ALLOWED_VISER_MESSAGES and not view_only:
                    refuse(kind)
                    continue
            await up.send(data)

    async def viser_to_client() -> None:
        async for frame in up:
            if isinstance(frame, bytes):
                await ws.send_bytes(frame)
            else:
                await ws.send_text(frame)

    tasks: list[asyncio.Task[Any]] = [
        asyncio.create_task(client_to_viser()),
        asyncio.create_task(viser_to_client()),
    ]
    if ended is not None:
        tasks.append(asyncio.create_task(ended.wait()))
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
                if ended is not None and ended.is_set():
                    await ws.close(code=4409, reason="this console's session has ended: reload the page")
                else:
                    await ws.close()


#: viser frames that are a person commanding (a click, a gizmo drag): refused visibly when dropped
_COMMAND_FRAMES = frozenset(
    {"GuiUpdateMessage", "TransformControlsDragStartMessage", "TransformControlsUpdateMessage"}
)


def _frame_kind(data: bytes | str, msgspec: Any) -> tuple[str, str]:
    """(type, uuid) of a viser client frame ("" when it is not one)."""
    if isinstance(data, str):
        return "", ""
    try:
        msg = msgspec.msgpack.decode(data)
    except Exception:  # noqa: BLE001 - undecodable: dropped
        return "", ""
    if not isinstance(msg, dict):
        return "", ""
    kind, uuid = msg.get("type"), msg.get("uuid")
    return (kind if isinstance(kind, str) else ""), (uuid if isinstance(uuid, str) else "")


def _refusal(link: CoreLink | None, sid: int) -> str:
    try:
        c = link.snapshot().control if link is not None else None
    except Exception:  # noqa: BLE001
        c = None
    if c is None or not c.holder:
        return "nobody holds control: take control first (status bar)"
    return f"control is held by {c.label} #{c.holder}, not by this console: take control first (status bar)"
