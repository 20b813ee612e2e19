"""The Python client of pliant's API, for scripts and missions: :class:`Client` (blocking) and
:class:`AsyncClient` (asyncio), the same methods (a test compares them).

    from pliant import Client

    with Client("http://127.0.0.1:8000", token) as c:
        with c.flight(altitude_m=1.2):            # arms, takes off, waits; lands on exit or error
            c.set_stiffness(200)
            for s in c.stream_state(rate_hz=20):  # typed snapshots; reconnects across restarts
                print(s.contact.estimate_N)       # N, along the arm's axis
                break
        m = c.start_mission(doc)
        c.wait_mission(m.id)

**Typed.** The state is :class:`~pliant.server.messages.Snapshot` (attribute access; every field's
unit, frame and meaning in its description, the same text as the OpenAPI schema's); commands answer
a :class:`~pliant.web.models.CommandOutcome`, missions a :class:`~pliant.web.models.MissionStatus`.

**Errors are typed** (every one a :class:`PliantAPIError` with ``status``, ``message`` and, when the
flight core refused, ``refusal``: its kind, the protection in force, who holds control or landed):
:class:`Unauthorized` (401/403), :class:`NotFound` (404), :class:`Conflict` (409: not now),
:class:`InvalidRequest` (422, with ``fields``; NaN, infinity and non-numbers are refused by the client
before anything is sent), :class:`RateLimited` (429), :class:`Unavailable` (503: a device or the
flight core did not answer; not applied), :class:`ConnectionLost` (the server cannot be reached).

**Restarts.** Commands are never retried by the client (a retry could apply one twice); reads and
waits ride out a server restart for ``reconnect_s`` (default :data:`RECONNECT_S`, 60 s: a restart
on a slow machine takes up to half a minute). Streams reconnect for ever and report a restart as a
:class:`Restarted` event (the snapshot's ``boot_id`` changed), never as a silent gap.

**Kill, land and disarm travel on a connection kept for them** (:class:`_SafetyLane`): opened at the
client's first request, its sign-in (in the background: it never waits for the server), to the teleop
gateway's port when the server has one and it answers from here (a process of its own above the
front's priority, which serves these three too), else the main port; shown the token at once so the
server files it in the operator's lane (pliant.web.protocol), and kept alive with a
``GET /api/health`` every ``keepalive_s`` (below the server's idle close). So a KILL never waits for
a new connection to be accepted, however many anonymous or viewer connections crowd the server, nor
behind the front's viewers and scripts. If the gateway cannot be reached when one is sent, it goes to
the main port at once.
These three are the only commands sent again, once, if the kept connection turns out closed when
one is sent (each is idempotent: a second kill, land or disarm changes nothing).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import ssl
import threading
import time
import urllib.parse
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import httpx
import msgspec

from pliant.server.messages import Refusal, Snapshot
from pliant.server.topics import TOPICS, Topic
from pliant.web.models import CommandOutcome, Health, MissionLogRow, MissionStatus, Params

__all__ = [
    "AsyncClient",
    "AsyncTeleop",
    "Client",
    "CommandOutcome",
    "Conflict",
    "ConnectionLost",
    "Health",
    "InvalidRequest",
    "MissionLogRow",
    "MissionStatus",
    "NotFound",
    "Params",
    "PliantAPIError",
    "RateLimited",
    "Restarted",
    "Snapshot",
    "Teleop",
    "Unauthorized",
    "Unavailable",
]

log = logging.getLogger("pliant.client")

V3 = tuple[float, float, float] | list[float]
#: the state: the flight core's snapshot, typed (every field's unit and frame in its docstring)
State = Snapshot
T = TypeVar("T")
#: a telemetry topic's record (pliant.server.topics)
TopicT = TypeVar("TopicT", bound=Topic)

#: how long reads, waits and streams keep trying to reach a server that went away (a restart on a
#: slow machine takes up to half a minute: the flight core, the web front and the gateway start anew)
RECONNECT_S = 60.0
#: mission states after which a mission changes no more
ENDED = ("done", "aborted", "failed", "interrupted")


class PliantAPIError(Exception):
    """A request the server refused (``status``, ``message``) or could not be made. ``refusal``: the
    flight core's reason as data (who holds control, the protection in force, who landed), when it
    gave one."""

    def __init__(self, status: int, message: str, body: Any = None) -> None:
        super().__init__(f"{status}: {message}")
        self.status = status
        self.message = message
        self.body = body
        ref = body.get("refusal") if isinstance(body, dict) else None
        self.refusal: Refusal | None = None
        if isinstance(ref, dict):
            with contextlib.suppress(msgspec.ValidationError):
                self.refusal = msgspec.convert(ref, Refusal)


class Unauthorized(PliantAPIError):
    """401 (no or a wrong token) or 403 (the viewer token cannot command)."""


class NotFound(PliantAPIError):
    """404: no such mission."""


class Conflict(PliantAPIError):
    """409: not now: the phase, a protection in force (``refusal.name``: the safety state, landing,
    killed; ``refusal.by_label``: who landed or killed), control held by another principal
    (``refusal.by``, ``refusal.by_label``), a mission running."""


class InvalidRequest(PliantAPIError):
    """422, or refused by the client before sending (NaN, infinity, not a number): invalid values;
    ``fields`` lists each field (``loc``) and what is wrong with it (``msg``)."""

    def __init__(self, status: int, message: str, body: Any = None) -> None:
        super().__init__(status, message, body)
        errs = (body or {}).get("errors") if isinstance(body, dict) else None
        self.fields: list[dict[str, Any]] = list(errs or [])


class RateLimited(PliantAPIError):
    """429: too many requests with this credential."""


class Unavailable(PliantAPIError):
    """503: a device or the flight core did not answer in time; the command was not applied."""


class ConnectionLost(PliantAPIError):
    """The server could not be reached (status 0)."""


_BY_STATUS: dict[int, type[PliantAPIError]] = {
    401: Unauthorized,
    403: Unauthorized,
    404: NotFound,
    409: Conflict,
    422: InvalidRequest,
    429: RateLimited,
    503: Unavailable,
}


def _error(r: httpx.Response) -> PliantAPIError:
    try:
        body = r.json()
        msg = body.get("detail", r.text) if isinstance(body, dict) else r.text
    except ValueError:
        body, msg = None, r.text
    return _BY_STATUS.get(r.status_code, PliantAPIError)(r.status_code, str(msg), body)


def _checked(r: httpx.Response) -> Any:
    if r.status_code >= 400:
        raise _error(r)
    return r.json()


def _as(t: type[T], data: Any) -> T:
    """The server's answer as its typed model (pliant.web.models, pliant.server.messages)."""
    return msgspec.convert(data, t)


def _invalid(field: str, what: str, value: Any) -> InvalidRequest:
    msg = f"{field}: {what}, got {value!r}"[:300]
    return InvalidRequest(
        422, msg, {"detail": msg, "errors": [{"loc": ["body", field], "msg": what, "type": "client"}]}
    )


def _num(x: Any, field: str) -> float:
    """A finite number (int or float, never a bool or a string): else :class:`InvalidRequest` naming
    ``field``, raised before anything is sent (the server would answer 422 the same)."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise _invalid(field, "must be a number", x)
    v = float(x)
    if not math.isfinite(v):
        raise _invalid(field, "must be finite (not NaN or infinity)", x)
    return v


def _vec(p: Any, name: str) -> list[float]:
    """Three finite numbers (see :func:`_num`); ``name[i]`` names the bad one."""
    try:
        items = list(p)
    except TypeError:
        raise _invalid(name, "must be 3 numbers", p) from None
    if len(items) != 3:
        raise _invalid(name, f"needs 3 numbers, got {len(items)}", p)
    return [_num(x, f"{name}[{i}]") for i, x in enumerate(items)]


def _flag(x: Any, field: str) -> bool:
    if not isinstance(x, bool):
        raise _invalid(field, "must be true or false", x)
    return x


@dataclass(frozen=True)
class Restarted:
    """A server restart seen by a stream: the flight core that answers now is another start
    (``Snapshot.boot_id``) than the one before. ``old_boot_id``/``new_boot_id``; ``gap_s`` the time
    without state, s; ``last_seq`` the last snapshot's ``seq`` before it (``seq`` restarts from 1)."""

    old_boot_id: str
    new_boot_id: str
    gap_s: float
    last_seq: int


