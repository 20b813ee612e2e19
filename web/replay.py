"""`pliant replay FILE`: play a flight record into the same viser view, with a timeline.

The recorded ``/state`` snapshots drive the operator UI's own scene, folding panel, status and plots;
a "Replay" folder has play/pause, speed and a time slider to seek. The controls that would command
the robot are inert (a record cannot be flown). The viser server listens on loopback only.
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

from pliant.control.params import Params, default_params
from pliant.server.messages import Snapshot
from pliant.server.recorder import read_record
from pliant.web.commands import CommandError, CommandResult
from pliant.web.ui import OperatorUI


class _ReadOnly:
    """Stands in for the command API during a replay: every command is refused with a reason."""

    def __init__(self, settings: Any) -> None:
        self.settings = settings
        self.sync = self

    def __getattr__(self, name: str) -> Any:
        def refuse(*args: Any, **kw: Any) -> CommandResult:
            raise CommandError("this is a replay of a flight record: nothing can be commanded", 409)

        return refuse


def _snapshot(d: dict[str, Any]) -> Snapshot:
    return msgspec.convert(d, Snapshot)


class ReplayUI(OperatorUI):
    """The operator UI fed from a record instead of the control loop."""

    def __init__(self, path: str | Path, params: Params | None = None, port: int = 0) -> None:
        msgs = read_record(path)
        self.states = [(t / 1e9, m) for topic, t, m in msgs if topic == "/state"]
        if not self.states:
            raise ValueError(f"{path}: no /state messages to replay")
        try:
            _snapshot(self.states[0][1])
        except msgspec.ValidationError as exc:
            raise ValueError(f"{path}: its states are not this version's snapshots ({exc}); replay it with the "
                             "pliant version that recorded it") from None  # fmt: skip
        self.events = [
            (t / 1e9, topic, m) for topic, t, m in msgs if topic in ("/warning", "/safety", "/command")
        ]
        self.times = [t for t, _ in self.states]
        self.t0, self.t1 = self.times[0], self.times[-1]
        settings = SimpleNamespace(backend="replay", pitch_max_deg=30.0)
        p = params or default_params()
        self.playing = True
        self.speed = 1.0
        self.t_play = self.t0
        self._seek_at = 0.0  # perf_counter of the operator's last seek
        self._seeking = False
        # An operator's seek, applied by the playback thread, the one writer of t_play: a seek
        # written from viser's thread could land between that thread's read and write of t_play
        # while playing, and be shifted by a frame's advance or lost.
        self._seek_to: float | None = None
        super().__init__(
            _ReadOnly(settings),  # type: ignore[arg-type]  # inert: every command refused (read-only)
            None,
            p,
            None,
            asyncio.new_event_loop(),
            port=port,
            guarded=False,
        )

    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Replay"):
            self.replay_md = gui.add_markdown("")
            self.b_play = gui.add_button("Pause")
            self.d_speed = gui.add_dropdown(
                "Speed", options=("0.25x", "0.5x", "1x", "2x", "5x"), initial_value="1x"
            )
            self.s_time = gui.add_slider(
                "Time (s)", min=0.0, max=max(self.t1 - self.t0, 0.1), step=0.05, initial_value=0.0
            )
        self.b_play.on_click(self._toggle)
        self.d_speed.on_update(lambda ev: setattr(self, "speed", float(self.d_speed.value.rstrip("x"))))
        self.s_time.on_update(self._seek)
        super()._build_gui()

    def _toggle(self, ev: Any) -> None:
        self.playing = not self.playing
        self.b_play.label = "Pause" if self.playing else "Play"

    def _seek(self, ev: Any) -> None:
        if self._seeking or ev.client is None:
            return
        self._seek_at = time.perf_counter()
        self._seek_to = self.t0 + float(self.s_time.value)

    def _show_recorded_inputs(self, s: Any) -> None:
        """Put the operator's recorded inputs on the (inert) controls."""
        p = self.panel
        assert p is not None
        if s.p_DE_ref:
            p.s_height.value = round(s.p_DE_ref[2] * 1e3 * 2) / 2
            p.s_stiff.value = round(self.params.stiffness.stiffness_clamped(s.p_DE_ref[2]))
        p.s_pitch.value = round(s.pitch_ref_deg * 2) / 2
        p.s_yaw.value = round(s.yaw_ref_deg)
        p.c_comp.value = bool(s.compensate)

    def state_at(self, t: float) -> dict[str, Any]:
        i = max(0, bisect.bisect_right(self.times, t) - 1)
        return self.states[i][1]

    def _run(self) -> None:
        period = 1.0 / self.RATE_HZ
        plot_every = max(1, int(self.RATE_HZ / self.PLOT_HZ))
        k = 0
        last = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            seek, self._seek_to = self._seek_to, None
            if seek is not None:  # the seek's frame shows the instant sought, then playback goes on
                self.t_play = seek
                if self.panel is not None:
                    self.panel.hist.clear()
                self.scene.trail_points.clear()
            advanced = self.playing and seek is None
            if advanced:
                self.t_play = min(self.t1, self.t_play + (now - last) * self.speed)
                if self.t_play >= self.t1:
                    self.playing = False
                    self.b_play.label = "Play"
            last = now
            d = self.state_at(self.t_play)
            s = _snapshot(d)
            try:
                if self.panel is not None:
                    self.panel.sync(lambda s=s: self._show_recorded_inputs(s))
                fut = asyncio.run_coroutine_threadsafe(
                    self._update_async(s, k % plot_every == 0), self._viser_loop
                )
                fut.result(timeout=2.0)
                # The slider follows playback only while playing, and not just after an operator's
                # seek: writing it then could overwrite the value the seek is about to read (a lost seek).
                if advanced and now - self._seek_at > 0.5:
                    self._seeking = True
                    try:
                        self.s_time.value = round(self.t_play - self.t0, 2)
                    finally:
                        self._seeking = False
                recent = [e for e in self.events if e[0] <= self.t_play][-4:]
                lines = [f"- {e[0] - self.t0:7.2f} s {e[1]}: {_brief(e[2])}" for e in recent]
                self.replay_md.content = (f"**t = {self.t_play - self.t0:.2f} s** of {self.t1 - self.t0:.1f} s"
                                          f" · {'playing' if self.playing else 'paused'}\n\n" + "\n".join(lines))  # fmt: skip
            except Exception:  # noqa: BLE001 - a bad frame must not stop the replay
                pass
            k += 1
            self._stop.wait(max(0.0, period - (time.perf_counter() - now)))


def _brief(m: dict[str, Any]) -> str:
    if "text" in m:
        return str(m["text"])[:100]
    if "to" in m:
        return f"{m['from']} -> {m['to']}: {m.get('reason', '')}"[:100]
    return f"{m.get('name')} {'ok' if m.get('ok') else 'refused'}"


def replay(path: str | Path, port: int = 0, seconds: float | None = None) -> int:
    """Serve the replay until Ctrl-C (or ``seconds``); prints the loopback URL."""
    ui = ReplayUI(path, port=port)
    print(
        f"pliant replay: {len(ui.states)} states over {ui.t1 - ui.t0:.1f} s; open http://127.0.0.1:{ui.port}/",
        flush=True,
    )
    stop = threading.Event()
    try:
        stop.wait(seconds) if seconds is not None else stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            ui.stop()
    return 0
