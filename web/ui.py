"""The operator UI's 3D view: a viser scene bound to the flight core's snapshots.

A thin binding: it reads :class:`pliant.server.messages.Snapshot` at 20 Hz and draws it. viser
listens on loopback only and is reached through the FastAPI app's authenticating proxy
(``web/app.py``), inside the operator console page (``web/console/``), which draws the status bar,
alerts, controls, teleop and plots itself. This module draws what only a 3D view can show:

* the body, both tilting rotor groups and the tail at their live tilt with their thrust arrows
  (only while armed; the geometry is :func:`rotor_forces_B`, from the allocation's input vector),
  the delta arm from the measured joint angles, coloured by the folding level every screen shows
  (the core's, ``Snapshot.alerts.folding``), a label while it is not ok, the wall, the contact force
  (only when there is one), the body reference as a ghost, the end-effector trail, the achieved end
  effector and its target;
* for each operator's browser its own translation gizmo on the end-effector target. It sits on the
  target whenever that browser is not dragging it (after a take-off, a mission, an API command,
  another operator); a release commands the target the gizmo was dragged to, through the same
  command API as HTTP; a move larger than :data:`GIZMO_MAX_STEP_M` asks first. Viewers get no gizmo.
* a small per-browser panel of view settings (camera follow, reset view, what the gizmo moves).

Which browser is which: the proxy connects to viser with headers naming the connection's role and
operator session (:data:`ROLE_HEADER`, :data:`SESSION_HEADER`); viser answers nothing but the proxy
(``web/viser_guard.py``), so a browser cannot set them. Reading them back reaches into viser's
internals (the connection of a client id), like the guard, which pins viser 1.1.1; without them a
client is a viewer (fail closed). The proxy also holds the lock: a browser whose page does not hold
control has its gizmo and GUI frames dropped, and is told why (:meth:`OperatorUI.refused`).

``panels=True`` (``pliant replay``) also builds the old viser side panel (status, sliders, folding,
plots, missions) for a record's playback, where the console page is not served.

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
from dataclasses import dataclass
from typing import Any

import numpy as np

from pliant.control.delta import forward_kinematics
from pliant.control.folding import level_rank
from pliant.control.params import Params, VehicleParams
from pliant.server.messages import Snapshot
from pliant.web.commands import CommandError, Commands
from pliant.web.link import CoreLink
from pliant.web.missions import PRESETS, MissionRunner, MissionSpec

log = logging.getLogger("pliant.ui")

LEVEL_COLORS = {"ok": (40, 180, 80), "caution": (240, 170, 0), "critical": (220, 40, 40)}
LEG_COLORS = {"ok": (230, 230, 60), "caution": (245, 150, 0), "critical": (230, 30, 30)}

#: a gizmo drag that moves the end-effector target further than this asks for a confirmation, m
GIZMO_MAX_STEP_M = 0.25
#: the contact arrow is drawn only for a contact force at least this large, N (the estimate of a
#: free arm moving fast is a few tenths of a newton of dynamics, not a contact)
CONTACT_MIN_N = 0.3
#: thrust arrows: length per newton, m
THRUST_M_PER_N = 0.01
#: headers the proxy (web/app.py) sets on its upstream connection to viser
ROLE_HEADER = "X-Pliant-Role"
SESSION_HEADER = "X-Pliant-Session"

INITIAL_CAMERA = ((-0.95, -1.25, 1.55), (0.35, 0.0, 0.8))  # position, look-at (viser's z-up world)

#: the missions offered in the UI: the shared presets (web/missions.py)
EXAMPLE_MISSIONS = PRESETS


# --- the rotor groups (pure geometry; tests/unit/test_scene.py) ----------------------------------


def rotor_forces_B(T12: float, T34: float, T5: float, alpha0: float, alpha1: float) -> np.ndarray:
    """Thrust force of each rotor group in B (N), rows: group 12, group 34, tail. Shape (3, 3).

    From the allocation's input vector ``u = [T12 sin a1, T12 cos a1, T34 sin a0, T34 cos a0, T5]``
    and ``w = A u`` (control/allocation.py, ERRATA 1): group 12 adds ``(+u0, 0, -u1)``, group 34
    ``(-u2, 0, -u3)`` (mirrored tilts, ``f_x = u0 - u2``), the tail ``(0, 0, -u4)``. For a forward
    force both groups lean forward: ``a1 > 0`` and ``a0 < 0``."""
    return np.array(
        [
            [T12 * math.sin(alpha1), 0.0, -T12 * math.cos(alpha1)],
            [-T34 * math.sin(alpha0), 0.0, -T34 * math.cos(alpha0)],
            [0.0, 0.0, -T5],
        ]
    )


def rotor_origins_B(v: VehicleParams) -> np.ndarray:
    """Where each group acts in B (m): group 12 at y = -l1, group 34 at y = +l1, the tail at
    x = -l2. Shape (3, 3)."""
    return np.array([[0.0, -v.l1, 0.0], [0.0, v.l1, 0.0], [-v.l2, 0.0, 0.0]])


def group_tilt_wxyz(alpha0: float, alpha1: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Orientation in B of the discs of group 12 and group 34 (wxyz): each disc's -z axis is its
    group's thrust direction, ``R_y(b) (0, 0, -1) = (-sin b, 0, -cos b)``, so group 12 turns by
    ``-a1`` and group 34 by ``+a0`` (both lean the same way for a forward force)."""
    return _rot_y_wxyz(-alpha1), _rot_y_wxyz(alpha0)


