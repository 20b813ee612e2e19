"""The Python client of pliant's API, for scripts and missions: :class:`Client` (blocking) and
:class:`AsyncClient` (asyncio), the same methods.

    from pliant import Client

    with Client("http://127.0.0.1:8000", token) as c:
        with c.flight(altitude_m=1.2):            # arms, takes off, waits; lands on exit or error
            c.set_stiffness(200)
            for s in c.stream_state(rate_hz=20):  # reconnects across server restarts
                print(s["contact"]["estimate_N"])
                break
        m = c.start_mission(doc)
        c.wait_mission(m["id"])

Errors are typed (every one a :class:`PliantAPIError` with ``status`` and ``message``):
:class:`Unauthorized` (401/403), :class:`NotFound` (404), :class:`Conflict` (409: not now),
:class:`InvalidRequest` (422, with ``fields``), :class:`RateLimited` (429), :class:`Unavailable`
(503: a device or the flight core did not answer; not applied), :class:`ConnectionLost` (the
server cannot be reached). Commands are never retried by the client (a retry could apply one
twice); reads and waits ride out a server restart for ``reconnect_s``.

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
import ssl
import threading
import time
import urllib.parse
from collections.abc import AsyncIterator, Callable, Iterator
from typing import Any

import httpx

V3 = tuple[float, float, float] | list[float]
State = dict[str, Any]


class PliantAPIError(Exception):
    """A request the server refused (``status``, ``message``) or could not be made."""

    def __init__(self, status: int, message: str, body: Any = None) -> None:
        super().__init__(f"{status}: {message}")
        self.status = status
        self.message = message
        self.body = body


class Unauthorized(PliantAPIError):
    """401 (no or a wrong token) or 403 (the viewer token cannot command)."""


class NotFound(PliantAPIError):
    """404: no such mission."""


class Conflict(PliantAPIError):
    """409: not in this state (the phase, control held by another, a mission running)."""


class InvalidRequest(PliantAPIError):
    """422: invalid values; ``fields`` lists each field and what is wrong with it."""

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


def _vec(p: V3, name: str) -> list[float]:
    v = [float(x) for x in p]
    if len(v) != 3:
        raise ValueError(f"{name} needs 3 numbers, got {len(v)}")
    return v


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
    """What both clients share: the requests each method makes."""

    base_url: str
    token: str
    reconnect_s: float

    def _arm_target(self, p_DE_m: V3, allow_clamp: bool) -> tuple[str, str, dict[str, Any]]:
        return "POST", "/api/arm/target", {"p_DE_m": _vec(p_DE_m, "p_DE_m"), "clamp": allow_clamp}

    def _ee_target(self, p_WE_m: V3, mode: str, allow_clamp: bool) -> tuple[str, str, dict[str, Any]]:
        return (
            "POST",
            "/api/ee/target",
            {"p_WE_m": _vec(p_WE_m, "p_WE_m"), "mode": mode, "clamp": allow_clamp},
        )

    @staticmethod
    def _confirm(confirm: bool, what: str) -> None:
        if confirm is not True:
            raise ValueError(f"{what} needs confirm=True from the caller (it is never a stray call)")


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
        reconnect_s: float = 10.0,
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

    def _open_lane(self) -> None:
        if self._lane is None and self._lane_args is not None:
            verify, timeout_s, keepalive_s = self._lane_args
            self._lane = _SafetyLane(self.base_url, self.token, verify, timeout_s, keepalive_s)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connections (the kept one included)."""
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
                return _checked(self._http.request(method, path, json=body, headers=hdr))
            except httpx.TransportError as exc:
                if time.monotonic() >= t_end:
                    raise ConnectionLost(
                        0, f"cannot reach {self.base_url}: {type(exc).__name__}: {exc}"
                    ) from None
                time.sleep(0.2)

    def _command(self, method: str, path: str, body: Any = None) -> dict[str, Any]:
        return self._request(method, path, body)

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

    def health(self) -> dict[str, Any]:
        """``{"ok": ..., "backend": ..., "state_age_s": ..., "teleop_port": ...}`` (no token needed;
        ``teleop_port``: the teleop gateway's, 0 for none)."""
        return self._request("GET", "/api/health", retry=True)

    def state(self) -> State:
        """The latest snapshot (see ``GET /openapi.json``, schema ``Snapshot``)."""
        return self._request("GET", "/api/state", retry=True)

    def params(self) -> dict[str, Any]:
        """The robot parameters the server runs with."""
        return self._request("GET", "/api/params", retry=True)

    def wait_for(self, pred: Callable[[State], bool], timeout_s: float = 30.0, poll_s: float = 0.05) -> State:
        """Poll the state until ``pred(state)``; TimeoutError with the last phase. Rides out restarts."""
        t_end = time.monotonic() + timeout_s
        s: State = {}
        while True:
            with contextlib.suppress(ConnectionLost):
                s = self.state()
                if pred(s):
                    return s
            if time.monotonic() > t_end:
                raise TimeoutError(f"condition not met in {timeout_s} s (phase {s.get('phase')})")
            time.sleep(poll_s)

    def stream_state(
        self, rate_hz: float = 10.0, typed: bool = False, reconnect: bool = True
    ) -> Iterator[Any]:
        """Snapshots at ``rate_hz`` from ``/ws/state``, forever; reconnects (with a back-off) when the
        server restarts, unless ``reconnect`` is False. ``typed``: pliant.server.messages.Snapshot."""
        from websockets.exceptions import ConnectionClosed, InvalidMessage, InvalidStatus
        from websockets.sync.client import connect

        url = _ws_url(self.base_url, "/ws/state", rate_hz=rate_hz)
        delay = 0.2
        while True:
            try:
                with connect(url, additional_headers={"Authorization": f"Bearer {self.token}"},
                             ssl=_ssl_for(self.verify), max_size=None, open_timeout=5) as ws:  # fmt: skip
                    delay = 0.2
                    while True:
                        d = json.loads(ws.recv())
                        yield _typed(d) if typed else d
            except InvalidStatus as exc:
                if exc.response.status_code in (401, 403):
                    raise Unauthorized(
                        exc.response.status_code, "the state stream refused the token"
                    ) from None
                if not reconnect:
                    raise ConnectionLost(0, f"state stream refused: {exc}") from None
            except (ConnectionClosed, InvalidMessage, OSError, TimeoutError) as exc:
                # InvalidMessage: the port took the connection and closed it before answering (a
                # server starting or stopping on it)
                if not reconnect:
                    raise ConnectionLost(0, f"state stream lost: {exc}") from None
            time.sleep(delay)
            delay = min(2.0, delay * 2)

    # --- the arm ------------------------------------------------------------------------------

    def set_arm_target(self, p_DE_m: V3, allow_clamp: bool = True) -> dict[str, Any]:
        """Arm target in the delta frame D (m). Out of reach it is clamped into the workspace (the
        answer's ``warnings`` say by how much); with ``allow_clamp=False`` the server refuses it
        instead (:class:`InvalidRequest`)."""
        return self._command(*self._arm_target(p_DE_m, allow_clamp))

    def set_arm_height(self, height_mm: float) -> dict[str, Any]:
        """Arm height along z_D (mm); a lateral offset is kept."""
        return self._command("POST", "/api/arm/height", {"height_mm": float(height_mm)})

    def set_stiffness(self, k_N_per_m: float) -> dict[str, Any]:
        """Arm stiffness (N/m, within the characterised range): the arm moves to the height with that
        stiffness; a lateral offset is kept."""
        return self._command("POST", "/api/arm/stiffness", {"k_N_per_m": float(k_N_per_m)})

    def set_compensation(self, enabled: bool) -> dict[str, Any]:
        """Whether the arm compensates the body's motion (keeps the end effector still)."""
        return self._command("POST", "/api/arm/compensation", {"enabled": bool(enabled)})

    def set_arm_torque(self, enabled: bool) -> dict[str, Any]:
        """Arm servo torque on or off (on is refused while a servo reports a fault)."""
        return self._command("POST", "/api/arm/torque", {"enabled": bool(enabled)})

    def set_ee_target(self, p_WE_m: V3, mode: str = "auto", allow_clamp: bool = True, wait: bool = False,
                      tolerance_m: float = 0.005, timeout_s: float = 10.0) -> dict[str, Any]:  # fmt: skip
        """End-effector target in the world (NED, m); ``mode`` "arm", "body" or "auto" (the arm when
        it reaches, else the body). ``wait``: until the end effector is within ``tolerance_m``."""
        r = self._command(*self._ee_target(p_WE_m, mode, allow_clamp))
        if wait:
            self.wait_for(lambda s: s["ee_error_m"] is not None and s["ee_error_m"] < tolerance_m, timeout_s)
        return r

    # --- the body -----------------------------------------------------------------------------

    def set_body_target(self, p_WB_m: V3, wait: bool = False, tolerance_m: float = 0.05,
                        timeout_s: float = 30.0) -> dict[str, Any]:  # fmt: skip
        """Body position target (NED, m; z = -altitude), in flight. ``wait``: until within ``tolerance_m``."""
        p = _vec(p_WB_m, "p_WB_m")
        r = self._command("POST", "/api/body/target", {"p_WB_m": p})
        if wait:
            self.wait_for(lambda s: sum((a - b) ** 2 for a, b in zip(s["p_WB"], p, strict=True)) ** 0.5 < tolerance_m,
                          timeout_s)  # fmt: skip
        return r

    def set_attitude(self, pitch_deg: float | None = None, yaw_deg: float | None = None) -> dict[str, Any]:
        """Pitch and/or yaw references (deg)."""
        return self._command("POST", "/api/body/attitude", {"pitch_deg": pitch_deg, "yaw_deg": yaw_deg})

    # --- the vehicle --------------------------------------------------------------------------

    def arm(self) -> dict[str, Any]:
        """Arm the motors (on the ground)."""
        return self._command("POST", "/api/vehicle/arm")

    def disarm(self) -> dict[str, Any]:
        """Disarm the motors (on the ground). On the kept connection."""
        return self._safety("/api/vehicle/disarm")

    def takeoff(self, altitude_m: float = 1.0, wait: bool = False, timeout_s: float = 30.0) -> dict[str, Any]:
        """Take off to ``altitude_m`` (armed, on the ground). ``wait``: until flying there (5 cm)."""
        r = self._command("POST", "/api/vehicle/takeoff", {"altitude_m": float(altitude_m)})
        if wait:
            self.wait_for(
                lambda s: s["phase"] == "flying" and abs(-s["p_WB"][2] - altitude_m) < 0.05, timeout_s
            )
        return r

    def land(self, wait: bool = False, timeout_s: float = 60.0) -> dict[str, Any]:
        """Land (the motors disarm on the ground). ``wait``: until landed and disarmed. On the kept
        connection."""
        r = self._safety("/api/vehicle/land")
        if wait:
            self.wait_for(lambda s: s["landed"] and s["phase"] == "idle", timeout_s)
        return r

    def kill(self, confirm: bool = False) -> dict[str, Any]:
        """Motors off now: the robot falls. Needs ``confirm=True`` from the caller. On the kept
        connection: it never waits for a free one."""
        self._confirm(confirm, "kill")
        return self._safety("/api/vehicle/kill", {"confirm": True})

    def reset_kill(self, confirm: bool = False) -> dict[str, Any]:
        """After a kill, landed and disarmed: allow arming again. Needs ``confirm=True``."""
        self._confirm(confirm, "reset_kill")
        return self._command("POST", "/api/vehicle/reset", {"confirm": True})

    @contextlib.contextmanager
    def flight(self, altitude_m: float = 1.0, timeout_s: float = 60.0) -> Iterator[Client]:
        """Arm, take off and wait; on leaving the block (normally or by an exception) land and wait."""
        s = self.state()
        if s["phase"] != "flying":
            if not s["armed"]:
                self.arm()
            self.takeoff(altitude_m, wait=True, timeout_s=timeout_s)
        try:
            yield self
        finally:
            if self.state()["phase"] in ("flying", "takeoff"):
                self.land(wait=True, timeout_s=timeout_s)

    def teleop(self, rate_hz: float = 20.0, takeover: bool = True) -> Teleop:
        """A teleop session (``with c.teleop() as t: t.arm_target(...)``): heartbeats at ``rate_hz``
        keep the deadman fed while the block runs; leaving it closes the session cleanly (control is
        released; the robot keeps its last targets). While it is open this client's HTTP commands
        act as that session (one principal: they are not refused for the lock it holds). After a
        protection (a hold, the fold retract), its stream waits for :meth:`Teleop.resume`."""
        return Teleop(self, rate_hz, takeover)

    # --- control (the operator lock, pliant.server.sessions) ----------------------------------

    def take_control(self) -> dict[str, Any]:
        """Take control from whoever holds it (a console, a mission: which then ends)."""
        return self._command("POST", "/api/control/take")

    def release_control(self) -> dict[str, Any]:
        """Give control up (nobody holds it then)."""
        return self._command("POST", "/api/control/release")

    def resume(self) -> dict[str, Any]:
        """After a protection: this principal's stream acts again; ends its teleop hold."""
        return self._command("POST", "/api/control/resume")

    # --- missions -----------------------------------------------------------------------------

    def start_mission(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Start a mission document (see web/missions.py); returns its status (``id``)."""
        return self._request("POST", "/api/missions", spec)

    def mission(self, mid: str) -> dict[str, Any]:
        """A mission's status: state, step, progress, message, result, log, steps."""
        return self._request("GET", f"/api/missions/{mid}", retry=True)

    def missions(self) -> list[dict[str, Any]]:
        """Every mission kept (they survive restarts)."""
        return self._request("GET", "/api/missions", retry=True)

    def mission_log(self, mid: str) -> list[dict[str, Any]]:
        """The samples a mission with ``log_rate_hz`` took."""
        return self._request("GET", f"/api/missions/{mid}/log", retry=True)

    def abort_mission(self, mid: str) -> dict[str, Any]:
        """Abort a mission; returns its status once it ended in its safe state."""
        return self._request("POST", f"/api/missions/{mid}/abort")

    def wait_mission(self, mid: str, timeout_s: float = 300.0) -> dict[str, Any]:
        """Wait until a mission has ended (done, aborted, failed, interrupted); rides out restarts."""
        t_end = time.monotonic() + timeout_s
        m: dict[str, Any] = {}
        while True:
            with contextlib.suppress(ConnectionLost):
                m = self.mission(mid)
                if m["state"] in ("done", "aborted", "failed", "interrupted"):
                    return m
            if time.monotonic() > t_end:
                raise TimeoutError(f"mission {mid} still {m.get('state')} after {timeout_s} s")
            time.sleep(0.1)


class Teleop:
    """A blocking teleop session over ``/ws/teleop`` (from :meth:`Client.teleop`)."""

    def __init__(self, client: Client, rate_hz: float, takeover: bool) -> None:
        self.client = client
        self.period_s = 1.0 / rate_hz
        self.takeover = takeover
        self.replies: list[dict[str, Any]] = []
        self._ws: Any = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._last = 0.0
        self._id = 0
        self.url = ""  # where the session's socket is: the teleop gateway, or the main port
        self.session = 0  # its session in the flight core (from the socket's hello)

    def __enter__(self) -> Teleop:
        from websockets.exceptions import InvalidMessage
        from websockets.sync.client import connect

        c = self.client
        hdr = {"Authorization": f"Bearer {c.token}"}
        main = _ws_url(c.base_url, "/ws/teleop", key=1)
        urls = [main]
        port = c.health().get("teleop_port") or 0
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
            raise err
        hello = json.loads(self._ws.recv(timeout=10))["hello"]  # the session and its key
        self.session = int(hello["session"])
        c.session_key = hello["key"]
        if self.takeover:
            self._send({"takeover": True})
        self._threads = [
            threading.Thread(target=self._beat, daemon=True),
            threading.Thread(target=self._read, daemon=True),
        ]
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """End the session cleanly: control is released (a lost connection, not this, holds)."""
        self._stop.set()
        if self.client.session_key and self.session:
            self.client.session_key = ""
        with contextlib.suppress(Exception):
            self._ws.close()

    def resume(self) -> int:
        """After a protection: the stream acts again (ends this session's teleop hold)."""
        return self._send({"resume": True})

    def _send(self, msg: dict[str, Any]) -> int:
        with self._lock:
            self._id += 1
            msg = {**msg, "id": self._id}
            self._ws.send(json.dumps(msg))
            self._last = time.monotonic()
            return self._id

    def _beat(self) -> None:
        while not self._stop.wait(self.period_s / 2):
            if time.monotonic() - self._last >= self.period_s:
                with contextlib.suppress(Exception):
                    self._send({"heartbeat": True})

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                self.replies.append(json.loads(self._ws.recv(timeout=0.5)))
                del self.replies[:-1000]
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed
                return

    def arm_target(self, p_DE_m: V3) -> int:
        """Send an arm target (D, m); returns its id (its answer arrives in ``replies``)."""
        return self._send({"p_DE_m": _vec(p_DE_m, "p_DE_m")})

    def ee_target(self, p_WE_m: V3, mode: str = "auto") -> int:
        """Send an end-effector target (W, m)."""
        return self._send({"p_WE_m": _vec(p_WE_m, "p_WE_m"), "mode": mode})


def _typed(d: dict[str, Any]) -> Any:
    import msgspec

    from pliant.server.messages import Snapshot

    return msgspec.convert(d, Snapshot)


class AsyncClient(_Common):
    """Asynchronous client: the same methods as :class:`Client`, awaitable. The connection kept for
    kill, land and disarm is opened on entering ``async with`` (or at the first of them)."""

    def __init__(self, base_url: str, token: str, timeout_s: float = 10.0, reconnect_s: float = 10.0,
                 verify: Any = True, http: httpx.AsyncClient | None = None,
                 keepalive_s: float = KEEPALIVE_S) -> None:  # fmt: skip
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.reconnect_s = reconnect_s
        self.verify = verify
        self._http = http or httpx.AsyncClient(base_url=self.base_url, timeout=timeout_s, verify=verify)
        self._http.headers["Authorization"] = f"Bearer {token}"
        self._lane_args = None if http is not None else (timeout_s, keepalive_s)
        self._lane: httpx.AsyncClient | None = None
        self._where = _Where(self.base_url)
        self._keeper: asyncio.Task[None] | None = None

    async def __aenter__(self) -> AsyncClient:
        self._open_lane()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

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
                except (httpx.HTTPError, ValueError):
                    where.url = where.main
                await asyncio.sleep(keepalive_s)

        self._keeper = asyncio.get_running_loop().create_task(keep())

    async def _safety(self, path: str, body: Any = None) -> dict[str, Any]:
        """Kill, land or disarm: on the kept connection."""
        self._open_lane()
        if self._lane is None:
            return await self._request("POST", path, body)
        async with self._lane_lock:
            return await self._lane_post(path, body)

    async def _lane_post(self, path: str, body: Any) -> dict[str, Any]:
        assert self._lane is not None
        where = self._where
        url = where.url
        try:
            try:
                try:
                    r = await self._lane.post(f"{url}{path}", json=body)
                except _STALE:
                    r = await self._lane.post(
                        f"{url}{path}", json=body
                    )  # idempotent: see the module docstring
            except httpx.TransportError:
                if url == where.main:
                    raise
                where.url = where.main  # the gateway went away: the main port, at once
                r = await self._lane.post(f"{where.main}{path}", json=body)
        except httpx.TransportError as exc:
            raise ConnectionLost(0, f"cannot reach {self.base_url}: {type(exc).__name__}: {exc}") from None
        return _checked(r)

    async def aclose(self) -> None:
        """Close the connections (the kept one included)."""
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
                return _checked(await self._http.request(method, path, json=body))
            except httpx.TransportError as exc:
                if time.monotonic() >= t_end:
                    raise ConnectionLost(
                        0, f"cannot reach {self.base_url}: {type(exc).__name__}: {exc}"
                    ) from None
                await asyncio.sleep(0.2)

    async def _command(self, method: str, path: str, body: Any = None) -> dict[str, Any]:
        return await self._request(method, path, body)

    async def health(self) -> dict[str, Any]:
        """``{"ok": ..., "backend": ..., "state_age_s": ...}``."""
        return await self._request("GET", "/api/health", retry=True)

    async def state(self) -> State:
        """The latest snapshot."""
        return await self._request("GET", "/api/state", retry=True)

    async def params(self) -> dict[str, Any]:
        """The robot parameters the server runs with."""
        return await self._request("GET", "/api/params", retry=True)

    async def wait_for(
        self, pred: Callable[[State], bool], timeout_s: float = 30.0, poll_s: float = 0.05
    ) -> State:
        """Poll the state until ``pred(state)``; TimeoutError with the last phase."""
        t_end = time.monotonic() + timeout_s
        s: State = {}
        while True:
            with contextlib.suppress(ConnectionLost):
                s = await self.state()
                if pred(s):
                    return s
            if time.monotonic() > t_end:
                raise TimeoutError(f"condition not met in {timeout_s} s (phase {s.get('phase')})")
            await asyncio.sleep(poll_s)

    async def stream_state(
        self, rate_hz: float = 10.0, typed: bool = False, reconnect: bool = True
    ) -> AsyncIterator[Any]:
        """Snapshots at ``rate_hz``, forever; reconnects across server restarts."""
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed, InvalidMessage, InvalidStatus

        url = _ws_url(self.base_url, "/ws/state", rate_hz=rate_hz)
        delay = 0.2
        while True:
            try:
                async with connect(url, additional_headers={"Authorization": f"Bearer {self.token}"},
                                   ssl=_ssl_for(self.verify), max_size=None, open_timeout=5) as ws:  # fmt: skip
                    delay = 0.2
                    async for raw in ws:
                        d = json.loads(raw)
                        yield _typed(d) if typed else d
            except InvalidStatus as exc:
                if exc.response.status_code in (401, 403):
                    raise Unauthorized(
                        exc.response.status_code, "the state stream refused the token"
                    ) from None
                if not reconnect:
                    raise ConnectionLost(0, f"state stream refused: {exc}") from None
            except (ConnectionClosed, InvalidMessage, OSError, TimeoutError) as exc:
                # InvalidMessage: the port took the connection and closed it before answering (a
                # server starting or stopping on it)
                if not reconnect:
                    raise ConnectionLost(0, f"state stream lost: {exc}") from None
            await asyncio.sleep(delay)
            delay = min(2.0, delay * 2)

    async def set_arm_target(self, p_DE_m: V3, allow_clamp: bool = True) -> dict[str, Any]:
        """Arm target in D (m); clamped when out of reach, or refused with ``allow_clamp=False``."""
        return await self._command(*self._arm_target(p_DE_m, allow_clamp))

    async def set_arm_height(self, height_mm: float) -> dict[str, Any]:
        """Arm height along z_D (mm); a lateral offset is kept."""
        return await self._command("POST", "/api/arm/height", {"height_mm": float(height_mm)})

    async def set_stiffness(self, k_N_per_m: float) -> dict[str, Any]:
        """Arm stiffness (N/m); a lateral offset is kept."""
        return await self._command("POST", "/api/arm/stiffness", {"k_N_per_m": float(k_N_per_m)})

    async def set_compensation(self, enabled: bool) -> dict[str, Any]:
        """Whether the arm compensates the body's motion."""
        return await self._command("POST", "/api/arm/compensation", {"enabled": bool(enabled)})

    async def set_arm_torque(self, enabled: bool) -> dict[str, Any]:
        """Arm servo torque on or off."""
        return await self._command("POST", "/api/arm/torque", {"enabled": bool(enabled)})

    async def set_ee_target(self, p_WE_m: V3, mode: str = "auto", allow_clamp: bool = True, wait: bool = False,
                            tolerance_m: float = 0.005, timeout_s: float = 10.0) -> dict[str, Any]:  # fmt: skip
        """End-effector target in the world (m); ``wait``: until within ``tolerance_m``."""
        r = await self._command(*self._ee_target(p_WE_m, mode, allow_clamp))
        if wait:
            await self.wait_for(
                lambda s: s["ee_error_m"] is not None and s["ee_error_m"] < tolerance_m, timeout_s
            )
        return r

    async def set_body_target(self, p_WB_m: V3, wait: bool = False, tolerance_m: float = 0.05,
                              timeout_s: float = 30.0) -> dict[str, Any]:  # fmt: skip
        """Body position target (NED, m), in flight; ``wait``: until within ``tolerance_m``."""
        p = _vec(p_WB_m, "p_WB_m")
        r = await self._command("POST", "/api/body/target", {"p_WB_m": p})
        if wait:
            await self.wait_for(lambda s: sum((a - b) ** 2 for a, b in zip(s["p_WB"], p, strict=True)) ** 0.5
                                < tolerance_m, timeout_s)  # fmt: skip
        return r

    async def set_attitude(
        self, pitch_deg: float | None = None, yaw_deg: float | None = None
    ) -> dict[str, Any]:
        """Pitch and/or yaw references (deg)."""
        return await self._command("POST", "/api/body/attitude", {"pitch_deg": pitch_deg, "yaw_deg": yaw_deg})

    async def arm(self) -> dict[str, Any]:
        """Arm the motors (on the ground)."""
        return await self._command("POST", "/api/vehicle/arm")

    async def disarm(self) -> dict[str, Any]:
        """Disarm the motors (on the ground). On the kept connection."""
        return await self._safety("/api/vehicle/disarm")

    async def takeoff(
        self, altitude_m: float = 1.0, wait: bool = False, timeout_s: float = 30.0
    ) -> dict[str, Any]:
        """Take off to ``altitude_m``; ``wait``: until flying there."""
        r = await self._command("POST", "/api/vehicle/takeoff", {"altitude_m": float(altitude_m)})
        if wait:
            await self.wait_for(
                lambda s: s["phase"] == "flying" and abs(-s["p_WB"][2] - altitude_m) < 0.05, timeout_s
            )
        return r

    async def land(self, wait: bool = False, timeout_s: float = 60.0) -> dict[str, Any]:
        """Land; ``wait``: until landed and disarmed. On the kept connection."""
        r = await self._safety("/api/vehicle/land")
        if wait:
            await self.wait_for(lambda s: s["landed"] and s["phase"] == "idle", timeout_s)
        return r

    async def kill(self, confirm: bool = False) -> dict[str, Any]:
        """Motors off now. Needs ``confirm=True`` from the caller. On the kept connection."""
        self._confirm(confirm, "kill")
        return await self._safety("/api/vehicle/kill", {"confirm": True})

    async def reset_kill(self, confirm: bool = False) -> dict[str, Any]:
        """After a kill, landed and disarmed: allow arming again. Needs ``confirm=True``."""
        self._confirm(confirm, "reset_kill")
        return await self._command("POST", "/api/vehicle/reset", {"confirm": True})

    async def take_control(self) -> dict[str, Any]:
        """Take control from whoever holds it (a console, a mission: which then ends)."""
        return await self._command("POST", "/api/control/take")

    async def release_control(self) -> dict[str, Any]:
        """Give control up (nobody holds it then)."""
        return await self._command("POST", "/api/control/release")

    async def resume(self) -> dict[str, Any]:
        """After a protection: this principal's stream acts again; ends its teleop hold."""
        return await self._command("POST", "/api/control/resume")

    @contextlib.asynccontextmanager
    async def flight(self, altitude_m: float = 1.0, timeout_s: float = 60.0) -> AsyncIterator[AsyncClient]:
        """Arm, take off and wait; on leaving the block (normally or by an exception) land and wait."""
        s = await self.state()
        if s["phase"] != "flying":
            if not s["armed"]:
                await self.arm()
            await self.takeoff(altitude_m, wait=True, timeout_s=timeout_s)
        try:
            yield self
        finally:
            if (await self.state())["phase"] in ("flying", "takeoff"):
                await self.land(wait=True, timeout_s=timeout_s)

    async def start_mission(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Start a mission document; returns its status."""
        return await self._request("POST", "/api/missions", spec)

    async def mission(self, mid: str) -> dict[str, Any]:
        """A mission's status."""
        return await self._request("GET", f"/api/missions/{mid}", retry=True)

    async def missions(self) -> list[dict[str, Any]]:
        """Every mission kept."""
        return await self._request("GET", "/api/missions", retry=True)

    async def mission_log(self, mid: str) -> list[dict[str, Any]]:
        """The samples a mission with ``log_rate_hz`` took."""
        return await self._request("GET", f"/api/missions/{mid}/log", retry=True)

    async def abort_mission(self, mid: str) -> dict[str, Any]:
        """Abort a mission; returns its status once it ended."""
        return await self._request("POST", f"/api/missions/{mid}/abort")

    async def wait_mission(self, mid: str, timeout_s: float = 300.0) -> dict[str, Any]:
        """Wait until a mission has ended; rides out restarts."""
        t_end = time.monotonic() + timeout_s
        m: dict[str, Any] = {}
        while True:
            with contextlib.suppress(ConnectionLost):
                m = await self.mission(mid)
                if m["state"] in ("done", "aborted", "failed", "interrupted"):
                    return m
            if time.monotonic() > t_end:
                raise TimeoutError(f"mission {mid} still {m.get('state')} after {timeout_s} s")
            await asyncio.sleep(0.1)
