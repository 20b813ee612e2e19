"""The 3D view's robot: the viser scene nodes and how a snapshot draws them (one scene for every browser).

* the body, both tilting rotor groups and the tail at their live tilt with their thrust arrows
  (only while armed; the geometry is :func:`rotor_forces_B`, from the allocation's input vector),
  the delta arm from the measured joint angles, coloured by the folding level every screen shows
  (the core's, ``Snapshot.alerts.folding``), a label while it is not ok, the wall, the contact force
  (only when there is one), the body reference as a ghost, the end-effector trail, the achieved end
  effector and its target.

The scene is drawn in NED under ``/ned`` (a frame turned 180 deg about x so that viser's z-up view
shows "down" downwards): every child uses the project's frames directly. Each browser's own gizmo
and camera are :mod:`pliant.web.view_clients`'.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from pliant.control.delta import forward_kinematics
from pliant.control.params import Params, VehicleParams
from pliant.server.messages import Snapshot

LEVEL_COLORS = {"ok": (40, 180, 80), "caution": (240, 170, 0), "critical": (220, 40, 40)}
LEG_COLORS = {"ok": (230, 230, 60), "caution": (245, 150, 0), "critical": (230, 30, 30)}

#: the contact arrow is drawn only for a contact force at least this large, N (the estimate of a
#: free arm moving fast is a few tenths of a newton of dynamics, not a contact)
CONTACT_MIN_N = 0.3
#: thrust arrows: length per newton, m
THRUST_M_PER_N = 0.01

INITIAL_CAMERA = ((-0.95, -1.25, 1.55), (0.35, 0.0, 0.8))  # position, look-at (viser's z-up world)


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


# --- the robot's scene ------------------------------------------------------------------------------


class RobotScene:
    """The scene nodes of one viser server, drawn from a snapshot by :meth:`draw` (on viser's loop)."""

    def __init__(self, server: Any, params: Params) -> None:
        self.server = server
        self.params = params
        self.trail_points: deque[tuple[float, float, float]] = deque(maxlen=100)  # 5 s at 20 Hz
        self._shown_key = ""
        self._build()

    def _build(self) -> None:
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

    def draw(self, s: Snapshot, lvl: str, redraw_trail: bool) -> None:
        """The robot at snapshot ``s`` with folding level ``lvl``; the trail redrawn when
        ``redraw_trail`` (at the plot rate)."""
        P = self.params
        srv = self.server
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
            self.show_level(lvl, s)
            if s.ee_W is not None:
                self.ee_achieved.position = s.ee_W
                self.trail_points.append(s.ee_W)
                if len(self.trail_points) > 2 and redraw_trail:  # the trail is redrawn at the plot rate
                    pts = np.array(self.trail_points)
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

    def show_level(self, lvl: str, s: Snapshot) -> None:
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
