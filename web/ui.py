"""The operator UI's 3D view: a viser scene bound to the flight core's snapshots.

A thin binding: it reads :class:`pliant.server.messages.Snapshot` at 20 Hz and draws it. viser
listens on loopback only and is reached through the FastAPI app's authenticating proxy
(``web/app.py``), inside the operator console page (``web/console/``), which draws the status bar,
alerts, controls, teleop and plots itself. This module owns the viser server and the thread that
keeps it current; what it draws is in modules of their own:

* :mod:`pliant.web.scene`: the robot (body, rotor groups and thrust, the arm coloured by the
  core's folding level, the wall, the contact force, the ghost, the trail, the target);
* :mod:`pliant.web.view_clients`: each browser's own view (who it is, its gizmo on the target, its
  camera and view settings);
* :mod:`pliant.web.side_panel`: with ``panels=True`` (``pliant replay --viser``), the old viser
  side panel (status, sliders, folding, plots, missions) for a record's playback.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import threading
import time
from typing import Any

from pliant.control.params import Params
from pliant.server.messages import Snapshot
from pliant.web.commands import Commands
from pliant.web.link import CoreLink
from pliant.web.missions import MissionRunner
from pliant.web.scene import (
    CONTACT_MIN_N,
    INITIAL_CAMERA,
    LEG_COLORS,
    LEVEL_COLORS,
    THRUST_M_PER_N,
    RobotScene,
    group_tilt_wxyz,
    ned_to_viser,
    rotor_forces_B,
    rotor_origins_B,
    thrust_segments,
)
from pliant.web.side_panel import EXAMPLE_MISSIONS, SidePanel
from pliant.web.view_clients import GIZMO_MAX_STEP_M, ROLE_HEADER, SESSION_HEADER, ViewClient, ViewClients

__all__ = [
    "CONTACT_MIN_N",
    "EXAMPLE_MISSIONS",
    "GIZMO_MAX_STEP_M",
    "INITIAL_CAMERA",
    "LEG_COLORS",
    "LEVEL_COLORS",
    "ROLE_HEADER",
    "SESSION_HEADER",
    "THRUST_M_PER_N",
    "OperatorUI",
    "ViewClient",
    "group_tilt_wxyz",
    "ned_to_viser",
    "rotor_forces_B",
    "rotor_origins_B",
    "thrust_segments",
]

log = logging.getLogger("pliant.ui")


class OperatorUI:
    """The viser server, its scene, its browsers' views and the thread that keeps them current."""

    RATE_HZ = 20.0  # 3D view refresh; each viewer costs viser a serialisation per frame (docs/benchmarks.md)
    PLOT_HZ = SidePanel.PLOT_HZ

    def __init__(
        self,
        commands: Commands,
        link: CoreLink | None,
        params: Params,
        missions: MissionRunner | None,
        app_loop: asyncio.AbstractEventLoop,
        port: int = 0,
        guarded: bool = True,
        panels: bool = True,
    ) -> None:
        """``guarded``: viser answers only this process's proxy (the live UI, always); False only for
        ``pliant replay``, a read-only view on loopback with inert controls. ``panels``: also build
        the viser side panel (replay); the live console draws its own."""
        self.commands = commands
        self.link = link
        self.params = params
        self.missions = missions
        self.app_loop = app_loop
        self.panels = panels
        from pliant.web.viser_guard import start_guarded_viser, start_unguarded_viser

        if guarded:
            self.server, self.proxy_secret = start_guarded_viser(port)  # only our proxy gets through
        else:
            self.server, self.proxy_secret = start_unguarded_viser(port), ""
        self.port = self.server.get_port()
        self.server.gui.configure_theme(
            show_share_button=False, show_logo=False, control_width="large" if panels else "small"
        )
        self._lock = threading.Lock()
        self._viser_loop = self.server.get_event_loop()
        self.scene = RobotScene(self.server, params)
        self.views = ViewClients(self.server, commands, self._viser_loop, self._latest, self._lock)
        self.panel: SidePanel | None = None
        if panels:
            self._build_gui()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pliant-ui", daemon=True)
        self._thread.start()

    def _build_gui(self) -> None:
        """The side panel (``panels=True``); a subclass adds its own controls first."""
        self.panel = SidePanel(
            self.server, self.commands, self.params, self.missions, self.app_loop, self.views, self._lock
        )

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()

    # --- the proxy's side ----------------------------------------------------------------------

    @property
    def view_uuids(self) -> frozenset[str]:
        """GUI elements that change only a browser's own view (camera follow, reset view, what its
        gizmo moves): the proxy passes their clicks from anybody, viewers included."""
        return self.views.view_uuids

    def refused(self, session: int, why: str) -> None:
        """The proxy dropped a gizmo or GUI frame from a browser of ``session`` (it does not hold
        control): tell that browser why, and put its gizmo back on the target. Any thread."""
        self.views.refused(session, why)

    # --- the update thread -----------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.RATE_HZ
        plot_every = max(1, int(self.RATE_HZ / self.PLOT_HZ))
        k = 0
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                snap = self._current()
                # Update the scene on viser's own event loop: its message buffer pulses an asyncio
                # event from the calling thread, which races with the loop thread otherwise.
                fut = asyncio.run_coroutine_threadsafe(
                    self._update_async(snap, k % plot_every == 0), self._viser_loop
                )
                fut.result(timeout=2.0)
            except Exception:  # the UI must not die with one bad frame
                log.exception("UI update failed")
            k += 1
            self._stop.wait(max(0.0, period - (time.perf_counter() - t0)))

    def _current(self) -> Any:
        assert self.link is not None
        return self.link.snapshot()

    async def _update_async(self, s: Snapshot, plots: bool) -> None:
        self._update(s, plots)

    def _latest(self) -> Snapshot | None:
        """The link's latest snapshot (None without a link: a replay's views use the last drawn)."""
        return self.link.snapshot() if self.link is not None else None

    @staticmethod
    def _level(s: Snapshot) -> str:
        """The folding level every screen shows: the core's (``Snapshot.alerts.folding``), verbatim.
        A record written before the core kept its alerts has none: its monitor's level then."""
        if s.alerts.seq == 0 and s.folding is not None and s.alerts.folding.level == "ok":
            return s.folding.level
        return s.alerts.folding.level

    def _update(self, s: Snapshot, plots: bool) -> None:
        lvl = self._level(s)
        self.scene.draw(s, lvl, plots)
        self.views.update(s)
        if self.panel is not None:
            self.panel.update(s, lvl, s.folding)
            if plots:
                self.panel.update_plots(s)
