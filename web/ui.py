"""The operator UI: a viser scene and GUI bound to the flight core's snapshots.

A thin binding: it reads :class:`pliant.server.messages.Snapshot` at 20 Hz and draws it; every GUI
callback goes through :class:`pliant.web.commands.Commands`, the same API as HTTP (blocking twins:
viser runs callbacks on its own threads). viser listens on loopback only and is reached through the
FastAPI app's authenticating proxy.

The scene is drawn in NED under ``/ned`` (a frame turned 180 deg about x so that viser's z-up view
shows "down" downwards): every child uses the project's frames directly.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import math
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from pliant.control.delta import forward_kinematics
from pliant.control.folding import level_rank
from pliant.control.params import Params
from pliant.server.messages import Snapshot
from pliant.web.commands import CommandError, Commands
from pliant.web.link import CoreLink
from pliant.web.missions import MissionRunner, MissionSpec

log = logging.getLogger("pliant.ui")

LEVEL_COLORS = {"ok": (40, 180, 80), "caution": (240, 170, 0), "critical": (220, 40, 40)}

EXAMPLE_MISSIONS: dict[str, dict[str, Any]] = {
    "push with rising stiffness (paper)": {
        "name": "push-stiff",
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_arm", "k_N_per_m": 200, "settle_s": 1.0},
            {"type": "approach", "speed_m_s": 0.1, "contact_N": 0.3, "max_distance_m": 1.5, "timeout_s": 30},
            {"type": "push", "stiffness_to_N_per_m": 290, "ramp_s": 20, "duration_s": 25},
            {"type": "retract"},
            {"type": "land"},
        ],
    },
    "push with the base, softest arm (paper)": {
        "name": "push-soft",
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_arm", "k_N_per_m": 80, "settle_s": 1.0},
            {"type": "approach", "speed_m_s": 0.1, "contact_N": 0.2, "max_distance_m": 1.5, "timeout_s": 30},
            {"type": "push", "base_speed_m_s": 0.01, "duration_s": 30},
            {"type": "retract"},
            {"type": "land"},
        ],
    },
    "hover at 15 deg pitch": {
        "name": "pitch",
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_pitch", "pitch_deg": 15, "settle_s": 5},
            {"type": "set_pitch", "pitch_deg": 0, "settle_s": 3},
            {"type": "land"},
        ],
    },
}


class OperatorUI:
    """The viser server, its scene and GUI, and the thread that keeps them current."""

    RATE_HZ = 20.0  # 3D view refresh; each viewer costs viser a serialisation per frame (docs/benchmarks.md)
    PLOT_HZ = 5.0
    PLOT_WINDOW_S = 20.0

    def __init__(
        self,
        commands: Commands,
        link: CoreLink | None,
        params: Params,
        missions: MissionRunner | None,
        app_loop: asyncio.AbstractEventLoop,
        port: int = 0,
        guarded: bool = True,
    ) -> None:
        """``guarded``: viser answers only this process's proxy (the live UI, always); False only for
        ``pliant replay``, a read-only view on loopback with inert controls."""
        self.commands = commands
        self.link = link
        self.params = params
        self.missions = missions
        self.app_loop = app_loop
        self._last_holder: int | None = None
        from pliant.web.viser_guard import start_guarded_viser, start_unguarded_viser

        if guarded:
            self.server, self.proxy_secret = start_guarded_viser(port)  # only our proxy gets through
        else:
            self.server, self.proxy_secret = start_unguarded_viser(port), ""
        self.port = self.server.get_port()
        self.server.gui.configure_theme(show_share_button=False, control_width="large")
        self._lock = threading.Lock()
        self._syncing = False  # guards slider updates made by the UI itself
        self._last_level = "ok"
        self._last_safety: str | None = None
        self._hist: deque[tuple[float, float, float, float]] = deque(
            maxlen=int(self.PLOT_WINDOW_S * self.PLOT_HZ)
        )
        self._trail: deque[tuple[float, float, float]] = deque(maxlen=100)  # 5 s at 20 Hz
        self._mission_id: str | None = None
        self._viser_loop = self.server.get_event_loop()
        self._build_scene()
        self._build_gui()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pliant-ui", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()

    # --- scene -------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        sc = self.server.scene
        P = self.params
        v = P.vehicle
        sc.set_up_direction("+z")
        # Start looking at the robot from behind-left, above its hover height (viser's world is z-up).
        self.server.initial_camera.position = (-1.4, -1.6, 1.7)
        self.server.initial_camera.look_at = (0.4, 0.0, 0.9)
        sc.add_frame("/ned", wxyz=(0.0, 1.0, 0.0, 0.0), show_axes=False)
        sc.add_grid("/ned/ground", width=6.0, height=6.0, position=(0.0, 0.0, 0.0), plane="xy")
        self.body = sc.add_frame("/ned/body", axes_length=0.12, axes_radius=0.004)
        sc.add_box("/ned/body/frame", dimensions=(0.25, 0.12, 0.06), color=(60, 60, 70))
        sc.add_box("/ned/body/arm_beam", dimensions=(0.02, 2 * v.l1, 0.02), color=(40, 40, 40))
        sc.add_box(
            "/ned/body/tail_beam",
            dimensions=(v.l2, 0.02, 0.02),
            position=(-v.l2 / 2, 0.0, 0.0),
            color=(40, 40, 40),
        )
        # Rotor groups: frames that tilt about y_B (alpha1 for group 12 at y = -l1, alpha0 for 34).
        self.g12 = sc.add_frame("/ned/body/g12", position=(0.0, -v.l1, 0.0), show_axes=False)
        self.g34 = sc.add_frame("/ned/body/g34", position=(0.0, v.l1, 0.0), show_axes=False)
        for g in ("g12", "g34"):
            sc.add_cylinder(
                f"/ned/body/{g}/disc", radius=0.115, height=0.01, color=(90, 140, 220), opacity=0.55
            )
        self.tail = sc.add_frame("/ned/body/tail", position=(-v.l2, 0.0, 0.0), show_axes=False)
        sc.add_cylinder("/ned/body/tail/disc", radius=0.1, height=0.01, color=(220, 140, 90), opacity=0.55)
        self.thrust = sc.add_line_segments(
            "/ned/body/thrust",
            points=np.zeros((3, 2, 3)),
            colors=(255, 80, 0),
            thickness=4.0,
            thickness_units="screen",
        )
        m = P.mount
        self.delta = sc.add_frame(
            "/ned/body/delta",
            position=tuple(m.p_BD.tolist()),
            wxyz=tuple(_rot_to_wxyz(m.R_BD)),
            axes_length=0.05,
            axes_radius=0.002,
        )
        sc.add_cylinder("/ned/body/delta/base", radius=P.delta.r_D * 1.1, height=0.006, color=(200, 200, 200))
        self.legs = sc.add_line_segments(
            "/ned/body/delta/legs",
            points=np.zeros((15, 2, 3)),
            colors=(230, 230, 60),
            thickness=3.0,
            thickness_units="screen",
        )
        self.plate = sc.add_cylinder(
            "/ned/body/delta/plate", radius=P.delta.r_E, height=0.006, color=(250, 250, 250)
        )
        self.ghost = sc.add_box(
            "/ned/ghost", dimensions=(0.25, 0.12, 0.06), color=(120, 200, 255), opacity=0.25
        )
        self.ee_achieved = sc.add_icosphere("/ned/ee_achieved", radius=0.012, color=(40, 200, 120))
        self.ee_target = sc.add_transform_controls(
            "/ned/ee_target", scale=0.2, disable_rotations=True, depth_test=False
        )
        self.ee_target.on_update(self._on_gizmo)
        self.force = sc.add_line_segments(
            "/ned/force",
            points=np.zeros((1, 2, 3)),
            colors=(40, 180, 80),
            thickness=6.0,
            thickness_units="screen",
        )
        self.trail = sc.add_line_segments(
            "/ned/trail",
            points=np.zeros((1, 2, 3)),
            colors=(150, 150, 255),
            thickness=1.5,
            thickness_units="screen",
        )
        self.surface = None
        self._gizmo_dragging = False
        self._gizmo_initialised = False

    def _on_gizmo(self, ev: Any) -> None:
        phase = getattr(ev, "phase", "end")
        if phase in ("start", "update"):
            self._gizmo_dragging = True
            if phase == "start":
                return
        pos = tuple(float(x) for x in self.ee_target.position)
        if phase == "update":
            return  # clamp and command on release (viser does not show clamps made mid-drag)
        self._gizmo_dragging = False
        try:
            res = self.commands.sync.set_ee_target(pos, self.gizmo_mode.value)
        except CommandError as exc:
            self._notify_client(ev, "Target rejected", str(exc), "red")
            return
        if res.warnings:
            self._notify_client(ev, "Target clamped", res.warnings[0], "yellow")
        self._snap_gizmo_to_target = True

    # --- GUI ---------------------------------------------------------------------------------

    def _build_gui(self) -> None:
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
            self.b_kill = gui.add_button("KILL motors...", color="red")
            self.control_md = gui.add_markdown("")
            self.b_takeover = gui.add_button("Take control")  # handled by the proxy (server/app.py)
        cs = self.commands.sync
        self.b_arm.on_click(lambda ev: self._cmd(ev, cs.arm))
        self.b_disarm.on_click(lambda ev: self._cmd(ev, cs.disarm))
        self.b_takeoff.on_click(lambda ev: self._cmd(ev, cs.takeoff, self.n_alt.value))
        self.b_land.on_click(lambda ev: self._cmd(ev, cs.land))
        self.b_kill.on_click(self._kill_dialog)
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
            self.gizmo_mode = gui.add_dropdown(
                "Target gizmo moves", options=("auto", "arm", "body"), initial_value="auto"
            )
            self.b_torque = gui.add_button("Arm torque on", color="yellow", visible=False)
        self.b_torque.on_click(lambda ev: self._cmd(ev, cs.set_arm_torque, True))
        self.s_height.on_update(self._on_height)
        self.s_stiff.on_update(self._on_stiffness)
        self.c_comp.on_update(lambda ev: self._cmd(ev, cs.set_compensation, self.c_comp.value))
        with gui.add_folder("Attitude"):
            self.s_pitch = gui.add_slider(
                "Pitch (deg)",
                min=-self.commands.settings.pitch_max_deg,
                max=self.commands.settings.pitch_max_deg,
                step=0.5,
                initial_value=0.0,
            )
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
            self.plot_force = gui.add_uplot(
                (np.array([0.0, 1.0]), z),
                ({"label": "t (s)"}, {"label": "contact force (N)", "stroke": "blue"}),
                title="Contact force (N)",
                aspect=2.0,
            )
            self.plot_stiff = gui.add_uplot(
                (np.array([0.0, 1.0]), z),
                ({"label": "t (s)"}, {"label": "stiffness (N/m)", "stroke": "red"}),
                title="Arm stiffness (N/m)",
                aspect=2.0,
            )
            self.plot_err = gui.add_uplot(
                (np.array([0.0, 1.0]), z),
                ({"label": "t (s)"}, {"label": "EE error (mm)", "stroke": "green"}),
                title="End-effector error (mm)",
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

    @property
    def takeover_uuid(self) -> str:
        """The take-over button's id: the proxy lets an operator without control click it."""
        return str(self.b_takeover._impl.uuid)

    def _on_holder_change(self, prev: int, holder: int, label: str) -> None:
        if holder and prev:
            body = f"{label} #{holder} took control; #{prev} is now a viewer"
        elif holder:
            body = f"{label} #{holder} has control"
        else:
            body = f"#{prev} left; nobody holds control"
        for c in self.server.get_clients().values():
            try:
                c.add_notification("Control", body, color="blue", auto_close_seconds=8.0)
            except Exception:  # noqa: BLE001
                pass

    def _notify_client(self, ev: Any, title: str, body: str, color: str) -> None:
        client = getattr(ev, "client", None)
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            try:
                c.add_notification(title, body, color=color, auto_close_seconds=6.0)  # type: ignore[arg-type]
            except Exception:  # noqa: BLE001 - a closing client
                pass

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

    def _on_height(self, ev: Any) -> None:
        if self._syncing or ev.client is None:
            return
        self._cmd(ev, self.commands.sync.set_arm_height, self.s_height.value)
        self._sync(
            lambda: setattr(
                self.s_stiff,
                "value",
                round(self.params.stiffness.stiffness_clamped(self.s_height.value / 1e3)),
            )
        )

    def _on_stiffness(self, ev: Any) -> None:
        if self._syncing or ev.client is None:
            return
        self._cmd(ev, self.commands.sync.set_stiffness, self.s_stiff.value)
        self._sync(
            lambda: setattr(
                self.s_height,
                "value",
                round(self.params.stiffness.height_for(self.s_stiff.value) * 1e3 * 2) / 2,
            )
        )

    def _sync(self, fn: Any) -> None:
        with self._lock:
            self._syncing = True
            try:
                fn()
            finally:
                self._syncing = False

    def _kill_dialog(self, ev: Any) -> None:
        client = ev.client
        if client is None:
            return
        with client.gui.add_modal("Kill the motors?") as modal:
            client.gui.add_markdown("The motors stop **now** and the robot falls. Use only in an emergency.")
            confirm = client.gui.add_button("Yes, KILL now", color="red")
            cancel = client.gui.add_button("Cancel")

            @confirm.on_click
            def _(_ev: Any) -> None:
                self.commands.sync.kill("operator (UI)")
                modal.close()
                self._notify_client(_ev, "KILLED", "motors stopped", "red")

            @cancel.on_click
            def _(_ev: Any) -> None:
                modal.close()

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
        return self.missions.start(spec)

    def _abort_mission(self, ev: Any) -> None:
        if self._mission_id is not None and self.missions is not None:
            self.missions.abort(self._mission_id)

    # --- the update thread -------------------------------------------------------------------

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

    def _update(self, s: Snapshot, plots: bool) -> None:
        P = self.params
        srv = self.server
        with srv.atomic():
            self.body.position = s.p_WB
            self.body.wxyz = s.q_WB
            self.ghost.position = s.body_ref
            self.ghost.wxyz = _pitch_yaw_wxyz(math.radians(s.pitch_ref_deg), math.radians(s.yaw_ref_deg))
            a = s.actuators
            if a is not None:
                self.g12.wxyz = _rot_y_wxyz(math.radians(a.alpha1_deg))
                self.g34.wxyz = _rot_y_wxyz(math.radians(a.alpha0_deg))
                v = P.vehicle
                sc = 0.01  # m per N
                self.thrust.points = np.array(
                    [
                        [
                            [0.0, -v.l1, 0.0],
                            [
                                -sc * a.T12_N * math.sin(math.radians(a.alpha1_deg)),
                                -v.l1,
                                -sc * a.T12_N * math.cos(math.radians(a.alpha1_deg)),
                            ],
                        ],
                        [
                            [0.0, v.l1, 0.0],
                            [
                                sc * a.T34_N * math.sin(math.radians(a.alpha0_deg)),
                                v.l1,
                                -sc * a.T34_N * math.cos(math.radians(a.alpha0_deg)),
                            ],
                        ],
                        [[-v.l2, 0.0, 0.0], [-v.l2, 0.0, -sc * a.T5_N]],
                    ]
                )
            self.legs.points = _leg_segments(s.theta_meas, s.p_DE_meas, P)
            if s.p_DE_meas is not None:
                self.plate.position = s.p_DE_meas
            if s.ee_W is not None:
                self.ee_achieved.position = s.ee_W
                self._trail.append(s.ee_W)
                if len(self._trail) > 2 and plots:  # the trail is redrawn at the plot rate
                    pts = np.array(self._trail)
                    self.trail.points = np.stack([pts[:-1], pts[1:]], axis=1)
            if not self._gizmo_initialised or getattr(self, "_snap_gizmo_to_target", False):
                # Show the target the controller really holds (clamped on release).
                self.ee_target.position = s.ee_ref_W
                self._gizmo_initialised = True
                self._snap_gizmo_to_target = False
            f = s.folding
            lvl = f.level if f else "ok"
            col = LEVEL_COLORS.get(lvl, (200, 200, 200))
            if s.ee_W is not None and s.contact is not None:
                Rm = _wxyz_to_rot(s.q_WB) @ P.mount.R_BD
                fw = Rm @ np.asarray(s.contact.estimate_D)
                e = np.asarray(s.ee_W)
                self.force.points = np.array([[e, e + 0.05 * fw]])
                self.force.colors = np.array([[col, col]], dtype=np.uint8)
            if s.sim is not None and s.sim.surface is not None and self.surface is None:
                sp = s.sim.surface
                self.surface = srv.scene.add_box(
                    "/ned/surface",
                    dimensions=(0.02, 1.5, 1.5),
                    position=tuple(sp.point_W),
                    color=(180, 150, 120),
                    opacity=0.8,
                )
        self._update_gui(s, lvl, f)
        ctl = s.control
        self.control_md.content = (
            f"**control** held by {ctl.label} #{ctl.holder}"
            if ctl.holder
            else "**control** nobody holds control"
        )
        if self._last_holder is not None and ctl.holder != self._last_holder:
            self._on_holder_change(self._last_holder, ctl.holder, ctl.label)
        self._last_holder = ctl.holder
        if plots:
            self._update_plots(s)

    def _update_gui(self, s: Snapshot, lvl: str, f: Any) -> None:
        b = s.battery
        lp = s.loop
        servo_bad = [i + 1 for i, x in enumerate(s.servos) if not x.ok]
        faults = ", ".join(f"{i}: {s.servos[i - 1].fault or 'fault'}" for i in servo_bad)
        devices = ""
        d = s.devices
        if self.b_torque.visible == s.arm_torque_enabled:  # shown only while the arm's torque is off
            self.b_torque.visible = not s.arm_torque_enabled
        if d:
            parts = []
            if d.flight == "MavlinkFlight":
                parts.append(f"flight controller MAVLink ({d.flight_mode})")
            if d.arm == "DynamixelArm":
                parts.append(f"arm bus {d.arm_bus_hz:.0f} Hz")
            last = (d.flight_events or ("",))[-1]
            if last:
                parts.append(f"last FC event: {last}")
            if parts:
                devices = "\n\n**devices** " + " · ".join(parts)
        self.status_md.content = (
            f"**backend** {self.commands.settings.backend} · **link** {s.link} · **phase** {s.phase}"
            f" · {'armed' if s.armed else 'disarmed'}{' · landed' if s.landed else ''}\n\n"
            f"**battery** {b.voltage_V:.1f} V, {100 * b.remaining:.0f} %, "
            f"{b.flight_time_remaining_s / 60:.1f} min left\n\n"
            f"**safety** {s.safety.state}{' — ' + s.safety.reason if s.safety.state != 'nominal' else ''}\n\n"
            f"**loop** {lp.rate_hz:.0f} Hz, jitter p99 {lp.jitter_p99_ms:.2f} ms"
            f"{' · **servo fault** ' + faults if servo_bad else ''}"
            f"{' · **arm torque off**' if not s.arm_torque_enabled else ''}"
            f"{devices}"
            f"{' · **teleop hold**' if s.teleop.deadman_tripped else ''}"
        )
        if f:
            self.fold_md.content = f"**{lvl.upper()}** ({f.mode} nearer) — {f.reason}"
            for bar, m in ((self.p_knee, f.knee_margin), (self.p_ankle, f.ankle_margin)):
                bar.value = max(0.0, min(100.0, 100.0 * m))
                bar.color = (
                    "green"
                    if m >= self.params.folding.caution_margin
                    else ("orange" if m >= self.params.folding.critical_margin else "red")
                )
        if level_rank(lvl) > level_rank(self._last_level):
            for c in self.server.get_clients().values():
                try:
                    c.add_notification(
                        f"Folding {lvl}",
                        f.reason if f else "",
                        color="red" if lvl == "critical" else "yellow",
                        auto_close_seconds=8.0,
                    )
                except Exception:  # noqa: BLE001
                    pass
        self._last_level = lvl
        if s.safety.state != self._last_safety:
            if self._last_safety is not None:  # every transition is shown to every client
                color = "green" if s.safety.state == "nominal" else "red"
                for c in self.server.get_clients().values():
                    try:
                        c.add_notification(f"Safety: {s.safety.state}", s.safety.reason, color=color,
                                           auto_close_seconds=10.0)  # fmt: skip
                    except Exception:  # noqa: BLE001
                        pass
            self._last_safety = s.safety.state
        if self._mission_id is not None and self.missions is not None:
            m = self.missions.missions.get(self._mission_id)
            if m is not None:
                self.p_mission.value = 100.0 * (
                    m.progress if m.state == "running" else (1.0 if m.state == "done" else m.progress)
                )
                self.mission_md.content = (
                    f"**{m.name}** {m.state}: step {m.step_index + 1} {m.step_type} {m.message}"
                )

    def _update_plots(self, s: Snapshot) -> None:
        f = s.folding
        err = math.dist(s.ee_W, s.ee_ref_W) * 1e3 if s.ee_W is not None else 0.0
        self._hist.append((s.t_s, f.load_N if f else 0.0, s.stiffness_N_per_m or 0.0, err))
        if len(self._hist) < 2:
            return
        h = np.array(self._hist)
        t = h[:, 0]
        self.plot_force.data = (t, h[:, 1])
        self.plot_stiff.data = (t, h[:, 2])
        self.plot_err.data = (t, h[:, 3])