def thrust_segments(
    forces_B: np.ndarray, origins_B: np.ndarray, m_per_N: float = THRUST_M_PER_N
) -> np.ndarray:
    """Arrows for the thrust forces, as line segments in B: for each group a shaft from its origin
    along its force (``m_per_N`` m per N) and two head strokes in the x-z plane of B. Shape (9, 2, 3);
    segment ``3 i`` is group ``i``'s shaft."""
    segs = np.zeros((9, 2, 3))
    for i in range(3):
        o = origins_B[i]
        tip = o + m_per_N * forces_B[i]
        d = tip - o
        n = float(np.linalg.norm(d))
        segs[3 * i] = (o, tip)
        if n < 1e-9:
            segs[3 * i + 1] = segs[3 * i + 2] = (tip, tip)
            continue
        u = d / n
        perp = np.array([u[2], 0.0, -u[0]])  # in the x-z plane, perpendicular to u
        h = min(0.03, 0.35 * n)
        for k, sgn in ((1, 1.0), (2, -1.0)):
            segs[3 * i + k] = (tip, tip - h * (0.9 * u + sgn * 0.45 * perp))
    return segs


def ned_to_viser(p: Any) -> np.ndarray:
    """A point in W (NED) in viser's world (the /ned frame is turned 180 deg about x)."""
    x, y, z = (float(a) for a in p)
    return np.array([x, -y, -z])


# --- one browser's 3D view ---------------------------------------------------------------------


@dataclass
class ViewClient:
    """One viser client (one browser's 3D view). ``session``: the operator session of its page (0
    for viewers); the gizmo state is this client's alone."""

    client: Any
    role: str
    session: int
    gizmo: Any = None
    dragging: bool = False
    drag_from: tuple[float, float, float] | None = None
    pending: tuple[float, float, float] | None = None
    modal: Any = None
    resend: bool = False
    mode: str = "auto"
    follow: bool = False
    follow_last: np.ndarray | None = None
    uuids: tuple[str, ...] = ()


