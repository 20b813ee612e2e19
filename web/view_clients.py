"""Each browser's own 3D view: who it is, its translation gizmo on the end-effector target, its
camera and its few view settings.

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
control has its gizmo and GUI frames dropped, and is told why (:meth:`ViewClients.refused`).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pliant.server.messages import Snapshot
from pliant.web.commands import CommandError, Commands
from pliant.web.scene import INITIAL_CAMERA, ned_to_viser

#: a gizmo drag that moves the end-effector target further than this asks for a confirmation, m
GIZMO_MAX_STEP_M = 0.25
#: headers the proxy (web/app.py) sets on its upstream connection to viser
ROLE_HEADER = "X-Pliant-Role"
SESSION_HEADER = "X-Pliant-Session"


def notify(client: Any, title: str, body: str, color: str) -> None:
    """A notification in one browser's 3D view (call on viser's loop)."""
    try:
        client.add_notification(title, body, color=color, auto_close_seconds=6.0)
    except Exception:  # noqa: BLE001 - a closing client
        pass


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


class ViewClients:
    """The browsers of one viser server: each one's :class:`ViewClient`, gizmo and camera.

    ``latest()`` is the freshest snapshot (the link's); :meth:`update` is called with each snapshot
    drawn, on viser's loop."""

    def __init__(
        self,
        server: Any,
        commands: Commands,
        viser_loop: asyncio.AbstractEventLoop,
        latest: Callable[[], Snapshot | None],
        lock: threading.Lock,
    ) -> None:
        self.server = server
        self.commands = commands
        self._viser_loop = viser_loop
        self._latest = latest
        self._lock = lock
        self._clients: dict[int, ViewClient] = {}
        self._view_uuids: frozenset[str] = frozenset()
        self._snap: Snapshot | None = None  # the last snapshot drawn
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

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
        notify(client, title, body, color)

    def notify_soon(self, client: Any, title: str, body: str, color: str) -> None:
        """A notification in one browser's 3D view, from any thread."""
        self._viser_loop.call_soon_threadsafe(notify, client, title, body, color)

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
            return self._latest() or self._snap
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
            self.notify_soon(c.client, "Target refused", str(exc), "red")
        else:
            if res.warnings:
                self.notify_soon(c.client, "Target clamped", res.warnings[0], "yellow")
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
                self.notify_soon(c.client, "Refused", why, "red")
                return
            self._send_target(c, target)

        yes.on_click(lambda _ev: answer(True))
        no.on_click(lambda _ev: answer(False))

    def update(self, s: Snapshot) -> None:
        """Each browser's gizmo on the target (unless it is dragging it or a move awaits its
        answer) and its camera following the robot."""
        self._snap = s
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
