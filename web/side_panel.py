"""The old viser side panel of ``pliant replay --viser``: status, the (inert) vehicle and arm
controls, the folding margins, short plots and missions, in viser's own GUI.

The live console does not use it (``web/console`` draws its own panels, and so does the console's
replay, ``web/replay_console.py``); :class:`~pliant.web.ui.OperatorUI` builds it with ``panels=True``.
Every level it shows is the core's, from the snapshot.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections import deque
from typing import Any

import numpy as np

from pliant.control.folding import level_rank
from pliant.control.params import Params
from pliant.server.messages import Snapshot
from pliant.web.commands import CommandError, Commands
from pliant.web.missions import PRESETS, MissionRunner, MissionSpec
from pliant.web.view_clients import ViewClients, notify

#: the missions offered in the UI: the shared presets (web/missions.py)
EXAMPLE_MISSIONS = PRESETS


class SidePanel:
    """viser's GUI panel, bound to the snapshots (:meth:`update`, :meth:`update_plots`)."""

    PLOT_HZ = 5.0
    PLOT_WINDOW_S = 20.0

    def __init__(
        self,
        server: Any,
        commands: Commands,
        params: Params,
        missions: MissionRunner | None,
        app_loop: asyncio.AbstractEventLoop,
        views: ViewClients,
        lock: threading.Lock,
    ) -> None:
        self.server = server
        self.commands = commands
        self.params = params
        self.missions = missions
        self.app_loop = app_loop
        self.views = views
        self._lock = lock
        self._syncing = False  # guards slider updates made by the UI itself
        self._last_level = "ok"
        self._last_safety: str | None = None
        self.hist: deque[tuple[float, float, float, float]] = deque(
            maxlen=int(self.PLOT_WINDOW_S * self.PLOT_HZ)
        )
        self._mission_id: str | None = None
        self._build()

    def _build(self) -> None:
        gui = self.server.gui
        P = self.params
        with gui.add_folder("Vehicle"):
            self.status_md = gui.add_markdown("connecting...")
            self.b_arm = gui.add_button("Arm", color="green")
            self.b_disarm = gui.add_button("Disarm")
            self.n_alt = gui.add_number(
                "Take-off altitude (m)", initial_value=1.0, min=0.3, max=5.0, step=0.1
            )
            self.b_takeoff = gui.add_button("Take off", color="blue")
            self.b_land = gui.add_button("Land")
            self.control_md = gui.add_markdown("")
        cs = self.commands.sync
        self.b_arm.on_click(lambda ev: self._cmd(ev, cs.arm))
        self.b_disarm.on_click(lambda ev: self._cmd(ev, cs.disarm))
        self.b_takeoff.on_click(lambda ev: self._cmd(ev, cs.takeoff, self.n_alt.value))
        self.b_land.on_click(lambda ev: self._cmd(ev, cs.land))
        k_lo, k_hi = P.stiffness.k_range
        z_lo, z_hi = P.stiffness.z_min * 1e3, P.stiffness.z_max * 1e3
        with gui.add_folder("Arm"):
            self.s_height = gui.add_slider(
                "Arm height (mm)", min=round(z_lo), max=round(z_hi), step=0.5, initial_value=137.5
            )
            self.s_stiff = gui.add_slider(
                "Stiffness (N/m)",
                min=round(k_lo),
                max=round(k_hi),
                step=1.0,
                initial_value=round(P.stiffness.stiffness(0.1375)),
            )
            self.c_comp = gui.add_checkbox("Compensate body motion", initial_value=True)
        self.s_height.on_update(lambda ev: self._guarded(ev, cs.set_arm_height, self.s_height.value))
        self.s_stiff.on_update(lambda ev: self._guarded(ev, cs.set_stiffness, self.s_stiff.value))
        self.c_comp.on_update(lambda ev: self._guarded(ev, cs.set_compensation, self.c_comp.value))
        with gui.add_folder("Attitude"):
            pmax = self.commands.settings.pitch_max_deg
            self.s_pitch = gui.add_slider("Pitch (deg)", min=-pmax, max=pmax, step=0.5, initial_value=0.0)
            self.s_yaw = gui.add_slider("Yaw (deg)", min=-180.0, max=180.0, step=1.0, initial_value=0.0)
        self.s_pitch.on_update(lambda ev: self._guarded(ev, cs.set_attitude, self.s_pitch.value, None))
        self.s_yaw.on_update(lambda ev: self._guarded(ev, cs.set_attitude, None, self.s_yaw.value))
        with gui.add_folder("Critical folding"):
            self.fold_md = gui.add_markdown("**ok**")
            gui.add_markdown("knee margin")
            self.p_knee = gui.add_progress_bar(100.0, color="green")
            gui.add_markdown("ankle margin")
            self.p_ankle = gui.add_progress_bar(100.0, color="green")
        with gui.add_folder("Plots"):
            z = np.zeros(2)
            x = {"x": {"time": False}}  # seconds, not dates
            self.plot_force = gui.add_uplot(
                (np.array([0.0, 1.0]), z),
                ({"label": "t (s)"}, {"label": "contact force (N)", "stroke": "blue"}),
                title="Contact force (N)",
                scales=x,
                aspect=2.0,
            )
            self.plot_stiff = gui.add_uplot(
                (np.array([0.0, 1.0]), z),
                ({"label": "t (s)"}, {"label": "stiffness (N/m)", "stroke": "red"}),
                title="Arm stiffness (N/m)",
                scales=x,
                aspect=2.0,
            )
            self.plot_err = gui.add_uplot(
                (np.array([0.0, 1.0]), z),
                ({"label": "t (s)"}, {"label": "EE error (mm)", "stroke": "green"}),
                title="End-effector error (mm)",
                scales=x,
                aspect=2.0,
            )
        with gui.add_folder("Missions"):
            self.d_mission = gui.add_dropdown(
                "Mission", options=tuple(EXAMPLE_MISSIONS), initial_value=next(iter(EXAMPLE_MISSIONS))
            )
            self.b_run = gui.add_button("Run mission", color="blue")
            self.b_abort = gui.add_button("Abort mission", color="orange")
            self.p_mission = gui.add_progress_bar(0.0)
            self.mission_md = gui.add_markdown("no mission")
        self.b_run.on_click(self._run_mission)
        self.b_abort.on_click(self._abort_mission)

    def _notify_client(self, ev: Any, title: str, body: str, color: str) -> None:
        client = getattr(ev, "client", None)
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            self.views.notify_soon(c, title, body, color)

    def _cmd(self, ev: Any, fn: Any, *args: Any) -> None:
        try:
            res = fn(*args)
        except CommandError as exc:
            self._notify_client(ev, "Refused", str(exc), "red")
            return
        for w in res.warnings:
            self._notify_client(ev, "Warning", w, "yellow")

    def _guarded(self, ev: Any, fn: Any, *args: Any) -> None:
        if self._syncing or getattr(ev, "client", None) is None:
            return
        self._cmd(ev, fn, *args)

    def sync(self, fn: Any) -> None:
        """Run ``fn`` (which sets controls) without their callbacks commanding anything."""
        with self._lock:
            self._syncing = True
            try:
                fn()
            finally:
                self._syncing = False

    def _run_mission(self, ev: Any) -> None:
        spec = MissionSpec.model_validate(EXAMPLE_MISSIONS[self.d_mission.value])
        fut = asyncio.run_coroutine_threadsafe(self._start(spec), self.app_loop)
        try:
            st = fut.result(2.0)
        except CommandError as exc:
            self._notify_client(ev, "Mission refused", str(exc), "red")
            return
        self._mission_id = st.id

    async def _start(self, spec: MissionSpec) -> Any:
        assert self.missions is not None
        return await self.missions.start(spec)

    def _abort_mission(self, ev: Any) -> None:
        if self._mission_id is not None and self.missions is not None:
            self.missions.abort(self._mission_id)

    def update(self, s: Snapshot, lvl: str, f: Any) -> None:
        b = s.battery
        lp = s.loop
        self.status_md.content = (
            f"**backend** {self.commands.settings.backend} · **link** {s.link} · **phase** {s.phase}"
            f" · {'armed' if s.armed else 'disarmed'}{' · landed' if s.landed else ''}\n\n"
            f"**battery** {b.voltage_V:.1f} V, {100 * b.remaining:.0f} %, "
            f"{b.flight_time_remaining_s / 60:.1f} min left\n\n"
            f"**safety** {s.safety.state}{' — ' + s.safety.reason if s.safety.state != 'nominal' else ''}\n\n"
            f"**loop** {lp.rate_hz:.0f} Hz, jitter p99 {lp.jitter_p99_ms:.2f} ms"
        )
        ctl = s.control
        self.control_md.content = (
            f"**control** held by {ctl.label} #{ctl.holder}" if ctl.holder else "**control** nobody"
        )
        if f:
            self.fold_md.content = f"**{lvl.upper()}** ({f.mode} nearer) — {f.reason}"
            colours = {"ok": "green", "caution": "orange", "critical": "red"}
            for bar, m, lv in (
                (self.p_knee, f.knee_margin, f.knee_level),
                (self.p_ankle, f.ankle_margin, f.ankle_level),
            ):
                bar.value = max(0.0, min(100.0, 100.0 * m))
                bar.color = colours.get(lv, "red")  # the core's level of each margin
        else:
            self.fold_md.content = "no folding estimate (motors killed or no arm state)"
        if level_rank(lvl) > level_rank(self._last_level):
            for c in self.server.get_clients().values():
                notify(c, f"Folding {lvl}", f.reason if f else "", "red" if lvl == "critical" else "yellow")
        self._last_level = lvl
        if s.safety.state != self._last_safety:
            if self._last_safety is not None:  # every transition is shown to every client
                color = "green" if s.safety.state == "nominal" else "red"
                for c in self.server.get_clients().values():
                    notify(c, f"Safety: {s.safety.state}", s.safety.reason, color)
            self._last_safety = s.safety.state
        if self._mission_id is not None and self.missions is not None:
            m = self.missions.missions.get(self._mission_id)
            if m is not None:
                self.p_mission.value = 100.0 * (1.0 if m.state == "done" else m.progress)
                self.mission_md.content = (
                    f"**{m.name}** {m.state}: step {m.step_index + 1} {m.step_type} {m.message}"
                )

    def update_plots(self, s: Snapshot) -> None:
        f = s.folding
        err = math.dist(s.ee_W, s.ee_ref_W) * 1e3 if s.ee_W is not None else 0.0
        self.hist.append((s.t_s, f.load_N if f else 0.0, s.stiffness_N_per_m or 0.0, err))
        if len(self.hist) < 2:
            return
        h = np.array(self.hist)
        t = h[:, 0]
        self.plot_force.data = (t, h[:, 1])
        self.plot_stiff.data = (t, h[:, 2])
        self.plot_err.data = (t, h[:, 3])
        self.plot_force.title = f"Contact force: {h[-1, 1]:.2f} N"
        self.plot_stiff.title = f"Arm stiffness: {h[-1, 2]:.0f} N/m"
        self.plot_err.title = f"End-effector error: {h[-1, 3]:.1f} mm"