class _BootWatch:
    """Tells a restart in a stream of snapshots by their ``boot_id``: never by a clock going back."""

    def __init__(self, on_restart: Callable[[Restarted], Any] | None) -> None:
        self.on_restart = on_restart
        self.boot = ""
        self.seq = 0
        self.t_last = 0.0

    def see(self, s: Snapshot | Topic) -> Restarted | None:
        now = time.monotonic()
        ev = None
        if self.boot and s.boot_id != self.boot:
            ev = Restarted(self.boot, s.boot_id, now - self.t_last, self.seq)
            log.warning("the server restarted (boot %s -> %s, %.1f s without state)", ev.old_boot_id,
                        ev.new_boot_id, ev.gap_s)  # fmt: skip
        self.boot, self.seq, self.t_last = s.boot_id, s.seq, now
        return ev


_snap_dec = msgspec.json.Decoder(Snapshot)
_topic_decs: dict[type[Topic], msgspec.json.Decoder[Any]] = {
    t: msgspec.json.Decoder(t) for t in TOPICS.values()
}


def _rate(rate_hz: Any) -> float:
    r = _num(rate_hz, "rate_hz")
    if not 0.1 <= r <= 250.0:
        raise _invalid("rate_hz", "must be within 0.1-250 (Hz)", rate_hz)
    return r


def _what(path: str) -> str:
    """A stream's name in messages: ``state stream``, ``pose stream``."""
    return f"{path.rsplit('/', 1)[-1]} stream"


def _stream_refusal(code: int, reason: str) -> PliantAPIError:
    """The server closed a stream at its start with a 44xx code: a refusal, never retried."""
    if code in (4401, 4403):
        return Unauthorized(code - 4000, reason or "the stream refused the token")
    if code == 4404:
        return NotFound(404, reason)
    if code == 4422:
        return InvalidRequest(422, reason, {"errors": [{"loc": ["query", "rate_hz"], "msg": reason}]})
    return PliantAPIError(code - 4000, reason)


def _topic_path(topic: Any) -> tuple[str, msgspec.json.Decoder[Any]]:
    """The socket path and the decoder of a topic record class (refused before connecting)."""
    if not (isinstance(topic, type) and topic in _topic_decs):
        names = ", ".join(t.__name__ for t in TOPICS.values())
        raise _invalid("topic", f"must be one of the topic records ({names})", topic)
    return f"/ws/telemetry/{topic.NAME}", _topic_decs[topic]


def _ws_url(base_url: str, path: str, **query: Any) -> str:
    u = urllib.parse.urlsplit(base_url)
    scheme = "wss" if u.scheme == "https" else "ws"
    q = urllib.parse.urlencode({k: v for k, v in query.items() if v is not None})
    return urllib.parse.urlunsplit((scheme, u.netloc, path, q, ""))


def _on_port(url: str, port: int) -> str:
    """``url`` on the same host, another port."""
    u = urllib.parse.urlsplit(url)
    host = u.hostname or "127.0.0.1"
    host = f"[{host}]" if ":" in host else host
    return urllib.parse.urlunsplit((u.scheme, f"{host}:{port}", u.path, u.query, ""))


def _ssl_for(verify: Any) -> ssl.SSLContext | None:
    if isinstance(verify, ssl.SSLContext):
        return verify
    if verify is False:
        ctx = ssl.create_default_context()
        ctx.check_hostname = False
        ctx.verify_mode = ssl.CERT_NONE
        return ctx
    if isinstance(verify, str):
        return ssl.create_default_context(cafile=verify)
    return None


class _Common:
    """What both clients share: the requests each method makes, their values checked before
    anything is sent (NaN, infinity, a string or a bool for a number: :class:`InvalidRequest`)."""

    base_url: str
    token: str
    reconnect_s: float

    def _arm_target(self, p_DE_m: V3, allow_clamp: bool) -> tuple[str, str, dict[str, Any]]:
        body = {"p_DE_m": _vec(p_DE_m, "p_DE_m"), "clamp": _flag(allow_clamp, "allow_clamp")}
        return "POST", "/api/arm/target", body

    def _ee_target(self, p_WE_m: V3, mode: str, allow_clamp: bool) -> tuple[str, str, dict[str, Any]]:
        body = {
            "p_WE_m": _vec(p_WE_m, "p_WE_m"),
            "mode": _mode(mode),
            "clamp": _flag(allow_clamp, "allow_clamp"),
        }
        return "POST", "/api/ee/target", body

    @staticmethod
    def _height(height_mm: float) -> tuple[str, str, dict[str, Any]]:
        return "POST", "/api/arm/height", {"height_mm": _num(height_mm, "height_mm")}

    @staticmethod
    def _stiffness(k_N_per_m: float) -> tuple[str, str, dict[str, Any]]:
        return "POST", "/api/arm/stiffness", {"k_N_per_m": _num(k_N_per_m, "k_N_per_m")}

    @staticmethod
    def _body(p_WB_m: V3) -> tuple[str, str, dict[str, Any]]:
        return "POST", "/api/body/target", {"p_WB_m": _vec(p_WB_m, "p_WB_m")}

    @staticmethod
    def _attitude(pitch_deg: float | None, yaw_deg: float | None) -> tuple[str, str, dict[str, Any]]:
        body = {
            "pitch_deg": None if pitch_deg is None else _num(pitch_deg, "pitch_deg"),
            "yaw_deg": None if yaw_deg is None else _num(yaw_deg, "yaw_deg"),
        }
        return "POST", "/api/body/attitude", body

    @staticmethod
    def _takeoff(altitude_m: float) -> tuple[str, str, dict[str, Any]]:
        return "POST", "/api/vehicle/takeoff", {"altitude_m": _num(altitude_m, "altitude_m")}

    @staticmethod
    def _confirm(confirm: bool, what: str) -> None:
        if confirm is not True:
            raise ValueError(f"{what} needs confirm=True from the caller (it is never a stray call)")


def _mode(mode: Any) -> str:
    if mode not in ("auto", "arm", "body"):
        raise _invalid("mode", "must be auto, arm or body", mode)
    return str(mode)


def _near(a: tuple[float, ...], b: list[float], tol: float) -> bool:
    return math.dist(a, b) < tol


#: how often the kept connection is used when idle (the server closes idle ones after 5 s)
KEEPALIVE_S = 2.0
#: the transport errors after which a safety command is sent once more on a fresh connection: the
#: kept one was closed under it (a server restart, or its idle close racing the command)
_STALE = (httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError, httpx.ConnectError)


def _lane_http(token: str, verify: Any, timeout_s: float) -> dict[str, Any]:
    # two connections at most: the one kept (the gateway's port, once known) and the main port's,
    # used only when the gateway cannot be reached
    return dict(timeout=timeout_s, verify=verify, headers={"Authorization": f"Bearer {token}"},
                limits=httpx.Limits(max_connections=2, max_keepalive_connections=2, keepalive_expiry=None))  # fmt: skip


class _Where:
    """Where the kept connection goes: the teleop gateway's port when it answers, else the main one."""

    def __init__(self, main: str) -> None:
        self.main = main
        self.url = main

    def found(self, health: Any) -> str:
        """The URL to try next, from the main port's ``/api/health`` answer."""
        port = health.get("teleop_port") if isinstance(health, dict) else 0
        return _on_port(self.main, int(port)) if port else ""


def _keep_alive(http: httpx.Client, lock: threading.Lock, where: _Where, stop: threading.Event,
                opened: threading.Event, period_s: float) -> None:  # fmt: skip
    """The kept connection's heartbeat (a thread holding no reference to the client). One request at
    a time (``lock``): a kill never finds the kept connection busy and opens another."""
    while not stop.is_set():
        try:
            with lock:
                r = http.get(f"{where.url}/api/health")
            if where.url == where.main and (gw := where.found(r.json())):
                try:
                    with lock:
                        up = http.get(f"{gw}/api/health").status_code == 200
                    if up:
                        where.url = gw  # from now on the kept connection is the gateway's
                except httpx.HTTPError:
                    pass  # not reachable from here: the main port it is
            opened.set()
        except (httpx.HTTPError, ValueError, RuntimeError):  # not up (yet), or closed: the next period
            opened.clear()
            where.url = where.main  # and look for the gateway again
        stop.wait(period_s)