class OperatorUI:
    """The viser server, its scene and the thread that keeps it current."""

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
        panels: bool = True,
    ) -> None:
        """``guarded``: viser answers only this process's proxy (the live UI, always); False only for
        ``pliant replay``, a read-only view on loopback with inert controls. ``panels``: also build
        the viser side panel (replay); the live console draws its own. Every level it shows is the
        core's, from the snapshot."""
        self.commands = commands
        self.link = link
        self.params = params
        self.missions = missions
        self.app_loop = app_loop
        self.panels = panels
        self._last_holder: int | None = None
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
        self._syncing = False  # guards slider updates made by the UI itself
        self._last_level = "ok"
        self._last_safety: str | None = None
        self._hist: deque[tuple[float, float, float, float]] = deque(
            maxlen=int(self.PLOT_WINDOW_S * self.PLOT_HZ)
        )
        self._trail: deque[tuple[float, float, float]] = deque(maxlen=100)  # 5 s at 20 Hz
        self._mission_id: str | None = None
        self._viser_loop = self.server.get_event_loop()
        self._clients: dict[int, ViewClient] = {}
        self._view_uuids: frozenset[str] = frozenset()
        self._snap: Snapshot | None = None
        self._shown_key = ""
        self._build_scene()
        if panels:
            self._build_gui()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pliant-ui", daemon=True)
        self._thread.start()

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
        return self._view_uuids

    def refused(self, session: int, why: str) -> None:
        """The proxy dropped a gizmo or GUI frame from a browser of ``session`` (it does not hold
        control): tell that browser why, and put its gizmo back on the target. Any thread."""

        def run() -> None:
            for c in list(self._clients.values()):
                if c.session == session and session:
                    c.dragging, c.drag_from, c.resend = False, None, True
                    self._notify(c.client, "Refused", why, "red")

        self._viser_loop.call_soon_threadsafe(run)

    # --- clients -------------------------------------------------------------------------------

    def _identify(self, client: Any) -> tuple[str, int]:
        """(role, session) the proxy gave this client's connection; a viewer without them."""
        try:
            conn = self.server._websock_server._live_connections.get(client.client_id)
            headers = conn.request.headers  # the upstream request made by web/app.py's proxy
            role = headers.get(ROLE_HEADER, "viewer")
            session = int(headers.get(SESSION_HEADER, "0") or 0)
        except Exception:  # noqa: BLE001 - not through the proxy (replay) or viser changed: fail closed
            return "viewer", 0
        return ("operator", session) if role == "operator" and session > 0 else ("viewer", 0)

    async def _on_connect(self, client: Any) -> None:
        role, session = self._identify(client)
        c = ViewClient(client, role, session)
        uuids = []
        with client.gui.add_folder("3D view", expand_by_default=False):
            follow = client.gui.add_checkbox("Camera follows the robot", initial_value=False)
            reset = client.gui.add_button("Reset view")
            uuids += [follow._impl.uuid, reset._impl.uuid]
            if role == "operator":
                mode = client.gui.add_dropdown(
                    "Gizmo moves", options=("auto", "arm", "body"), initial_value="auto"
                )
                uuids.append(mode._impl.uuid)

                @mode.on_update
                def _(_ev: Any) -> None:
                    c.mode = str(mode.value)

        @follow.on_update
        def _(_ev: Any) -> None:
            c.follow, c.follow_last = bool(follow.value), None

        @reset.on_click
        def _(_ev: Any) -> None:
            self._viser_loop.call_soon_threadsafe(self._reset_view, c)

        if role == "operator":
            s = self._snap
            target = s.ee_ref_W if s is not None else (0.0, 0.0, 0.0)
            c.gizmo = client.scene.add_transform_controls(
                "/ned/ee_target",
                scale=0.3,
                line_width=5.0,
                disable_rotations=True,
                depth_test=False,
                position=target,
            )
            cid = client.client_id

            async def on_gizmo(ev: Any) -> None:  # on viser's loop: the phases arrive in order
                self._on_gizmo(cid, ev)

            c.gizmo.on_update(on_gizmo)
        c.uuids = tuple(str(u) for u in uuids)
        with self._lock:
            self._clients[client.client_id] = c
            self._view_uuids = self._view_uuids | set(c.uuids)

    async def _on_disconnect(self, client: Any) -> None:
        with self._lock:
            c = self._clients.pop(client.client_id, None)
            if c is not None and c.modal is not None:
                c.pending = None
            self._view_uuids = frozenset(u for x in self._clients.values() for u in x.uuids)

    def _reset_view(self, c: ViewClient) -> None:
        pos, look = INITIAL_CAMERA
        off = np.zeros(3)
        s = self._snap
        if c.follow and s is not None:
            off = ned_to_viser(s.p_WB) - ned_to_viser((0.0, 0.0, -1.0))
        with c.client.atomic():
            c.client.camera.look_at = np.array(look) + off
            c.client.camera.position = np.array(pos) + off
        c.follow_last = None

    def _notify(self, client: Any, title: str, body: str, color: str) -> None:
        """A notification in one browser's 3D view (call on viser's loop)."""
        try:
            client.add_notification(title, body, color=color, auto_close_seconds=6.0)
        except Exception:  # noqa: BLE001 - a closing client
            pass

    def _notify_soon(self, client: Any, title: str, body: str, color: str) -> None:
        self._viser_loop.call_soon_threadsafe(self._notify, client, title, body, color)

    # --- the gizmo -----------------------------------------------------------------------------

    def _may_command(self, c: ViewClient) -> str | None:
        """Why this browser cannot command at all (a viewer's, or one without a session). Whether
        its session may move the robot now is the flight core's decision, on the command."""
        if c.role != "operator" or not c.session:
            return "this console is view only"
        return None

    def _fresh(self) -> Snapshot | None:
        """The latest snapshot (the link's, newer than the last frame drawn)."""
        try:
            return self.link.snapshot() if self.link is not None else self._snap
        except Exception:  # noqa: BLE001 - no state yet
            return self._snap

    def _target(self) -> tuple[float, float, float]:
        s = self._fresh()
        return tuple(s.ee_ref_W) if s is not None else (0.0, 0.0, 0.0)  # type: ignore[return-value]

    def _on_gizmo(self, cid: int, ev: Any) -> None:
        """A drag's phase, on viser's loop (in order); the command itself goes to a thread."""
        c = self._clients.get(cid)
        if c is None:
            return
        phase = getattr(ev, "phase", "end")
        if phase == "start":
            c.dragging, c.drag_from = True, self._target()
            return
        if phase == "update":
            c.dragging = True
            return  # command on release (viser does not show clamps made mid-drag)
        pos: tuple[float, float, float] = tuple(float(x) for x in ev.target.position)  # type: ignore[assignment]
        frm = c.drag_from or self._target()
        c.dragging, c.drag_from = False, None
        why = self._may_command(c)
        if why is not None:
            c.resend = True
            self._notify(c.client, "Refused", why, "red")
            return
        step = math.dist(pos, frm)
        if step > GIZMO_MAX_STEP_M:
            c.pending = pos
            self._ask_move(c, pos, step)
            return
        c.pending = pos  # the gizmo stays where it was dropped until the core answers
        threading.Thread(
            target=self._send_target, args=(c, pos), name="pliant-ui-target", daemon=True
        ).start()

    def _send_target(self, c: ViewClient, pos: tuple[float, float, float]) -> None:
        """Command the end-effector target (blocking: viser's thread pool)."""
        try:
            res = self.commands.sync.set_ee_target(pos, c.mode, session=c.session)
        except CommandError as exc:
            self._notify_soon(c.client, "Target refused", str(exc), "red")
        else:
            if res.warnings:
                self._notify_soon(c.client, "Target clamped", res.warnings[0], "yellow")
        finally:
            c.pending = None
            c.resend = True  # show the target the controller really holds (clamped on release)

    def _ask_move(self, c: ViewClient, pos: tuple[float, float, float], step: float) -> None:
        client = c.client
        with client.gui.add_modal(f"Move the target {step:.2f} m?") as modal:
            client.gui.add_markdown(
                f"This drag moves the end-effector target **{step:.2f} m**, more than one step "
                f"({GIZMO_MAX_STEP_M:.2f} m). In *{c.mode}* mode the "
                f"{'body' if c.mode == 'body' else 'arm, or the body if the arm cannot reach,'} moves there."
            )
            # the safe choice first (it takes the focus, as the console's dialogs do)
            no = client.gui.add_button("Cancel")
            yes = client.gui.add_button("Move there", color="orange")
        c.modal = modal

        def answer(ok: bool) -> None:  # viser's thread pool
            c.modal = None
            with contextlib.suppress(Exception):
                modal.close()
            target = c.pending
            if not ok or target is None:
                c.pending, c.resend = None, True
                return
            why = self._may_command(c)
            if why is not None:
                c.pending, c.resend = None, True
                self._notify_soon(c.client, "Refused", why, "red")
                return
            self._send_target(c, target)

        yes.on_click(lambda _ev: answer(True))
        no.on_click(lambda _ev: answer(False))

    # --- scene ---------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        sc = self.server.scene
        P = self.params
        v = P.vehicle
        sc.set_up_direction("+z")
        # Start looking at the robot from behind-left, above its hover height (viser's world is z-up).
        self.server.initial_camera.position = INITIAL_CAMERA[0]
        self.server.initial_camera.look_at = INITIAL_CAMERA[1]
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
        # Rotor groups: frames tilted so that each disc's -z is its thrust (group_tilt_wxyz).
        o = rotor_origins_B(v)
        self.g12 = sc.add_frame("/ned/body/g12", position=tuple(o[0]), show_axes=False)
        self.g34 = sc.add_frame("/ned/body/g34", position=tuple(o[1]), show_axes=False)
        for g in ("g12", "g34"):
            sc.add_cylinder(
                f"/ned/body/{g}/disc", radius=0.115, height=0.01, color=(90, 140, 220), opacity=0.55
            )
        self.tail = sc.add_frame("/ned/body/tail", position=tuple(o[2]), show_axes=False)
        sc.add_cylinder("/ned/body/tail/disc", radius=0.1, height=0.01, color=(220, 140, 90), opacity=0.55)
        self.thrust = sc.add_line_segments(
            "/ned/body/thrust",
            points=np.zeros((9, 2, 3)),
            colors=(255, 80, 0),
            thickness=4.0,
            thickness_units="screen",
            visible=False,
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
            colors=LEG_COLORS["ok"],
            thickness=3.0,
            thickness_units="screen",
        )
        self.plate = sc.add_cylinder(
            "/ned/body/delta/plate", radius=P.delta.r_E, height=0.006, color=(250, 250, 250)
        )
        self.fold_label = sc.add_label(
            "/ned/body/delta/plate/fold_label", "", position=(0.0, 0.0, 0.06), visible=False
        )
        self.ghost = sc.add_box(
            "/ned/ghost", dimensions=(0.25, 0.12, 0.06), color=(120, 200, 255), opacity=0.25
        )
        self.ee_achieved = sc.add_icosphere("/ned/ee_achieved", radius=0.012, color=(40, 200, 120))
        # The target, for every screen (operators' gizmos sit on it).
        self.ee_marker = sc.add_icosphere(
            "/ned/ee_target_marker", radius=0.016, color=(255, 120, 0), opacity=0.6
        )
        self.force = sc.add_line_segments(
            "/ned/force",
            points=np.zeros((1, 2, 3)),
            colors=(40, 180, 80),
            thickness=6.0,
            thickness_units="screen",
            visible=False,
        )
        self.trail = sc.add_line_segments(
            "/ned/trail",
            points=np.zeros((1, 2, 3)),
            colors=(150, 150, 255),
            thickness=1.5,
            thickness_units="screen",
        )
        self.surface = None

    # --- GUI (replay only) ---------------------------------------------------------------------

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
            self._notify_soon(c, title, body, color)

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

    def _sync(self, fn: Any) -> None:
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

    @staticmethod
    def _level(s: Snapshot) -> str:
        """The folding level every screen shows: the core's (``Snapshot.alerts.folding``), verbatim.
        A record written before the core kept its alerts has none: its monitor's level then."""
        if s.alerts.seq == 0 and s.folding is not None and s.alerts.folding.level == "ok":
            return s.folding.level
        return s.alerts.folding.level

    def _update(self, s: Snapshot, plots: bool) -> None:
        P = self.params
        srv = self.server
        self._snap = s
        lvl = self._level(s)
        with srv.atomic():
            self.body.position = s.p_WB
            self.body.wxyz = s.q_WB
            self.ghost.position = s.body_ref
            self.ghost.wxyz = _pitch_yaw_wxyz(math.radians(s.pitch_ref_deg), math.radians(s.yaw_ref_deg))
            a = s.actuators
            if a is not None:
                a0, a1 = math.radians(a.alpha0_deg), math.radians(a.alpha1_deg)
                q12, q34 = group_tilt_wxyz(a0, a1)
                self.g12.wxyz = q12
                self.g34.wxyz = q34
            show = bool(a is not None and s.armed and not s.killed)
            if show and a is not None:
                f = rotor_forces_B(a.T12_N, a.T34_N, a.T5_N, a0, a1)
                self.thrust.points = thrust_segments(f, rotor_origins_B(P.vehicle)).astype(np.float32)
            self.thrust.visible = show  # no thrust is drawn while disarmed or killed
            self.legs.points = _leg_segments(s.theta_meas, s.p_DE_meas, P)
            if s.p_DE_meas is not None:
                self.plate.position = s.p_DE_meas
            self._show_level(lvl, s)
            if s.ee_W is not None:
                self.ee_achieved.position = s.ee_W
                self._trail.append(s.ee_W)
                if len(self._trail) > 2 and plots:  # the trail is redrawn at the plot rate
                    pts = np.array(self._trail)
                    self.trail.points = np.stack([pts[:-1], pts[1:]], axis=1)
            self.ee_marker.position = s.ee_ref_W
            col = LEVEL_COLORS.get(lvl, (200, 200, 200))
            fd = np.asarray(s.contact.estimate_D, dtype=float) if s.contact is not None else np.zeros(3)
            contact = s.ee_W is not None and float(np.linalg.norm(fd)) >= CONTACT_MIN_N
            if contact and s.ee_W is not None:
                Rm = _wxyz_to_rot(s.q_WB) @ P.mount.R_BD
                fw = Rm @ fd
                e = np.asarray(s.ee_W)
                self.force.points = np.array([[e, e + 0.05 * fw]])
                self.force.colors = np.array([[col, col]], dtype=np.uint8)
            self.force.visible = contact  # only a real contact force
            if s.sim is not None and s.sim.surface is not None and self.surface is None:
                sp = s.sim.surface
                self.surface = srv.scene.add_box(
                    "/ned/surface",
                    dimensions=(0.02, 1.5, 1.5),
                    position=tuple(sp.point_W),
                    color=(180, 150, 120),
                    opacity=0.8,
                )
        self._update_clients(s)
        if self.panels:
            self._update_gui(s, lvl, s.folding)
            if plots:
                self._update_plots(s)

    def _show_level(self, lvl: str, s: Snapshot) -> None:
        """The folding level in the 3D view: the arm's colour and, unless ok, a label."""
        text = ""
        if lvl != "ok":
            fd = s.alerts.folding
            f = s.folding
            if fd.workspace and fd.knee_level == "ok" and fd.ankle_level == "ok":
                text = f"{lvl.upper()} · near a joint limit"
            elif f is not None:
                text = f"{lvl.upper()} · {f.mode} margin {100 * min(f.knee_margin, f.ankle_margin):.0f} %"
            else:
                text = lvl.upper()
        key = f"{lvl}|{text}"
        if key == self._shown_key:
            return
        self._shown_key = key
        self.legs.colors = np.tile(
            np.array(LEG_COLORS.get(lvl, LEG_COLORS["ok"]), dtype=np.uint8), (15, 2, 1)
        )
        if text:
            self.fold_label.text = text
        self.fold_label.visible = bool(text)

    def _update_clients(self, s: Snapshot) -> None:
        """Each browser's gizmo on the target (unless it is dragging it or a move awaits its
        answer) and its camera following the robot."""
        target = np.asarray(s.ee_ref_W, dtype=float)
        robot = ned_to_viser(s.p_WB)
        for c in list(self._clients.values()):
            g = c.gizmo
            if g is not None and not c.dragging and c.pending is None:
                if c.resend:  # its browser moved it where the server did not see: send it again
                    g.position = target + 1e-3
                    c.resend = False
                g.position = target
            if c.follow:
                last = c.follow_last
                if last is None:
                    c.follow_last = robot
                elif float(np.linalg.norm(robot - last)) > 0.002:
                    d = robot - last
                    cam = c.client.camera
                    with contextlib.suppress(Exception), c.client.atomic():
                        cam.look_at = np.asarray(cam.look_at) + d
                        cam.position = np.asarray(cam.position) + d
                    c.follow_last = robot

    def _update_gui(self, s: Snapshot, lvl: str, f: Any) -> None:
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
                self._notify(
                    c, f"Folding {lvl}", f.reason if f else "", "red" if lvl == "critical" else "yellow"
                )
        self._last_level = lvl
        if s.safety.state != self._last_safety:
            if self._last_safety is not None:  # every transition is shown to every client
                color = "green" if s.safety.state == "nominal" else "red"
                for c in self.server.get_clients().values():
                    self._notify(c, f"Safety: {s.safety.state}", s.safety.reason, color)
            self._last_safety = s.safety.state
        if self._mission_id is not None and self.missions is not None:
            m = self.missions.missions.get(self._mission_id)
            if m is not None:
                self.p_mission.value = 100.0 * (1.0 if m.state == "done" else m.progress)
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
        self.plot_force.title = f"Contact force: {h[-1, 1]:.2f} N"
        self.plot_stiff.title = f"Arm stiffness: {h[-1, 2]:.0f} N/m"
        self.plot_err.title = f"End-effector error: {h[-1, 3]:.1f} mm"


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
