"""No unauthenticated path reaches viser: its own port answers only requests that carry a per-start
secret, which only this process's authenticating proxy knows.

viser 1.1.1 has no authentication and no Origin check: anything that reaches its port is a full
client (GUI updates, gizmo drags), and ``GET /`` there serves the whole UI. viser serves HTTP and its
websocket through ``websockets.asyncio.server.serve(..., process_request=...)`` inside
``viser/infra/_infra.py``; every request, the websocket upgrade included, passes through that hook
before anything else. The guard replaces the ``websockets`` name *in that module only* with a view of
the real module whose ``asyncio.server.serve`` wraps the hook: a request without the header
``X-Pliant-Proxy-Secret: <secret>`` (compared in constant time) gets 403 and nothing else. viser stays
bound to 127.0.0.1 as well.

This reaches into viser's internals, so it is pinned: :func:`start_guarded_viser` refuses any viser
version but :data:`PINNED_VISER` (pyproject.toml pins the same), and
``tests/integration/test_security.py`` connects to viser's port directly, without and with the
secret, so the suite fails the day the mechanism stops working.
"""

from __future__ import annotations

import contextlib
import hmac
import io
import secrets
import threading
from typing import Any

PINNED_VISER = "1.1.1"
HEADER = "X-Pliant-Proxy-Secret"

_lock = threading.Lock()
_construct = threading.Lock()  # one guarded server under construction at a time
_pending: list[str | None] = []  # the server being constructed: its secret (None: unguarded, replay)
_installed = False


class _View:
    """A module seen through a few replaced attributes; everything else is the real module's."""

    def __init__(self, real: Any, **overrides: Any) -> None:
        self._real = real
        self._overrides = overrides

    def __getattr__(self, name: str) -> Any:
        if name in self._overrides:
            return self._overrides[name]
        return getattr(self._real, name)


def _install() -> None:
    global _installed
    if _installed:
        return
    import viser

    if viser.__version__ != PINNED_VISER:
        raise RuntimeError(
            f"pliant's viser guard is written for viser {PINNED_VISER} (its internals), found {viser.__version__}: "
            f"install viser=={PINNED_VISER}"
        )
    import viser.infra._infra as infra
    import websockets
    import websockets.asyncio.server

    real_serve = websockets.asyncio.server.serve

    def serve(
        handler: Any, host: Any = None, port: Any = None, *, process_request: Any = None, **kw: Any
    ) -> Any:
        with _lock:
            # A server started some other way fails closed: a secret nobody knows.
            secret = _pending[-1] if _pending else secrets.token_urlsafe(32)
        if secret is None:
            return real_serve(handler, host, port, process_request=process_request, **kw)
        key = secret.encode()

        def guarded(connection: Any, request: Any) -> Any:
            given = request.headers.get(HEADER, "")
            if not hmac.compare_digest(given.encode(), key):
                return connection.respond(403, "forbidden: reach the UI through pliant's address\n")
            return process_request(connection, request) if process_request is not None else None

        return real_serve(handler, host, port, process_request=guarded, **kw)

    server_view = _View(websockets.asyncio.server, serve=serve)
    infra.websockets = _View(websockets, asyncio=_View(websockets.asyncio, server=server_view))  # type: ignore[assignment]
    _installed = True


def start_guarded_viser(port: int = 0) -> tuple[Any, str]:
    """A :class:`viser.ViserServer` on 127.0.0.1 that answers only the proxy; returns (server, secret)."""
    secret = secrets.token_urlsafe(32)
    return _start(port, secret), secret


def start_unguarded_viser(port: int = 0) -> Any:
    """A plain viser server on 127.0.0.1, for ``pliant replay`` only (a read-only view, inert controls)."""
    return _start(port, None)


def _start(port: int, secret: str | None) -> Any:
    import viser

    with _construct:
        with _lock:
            _install()
            _pending.append(secret)
        try:
            # viser prints its own banner with its loopback URL; the operator must only see the
            # authenticated URL that `pliant serve` prints, so the banner is swallowed.
            with contextlib.redirect_stdout(io.StringIO()):
                server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        finally:
            with _lock:
                _pending.pop()
    return server