class _SafetyLane:
    """One connection for kill, land and disarm, opened at once and kept alive (blocking client): on
    the teleop gateway's port (its own process, above the front's priority), else the main port."""

    def __init__(self, base_url: str, token: str, verify: Any, timeout_s: float, keepalive_s: float) -> None:
        import weakref

        self.http = httpx.Client(**_lane_http(token, verify, timeout_s))
        self.lock = threading.Lock()
        self.where = _Where(base_url)
        self.stop = threading.Event()
        self.opened = threading.Event()  # the connection answered (it is kept)
        threading.Thread(target=_keep_alive, args=(self.http, self.lock, self.where, self.stop, self.opened,
                         keepalive_s), daemon=True, name="pliant-safety-lane").start()  # fmt: skip
        weakref.finalize(self, self.stop.set)

    def request(
        self, method: str, path: str, body: Any, headers: dict[str, str] | None = None
    ) -> httpx.Response:
        with self.lock:
            return self._request(method, path, body, headers)

    def _request(self, method: str, path: str, body: Any, headers: dict[str, str] | None) -> httpx.Response:
        url = self.where.url
        try:
            try:
                return self.http.request(method, f"{url}{path}", json=body, headers=headers)
            except _STALE:  # idempotent: see above
                return self.http.request(method, f"{url}{path}", json=body, headers=headers)
        except httpx.TransportError:
            if url == self.where.main:
                raise
            self.where.url = self.where.main  # the gateway went away: the main port, at once
            return self.http.request(method, f"{self.where.main}{path}", json=body, headers=headers)

    def close(self) -> None:
        self.stop.set()
        self.http.close()


