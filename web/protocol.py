"""uvicorn's HTTP/1.1 protocol with admission: who may hold a connection, decided before any work.

uvicorn 0.58 starts no timer when a connection opens, nor while a request's headers arrive, and caps
nothing (``limit_concurrency`` only answers 503 to new *requests*). Refusing a request at the edge
(:mod:`pliant.web.edge`) still costs a connection, so one shared cap let anybody crowd the operator
out: slowloris connections (headers never finished) from six addresses, or 64 viewer streams from
the operator's own address, and the operator's new requests were refused. So every connection is in
one **pool**, by what it has shown (:class:`Admission`, one per server):

* **anonymous**: every connection until a request's headers carry a valid credential, and any
  that never does. A pool of its own, small (``anon_max_connections``, ``anon_max_per_client`` per
  address), with a short deadline: a request's headers within ``anon_header_timeout_s`` of the
  connection opening or of the previous response. Full, it takes the newest and closes its oldest
  waiting connection (of that address when the address is over its share) once that one has had
  ``anon_grace_s``: a new connection (the operator's, before it has said who it is) always gets its
  chance to send its headers, and slowloris connections push out only each other;
* **operator** (the operator token): a lane of its own (``operator_max_connections``) that nothing
  else can fill; its connections are never closed to make room;
* **viewer** (the viewer token): its own caps, for the credential (``viewer_max_connections``) and
  per address (``viewer_max_per_client``); over them a request is answered 503 and its connection
  closed, a websocket upgrade refused before it is upgraded.

The credential is read here from the request's headers with the edge's own
:func:`~pliant.web.auth.identify` (the edge then checks it again with the path's rules); a refusal is
handed to the edge in the request's scope (``pliant_admission``), which answers it. Authenticated
connections keep the longer ``header_timeout_s``; idle keep-alive connections are closed by
uvicorn's ``timeout_keep_alive``; bodies are bounded in time by the edge. Upgraded websockets leave
this protocol (uvicorn hands them to its websocket protocol) but stay counted in their pool until
they close.
"""

from __future__ import annotations

import asyncio
import json
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from typing import Any, ClassVar

from uvicorn.protocols.http.h11_impl import H11Protocol

from pliant.web.auth import Role, Tokens, identify

ANON = "anonymous"


@dataclass
class Limits:
    """The pools' sizes and deadlines (from the settings of the same names)."""

    anon_max_connections: int = 64
    anon_max_per_client: int = 16
    anon_header_timeout_s: float = 2.0
    anon_grace_s: float = 0.5
    anon_burst_max: int = 1024
    header_timeout_s: float = 10.0
    operator_max_connections: int = 64
    viewer_max_connections: int = 64
    viewer_max_per_client: int = 16


@dataclass
class Counts:
    """What admission did (``GET /api/diagnostics/admission``)."""

    evicted: int = 0  # anonymous connections closed to make room for a newer one
    timed_out: int = 0  # connections whose headers did not come in time
    refused_viewer: int = 0  # viewer requests over the viewer caps
    refused_operator: int = 0  # operator requests over the operator lane
    admitted: Counter[str] = field(default_factory=Counter)  # requests admitted, by pool


