"""``pliant replay FILE --console``: a flight record played into the operator console itself.

The same page as a live flight (``web/console``), served read-only (the viewer's page: no command
control at all) in *replay mode*: the status bar, the alert list, the plots and the 3D view show the
recorded robot at the playback time, and a timeline card plays, pauses, seeks and lists the
record's events with the safety events first, filters, and the wall-clock time of each.

The record is read only through :func:`pliant.server.recorder.read_record` (topic, log time,
message), whatever its format on disk. The alerts are the flight core's own list, recorded as it
changed (``/alert``); a record from before that channel has them rebuilt by an
:class:`~pliant.server.alerts.AlertLog` fed with the recorded snapshots and journal lines in order
(which misses a level that lasted less than the time between two recorded states). Either way the
severities and the true times are those the operator saw. The 3D view is the live
console's viser scene (:class:`~pliant.web.ui.OperatorUI` without its side panel), drawn from the
recorded snapshot at the playback time. Everything listens on loopback only.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import io
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import msgspec
from fastapi import FastAPI, HTTPException, Query, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, Response
from pydantic import BaseModel, ConfigDict

from pliant.control.params import Params, default_params
from pliant.server.alerts import AlertLog
from pliant.server.messages import AlertView, Snapshot
from pliant.server.recorder import read_record
from pliant.web.commands import CommandError, CommandResult
from pliant.web.ui import OperatorUI

#: how an event of the record is shown in the timeline: its kind (a filter), its severity
SAFETY_SOURCES = ("safety", "folding", "arm", "battery")


class _ReadOnly:
    """The command API of a replay: every command refused, with the reason."""

    def __init__(self) -> None:
        self.settings = SimpleNamespace(backend="replay", pitch_max_deg=30.0)
        self.sync = self

    def __getattr__(self, name: str) -> Any:
        def refuse(*args: Any, **kw: Any) -> CommandResult:
            raise CommandError("this is a replay of a flight record: nothing can be commanded", 409)

        return refuse


class ControlIn(BaseModel):
    """Playback: play or pause, the speed, a seek (s from the record's start)."""

    model_config = ConfigDict(extra="forbid")
    playing: bool | None = None
    speed: float | None = None
    seek_s: float | None = None


class Record:
    """A record's snapshots (at their log times, s), the core's alerts and the timeline events."""

    def __init__(self, path: str | Path) -> None:
        msgs = read_record(path)
        raw = [(t / 1e9, m) for topic, t, m in msgs if topic == "/state"]
        if not raw:
            raise ValueError(f"{path}: no /state messages to replay")
        try:
            self.states = [(t, msgspec.convert(m, Snapshot)) for t, m in raw]
        except msgspec.ValidationError as exc:
            raise ValueError(f"{path}: its states are not this version's snapshots ({exc}); replay it "
                             "with the pliant version that recorded it") from None  # fmt: skip
        self.raw = [m for _, m in raw]
        self.times = [t for t, _ in self.states]
        self.t0, self.t1 = self.times[0], self.times[-1]
        lines = sorted(
            ((t / 1e9, m) for topic, t, m in msgs if topic == "/warning" and isinstance(m, dict)),
            key=lambda x: x[0],
        )
        # The core's alert list, rebuilt as it was: every snapshot and journal line in order.
        log = AlertLog()
        j = 0
        for t, s in self.states:
            while j < len(lines) and lines[j][0] <= t:
                lt, lm = lines[j]
                sev = lm.get("severity", "warning")
                log.journal_line(
                    sev if sev in ("info", "warning", "critical") else "warning",
                    str(lm.get("text", "")),
                    self.wall(lt),
                )
                j += 1
            log.update(s, now=t)
        self.alerts: list[AlertView] = log.history()
        recorded = [m for topic, _, m in msgs if topic == "/alert" and isinstance(m, dict)]
        if recorded:
            # the core's own list, as the operator saw it (a one-tick critical folding level that
            # fell between two recorded states included); a record from before it was kept is rebuilt
            kept: dict[int, AlertView] = {}
            for d in recorded:
                try:
                    a = msgspec.convert(d, AlertView)
                except msgspec.ValidationError:
                    continue
                if a.replaces:
                    kept.pop(a.replaces, None)
                kept[a.seq] = a
            self.alerts = sorted(kept.values(), key=lambda a: a.seq)
        self.commands = [(t / 1e9, m) for topic, t, m in msgs if topic == "/command" and isinstance(m, dict)]

    def wall(self, t: float) -> float:
        """The wall-clock time (s since the epoch) of log time ``t``: the snapshot's own."""
        i = max(0, bisect.bisect_right(self.times, t) - 1)
        s = self.states[i][1]
        return (s.wall_time or self.times[i]) + (t - self.times[i])

    def index_at(self, t: float) -> int:
        return max(0, bisect.bisect_right(self.times, t) - 1)

    def timeline(self) -> list[dict[str, Any]]:
        """Every event: the core's alerts (safety ones marked), then the commands (their own filter:
        a teleop stream is 20 of them a second). Each with its wall time and its replay time."""
        out: list[dict[str, Any]] = []
        for a in self.alerts:
            kind = "safety" if a.source in SAFETY_SOURCES or a.severity == "critical" else "alert"
            t_rec = self.t0 + (a.t_wall - self.wall(self.t0))
            out.append({"kind": kind, "severity": a.severity, "source": a.source, "text": a.text,
                        "t_wall": a.t_wall, "t_s": t_rec - self.t0, "count": a.count})  # fmt: skip
        for t, m in self.commands:
            ok = m.get("ok")
            msg = str(m.get("message") or "")
            text = f"{m.get('name', 'command')} {'ok' if ok else 'refused'}" + (
                f": {msg}" if msg and not ok else ""
            )
            out.append({"kind": "command", "severity": "info", "source": "command", "text": text[:300],
                        "t_wall": self.wall(t), "t_s": t - self.t0, "count": 1})  # fmt: skip
        out.sort(key=lambda e: e["t_s"])
        return out

    def history(self, rate_hz: float = 10.0) -> list[list[float | None]]:
        """The plots' rows at ``rate_hz``: [wall s, core s, force N, k commanded, k measured, error mm]."""
        rows: list[list[float | None]] = []
        last = -1e9
        for t, s in self.states:
            if t - last < 1.0 / rate_hz:
                continue
            last = t
            err = None
            if s.ee_W is not None:
                err = sum((a - b) ** 2 for a, b in zip(s.ee_W, s.ee_ref_W, strict=True)) ** 0.5 * 1e3
            force = s.contact.estimate_N if s.contact is not None else None
            rows.append([s.wall_time, s.t_s, force, s.stiffness_target_N_per_m, s.stiffness_N_per_m, err])
        return rows


class Player:
    """The playback clock: play, pause, speed, seek (record time, s). Thread-safe."""

    def __init__(self, rec: Record) -> None:
        self.rec = rec
        self._lock = threading.Lock()
        self._t = rec.t0
        self._at = time.monotonic()
        self.playing = True
        self.speed = 1.0

    def now(self) -> float:
        with self._lock:
            if self.playing:
                self._t = min(self.rec.t1, self._t + (time.monotonic() - self._at) * self.speed)
                if self._t >= self.rec.t1:
                    self.playing = False
            self._at = time.monotonic()
            return self._t

    def control(
        self, playing: bool | None = None, speed: float | None = None, seek_s: float | None = None
    ) -> None:
        self.now()
        with self._lock:
            if speed is not None:
                if not 0.05 <= speed <= 20.0:
                    raise ValueError(f"speed {speed} outside [0.05, 20]")
                self.speed = speed
            if seek_s is not None:
                self._t = min(max(self.rec.t0 + seek_s, self.rec.t0), self.rec.t1)
            if playing is not None:
                self.playing = playing
                if playing and self._t >= self.rec.t1:
                    self._t = self.rec.t0

    def status(self) -> dict[str, Any]:
        t = self.now()
        return {"t_s": t - self.rec.t0, "duration_s": self.rec.t1 - self.rec.t0, "t_wall": self.rec.wall(t),
                "playing": self.playing, "speed": self.speed}  # fmt: skip


class ReplayScene(OperatorUI):
    """The console's 3D view drawn from the recorded snapshot at the playback time (no side panel)."""

    def __init__(self, player: Player, params: Params) -> None:
        self.player = player
        super().__init__(
            _ReadOnly(),  # type: ignore[arg-type]  # inert: every command refused
            None,
            params,
            None,
            asyncio.new_event_loop(),
            port=0,
            guarded=False,
            panels=False,
        )

    def _current(self) -> Any:
        rec = self.player.rec
        return rec.states[rec.index_at(self.player.now())][1]


def make_replay_app(rec: Record, player: Player, viser_port: int, params: Params | None = None) -> FastAPI:
    """The console's page and files, the state stream at the playback time, the alerts up to it,
    the timeline, the plots' history and the playback control."""
    from pliant import __version__
    from pliant.web.app import _viser_index
    from pliant.web.auth import Role
    from pliant.web.operator_console import CSP, FILES, console_page, read_file

    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
    s0 = rec.states[0][1]
    st = (params or default_params()).stiffness  # the page's stiffness curve (what a height means)
    cfg = {
        "version": __version__,
        "backend": "replay",
        "fc_mode": "",
        "deadman_s": 0,
        "control_rate_hz": s0.loop.rate_hz if s0.loop is not None else 0,
        "max_step_m": 0,
        "pitch_max_deg": 30,
        "altitude_m": [0, 0],
        "arm": {
            "z_mm": [st.z_min * 1e3, st.z_max * 1e3],
            "k_N_per_m": list(st.k_range),
            "c": [st.c0, st.c1, st.c2],
        },
        "teleop": {},
        "missions": {},
        "replay": {"duration_s": rec.t1 - rec.t0, "viser_ws": f"ws://127.0.0.1:{viser_port}"},
    }

    @app.get("/")
    def page() -> Response:
        html = console_page(Role.VIEWER, cfg).replace(
            'data-role="viewer"', 'data-role="viewer" data-replay="1"'
        )
        return HTMLResponse(html, headers={"Cache-Control": "no-store", "Content-Security-Policy": CSP})

    for name, media in FILES.items():

        def serve(_n: str = name, _m: str = media) -> Response:
            return Response(read_file(_n), media_type=_m, headers={"Cache-Control": "no-cache"})

        app.add_api_route(f"/console/{name}", serve, methods=["GET"])

    @app.get("/ui")
    def ui() -> Response:
        return HTMLResponse(_viser_index(), headers={"Cache-Control": "no-store"})

    @app.websocket("/ws/state")
    async def state(ws: WebSocket) -> None:
        await ws.accept()
        try:
            while True:
                i = rec.index_at(player.now())
                await ws.send_text(msgspec.json.encode(rec.raw[i]).decode())
                await asyncio.sleep(0.05)
        except (WebSocketDisconnect, RuntimeError):
            return

    @app.get("/console/alerts")
    def alerts(after: int = Query(0, ge=0)) -> dict[str, Any]:
        """The core's alerts up to the playback time (all of them with ``seq`` > ``after``)."""
        t_wall = rec.wall(player.now())
        shown = [a for a in rec.alerts if a.t_wall <= t_wall + 1e-6]
        # an alert not yet reached is not shown: a seek back starts the list again (seq 0)
        return {
            "seq": len(shown),
            "alerts": [dict(msgspec.to_builtins(a), seq=i + 1) for i, a in enumerate(shown) if i + 1 > after],
        }

    @app.get("/api/missions")
    def missions() -> list[Any]:
        return []

    @app.get("/replay/timeline")
    def timeline() -> dict[str, Any]:
        return {"events": rec.timeline(), "duration_s": rec.t1 - rec.t0, "t0_wall": rec.wall(rec.t0)}

    @app.get("/replay/history")
    def history() -> dict[str, Any]:
        return {"rows": rec.history()}

    @app.get("/replay/status")
    def status() -> dict[str, Any]:
        return player.status()

    @app.post("/replay/control")
    def control(body: ControlIn) -> dict[str, Any]:
        try:
            player.control(body.playing, body.speed, body.seek_s)
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None
        return player.status()

    return app


class ReplayConsole:
    """The record, its player, the 3D scene and the console's server (uvicorn on loopback)."""

    def __init__(self, path: str | Path, port: int = 0, params: Params | None = None) -> None:
        import socket

        import uvicorn

        self.record = Record(path)
        self.player = Player(self.record)
        self.scene = ReplayScene(self.player, params or default_params())
        if not port:
            with socket.socket() as sk:
                sk.bind(("127.0.0.1", 0))
                port = int(sk.getsockname()[1])
        self.port = port
        app = make_replay_app(self.record, self.player, self.scene.port, params)
        self._server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        self._thread = threading.Thread(target=self._server.run, name="pliant-replay-console", daemon=True)
        self._thread.start()
        t_end = time.monotonic() + 30.0
        while not self._server.started and time.monotonic() < t_end and self._thread.is_alive():
            time.sleep(0.05)  # pacing: uvicorn starting on its own thread
        if not self._server.started:
            raise RuntimeError("the replay console's server did not start")

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(5.0)
        with contextlib.redirect_stdout(io.StringIO()):
            self.scene.stop()


def replay_console(path: str | Path, port: int = 0, seconds: float | None = None) -> int:
    """Serve the record in the console until Ctrl-C (or ``seconds``); prints the loopback URL."""
    rc = ReplayConsole(path, port=port)
    r = rc.record
    print(f"pliant replay: {len(r.states)} states over {r.t1 - r.t0:.1f} s; open {rc.url}", flush=True)
    stop = threading.Event()
    try:
        stop.wait(seconds) if seconds is not None else stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        rc.stop()
    return 0