class Client(_Common):
    """Blocking client. ``verify``: True, a CA file, an ``ssl.SSLContext`` or False (TLS).
    ``keepalive_s``: how often the connection kept for kill, land and disarm is used when idle."""

    def __init__(
        self,
        base_url: str,
        token: str,
        timeout_s: float = 10.0,
        reconnect_s: float = RECONNECT_S,
        verify: Any = True,
        http: httpx.Client | None = None,
        keepalive_s: float = KEEPALIVE_S,
    ) -> None:
        """``http``: an existing httpx client to use instead (e.g. FastAPI's TestClient; then the
        safety commands use it too)."""
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.reconnect_s = reconnect_s
        self.verify = verify
        self._http = http or httpx.Client(base_url=self.base_url, timeout=timeout_s, verify=verify)
        self._http.headers["Authorization"] = f"Bearer {token}"
        self.session_key = ""  # an open teleop session's: this client's HTTP commands act as it
        # the connection kept for kill, land and disarm: opened at the first request (sign-in)
        self._lane_args = None if http is not None else (verify, timeout_s, keepalive_s)
        self._lane: _SafetyLane | None = None
        self._closed = False
        self._streams: set[Any] = set()  # the open streams' sockets: closing the client ends them

    def _open_lane(self) -> None:
        if self._lane is None and self._lane_args is not None:
            verify, timeout_s, keepalive_s = self._lane_args
            self._lane = _SafetyLane(self.base_url, self.token, verify, timeout_s, keepalive_s)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connections (the kept one and the streams' included: their iterations end)."""
        self._closed = True
        for ws in list(self._streams):
            with contextlib.suppress(Exception):
                ws.close()
        if self._lane is not None:
            self._lane.close()
        self._http.close()

    @property
    def safety_lane_open(self) -> bool:
        """Whether the connection kept for kill, land and disarm has answered (and is kept)."""
        return self._lane is not None and self._lane.opened.is_set()

    # --- transport ---------------------------------------------------------------------------

    def _request(self, method: str, path: str, body: Any = None, retry: bool = False) -> Any:
        self._open_lane()
        t_end = time.monotonic() + (self.reconnect_s if retry else 0.0)
        while True:
            try:
                hdr = (
                    {"X-Pliant-Session-Key": self.session_key}
                    if self.session_key and method != "GET"
                    else None
                )
                r = self._http.request(method, path, json=body, headers=hdr)
                if retry and r.status_code == 503 and time.monotonic() < t_end:
                    time.sleep(0.2)  # starting: no state from the flight core yet
                    continue
                return _checked(r)
            except httpx.TransportError as exc:
                if time.monotonic() >= t_end:
                    raise ConnectionLost(
                        0, f"cannot reach {self.base_url}: {type(exc).__name__}: {exc}"
                    ) from None
                time.sleep(0.2)

    def _command(self, method: str, path: str, body: Any = None) -> CommandOutcome:
        return _as(CommandOutcome, self._request(method, path, body))

    def _safety(self, path: str, body: Any = None) -> dict[str, Any]:
        """Kill, land or disarm: on the kept connection."""
        self._open_lane()
        if self._lane is None:
            return self._request("POST", path, body)
        try:
            hdr = {"X-Pliant-Session-Key": self.session_key} if self.session_key else None
            return _checked(self._lane.request("POST", path, body, hdr))
        except httpx.TransportError as exc:
            raise ConnectionLost(0, f"cannot reach {self.base_url}: {type(exc).__name__}: {exc}") from None

    # --- reading ------------------------------------------------------------------------------

    def health(self) -> Health:
        """Whether the server is alive (no token needed): ``teleop_port`` the teleop gateway's (0:
        none), ``boot_id`` the flight core's start (it changes when the server restarts)."""
        return _as(Health, self._request("GET", "/api/health", retry=True))

    def state(self) -> Snapshot:
        """The latest snapshot, typed: ``s.contact.estimate_N``, ``s.safety.state`` (every field's
        unit, frame and meaning: :class:`~pliant.server.messages.Snapshot`). Rides out a server
        restart for ``reconnect_s``."""
        return _as(Snapshot, self._request("GET", "/api/state", retry=True))

    def params(self) -> Params:
        """The robot parameters the server runs with."""
        return _as(Params, self._request("GET", "/api/params", retry=True))

    def wait_for(
        self, pred: Callable[[Snapshot], bool], timeout_s: float = 30.0, poll_s: float = 0.05
    ) -> Snapshot:
        """Poll the state until ``pred(state)``; TimeoutError with the last phase. Rides out restarts."""
        t_end = time.monotonic() + timeout_s
        s: Snapshot | None = None
        while True:
            with contextlib.suppress(ConnectionLost, Unavailable):
                s = self.state()
                if pred(s):
                    return s
            if time.monotonic() > t_end:
                phase = s.phase if s is not None else "unknown"
                raise TimeoutError(f"condition not met in {timeout_s} s (phase {phase})")
            time.sleep(poll_s)

    def stream_state(
        self,
        rate_hz: float = 10.0,
        reconnect: bool = True,
        on_restart: Callable[[Restarted], Any] | None = None,
    ) -> Iterator[Snapshot]:
        """Whole snapshots at ``rate_hz`` (0.1-250) from ``/ws/state``, typed; the lifetime, the
        reconnection and the restart event of :meth:`stream`."""
        return self._stream("/ws/state", _snap_dec, rate_hz, reconnect, on_restart)

    def stream(
        self,
        topic: type[TopicT],
        rate_hz: float = 10.0,
        reconnect: bool = True,
        on_restart: Callable[[Restarted], Any] | None = None,
    ) -> Iterator[TopicT]:
        """One telemetry topic (:mod:`pliant.server.topics`: ``PoseTopic``, ``ArmTopic``,
        ``ContactTopic``, ``SafetyTopic``, ``MissionTopic``, ``BatteryTopic``) at ``rate_hz``
        (0.1-250): typed records, each cut from one new snapshot, at most ``rate_hz`` a second.

        Lifetime: the socket opens at the first ``next()`` and lives for as long as the caller
        iterates; leaving the ``for`` (or ``close()`` on the iterator) closes it, and so does
        closing the client (the iteration then ends). A lost connection is reconnected (back-off up
        to 2 s) for ever, unless ``reconnect`` is False (then :class:`ConnectionLost`). A server
        restart is never a silent gap: the first record of the new start (another ``boot_id``; its
        ``seq`` starts again from 1) is preceded by ``on_restart(Restarted(...))`` and a warning on
        the ``pliant.client`` logger. A topic that is not one of these raises
        :class:`InvalidRequest` before anything is sent."""
        path, dec = _topic_path(topic)
        return self._stream(path, dec, rate_hz, reconnect, on_restart)

    def _stream(
        self,
        path: str,
        dec: msgspec.json.Decoder[Any],
        rate_hz: float,
        reconnect: bool,
        on_restart: Callable[[Restarted], Any] | None,
    ) -> Iterator[Any]:
        url = _ws_url(self.base_url, path, rate_hz=_rate(rate_hz))
        return self._stream_from(url, _what(path), dec, reconnect, on_restart)

    def _stream_from(
        self,
        url: str,
        what: str,
        dec: msgspec.json.Decoder[Any],
        reconnect: bool,
        on_restart: Callable[[Restarted], Any] | None,
    ) -> Iterator[Any]:
        from websockets.exceptions import ConnectionClosed, InvalidMessage, InvalidStatus
        from websockets.sync.client import connect

        watch = _BootWatch(on_restart)
        delay = 0.2
        while not self._closed:
            try:
                with connect(url, additional_headers={"Authorization": f"Bearer {self.token}"},
                             ssl=_ssl_for(self.verify), max_size=None, open_timeout=5) as ws:  # fmt: skip
                    self._streams.add(ws)
                    try:
                        delay = 0.2
                        while True:
                            s = dec.decode(ws.recv())
                            ev = watch.see(s)
                            if ev is not None and on_restart is not None:
                                on_restart(ev)
                            yield s
                    finally:
                        self._streams.discard(ws)
            except InvalidStatus as exc:
                if exc.response.status_code in (401, 403):
                    raise Unauthorized(exc.response.status_code, f"the {what} refused the token") from None
                if not reconnect:
                    raise ConnectionLost(0, f"{what} refused: {exc}") from None
            except (ConnectionClosed, InvalidMessage, OSError, TimeoutError) as exc:
                # InvalidMessage: the port took the connection and closed it before answering (a
                # server starting or stopping on it)
                if self._closed:
                    return
                if (
                    isinstance(exc, ConnectionClosed)
                    and exc.rcvd is not None
                    and 4400 <= exc.rcvd.code < 4500
                ):
                    raise _stream_refusal(exc.rcvd.code, exc.rcvd.reason) from None
                if not reconnect:
                    raise ConnectionLost(0, f"{what} lost: {exc}") from None
            time.sleep(delay)
            delay = min(2.0, delay * 2)

    # --- the arm ------------------------------------------------------------------------------

    def set_arm_target(self, p_DE_m: V3, allow_clamp: bool = True) -> CommandOutcome:
        """Arm target in the delta frame D (m). Out of reach it is clamped into the workspace (the
        answer's ``warnings`` say by how much); with ``allow_clamp=False`` the server refuses it
        instead (:class:`InvalidRequest`)."""
        return self._command(*self._arm_target(p_DE_m, allow_clamp))

    def set_arm_height(self, height_mm: float) -> CommandOutcome:
        """Arm height along z_D (mm); a lateral offset is kept."""
        return self._command(*self._height(height_mm))

    def set_stiffness(self, k_N_per_m: float) -> CommandOutcome:
        """Arm stiffness (N/m, within the characterised range): the arm moves to the height with that
        stiffness; a lateral offset is kept. Out of the range: :class:`InvalidRequest` naming
        ``k_N_per_m``."""
        return self._command(*self._stiffness(k_N_per_m))

    def set_compensation(self, enabled: bool) -> CommandOutcome:
        """Whether the arm compensates the body's motion (keeps the end effector still)."""
        return self._command("POST", "/api/arm/compensation", {"enabled": _flag(enabled, "enabled")})

    def set_arm_torque(self, enabled: bool) -> CommandOutcome:
        """Arm servo torque on or off (on is refused while a servo reports a fault)."""
        return self._command("POST", "/api/arm/torque", {"enabled": _flag(enabled, "enabled")})

    def set_ee_target(self, p_WE_m: V3, mode: Literal["auto", "arm", "body"] = "auto", allow_clamp: bool = True,
                      wait: bool = False, tolerance_m: float = 0.005, timeout_s: float = 10.0) -> CommandOutcome:  # fmt: skip
        """End-effector target in the world (NED, m); ``mode`` "arm", "body" or "auto" (the arm when
        it reaches, else the body). ``wait``: until the end effector is within ``tolerance_m``."""
        r = self._command(*self._ee_target(p_WE_m, mode, allow_clamp))
        if wait:
            self.wait_for(lambda s: s.ee_error_m is not None and s.ee_error_m < tolerance_m, timeout_s)
        return r

    # --- the body -----------------------------------------------------------------------------

    def set_body_target(self, p_WB_m: V3, wait: bool = False, tolerance_m: float = 0.05,
                        timeout_s: float = 30.0) -> CommandOutcome:  # fmt: skip
        """Body position target (NED, m; z = -altitude), in flight. ``wait``: until within ``tolerance_m``."""
        req = self._body(p_WB_m)
        r = self._command(*req)
        if wait:
            p = req[2]["p_WB_m"]
            self.wait_for(lambda s: _near(s.p_WB, p, tolerance_m), timeout_s)
        return r

    def set_attitude(self, pitch_deg: float | None = None, yaw_deg: float | None = None) -> CommandOutcome:
        """Pitch and/or yaw references (deg)."""
        return self._command(*self._attitude(pitch_deg, yaw_deg))

    # --- the vehicle --------------------------------------------------------------------------

    def arm(self) -> CommandOutcome:
        """Arm the motors (on the ground)."""
        return self._command("POST", "/api/vehicle/arm")

    def disarm(self) -> CommandOutcome:
        """Disarm the motors (on the ground). On the kept connection."""
        return _as(CommandOutcome, self._safety("/api/vehicle/disarm"))

    def takeoff(self, altitude_m: float = 1.0, wait: bool = False, timeout_s: float = 30.0) -> CommandOutcome:
        """Take off to ``altitude_m`` (armed, on the ground). ``wait``: until flying there (5 cm)."""
        r = self._command(*self._takeoff(altitude_m))
        if wait:
            self.wait_for(lambda s: s.phase == "flying" and abs(-s.p_WB[2] - altitude_m) < 0.05, timeout_s)
        return r

    def land(self, wait: bool = False, timeout_s: float = 60.0) -> CommandOutcome:
        """Land (the motors disarm on the ground). ``wait``: until landed and disarmed. On the kept
        connection."""
        r = _as(CommandOutcome, self._safety("/api/vehicle/land"))
        if wait:
            self.wait_for(lambda s: s.landed and s.phase == "idle", timeout_s)
        return r

    def kill(self, confirm: bool = False) -> CommandOutcome:
        """Motors off now: the robot falls. Needs ``confirm=True`` from the caller. On the kept
        connection: it never waits for a free one."""
        self._confirm(confirm, "kill")
        return _as(CommandOutcome, self._safety("/api/vehicle/kill", {"confirm": True}))

    def reset_kill(self, confirm: bool = False) -> CommandOutcome:
        """After a kill, landed and disarmed: allow arming again. Needs ``confirm=True``."""
        self._confirm(confirm, "reset_kill")
        return self._command("POST", "/api/vehicle/reset", {"confirm": True})

    @contextlib.contextmanager
    def flight(self, altitude_m: float = 1.0, timeout_s: float = 60.0) -> Iterator[Client]:
        """Arm, take off and wait; on leaving the block (normally or by an exception) land and wait."""
        s = self.state()
        if s.phase != "flying":
            if not s.armed:
                self.arm()
            self.takeoff(altitude_m, wait=True, timeout_s=timeout_s)
        try:
            yield self
        finally:
            if self.state().phase in ("flying", "takeoff"):
                self.land(wait=True, timeout_s=timeout_s)

    def teleop(
        self,
        rate_hz: float = 20.0,
        takeover: bool = True,
        on_refusal: Callable[[PliantAPIError], Any] | None = None,
    ) -> Teleop:
        """A teleop session (``with c.teleop() as t: t.arm_target(...)``): heartbeats at ``rate_hz``
        keep the deadman fed while the block runs; leaving it closes the session cleanly (control is
        released; the robot keeps its last targets). While it is open this client's HTTP commands
        act as that session (one principal: they are not refused for the lock it holds). After a
        protection (a hold, the fold retract), its stream waits for :meth:`Teleop.resume`.

        Entering raises :class:`Conflict` when the session does not get control: another principal
        holds it and ``takeover`` is False (``refusal.by``/``by_label`` name it), or the take-over is
        refused. A refused target (a protection in force, control lost, a value out of range) raises
        its typed error from the session's next call, or from leaving the block; with
        ``on_refusal`` it goes to that callback instead (from the session's reader thread)."""
        return Teleop(self, rate_hz, takeover, on_refusal)

    # --- control (the operator lock, pliant.server.sessions) ----------------------------------

    def take_control(self) -> CommandOutcome:
        """Take control from whoever holds it (a console, a mission: which then ends)."""
        return self._command("POST", "/api/control/take")

    def release_control(self) -> CommandOutcome:
        """Give control up (nobody holds it then)."""
        return self._command("POST", "/api/control/release")

    def resume(self) -> CommandOutcome:
        """After a protection: this principal's stream acts again; ends its teleop hold."""
        return self._command("POST", "/api/control/resume")

    # --- missions -----------------------------------------------------------------------------

    def start_mission(self, spec: dict[str, Any]) -> MissionStatus:
        """Start a mission document (the schema ``MissionSpec``); returns its status (``id``)."""
        return _as(MissionStatus, self._request("POST", "/api/missions", spec))

    def mission(self, mid: str) -> MissionStatus:
        """A mission's status: state, step, progress, message, result, log, steps."""
        return _as(MissionStatus, self._request("GET", f"/api/missions/{mid}", retry=True))

    def missions(self) -> list[MissionStatus]:
        """Every mission kept (they survive restarts)."""
        return _as(list[MissionStatus], self._request("GET", "/api/missions", retry=True))

    def mission_log(self, mid: str) -> list[MissionLogRow]:
        """The samples a mission with ``log_rate_hz`` took."""
        return _as(list[MissionLogRow], self._request("GET", f"/api/missions/{mid}/log", retry=True))

    def abort_mission(self, mid: str) -> MissionStatus:
        """Abort a mission; returns its status once it ended in its safe state."""
        return _as(MissionStatus, self._request("POST", f"/api/missions/{mid}/abort"))

    def wait_mission(self, mid: str, timeout_s: float = 300.0) -> MissionStatus:
        """Wait until a mission has ended (done, aborted, failed, interrupted); rides out restarts
        (a mission the restart ended is ``interrupted``)."""
        t_end = time.monotonic() + timeout_s
        st: MissionStatus | None = None
        while True:
            with contextlib.suppress(ConnectionLost, Unavailable):
                st = self.mission(mid)
                if st.state in ENDED:
                    return st
            if time.monotonic() > t_end:
                raise TimeoutError(f"mission {mid} still {st.state if st else '?'} after {timeout_s} s")
            time.sleep(0.1)


def _reply_error(d: dict[str, Any], field: str) -> PliantAPIError:
    """A refused teleop frame's answer as the typed error an HTTP request would have raised."""
    status = int(d.get("status") or 0)
    msg = str(d.get("error") or d.get("message") or "refused")
    body: dict[str, Any] = {"detail": msg}
    if d.get("refusal") is not None:
        body["refusal"] = d["refusal"]
    if status == 422 and d.get("errors"):  # the frame's validation: each field, as the server names it
        body["errors"] = [{**e, "loc": ["body", *e.get("loc", ())]} for e in d["errors"]]
    elif status == 422:  # the core's: the frame's field
        body["errors"] = [{"loc": ["body", field] if field else ["body"], "msg": msg, "type": "value_error"}]
    return _BY_STATUS.get(status, PliantAPIError)(status, msg, body)


def _control_refusal(holder: int, label: str) -> Conflict:
    msg = f"control is held by {label} #{holder}: teleop(takeover=True) takes it"
    return Conflict(
        409, msg, {"detail": msg, "refusal": {"kind": "control", "by": holder, "by_label": label}}
    )


class _TeleopBase:
    """What both teleop sessions share: the frames, the refusals kept for the next call."""

    def __init__(
        self, rate_hz: float, takeover: bool, on_refusal: Callable[[PliantAPIError], Any] | None
    ) -> None:
        self.period_s = 1.0 / _num(rate_hz, "rate_hz")
        self.takeover = takeover
        self.on_refusal = on_refusal
        #: every answer, oldest first (the last 1000)
        self.replies: list[dict[str, Any]] = []
        #: refusals not raised yet (raised from the next call, or on leaving the block)
        self.refused: list[PliantAPIError] = []
        self._fields: dict[int, str] = {}  # a target frame's id -> its field (for a 422's name)
        self._id = 0
        self.url = ""  # where the session's socket is: the teleop gateway, or the main port
        self.session = 0  # its session in the flight core (from the socket's hello)

    def _frame(self, msg: dict[str, Any], field: str) -> tuple[int, str]:
        self._id += 1
        if field:
            self._fields[self._id] = field
            if len(self._fields) > 1000:
                self._fields.pop(next(iter(self._fields)))
        return self._id, json.dumps({**msg, "id": self._id}, allow_nan=False)

    def _got(self, d: dict[str, Any]) -> PliantAPIError | None:
        """An answer; returns the error of a refused target (or resume) frame, else None."""
        self.replies.append(d)
        del self.replies[:-1000]
        if d.get("ok", True) or "hello" in d or "notice" in d:
            return None
        i = d.get("id")
        field = self._fields.pop(i, "") if isinstance(i, int) else ""
        if not field:
            return None  # a heartbeat's: in ``replies`` only
        err = _reply_error(d, "" if field == "resume" else field)
        if self.on_refusal is not None:
            self.on_refusal(err)
        else:
            self.refused.append(err)
        return err

    def _raise_refused(self) -> None:
        if self.refused:
            err = self.refused.pop(0)
            raise err


class Teleop(_TeleopBase):
    """A blocking teleop session over ``/ws/teleop`` (from :meth:`Client.teleop`): lifetime the
    ``with`` block."""

    def __init__(self, client: Client, rate_hz: float, takeover: bool,
                 on_refusal: Callable[[PliantAPIError], Any] | None = None) -> None:  # fmt: skip
        super().__init__(rate_hz, takeover, on_refusal)
        self.client = client
        self._ws: Any = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._last = 0.0
        self._waiting: dict[int, tuple[threading.Event, list[dict[str, Any]]]] = {}

    def __enter__(self) -> Teleop:
        from websockets.exceptions import InvalidMessage
        from websockets.sync.client import connect

        c = self.client
        hdr = {"Authorization": f"Bearer {c.token}"}
        main = _ws_url(c.base_url, "/ws/teleop", key=1)
        urls = [main]
        port = c.health().teleop_port
        if port:  # the teleop gateway first (its own process: lower latency), then the main port
            urls.insert(0, _on_port(main, int(port)))
        err: Exception | None = None
        for url in urls:
            try:
                self._ws = connect(url, additional_headers=hdr, ssl=_ssl_for(c.verify), open_timeout=5)
                self.url = url
                break
            except (InvalidMessage, OSError, TimeoutError) as exc:  # not reachable from here (or
                # closed before answering, as a restarting gateway does): the next address
                err = exc
        else:
            assert err is not None
            raise ConnectionLost(0, f"cannot open a teleop session at {c.base_url}: {err}")
        hello = json.loads(self._ws.recv(timeout=10))["hello"]  # the session and its key
        self.session = int(hello["session"])
        holder = int(hello.get("holder") or 0)
        self._threads = [threading.Thread(target=self._read, daemon=True, name="pliant-teleop-read")]
        self._threads[0].start()
        try:
            if self.takeover:
                d = self._send({"takeover": True}, wait=True)
                if not d.get("ok"):
                    raise _reply_error(d, "")
            elif holder != self.session:
                ctl = c.state().control
                label = ctl.label if ctl.holder == holder else "another principal"
                raise _control_refusal(holder, label)
        except BaseException:
            self.close()
            raise
        c.session_key = hello["key"]
        beat = threading.Thread(target=self._beat, daemon=True, name="pliant-teleop-beat")
        self._threads.append(beat)
        beat.start()
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close()
        if exc_type is None:
            self._raise_refused()

    def close(self) -> None:
        """End the session cleanly: control is released (a lost connection, not this, holds)."""
        self._stop.set()
        if self.client.session_key and self.session:
            self.client.session_key = ""
        with contextlib.suppress(Exception):
            self._ws.close()

    def resume(self, wait: bool = True) -> dict[str, Any]:
        """After a protection: the stream acts again (ends this session's teleop hold). Refusals
        kept from before it are dropped (the resume answers them); ``wait``: raise if refused."""
        self.refused.clear()
        d = self._send({"resume": True}, field="resume", wait=wait)
        if wait and not d.get("ok"):
            raise _reply_error(d, "")
        return d

    def _send(
        self, msg: dict[str, Any], field: str = "", wait: bool = False, timeout_s: float = 10.0
    ) -> dict[str, Any]:
        ev: threading.Event | None = None
        slot: list[dict[str, Any]] = []
        with self._lock:
            i, text = self._frame(msg, field)
            if wait:
                ev = threading.Event()
                self._waiting[i] = (ev, slot)
            self._ws.send(text)
            self._last = time.monotonic()
        if ev is None:
            return {"id": i}
        if not ev.wait(timeout_s):
            self._waiting.pop(i, None)
            raise ConnectionLost(0, f"no answer to teleop frame {i} in {timeout_s} s")
        return slot[0]

    def _beat(self) -> None:
        while not self._stop.wait(self.period_s / 2):
            if time.monotonic() - self._last >= self.period_s:
                with contextlib.suppress(Exception):
                    self._send({"heartbeat": True})

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                d = json.loads(self._ws.recv(timeout=0.5))
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed
                return
            w = self._waiting.pop(d.get("id"), None) if isinstance(d.get("id"), int) else None
            if w is not None:
                self._fields.pop(d["id"], None)  # its caller raises
                self.replies.append(d)
                w[1].append(d)
                w[0].set()
                continue
            with contextlib.suppress(Exception):
                self._got(d)

    def _target(self, msg: dict[str, Any], field: str, wait: bool) -> int:
        self._raise_refused()
        d = self._send(msg, field=field, wait=wait)
        if wait and not d.get("ok"):
            raise _reply_error(d, field)
        return int(d["id"])

    def arm_target(self, p_DE_m: V3, wait: bool = False) -> int:
        """Send an arm target (D, m); returns its id. ``wait``: until its answer, raising if refused
        (else a refusal raises from the next call: see :meth:`Client.teleop`)."""
        return self._target({"p_DE_m": _vec(p_DE_m, "p_DE_m")}, "p_DE_m", wait)

    def ee_target(self, p_WE_m: V3, mode: Literal["auto", "arm", "body"] = "auto", wait: bool = False) -> int:
        """Send an end-effector target (W, NED, m)."""
        return self._target({"p_WE_m": _vec(p_WE_m, "p_WE_m"), "mode": _mode(mode)}, "p_WE_m", wait)

    def arm_height(self, height_mm: float, wait: bool = False) -> int:
        """Send an arm height along z_D (mm; the lateral offset is kept)."""
        return self._target({"height_mm": _num(height_mm, "height_mm")}, "height_mm", wait)


class AsyncTeleop(_TeleopBase):
    """An asyncio teleop session over ``/ws/teleop`` (from :meth:`AsyncClient.teleop`): lifetime the
    ``async with`` block; the same frames, refusals and entry checks as :class:`Teleop`."""

    def __init__(self, client: AsyncClient, rate_hz: float, takeover: bool,
                 on_refusal: Callable[[PliantAPIError], Any] | None = None) -> None:  # fmt: skip
        super().__init__(rate_hz, takeover, on_refusal)
        self.client = client
        self._ws: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._last = 0.0
        self._waiting: dict[int, asyncio.Future[dict[str, Any]]] = {}

    async def __aenter__(self) -> AsyncTeleop:
        from websockets.asyncio.client import connect
        from websockets.exceptions import InvalidMessage

        c = self.client
        hdr = {"Authorization": f"Bearer {c.token}"}
        main = _ws_url(c.base_url, "/ws/teleop", key=1)
        urls = [main]
        port = (await c.health()).teleop_port
        if port:
            urls.insert(0, _on_port(main, int(port)))
        err: Exception | None = None
        for url in urls:
            try:
                self._ws = await connect(url, additional_headers=hdr, ssl=_ssl_for(c.verify), open_timeout=5)
                self.url = url
                break
            except (InvalidMessage, OSError, TimeoutError) as exc:
                err = exc
        else:
            raise ConnectionLost(0, f"cannot open a teleop session at {c.base_url}: {err}")
        hello = json.loads(await asyncio.wait_for(self._ws.recv(), 10))["hello"]
        self.session = int(hello["session"])
        holder = int(hello.get("holder") or 0)
        loop = asyncio.get_running_loop()
        self._tasks.append(loop.create_task(self._read()))
        try:
            if self.takeover:
                d = await self._send({"takeover": True}, wait=True)
                if not d.get("ok"):
                    raise _reply_error(d, "")
            elif holder != self.session:
                ctl = (await c.state()).control
                label = ctl.label if ctl.holder == holder else "another principal"
                raise _control_refusal(holder, label)
        except BaseException:
            await self.aclose()
            raise
        c.session_key = hello["key"]
        self._tasks.append(loop.create_task(self._beat()))
        return self

    async def __aexit__(self, exc_type: object, *exc: object) -> None:
        await self.aclose()
        if exc_type is None:
            self._raise_refused()

    async def aclose(self) -> None:
        """End the session cleanly: control is released."""
        if self.client.session_key and self.session:
            self.client.session_key = ""
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(BaseException):
                await t
        if self._ws is not None:
            with contextlib.suppress(Exception):
                await self._ws.close()

    async def resume(self, wait: bool = True) -> dict[str, Any]:
        """After a protection: the stream acts again (see :meth:`Teleop.resume`)."""
        self.refused.clear()
        d = await self._send({"resume": True}, field="resume", wait=wait)
        if wait and not d.get("ok"):
            raise _reply_error(d, "")
        return d

    async def _send(self, msg: dict[str, Any], field: str = "", wait: bool = False,
                    timeout_s: float = 10.0) -> dict[str, Any]:  # fmt: skip
        i, text = self._frame(msg, field)
        fut: asyncio.Future[dict[str, Any]] | None = None
        if wait:
            fut = asyncio.get_running_loop().create_future()
            self._waiting[i] = fut
        await self._ws.send(text)
        self._last = time.monotonic()
        if fut is None:
            return {"id": i}
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            self._waiting.pop(i, None)
            raise ConnectionLost(0, f"no answer to teleop frame {i} in {timeout_s} s") from None

    async def _beat(self) -> None:
        while True:
            await asyncio.sleep(self.period_s / 2)
            if time.monotonic() - self._last >= self.period_s:
                with contextlib.suppress(Exception):
                    await self._send({"heartbeat": True})

    async def _read(self) -> None:
        with contextlib.suppress(Exception):
            async for raw in self._ws:
                d = json.loads(raw)
                i = d.get("id")
                fut = self._waiting.pop(i, None) if isinstance(i, int) else None
                if fut is not None:
                    self._fields.pop(i, None)
                    self.replies.append(d)
                    if not fut.done():
                        fut.set_result(d)
                    continue
                self._got(d)

    async def _target(self, msg: dict[str, Any], field: str, wait: bool) -> int:
        self._raise_refused()
        d = await self._send(msg, field=field, wait=wait)
        if wait and not d.get("ok"):
            raise _reply_error(d, field)
        return int(d["id"])

    async def arm_target(self, p_DE_m: V3, wait: bool = False) -> int:
        """Send an arm target (D, m); see :meth:`Teleop.arm_target`."""
        return await self._target({"p_DE_m": _vec(p_DE_m, "p_DE_m")}, "p_DE_m", wait)

    async def ee_target(
        self, p_WE_m: V3, mode: Literal["auto", "arm", "body"] = "auto", wait: bool = False
    ) -> int:
        """Send an end-effector target (W, NED, m)."""
        return await self._target({"p_WE_m": _vec(p_WE_m, "p_WE_m"), "mode": _mode(mode)}, "p_WE_m", wait)

    async def arm_height(self, height_mm: float, wait: bool = False) -> int:
        """Send an arm height along z_D (mm)."""
        return await self._target({"height_mm": _num(height_mm, "height_mm")}, "height_mm", wait)


class AsyncClient(_Common):
    """Asynchronous client: the same methods as :class:`Client`, awaitable (``aclose`` for
    ``close``). The connection kept for kill, land and disarm is opened on entering ``async with``
    (or at the first of them)."""

    def __init__(self, base_url: str, token: str, timeout_s: float = 10.0, reconnect_s: float = RECONNECT_S,
                 verify: Any = True, http: httpx.AsyncClient | None = None,
                 keepalive_s: float = KEEPALIVE_S) -> None:  # fmt: skip
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.reconnect_s = reconnect_s
        self.verify = verify
        self._http = http or httpx.AsyncClient(base_url=self.base_url, timeout=timeout_s, verify=verify)
        self._http.headers["Authorization"] = f"Bearer {token}"
        self.session_key = ""  # an open teleop session's: this client's HTTP commands act as it
        self._lane_args = None if http is not None else (timeout_s, keepalive_s)
        self._lane: httpx.AsyncClient | None = None
        self._lane_up = False
        self._where = _Where(self.base_url)
        self._keeper: asyncio.Task[None] | None = None
        self._closed = False
        self._streams: set[Any] = set()  # the open streams' sockets: closing the client ends them

    async def __aenter__(self) -> AsyncClient:
        self._open_lane()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    @property
    def safety_lane_open(self) -> bool:
        """Whether the connection kept for kill, land and disarm has answered (and is kept)."""
        return self._lane is not None and self._lane_up

    def _open_lane(self) -> None:
        if self._lane_args is None or self._lane is not None:
            return
        timeout_s, keepalive_s = self._lane_args
        self._lane = lane = httpx.AsyncClient(**_lane_http(self.token, self.verify, timeout_s))
        self._where = where = _Where(self.base_url)
        self._lane_lock = lock = asyncio.Lock()

        async def keep() -> None:
            while True:
                try:
                    async with lock:
                        r = await lane.get(f"{where.url}/api/health")
                    if where.url == where.main and (gw := where.found(r.json())):
                        with contextlib.suppress(httpx.HTTPError):
                            async with lock:
                                up = (await lane.get(f"{gw}/api/health")).status_code == 200
                            if up:
                                where.url = gw
                    self._lane_up = True
                except (httpx.HTTPError, ValueError):
                    self._lane_up = False
                    where.url = where.main
                await asyncio.sleep(keepalive_s)

        self._keeper = asyncio.get_running_loop().create_task(keep())

    async def _safety(self, path: str, body: Any = None) -> CommandOutcome:
        """Kill, land or disarm: on the kept connection."""
        self._open_lane()
        if self._lane is None:
            return _as(CommandOutcome, await self._request("POST", path, body))
        async with self._lane_lock:
            return _as(CommandOutcome, await self._lane_post(path, body))

    async def _lane_post(self, path: str, body: Any) -> dict[str, Any]:
        assert self._lane is not None
        where = self._where
        url = where.url
        hdr = {"X-Pliant-Session-Key": self.session_key} if self.session_key else None
        try:
            try:
                try:
                    r = await self._lane.post(f"{url}{path}", json=body, headers=hdr)
                except _STALE:  # idempotent: see the module docstring
                    r = await self._lane.post(f"{url}{path}", json=body, headers=hdr)
            except httpx.TransportError:
                if url == where.main:
                    raise
                where.url = where.main  # the gateway went away: the main port, at once
                r = await self._lane.post(f"{where.main}{path}", json=body, headers=hdr)
        except httpx.TransportError as exc:
            raise ConnectionLost(0, f"cannot reach {self.base_url}: {type(exc).__name__}: {exc}") from None
        return _checked(r)

    async def aclose(self) -> None:
        """Close the connections (the kept one and the streams' included: their iterations end)."""
        self._closed = True
        for ws in list(self._streams):
            with contextlib.suppress(Exception):
                await ws.close()
        if self._keeper is not None:
            self._keeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._keeper
        if self._lane is not None:
            await self._lane.aclose()
        await self._http.aclose()

    async def _request(self, method: str, path: str, body: Any = None, retry: bool = False) -> Any:
        t_end = time.monotonic() + (self.reconnect_s if retry else 0.0)
        while True:
            try:
                hdr = (
                    {"X-Pliant-Session-Key": self.session_key}
                    if self.session_key and method != "GET"
                    else None
                )
                r = await self._http.request(method, path, json=body, headers=hdr)
                if retry and r.status_code == 503 and time.monotonic() < t_end:
                    await asyncio.sleep(0.2)  # starting: no state from the flight core yet
                    continue
                return _checked(r)
            except httpx.TransportError as exc:
                if time.monotonic() >= t_end:
                    raise ConnectionLost(
                        0, f"cannot reach {self.base_url}: {type(exc).__name__}: {exc}"
                    ) from None
                await asyncio.sleep(0.2)

    async def _command(self, method: str, path: str, body: Any = None) -> CommandOutcome:
        return _as(CommandOutcome, await self._request(method, path, body))

    async def health(self) -> Health:
        """See :meth:`Client.health`."""
        return _as(Health, await self._request("GET", "/api/health", retry=True))

    async def state(self) -> Snapshot:
        """The latest snapshot, typed (see :meth:`Client.state`)."""
        return _as(Snapshot, await self._request("GET", "/api/state", retry=True))

    async def params(self) -> Params:
        """The robot parameters the server runs with."""
        return _as(Params, await self._request("GET", "/api/params", retry=True))

    async def wait_for(
        self, pred: Callable[[Snapshot], bool], timeout_s: float = 30.0, poll_s: float = 0.05
    ) -> Snapshot:
        """Poll the state until ``pred(state)``; TimeoutError with the last phase. Rides out restarts."""
        t_end = time.monotonic() + timeout_s
        s: Snapshot | None = None
        while True:
            with contextlib.suppress(ConnectionLost, Unavailable):
                s = await self.state()
                if pred(s):
                    return s
            if time.monotonic() > t_end:
                phase = s.phase if s is not None else "unknown"
                raise TimeoutError(f"condition not met in {timeout_s} s (phase {phase})")
            await asyncio.sleep(poll_s)

    async def stream_state(
        self,
        rate_hz: float = 10.0,
        reconnect: bool = True,
        on_restart: Callable[[Restarted], Any] | None = None,
    ) -> AsyncIterator[Snapshot]:
        """``async for s in c.stream_state(20)``: see :meth:`Client.stream_state` (the same
        lifetime, reconnection and restart event)."""
        url = _ws_url(self.base_url, "/ws/state", rate_hz=_rate(rate_hz))
        async for s in self._stream_from(url, "state stream", _snap_dec, reconnect, on_restart):
            yield s

    async def stream(
        self,
        topic: type[TopicT],
        rate_hz: float = 10.0,
        reconnect: bool = True,
        on_restart: Callable[[Restarted], Any] | None = None,
    ) -> AsyncIterator[TopicT]:
        """``async for p in c.stream(PoseTopic, 5)``: see :meth:`Client.stream` (the same topics,
        lifetime, reconnection and restart event; ``aclose()`` on the client ends the iteration)."""
        path, dec = _topic_path(topic)
        url = _ws_url(self.base_url, path, rate_hz=_rate(rate_hz))
        async for s in self._stream_from(url, _what(path), dec, reconnect, on_restart):
            yield s

    async def _stream_from(
        self,
        url: str,
        what: str,
        dec: msgspec.json.Decoder[Any],
        reconnect: bool,
        on_restart: Callable[[Restarted], Any] | None,
    ) -> AsyncIterator[Any]:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed, InvalidMessage, InvalidStatus

        watch = _BootWatch(on_restart)
        delay = 0.2
        while not self._closed:
            try:
                async with connect(url, additional_headers={"Authorization": f"Bearer {self.token}"},
                                   ssl=_ssl_for(self.verify), max_size=None, open_timeout=5) as ws:  # fmt: skip
                    self._streams.add(ws)
                    try:
                        delay = 0.2
                        async for raw in ws:
                            s = dec.decode(raw)
                            ev = watch.see(s)
                            if ev is not None and on_restart is not None:
                                on_restart(ev)
                            yield s
                    finally:
                        self._streams.discard(ws)
                    if ws.close_code is not None and 4400 <= ws.close_code < 4500:
                        raise _stream_refusal(ws.close_code, ws.close_reason or "")
            except InvalidStatus as exc:
                if exc.response.status_code in (401, 403):
                    raise Unauthorized(exc.response.status_code, f"the {what} refused the token") from None
                if not reconnect:
                    raise ConnectionLost(0, f"{what} refused: {exc}") from None
            except (ConnectionClosed, InvalidMessage, OSError, TimeoutError) as exc:
                if self._closed:
                    return
                if (
                    isinstance(exc, ConnectionClosed)
                    and exc.rcvd is not None
                    and 4400 <= exc.rcvd.code < 4500
                ):
                    raise _stream_refusal(exc.rcvd.code, exc.rcvd.reason) from None
                if not reconnect:
                    raise ConnectionLost(0, f"{what} lost: {exc}") from None
            if self._closed:
                return
            await asyncio.sleep(delay)
            delay = min(2.0, delay * 2)

    async def set_arm_target(self, p_DE_m: V3, allow_clamp: bool = True) -> CommandOutcome:
        """See :meth:`Client.set_arm_target`."""
        return await self._command(*self._arm_target(p_DE_m, allow_clamp))

    async def set_arm_height(self, height_mm: float) -> CommandOutcome:
        """Arm height along z_D (mm); a lateral offset is kept."""
        return await self._command(*self._height(height_mm))

    async def set_stiffness(self, k_N_per_m: float) -> CommandOutcome:
        """See :meth:`Client.set_stiffness`."""
        return await self._command(*self._stiffness(k_N_per_m))

    async def set_compensation(self, enabled: bool) -> CommandOutcome:
        """Whether the arm compensates the body's motion."""
        return await self._command("POST", "/api/arm/compensation", {"enabled": _flag(enabled, "enabled")})

    async def set_arm_torque(self, enabled: bool) -> CommandOutcome:
        """Arm servo torque on or off."""
        return await self._command("POST", "/api/arm/torque", {"enabled": _flag(enabled, "enabled")})

    async def set_ee_target(self, p_WE_m: V3, mode: Literal["auto", "arm", "body"] = "auto",
                            allow_clamp: bool = True, wait: bool = False, tolerance_m: float = 0.005,
                            timeout_s: float = 10.0) -> CommandOutcome:  # fmt: skip
        """See :meth:`Client.set_ee_target`."""
        r = await self._command(*self._ee_target(p_WE_m, mode, allow_clamp))
        if wait:
            await self.wait_for(lambda s: s.ee_error_m is not None and s.ee_error_m < tolerance_m, timeout_s)
        return r

    async def set_body_target(self, p_WB_m: V3, wait: bool = False, tolerance_m: float = 0.05,
                              timeout_s: float = 30.0) -> CommandOutcome:  # fmt: skip
        """See :meth:`Client.set_body_target`."""
        req = self._body(p_WB_m)
        r = await self._command(*req)
        if wait:
            p = req[2]["p_WB_m"]
            await self.wait_for(lambda s: _near(s.p_WB, p, tolerance_m), timeout_s)
        return r

    async def set_attitude(
        self, pitch_deg: float | None = None, yaw_deg: float | None = None
    ) -> CommandOutcome:
        """Pitch and/or yaw references (deg)."""
        return await self._command(*self._attitude(pitch_deg, yaw_deg))

    async def arm(self) -> CommandOutcome:
        """Arm the motors (on the ground)."""
        return await self._command("POST", "/api/vehicle/arm")

    async def disarm(self) -> CommandOutcome:
        """Disarm the motors (on the ground). On the kept connection."""
        return await self._safety("/api/vehicle/disarm")

    async def takeoff(
        self, altitude_m: float = 1.0, wait: bool = False, timeout_s: float = 30.0
    ) -> CommandOutcome:
        """See :meth:`Client.takeoff`."""
        r = await self._command(*self._takeoff(altitude_m))
        if wait:
            await self.wait_for(
                lambda s: s.phase == "flying" and abs(-s.p_WB[2] - altitude_m) < 0.05, timeout_s
            )
        return r

    async def land(self, wait: bool = False, timeout_s: float = 60.0) -> CommandOutcome:
        """Land; ``wait``: until landed and disarmed. On the kept connection."""
        r = await self._safety("/api/vehicle/land")
        if wait:
            await self.wait_for(lambda s: s.landed and s.phase == "idle", timeout_s)
        return r

    async def kill(self, confirm: bool = False) -> CommandOutcome:
        """Motors off now. Needs ``confirm=True`` from the caller. On the kept connection."""
        self._confirm(confirm, "kill")
        return await self._safety("/api/vehicle/kill", {"confirm": True})

    async def reset_kill(self, confirm: bool = False) -> CommandOutcome:
        """After a kill, landed and disarmed: allow arming again. Needs ``confirm=True``."""
        self._confirm(confirm, "reset_kill")
        return await self._command("POST", "/api/vehicle/reset", {"confirm": True})

    @contextlib.asynccontextmanager
    async def flight(self, altitude_m: float = 1.0, timeout_s: float = 60.0) -> AsyncIterator[AsyncClient]:
        """Arm, take off and wait; on leaving the block (normally or by an exception) land and wait."""
        s = await self.state()
        if s.phase != "flying":
            if not s.armed:
                await self.arm()
            await self.takeoff(altitude_m, wait=True, timeout_s=timeout_s)
        try:
            yield self
        finally:
            if (await self.state()).phase in ("flying", "takeoff"):
                await self.land(wait=True, timeout_s=timeout_s)

    def teleop(
        self,
        rate_hz: float = 20.0,
        takeover: bool = True,
        on_refusal: Callable[[PliantAPIError], Any] | None = None,
    ) -> AsyncTeleop:
        """``async with c.teleop() as t: await t.arm_target(...)``: see :meth:`Client.teleop` (the
        same entry checks and refusals)."""
        return AsyncTeleop(self, rate_hz, takeover, on_refusal)

    async def take_control(self) -> CommandOutcome:
        """Take control from whoever holds it (a console, a mission: which then ends)."""
        return await self._command("POST", "/api/control/take")

    async def release_control(self) -> CommandOutcome:
        """Give control up (nobody holds it then)."""
        return await self._command("POST", "/api/control/release")

    async def resume(self) -> CommandOutcome:
        """After a protection: this principal's stream acts again; ends its teleop hold."""
        return await self._command("POST", "/api/control/resume")

    async def start_mission(self, spec: dict[str, Any]) -> MissionStatus:
        """Start a mission document; returns its status."""
        return _as(MissionStatus, await self._request("POST", "/api/missions", spec))

    async def mission(self, mid: str) -> MissionStatus:
        """A mission's status."""
        return _as(MissionStatus, await self._request("GET", f"/api/missions/{mid}", retry=True))

    async def missions(self) -> list[MissionStatus]:
        """Every mission kept."""
        return _as(list[MissionStatus], await self._request("GET", "/api/missions", retry=True))

    async def mission_log(self, mid: str) -> list[MissionLogRow]:
        """The samples a mission with ``log_rate_hz`` took."""
        return _as(list[MissionLogRow], await self._request("GET", f"/api/missions/{mid}/log", retry=True))

    async def abort_mission(self, mid: str) -> MissionStatus:
        """Abort a mission; returns its status once it ended."""
        return _as(MissionStatus, await self._request("POST", f"/api/missions/{mid}/abort"))

    async def wait_mission(self, mid: str, timeout_s: float = 300.0) -> MissionStatus:
        """Wait until a mission has ended; rides out restarts."""
        t_end = time.monotonic() + timeout_s
        st: MissionStatus | None = None
        while True:
            with contextlib.suppress(ConnectionLost, Unavailable):
                st = await self.mission(mid)
                if st.state in ENDED:
                    return st
            if time.monotonic() > t_end:
                raise TimeoutError(f"mission {mid} still {st.state if st else '?'} after {timeout_s} s")
            await asyncio.sleep(0.1)
