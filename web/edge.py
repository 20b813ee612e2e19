"""The web front's edge: the first thing every HTTP request and websocket meets (pure ASGI).

In order, before any route runs and before any body is read:

1. **Host**: only names this server answers to (the address the connection arrived on, loopback
   names, this machine's host name, ``allowed_hosts``): a DNS-rebinding page gets 400.
2. **Who**: the credential (bearer, cookie, ``?token=`` on pages and websockets) is checked; a
   protected route without a valid one gets 401 (a websocket: close 4401) at once: the body, however
   long, is never read.
3. **Origin**: a websocket from a foreign Origin is closed (4403), and so is a cookie-authenticated
   state-changing request (403): same origin by default, ``allowed_origins`` for other cases (the
   teleop gateway also accepts the same host on the front's port, ``sibling_ports``).
4. **Rate**: one bucket per credential (operator, viewer) and one small bucket for everything
   unauthenticated, so a flood without a token cannot starve the operator; the operator's kill, land
   and disarm are never refused by a rate limit.
5. **Size**: the body is read here, counting the bytes actually received (chunked too), up to
   ``max_message_bytes`` (413) and within ``body_timeout_s`` (408), then handed to the route; a JSON
   body that is not UTF-8 text (or holds a NUL byte) gets 422 here.

Every response carries ``Referrer-Policy: no-referrer``, ``X-Content-Type-Options: nosniff`` and a
same-origin framing policy (and ``Strict-Transport-Security`` behind TLS).
"""

from __future__ import annotations

import asyncio
import ipaddress
import re
import socket
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from starlette.responses import JSONResponse

from pliant.server.jsonsafe import strict_dumps
from pliant.web.auth import Role, Tokens, identify

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: routes anybody may reach (the login page handles ``?token=`` itself)
PUBLIC = frozenset({"/", "/signin", "/api/health", "/favicon.ico"})
#: where ``?token=`` is accepted (pages a browser opens, websockets); the API wants a header or cookie
QUERY_TOKEN_OK = ("/", "/ui", "/docs", "/openapi.json", "/viser", "/ws/")
#: an operator's safety commands: never refused by a rate limit
NEVER_LIMITED = frozenset({"/api/vehicle/kill", "/api/vehicle/land", "/api/vehicle/disarm"})
UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})

SECURITY_HEADERS = [
    (b"referrer-policy", b"no-referrer"),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"SAMEORIGIN"),
]