# --- geometry helpers -------------------------------------------------------------------------


def _leg_segments(theta: Any, p_DE: Any, P: Params) -> np.ndarray:
    """Line segments of the arm in D: proximal links, the two bars of each parallelogram, the plate."""
    g = P.delta
    if p_DE is None:
        fk = forward_kinematics(theta, g)
        p_DE = fk.p_DE if fk.ok else np.array([0.0, 0.0, 0.1])
    p = np.asarray(p_DE)
    segs = []
    half = 0.012  # half the parallelogram's width, for drawing
    for phi, th in zip(g.leg_angles, theta, strict=True):
        c, s = math.cos(phi), math.sin(phi)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        hip = Rz @ [0.0, g.r_D, 0.0]
        knee = Rz @ [0.0, g.r_D + g.l_p * math.cos(th), g.l_p * math.sin(th)]
        ankle = p + Rz @ [0.0, g.r_E, 0.0]
        ax = Rz @ [half, 0.0, 0.0]
        segs += [
            (hip, knee),
            (knee + ax, ankle + ax),
            (knee - ax, ankle - ax),
            (knee - ax, knee + ax),
            (ankle - ax, ankle + ax),
        ]
    return np.array(segs, dtype=np.float32)


def _rot_to_wxyz(R: np.ndarray) -> tuple[float, ...]:
    from pliant.control.frames import rot_to_quat

    return tuple(rot_to_quat(R).tolist())


def _wxyz_to_rot(q: Any) -> np.ndarray:
    from pliant.control.frames import quat_to_rot

    return quat_to_rot(q)


def _rot_y_wxyz(a: float) -> tuple[float, float, float, float]:
    return (math.cos(a / 2), 0.0, math.sin(a / 2), 0.0)


def _pitch_yaw_wxyz(pitch: float, yaw: float) -> tuple[float, float, float, float]:
    qy = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    qp = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
    from pliant.control import _fast

    return _fast.quat_mul(qy, qp)