class Admission:
    """The pools of one server (front or gateway). Used from its event loop only."""

    def __init__(self, limits: Limits, tokens: Tokens | None = None) -> None:
        self.limits = limits
        self.tokens = tokens  # None: no credential is ever recognised (everything is anonymous)
        self.anon: OrderedDict[GuardedH11Protocol, None] = OrderedDict()  # oldest first
        self.anon_by_addr: dict[str, OrderedDict[GuardedH11Protocol, None]] = {}
        self.by_pool: Counter[str] = Counter()  # open connections per pool (anonymous included)
        self.viewer_by_addr: Counter[str] = Counter()
        self.counts = Counts()

    # --- bookkeeping ------------------------------------------------------------------------------

    def enter_anon(self, c: GuardedH11Protocol) -> None:
        self.anon[c] = None
        self.anon_by_addr.setdefault(c.peer, OrderedDict())[c] = None
        self.by_pool[ANON] += 1
        mine = self.anon_by_addr[c.peer]
        if len(mine) > self.limits.anon_max_per_client:
            self._evict_oldest(mine, c)
        if len(self.anon) > self.limits.anon_max_connections:
            self._evict_oldest(self.anon, c)

    def _evict_oldest(self, pool: OrderedDict[GuardedH11Protocol, None], newest: GuardedH11Protocol) -> None:
        """Close the oldest connection of ``pool`` that waits for its headers and has had its grace
        (a burst of connections is accepted before any of them is read: the newest must not push
        out one whose headers are already on their way), or, beyond ``anon_burst_max``, the
        oldest whatever its age."""
        lim = self.limits
        t_grace = newest.t_open - lim.anon_grace_s
        hard = len(self.anon) > lim.anon_burst_max
        for old in pool:
            if old is newest or old.busy:
                continue
            if old.t_open > t_grace and not hard:
                return  # the rest are younger still: the pool stays over its size for now
            self.counts.evicted += 1
            self.leave(old)
            old.transport.close()
            return

    def leave(self, c: GuardedH11Protocol) -> None:
        """``c`` leaves its pool (it closed, or it moves to another)."""
        pool, c.pool = c.pool, ""
        if not pool:
            return
        self.by_pool[pool] -= 1
        if pool == ANON:
            self.anon.pop(c, None)
            mine = self.anon_by_addr.get(c.peer)
            if mine is not None:
                mine.pop(c, None)
                if not mine:
                    del self.anon_by_addr[c.peer]
        elif pool == Role.VIEWER:
            self.viewer_by_addr[c.peer] -= 1
            if self.viewer_by_addr[c.peer] <= 0:
                del self.viewer_by_addr[c.peer]

    def admit(self, c: GuardedH11Protocol, role: Role | None) -> str:
        """A request's headers are in: the connection's pool for ``role``. "" when admitted, else why
        not (the edge answers 503 with it and the connection closes)."""
        want = ANON if role is None else str(role)
        if want == c.pool:
            self.counts.admitted[want] += 1
            return ""
        lim = self.limits
        if role == Role.OPERATOR and self.by_pool[Role.OPERATOR] >= lim.operator_max_connections:
            self.counts.refused_operator += 1
            return f"the operator's connections are at their cap ({lim.operator_max_connections}): close some"
        if role == Role.VIEWER:
            if self.by_pool[Role.VIEWER] >= lim.viewer_max_connections:
                self.counts.refused_viewer += 1
                return f"viewer connections are at their cap ({lim.viewer_max_connections}): try again later"
            if self.viewer_by_addr[c.peer] >= lim.viewer_max_per_client:
                self.counts.refused_viewer += 1
                return (f"viewer connections from {c.peer} are at their cap ({lim.viewer_max_per_client}): "
                        "try again later")  # fmt: skip
        self.leave(c)
        c.pool = want
        self.by_pool[want] += 1
        self.counts.admitted[want] += 1
        if role is None:
            self.anon[c] = None
            self.anon_by_addr.setdefault(c.peer, OrderedDict())[c] = None
        elif role == Role.VIEWER:
            self.viewer_by_addr[c.peer] += 1
        return ""

    def view(self) -> dict[str, Any]:
        c = self.counts
        return {
            "open": {p: n for p, n in self.by_pool.items() if n},
            "evicted": c.evicted,
            "timed_out": c.timed_out,
            "refused_viewer": c.refused_viewer,
            "refused_operator": c.refused_operator,
            "admitted": dict(c.admitted),
            "limits": self.limits.__dict__,
        }


