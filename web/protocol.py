"""uvicorn's HTTP/1.1 protocol with the timeouts and caps a robot's web front needs.

uvicorn 0.57 starts no timer when a connection opens, nor while a request's headers arrive, so a
client that connects and says nothing (idle) or sends its headers a byte at a time (slowloris) holds a
connection for as long as it likes; nor does it cap connections (``limit_concurrency`` only answers
503 to new *requests*). This protocol class (``uvicorn.Config(http=GuardedH11Protocol)``) adds:

* a **header timeout**: a request's headers must be complete within ``header_timeout_s`` of the
  connection opening or of the previous response (keep-alive); otherwise the connection is closed;
* a **connection cap**: beyond ``max_connections`` open HTTP connections, or
  ``max_connections_per_client`` from one address, a new connection is closed at once.

Idle keep-alive connections are closed by uvicorn's own ``timeout_keep_alive``; bodies are bounded
in time by the edge (:mod:`pliant.web.edge`). Upgraded websockets leave this protocol (uvicorn hands
them to its websocket protocol) and are authenticated at the handshake.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from typing import Any, ClassVar

from uvicorn.protocols.http.h11_impl import H11Protocol


class GuardedH11Protocol(H11Protocol):
    header_timeout_s: ClassVar[float] = 10.0
    max_connections: ClassVar[int] = 256
    max_connections_per_client: ClassVar[int] = 64
    per_client: ClassVar[Counter[str]] = Counter()
    refused: ClassVar[int] = 0
    timed_out: ClassVar[int] = 0

    @classmethod
    def configured(
        cls, header_timeout_s: float, max_connections: int, max_per_client: int
    ) -> type[GuardedH11Protocol]:
        """A subclass with these limits (one per server, so tests can run several)."""
        return type(
            "GuardedH11Protocol",
            (cls,),
            {
                "header_timeout_s": header_timeout_s,
                "max_connections": max_connections,
                "max_connections_per_client": max_per_client,
                "per_client": Counter(),
            },
        )

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._header_timer: asyncio.TimerHandle | None = None
        self._peer = self.client[0] if self.client else "?"
        self.per_client[self._peer] += 1
        self._counted = True
        if (
            len(self.connections) > self.max_connections
            or self.per_client[self._peer] > self.max_connections_per_client
        ):
            type(self).refused += 1
            transport.close()
            return
        self._arm_header_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        self._release()
        super().connection_lost(exc)

    def _release(self) -> None:
        if getattr(self, "_counted", False):
            self._counted = False
            self.per_client[self._peer] -= 1
            if self.per_client[self._peer] <= 0:
                del self.per_client[self._peer]

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self.cycle is not None and not self.cycle.response_complete:
            self._cancel_header_timer()  # a request's headers are complete: it is being served

    def handle_websocket_upgrade(self, event: Any) -> None:
        # uvicorn upgrades before it starts a request cycle, so the header timer armed for this
        # request would close the websocket header_timeout_s later: an upgraded connection is being
        # served. It leaves this protocol (uvicorn's websocket protocol takes the transport), so its
        # per-address count is released when the websocket closes, not never.
        self._cancel_header_timer()
        super().handle_websocket_upgrade(event)
        ws = self.transport.get_protocol()
        lost = ws.connection_lost

        def connection_lost(exc: Exception | None) -> None:
            self._release()
            lost(exc)

        ws.connection_lost = connection_lost  # type: ignore[method-assign]

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm_header_timer()  # the next request's headers must come in time too

    def _arm_header_timer(self) -> None:
        self._cancel_header_timer()
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._header_timeout)

    def _cancel_header_timer(self) -> None:
        t = getattr(self, "_header_timer", None)
        if t is not None:
            t.cancel()
            self._header_timer = None

    def _header_timeout(self) -> None:
        self._header_timer = None
        if self.cycle is None or self.cycle.response_complete:
            type(self).timed_out += 1
            self.transport.close()


def uvicorn_options(settings: Any) -> dict[str, Any]:
    """The uvicorn.Config options of the web front (both ``pliant serve`` and embedded servers)."""
    tls = {"ssl_certfile": settings.tls_cert, "ssl_keyfile": settings.tls_key} if settings.tls else {}
    return {
        **tls,
        "http": GuardedH11Protocol.configured(
            settings.header_timeout_s, settings.max_connections, settings.max_connections_per_client
        ),
        "timeout_keep_alive": int(max(1, settings.idle_timeout_s)),
        "ws_max_size": settings.max_message_bytes,
        "ws_per_message_deflate": False,  # state JSON is small and viser frames are zstd already
        "ws_ping_interval": 20.0,
        "ws_ping_timeout": 20.0,
        "log_level": "warning",
        "access_log": False,
    }