class Bucket:
    """A token bucket: ``rate`` per second sustained, ``burst`` at once."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = rate, burst
        self.level, self.t = burst, time.monotonic()
        self.refused = 0

    def take(self) -> bool:
        now = time.monotonic()
        self.level = min(self.burst, self.level + (now - self.t) * self.rate)
        self.t = now
        if self.level < 1.0:
            self.refused += 1
            return False
        self.level -= 1.0
        return True


def _headers(scope: Scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in scope.get("headers", []):
        key = k.decode("latin-1").lower()
        if key not in out:  # the first occurrence wins (no header smuggling by repetition)
            out[key] = v.decode("latin-1")
    return out


_REG_NAME = re.compile(
    r"[a-z0-9_](?:[a-z0-9_-]{0,61}[a-z0-9_])?(?:\.[a-z0-9_](?:[a-z0-9_-]{0,61}[a-z0-9_])?)*\.?"
)


def host_name(host_header: str) -> str | None:
    """The host in a Host header, lower case, or None when the header is not exactly
    ``host[:port]`` (RFC 9110 7.2, RFC 3986 3.2.2): a DNS name or IPv4 address, or an IPv6 address
    in brackets (and only an IPv6 address in brackets), then at most a port 1-65535; no user info,
    no empty port, nothing trailing. A header that only *starts* with an allowed name
    (``127.0.0.1:1@evil.example``, ``[::1]x``, ``localhost:x``) is no name at all."""
    h = host_header.lower()
    if h.startswith("["):
        end = h.find("]")
        if end < 0:
            return None
        name, rest = h[1:end], h[end + 1 :]
        try:
            ipaddress.IPv6Address(name)
        except ValueError:
            return None
    else:
        name, sep, port = h.partition(":")
        rest = sep + port
        if not _REG_NAME.fullmatch(name):
            return None
    if rest:
        port = rest[1:]
        if rest[0] != ":" or not (port.isascii() and port.isdigit()) or len(port) > 5:
            return None
        if not 1 <= int(port) <= 65535:
            return None
    return name


class Edge:
    def __init__(
        self,
        app: ASGIApp,
        tokens: Tokens,
        max_body_bytes: int,
        rate_per_s: float,
        anon_rate_per_s: float,
        allowed_hosts: list[str],
        allowed_origins: list[str],
        body_timeout_s: float = 10.0,
        hsts: bool = False,
        sibling_ports: tuple[int, ...] = (),
    ) -> None:
        self.app = app
        self.sibling_ports = sibling_ports
        self.tokens = tokens
        self.max_body = max_body_bytes
        self.body_timeout_s = body_timeout_s
        self.hsts = hsts
        self.buckets = {
            Role.OPERATOR: Bucket(rate_per_s, 2 * rate_per_s),
            Role.VIEWER: Bucket(rate_per_s, 2 * rate_per_s),
            None: Bucket(anon_rate_per_s, 2 * anon_rate_per_s),
        }
        me = socket.gethostname().lower()
        self.hosts = {"localhost", "127.0.0.1", "::1", me, f"{me}.local", socket.getfqdn().lower()}
        self.hosts |= {h.lower() for h in allowed_hosts}
        self.any_host = "*" in allowed_hosts
        self.origins = {o.rstrip("/").lower() for o in allowed_origins}

    # --- checks -------------------------------------------------------------------------------

    def host_ok(self, scope: Scope, headers: dict[str, str]) -> bool:
        name = host_name(headers.get("host", ""))
        if name is None:
            return False  # malformed: refused even where any name is allowed
        if self.any_host:
            return True
        server = scope.get("server")
        return name in self.hosts or (server is not None and name == str(server[0]).lower())

    def origin_ok(self, scope: Scope, headers: dict[str, str]) -> bool:
        origin = headers.get("origin")
        if origin is None:
            return True  # not a browser (browsers always send Origin on websockets and unsafe requests)
        o = origin.rstrip("/").lower()
        if o in self.origins:
            return True
        raw = str(scope.get("scheme") or "http")
        scheme = {"ws": "http", "wss": "https"}.get(raw, raw)
        host = headers.get("host", "").lower()
        if o == f"{scheme}://{host}":
            return True
        if self.sibling_ports:  # the same host on a sibling port (the teleop gateway's front)
            name = host[: host.rfind(":")] if host.rfind(":") > host.rfind("]") else host
            default = {"http": 80, "https": 443}.get(scheme)
            for p in self.sibling_ports:
                if o == (f"{scheme}://{name}" if p == default else f"{scheme}://{name}:{p}"):
                    return True
        return False

    # --- ASGI ---------------------------------------------------------------------------------

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind == "http":
            await self._http(scope, receive, send)
        elif kind == "websocket":
            await self._websocket(scope, receive, send)
        else:
            await self.app(scope, receive, send)

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        headers = _headers(scope)

        async def close(code: int, reason: str) -> None:
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": code, "reason": reason})

        if not self.host_ok(scope, headers):
            return await close(4400, "unknown Host")
        if not self.origin_ok(scope, headers):
            return await close(4403, "foreign Origin")
        role, how = identify(self.tokens, headers, scope.get("query_string", b""), allow_query=True)
        if role is None:
            return await close(4401, "missing or wrong token")
        scope.setdefault("state", {})["pliant_role"] = role
        await self.app(scope, receive, send)

    async def _http(self, scope: Scope, receive: Receive, send: Send) -> None:
        headers = _headers(scope)
        path: str = scope.get("path", "")
        method: str = scope.get("method", "GET")
        send = self._with_headers(send)
        refusal = scope.get("state", {}).get("pliant_admission")
        if refusal:  # over its pool's cap (web/protocol.py): answered before anything else
            return await _reply(send, 503, {"detail": refusal}, [(b"retry-after", b"1")])
        if not self.host_ok(scope, headers):
            return await _reply(send, 400, {"detail": "unknown Host: use the address pliant printed"})
        allow_query = path == "/" or any(path.startswith(p) for p in QUERY_TOKEN_OK[1:])
        role, how = identify(self.tokens, headers, scope.get("query_string", b""), allow_query=allow_query)
        if role is None and path not in PUBLIC:
            return await _reply(send, 401, {"detail": "missing or wrong token (send 'Authorization: Bearer <token>')"},
                                [(b"www-authenticate", b"Bearer")])  # fmt: skip
        if how == "cookie" and method in UNSAFE and not self.origin_ok(scope, headers):
            return await _reply(send, 403, {"detail": "foreign Origin"})
        exempt = role == Role.OPERATOR and path in NEVER_LIMITED
        if not exempt and (path.startswith("/api/") or role is None) and not self.buckets[role].take():
            return await _reply(
                send, 429, {"detail": "rate limit: too many requests"}, [(b"retry-after", b"1")]
            )
        scope.setdefault("state", {})["pliant_role"] = role
        scope["state"]["pliant_auth"] = how
        cl = headers.get("content-length")
        if cl is not None and (not cl.isdigit() or int(cl) > self.max_body):
            return await _reply(send, 413, {"detail": f"request body over {self.max_body} bytes"})
        try:
            body = await asyncio.wait_for(self._read_body(receive), self.body_timeout_s)
        except _TooLarge:
            return await _reply(send, 413, {"detail": f"request body over {self.max_body} bytes"})
        except TimeoutError:
            return await _reply(
                send, 408, {"detail": f"request body not received within {self.body_timeout_s:.0f} s"}
            )
        except _Disconnected:
            return
        if body and "json" in headers.get("content-type", "") and not _utf8_text(body):
            # JSON on the wire is UTF-8 (RFC 8259) and never holds a raw NUL; left to the framework,
            # such a body is guessed to be UTF-16 and answered 400 "error parsing the body"
            return await _reply(
                send, 422, {"detail": "malformed JSON: the body must be UTF-8 text without NUL bytes"}
            )
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _read_body(self, receive: Receive) -> bytes:
        chunks: list[bytes] = []
        n = 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                raise _Disconnected
            b = msg.get("body", b"")
            n += len(b)
            if n > self.max_body:
                raise _TooLarge
            chunks.append(b)
            if not msg.get("more_body", False):
                return b"".join(chunks)

    def _with_headers(self, send: Send) -> Send:
        extra = list(SECURITY_HEADERS)
        if self.hsts:
            extra.append((b"strict-transport-security", b"max-age=31536000"))

        async def wrapped(msg: Message) -> None:
            if msg["type"] == "http.response.start":
                have = {k.lower() for k, _ in msg.get("headers", [])}
                msg = dict(msg)
                msg["headers"] = list(msg.get("headers", [])) + [(k, v) for k, v in extra if k not in have]
            await send(msg)

        return wrapped


def _utf8_text(body: bytes) -> bool:
    if b"\x00" in body:
        return False
    try:
        body.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


class _TooLarge(Exception):
    pass


class _Disconnected(Exception):
    pass


class StrictJSONResponse(JSONResponse):
    """A JSON response that is always strict JSON: a non-finite number is written ``null``, where
    Starlette's JSONResponse raises (a 500) and ``json.dumps`` writes ``Infinity``, which no other
    parser reads. The default response class of the front and the gateway."""

    def render(self, content: Any) -> bytes:
        return strict_dumps(content).encode("utf-8")


async def _reply(
    send: Send, status: int, body: dict[str, Any], headers: list[tuple[bytes, bytes]] | None = None
) -> None:
    data = strict_dumps(body).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(data)).encode()),
                (b"cache-control", b"no-store"),
                (b"connection", b"close"),
                *(headers or []),
            ],  # fmt: skip
        }
    )
    await send({"type": "http.response.body", "body": data})


def install_edge(
    app: Any, settings: Any, tokens: Any, hsts: bool, sibling_ports: tuple[int, ...] = ()
) -> None:
    """Wrap ``app`` (the front's or the teleop gateway's) in the edge, configured from ``settings``."""
    app.add_middleware(
        Edge,
        tokens=tokens,
        max_body_bytes=settings.max_message_bytes,
        rate_per_s=settings.rate_limit_per_s,
        anon_rate_per_s=settings.anon_rate_limit_per_s,
        allowed_hosts=settings.allowed_hosts,
        allowed_origins=settings.allowed_origins,
        body_timeout_s=settings.body_timeout_s,
        hsts=hsts,
        sibling_ports=sibling_ports,
    )