class GuardedH11Protocol(H11Protocol):
    admission: ClassVar[Admission]

    @classmethod
    def configured(cls, admission: Admission) -> type[GuardedH11Protocol]:
        """A subclass for one server's pools (so tests can run several servers in one process)."""
        return type("GuardedH11Protocol", (cls,), {"admission": admission})

    # uvicorn assigns ``self.scope`` once a request's headers are parsed, before it upgrades the
    # connection or starts the app: the moment to admit it, whichever path parsed it.
    @property
    def scope(self) -> Any:
        return self._scope

    @scope.setter
    def scope(self, scope: Any) -> None:
        self._scope = scope
        if scope is not None:  # (None: uvicorn's __init__)
            self._on_headers(scope)

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._header_timer: asyncio.TimerHandle | None = None
        self.peer = self.client[0] if self.client else "?"
        self.t_open = self.loop.time()
        self.pool = ANON
        self.refusal = ""
        self.admission.enter_anon(self)
        if not transport.is_closing():
            self._arm_header_timer()

    @property
    def busy(self) -> bool:
        """Serving a request (not waiting for one)."""
        return getattr(self, "cycle", None) is not None and not self.cycle.response_complete

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        self.admission.leave(self)
        super().connection_lost(exc)

    def _on_headers(self, scope: dict[str, Any]) -> None:
        self._cancel_header_timer()  # a request's headers are complete: it is being served
        adm = self.admission
        role = None
        if adm.tokens is not None:
            headers: dict[str, str] = {}
            for k, v in scope.get("headers", []):
                headers.setdefault(k.decode("latin-1").lower(), v.decode("latin-1"))
            role, _ = identify(adm.tokens, headers, scope.get("query_string", b""), allow_query=True)
        self.refusal = adm.admit(self, role)
        if self.refusal:
            scope.setdefault("state", {})["pliant_admission"] = self.refusal

    def handle_websocket_upgrade(self, event: Any) -> None:
        if self.refusal:  # over its pool's cap: refused before it is upgraded
            body = json.dumps({"detail": self.refusal}).encode()
            self.transport.write(
                b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\n"
                b"connection: close\r\nretry-after: 1\r\ncontent-length: %d\r\n\r\n%s" % (len(body), body)
            )
            self.transport.close()
            return
        # It leaves this protocol (uvicorn's websocket protocol takes the transport) but stays in its
        # pool until the websocket closes.
        self._cancel_header_timer()
        super().handle_websocket_upgrade(event)
        ws = self.transport.get_protocol()
        lost = ws.connection_lost
        adm = self.admission

        def connection_lost(exc: Exception | None) -> None:
            adm.leave(self)
            lost(exc)

        ws.connection_lost = connection_lost  # type: ignore[method-assign]

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing() and not self.busy:
            self._arm_header_timer()  # the next request's headers must come in time too

    def _arm_header_timer(self) -> None:
        self._cancel_header_timer()
        lim = self.admission.limits
        t = lim.anon_header_timeout_s if self.pool == ANON else lim.header_timeout_s
        self._header_timer = self.loop.call_later(t, self._header_timeout)

    def _cancel_header_timer(self) -> None:
        t = getattr(self, "_header_timer", None)
        if t is not None:
            t.cancel()
            self._header_timer = None

    def _header_timeout(self) -> None:
        self._header_timer = None
        if not self.busy:
            self.admission.counts.timed_out += 1
            self.transport.close()


def limits_of(settings: Any) -> Limits:
    s = settings
    return Limits(
        anon_max_connections=s.anon_max_connections,
        anon_max_per_client=s.anon_max_per_client,
        anon_header_timeout_s=s.anon_header_timeout_s,
        anon_grace_s=s.anon_grace_s,
        anon_burst_max=s.anon_burst_max,
        header_timeout_s=s.header_timeout_s,
        operator_max_connections=s.operator_max_connections,
        viewer_max_connections=s.viewer_max_connections,
        viewer_max_per_client=s.viewer_max_per_client,
    )


def uvicorn_options(settings: Any, admission: Admission | None = None) -> dict[str, Any]:
    """The uvicorn.Config options of a web process (``pliant serve``'s and embedded servers).
    ``admission``: the pools (the app's ``state.admission``; without one, nothing is recognised
    as authenticated and every connection is in the anonymous pool)."""
    tls = {"ssl_certfile": settings.tls_cert, "ssl_keyfile": settings.tls_key} if settings.tls else {}
    return {
        **tls,
        "http": GuardedH11Protocol.configured(admission or Admission(limits_of(settings))),
        "timeout_keep_alive": int(max(1, settings.idle_timeout_s)),
        "ws_max_size": settings.max_message_bytes,
        "ws_per_message_deflate": False,  # state JSON is small and viser frames are zstd already
        "ws_ping_interval": 20.0,
        "ws_ping_timeout": 20.0,
        "log_level": "warning",
        "access_log": False,
    }
