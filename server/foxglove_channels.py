"""pliant's state in Foxglove's well-known schemas: the frame tree, the 3D scene, the log, and typed
plot channels. A pure function of the snapshots and the parameters (no IO, no clock): the flight
record (server/recorder.py) and the live feed (web/foxglove_live.py) send the same bytes.

**Encodings.** The Foxglove schemas (``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``,
``foxglove.Log``) are protobuf, encoded by the ``foxglove-sdk`` package's message classes, each
channel carrying the schema the SDK publishes (a protobuf file descriptor set). pliant's own
channels are JSON with a JSON schema: the full state (``/state``, the schema msgspec generates from
:class:`~pliant.server.messages.Snapshot`), the commands with their outcomes, the plot channels.

**Frames** (Foxglove frame ids; STYLE.md's letters in brackets)::

    map (ENU, z up: the 3D view's root)
    └── world [W, NED]
        ├── body [B, FRD, at the CoM]
        │   ├── tilt_12, tilt_34 (the tilting rotor groups: each disc's -z is its thrust)
        │   ├── tail
        │   └── delta [D, the arm's base]
        │       ├── leg{1,2,3}_proximal (at the hip, turned by the hip angle; +y along the link)
        │       │   └── leg{i}_distal (at the knee; +y along the distal link to the ankle)
        │       └── ee [E, the end effector: D's orientation, at p_DE_meas]
        └── ee_ref (the end-effector reference, in W)

A transform's translation and rotation are the child's pose in its parent (``p_parent = R p_child +
t``): ``world -> body`` is ``(p_WB, q_WB)``, so the chain ``world -> body -> delta -> ee`` composes to
``p_WB + R_WB (p_BD + R_BD p_DE)``, the state's ``ee_W``.

Every channel says its frame and units in its channel metadata (``frame_id``, ``units``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import msgspec

from pliant.control.params import Params
from pliant.server.messages import Snapshot

V3 = tuple[float, float, float]
Q4 = tuple[float, float, float, float]  # wxyz

#: format of a record written by this module (MCAP metadata ``pliant.record``)
RECORD_FORMAT = "foxglove-1"
#: the rotation of ``world`` (NED) in ``map`` (ENU): 180 deg about (1, 1, 0)/sqrt 2, wxyz
Q_MAP_WORLD: Q4 = (0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0)
#: thrust arrows: metres of arrow per newton
THRUST_M_PER_N = 0.01
#: contact force arrow: metres per newton
FORCE_M_PER_N = 0.05
#: a contact force shown only from this size on, N
CONTACT_MIN_N = 0.05
FRAMES = (
    "map", "world", "body", "tilt_12", "tilt_34", "tail", "delta",
    "leg1_proximal", "leg1_distal", "leg2_proximal", "leg2_distal", "leg3_proximal", "leg3_distal",
    "ee", "ee_ref",
)  # fmt: skip


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: topic, message encoding, schema (name, encoding, data), metadata."""

    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str] = field(default_factory=dict)


def _json_schema(title: str, properties: dict[str, Any], description: str) -> bytes:
    return json.dumps(
        {"title": title, "type": "object", "description": description, "properties": properties}
    ).encode()


_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
    "description": "time of the state it comes from (s and ns since the epoch)",
}
_XYZ = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_XYZ_OR_NULL = {"type": ["object", "null"], "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}


def _foxglove_schema(cls: Any) -> tuple[str, str, bytes]:
    s = cls.get_schema()
    return s.name, s.encoding, bytes(s.data)


def channel_specs() -> dict[str, ChannelSpec]:
    """Every channel of a record (and of the live feed, which leaves out ``/params``), by topic."""
    from foxglove import messages as M

    state_schema = json.dumps(msgspec.json.schema(Snapshot)).encode()
    specs = [
        ChannelSpec("/tf", "protobuf", *_foxglove_schema(M.FrameTransforms),
                    {"frame_id": "map (root); see the frame tree in docs/foxglove.md", "units": "m; unit quaternions"}),
        ChannelSpec("/scene", "protobuf", *_foxglove_schema(M.SceneUpdate),
                    {"frame_id": "body, tilt_*, tail, delta, ee, world (per entity)",
                     "units": f"m; thrust arrows {THRUST_M_PER_N} m/N, contact arrow {FORCE_M_PER_N} m/N"}),
        ChannelSpec("/scene/static", "protobuf", *_foxglove_schema(M.SceneUpdate),
                    {"frame_id": "body, tilt_*, tail, delta, world (per entity)", "units": "m"}),
        ChannelSpec("/log", "protobuf", *_foxglove_schema(M.Log),
                    {"frame_id": "", "units": "", "description": "warnings, alerts and safety transitions"}),
        ChannelSpec("/state", "json", "pliant.Snapshot", "jsonschema", state_schema,
                    {"frame_id": "world (W, NED) for *_W and p_WB; delta (D) for p_DE_*",
                     "units": "SI (m, m/s, rad, N, N/m); a suffix names any other (_deg, _mm, _ms, _V, _C, _Wh)"}),
        ChannelSpec("/contact", "json", "pliant.ContactForce", "jsonschema", _json_schema(
            "pliant.ContactForce",
            {"timestamp": _TIME, "frame_id": {"type": "string"}, "estimate_N": _NUM, "force_D_N": _XYZ,
             "true_N": _NUM_OR_NULL, "ft_sensor_N": _NUM_OR_NULL},
            "the contact force on the end effector: the robot's estimate (push along the arm's axis, "
            "and the vector in D), and the simulator's truth when it flies"),
            {"frame_id": "delta", "units": "N"}),
        ChannelSpec("/stiffness", "json", "pliant.Stiffness", "jsonschema", _json_schema(
            "pliant.Stiffness",
            {"timestamp": _TIME, "stiffness_N_per_m": _NUM_OR_NULL, "target_N_per_m": _NUM,
             "arm_height_mm": _NUM_OR_NULL},
            "the arm's physical stiffness at its measured configuration, the commanded height's, and the height"),
            {"frame_id": "delta", "units": "N/m; arm_height_mm mm"}),
        ChannelSpec("/ee", "json", "pliant.EndEffector", "jsonschema", _json_schema(
            "pliant.EndEffector",
            {"timestamp": _TIME, "frame_id": {"type": "string"}, "ee_W": _XYZ_OR_NULL, "ee_ref_W": _XYZ,
             "error_m": _NUM_OR_NULL, "error_mm": _NUM_OR_NULL},
            "the end effector and its reference in W, and the distance between them"),
            {"frame_id": "world", "units": "m; error_mm mm"}),
        ChannelSpec("/folding", "json", "pliant.FoldMargins", "jsonschema", _json_schema(
            "pliant.FoldMargins",
            {"timestamp": _TIME, "knee_margin": _NUM_OR_NULL, "ankle_margin": _NUM_OR_NULL,
             "min_margin": _NUM_OR_NULL, "load_N": _NUM_OR_NULL, "compression_to_fold_mm": _NUM_OR_NULL,
             "level": {"type": "string"}},
            "the critical-folding monitor: the margins (1 unloaded, 0 at the fold), the load, the level shown"),
            {"frame_id": "delta", "units": "margins: fraction (1 unloaded, 0 folded); load_N N; mm"}),
        ChannelSpec("/command", "json", "pliant.CommandRecord", "jsonschema", _json_schema(
            "pliant.CommandRecord",
            {"name": {"type": "string"}, "command": {"type": "object"}, "ok": {"type": "boolean"},
             "status": {"type": "integer"}, "message": {"type": "string"},
             "warnings": {"type": "array", "items": {"type": "string"}}, "applied": {"type": "object"},
             "superseded": {"type": "boolean"}},
            "an operator command (its message, as the core received it) and its outcome"),
            {"frame_id": "", "units": "as in the command's fields (suffixes)"}),
        ChannelSpec("/warning", "json", "pliant.Warning", "jsonschema", _json_schema(
            "pliant.Warning", {"text": {"type": "string"}, "severity": {"type": "string"}},
            "a line shown to every operator"), {"frame_id": "", "units": ""}),
        ChannelSpec("/safety", "json", "pliant.SafetyTransition", "jsonschema", _json_schema(
            "pliant.SafetyTransition",
            {"from": {"type": "string"}, "to": {"type": "string"}, "reason": {"type": "string"}, "t_mono": _NUM},
            "a failsafe state transition"), {"frame_id": "", "units": "t_mono s (CLOCK_MONOTONIC)"}),
        ChannelSpec("/alert", "json", "pliant.Alert", "jsonschema", _json_schema(
            "pliant.Alert",
            {"seq": {"type": "integer"}, "t_wall": _NUM, "severity": {"type": "string"},
             "source": {"type": "string"}, "text": {"type": "string"}, "replaces": {"type": "integer"}},
            "an alert of the flight core's list, new or changed (a change names the alert it replaces)"),
            {"frame_id": "", "units": "t_wall, t_last, acked_t s since the Unix epoch"}),
        ChannelSpec("/params", "json", "pliant.Params", "jsonschema", _json_schema(
            "pliant.Params", {}, "the robot parameters and settings of this run (no secrets)"),
            {"frame_id": "", "units": "SI (angles in rad) unless a suffix says otherwise"}),
        ChannelSpec("/mission", "json", "pliant.Mission", "jsonschema", _json_schema(
            "pliant.Mission", {"mission": {"type": "object"}},
            "the running mission's progress and each step's outcome (from the web front)"),
            {"frame_id": "", "units": ""}),
    ]  # fmt: skip
    return {s.topic: s for s in specs}


# --- geometry (plain floats) ---------------------------------------------------------------------


def _qmul(a: Q4, b: Q4) -> Q4:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _q_axis(axis: int, a: float) -> Q4:
    c, s = math.cos(a / 2), math.sin(a / 2)
    return (c, s, 0.0, 0.0) if axis == 0 else (c, 0.0, s, 0.0) if axis == 1 else (c, 0.0, 0.0, s)


def _q_of_rows(R: tuple[float, ...]) -> Q4:
    """Quaternion (wxyz, w >= 0) of a row-major rotation matrix (Shepperd)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R
    t = m00 + m11 + m22
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def _rot_q(q: Q4, v: V3) -> V3:
    """``R(q) v``."""
    w, x, y, z = q
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def _conj(q: Q4) -> Q4:
    return (q[0], -q[1], -q[2], -q[3])


@dataclass(frozen=True)
class LegPose:
    """One leg in D: the hip, the knee and the ankle (m), the proximal and distal link frames'
    orientations (wxyz, in D and in the proximal frame)."""

    hip_D: V3
    knee_D: V3
    ankle_D: V3
    q_D_proximal: Q4
    q_proximal_distal: Q4


def leg_poses(params: Params, theta: V3, p_DE: V3) -> tuple[LegPose, ...]:
    """The three legs at hip angles ``theta`` (rad) with the plate at ``p_DE`` (m, in D), after the
    kinematics' conventions (control/delta.py): hip ``Rz(phi) (0, r_D, 0)``, knee ``hip + Rz(phi)
    (0, l_p cos theta, l_p sin theta)``, ankle ``p_DE + Rz(phi) (0, r_E, 0)``."""
    g = params.delta
    out = []
    for phi, th in zip(g.leg_angles, theta, strict=True):
        qz = _q_axis(2, phi)
        q_prox = _qmul(qz, _q_axis(0, th))
        hip = _rot_q(qz, (0.0, g.r_D, 0.0))
        kv = _rot_q(q_prox, (0.0, g.l_p, 0.0))
        knee = (hip[0] + kv[0], hip[1] + kv[1], hip[2] + kv[2])
        av = _rot_q(qz, (0.0, g.r_E, 0.0))
        ankle = (p_DE[0] + av[0], p_DE[1] + av[1], p_DE[2] + av[2])
        # the distal frame: +y along knee -> ankle, +x the proximal x made perpendicular to it
        d = _rot_q(_conj(q_prox), (ankle[0] - knee[0], ankle[1] - knee[1], ankle[2] - knee[2]))
        n = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2) or 1.0
        y = (d[0] / n, d[1] / n, d[2] / n)
        x0 = (1.0 - y[0] * y[0], -y[0] * y[1], -y[0] * y[2])
        nx = math.sqrt(x0[0] ** 2 + x0[1] ** 2 + x0[2] ** 2) or 1.0
        x = (x0[0] / nx, x0[1] / nx, x0[2] / nx)
        z = (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])
        q_dist = _q_of_rows((x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]))
        out.append(LegPose(hip, knee, ankle, q_prox, q_dist))
    return tuple(out)


def margin_color(margin: float | None) -> tuple[float, float, float]:
    """RGB (0..1) of a fold margin: green at 1 (unloaded), through yellow, to red at 0 (folded);
    grey when unknown."""
    if margin is None or not math.isfinite(margin):
        return (0.6, 0.6, 0.6)
    m = min(1.0, max(0.0, margin))
    return (min(1.0, 2.0 * (1.0 - m)), min(1.0, 2.0 * m), 0.1)


# --- the converter --------------------------------------------------------------------------------


class FoxgloveConverter:
    """Snapshots to Foxglove messages. Not thread-safe: one owner (the recorder's writer thread, the
    live feed's task). Static parts are built once."""

    def __init__(self, params: Params) -> None:
        from foxglove import messages as M

        self.M = M
        self.params = params
        v = params.vehicle
        self._o12: V3 = (0.0, -v.l1, 0.0)
        self._o34: V3 = (0.0, v.l1, 0.0)
        self._otail: V3 = (-v.l2, 0.0, 0.0)
        self._p_BD: V3 = tuple(params.mount.p_BD.tolist())
        self._q_BD = _q_of_rows(tuple(params.mount.R_BD.reshape(9).tolist()))
        self._q_id = M.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        self._zero = M.Vector3(x=0.0, y=0.0, z=0.0)
        self._enc = msgspec.json.Encoder()
        # arrows point along their pose's +x: turned onto a disc's -z (its thrust, Ry(+90 deg))
        self._q_down = self._quat(_q_axis(1, math.pi / 2))
        self._q_up = self._quat(_q_axis(1, -math.pi / 2))
        self._legs_key: Any = None
        self._legs_val: tuple[LegPose, ...] = ()

    # small builders
    def _vec(self, p: Any) -> Any:
        return self.M.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def _pt(self, p: V3) -> Any:
        return self.M.Point3(x=p[0], y=p[1], z=p[2])

    def _quat(self, q: Q4) -> Any:
        return self.M.Quaternion(x=q[1], y=q[2], z=q[3], w=q[0])

    def _stamp(self, t_ns: int) -> Any:
        return self.M.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)

    def _pose(self, p: Any = None, q: Any = None) -> Any:
        return self.M.Pose(position=self._zero if p is None else self._vec(p), orientation=q or self._q_id)

    def _color(self, rgb: tuple[float, float, float], a: float = 1.0) -> Any:
        return self.M.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)

    def _legs(self, s: Snapshot) -> tuple[LegPose, ...]:
        """The legs at ``s`` (kept for the next call with the same configuration)."""
        p_DE = s.p_DE_meas if s.p_DE_meas is not None else s.p_DE_cmd
        key = (s.theta_meas, p_DE)
        if self._legs_key != key:
            self._legs_key, self._legs_val = key, leg_poses(self.params, s.theta_meas, p_DE)
        return self._legs_val

    # --- the frame tree ---------------------------------------------------------------------

    def transforms(self, s: Snapshot) -> list[tuple[str, str, V3, Q4]]:
        """(parent, child, translation, rotation wxyz) of every frame of the tree at ``s``."""
        out: list[tuple[str, str, V3, Q4]] = [
            ("map", "world", (0.0, 0.0, 0.0), Q_MAP_WORLD),
            ("world", "body", s.p_WB, s.q_WB),
        ]
        a = s.actuators
        a0 = math.radians(a.alpha0_deg) if a is not None else 0.0
        a1 = math.radians(a.alpha1_deg) if a is not None else 0.0
        out.append(("body", "tilt_12", self._o12, _q_axis(1, -a1)))  # web/ui.py's group_tilt_wxyz
        out.append(("body", "tilt_34", self._o34, _q_axis(1, a0)))
        out.append(("body", "tail", self._otail, (1.0, 0.0, 0.0, 0.0)))
        out.append(("body", "delta", self._p_BD, self._q_BD))
        p_DE = s.p_DE_meas if s.p_DE_meas is not None else s.p_DE_cmd
        for i, leg in enumerate(self._legs(s), start=1):
            out.append(("delta", f"leg{i}_proximal", leg.hip_D, leg.q_D_proximal))
            out.append((f"leg{i}_proximal", f"leg{i}_distal", (0.0, self.params.delta.l_p, 0.0),
                        leg.q_proximal_distal))  # fmt: skip
        out.append(("delta", "ee", p_DE, (1.0, 0.0, 0.0, 0.0)))
        out.append(("world", "ee_ref", s.ee_ref_W, (1.0, 0.0, 0.0, 0.0)))
        return out

    def frame_transforms(self, s: Snapshot, t_ns: int) -> bytes:
        M = self.M
        ts = self._stamp(t_ns)
        return M.FrameTransforms(
            transforms=[
                M.FrameTransform(
                    timestamp=ts,
                    parent_frame_id=p,
                    child_frame_id=c,
                    translation=self._vec(t),
                    rotation=self._quat(q),
                )  # fmt: skip
                for p, c, t, q in self.transforms(s)
            ]
        ).encode()

    # --- the scene ---------------------------------------------------------------------------

    def _entity(self, ts: Any, frame: str, eid: str, **prims: Any) -> Any:
        return self.M.SceneEntity(timestamp=ts, frame_id=frame, id=eid, frame_locked=True, **prims)

    def static_scene(self, s: Snapshot | None, t_ns: int) -> bytes:
        """What moves only with its frame: the body, the beams, the rotor discs, the arm's base and,
        when the simulator has one, the wall."""
        M = self.M
        v = self.params.vehicle
        ts = self._stamp(t_ns)
        grey, dark = self._color((0.25, 0.25, 0.28)), self._color((0.15, 0.15, 0.15))
        disc = self._color((0.35, 0.55, 0.86), 0.55)
        ents = [
            self._entity(ts, "body", "body", cubes=[
                M.CubePrimitive(pose=self._pose(), size=self._vec((0.25, 0.12, 0.06)), color=grey),
                M.CubePrimitive(pose=self._pose(), size=self._vec((0.02, 2 * v.l1, 0.02)), color=dark),
                M.CubePrimitive(pose=self._pose((-v.l2 / 2, 0.0, 0.0)), size=self._vec((v.l2, 0.02, 0.02)),
                                color=dark)]),
            self._entity(ts, "tilt_12", "rotor_12", cylinders=[M.CylinderPrimitive(
                pose=self._pose(), size=self._vec((0.23, 0.23, 0.01)), bottom_scale=1.0, top_scale=1.0, color=disc)]),
            self._entity(ts, "tilt_34", "rotor_34", cylinders=[M.CylinderPrimitive(
                pose=self._pose(), size=self._vec((0.23, 0.23, 0.01)), bottom_scale=1.0, top_scale=1.0, color=disc)]),
            self._entity(ts, "tail", "rotor_tail", cylinders=[M.CylinderPrimitive(
                pose=self._pose(), size=self._vec((0.2, 0.2, 0.01)), bottom_scale=1.0, top_scale=1.0,
                color=self._color((0.86, 0.55, 0.35), 0.55))]),
            self._entity(ts, "delta", "delta_base", cylinders=[M.CylinderPrimitive(
                pose=self._pose(), size=self._vec((2.2 * self.params.delta.r_D, 2.2 * self.params.delta.r_D, 0.006)),
                bottom_scale=1.0, top_scale=1.0, color=self._color((0.8, 0.8, 0.8)))]),
        ]  # fmt: skip
        surf = s.sim.surface if s is not None and s.sim is not None else None
        if surf is not None:
            # a slab 2 cm thick along the wall's normal (the pose's +x turned onto the normal)
            n = surf.normal_W
            yaw = math.atan2(n[1], n[0])
            pitch = -math.asin(max(-1.0, min(1.0, n[2])))
            q = _qmul(_q_axis(2, yaw), _q_axis(1, pitch))
            ents.append(self._entity(ts, "world", "wall", cubes=[M.CubePrimitive(
                pose=self._pose(surf.point_W, self._quat(q)), size=self._vec((0.02, 1.5, 1.5)),
                color=self._color((0.7, 0.59, 0.47), 0.8))]))  # fmt: skip
        return M.SceneUpdate(entities=ents).encode()

    def scene(self, s: Snapshot, t_ns: int) -> bytes:
        """What changes: the thrust arrows, the arm's links coloured by their fold margin, the end
        effector, its target, the contact force."""
        M = self.M
        ts = self._stamp(t_ns)
        ents = []
        a = s.actuators
        armed = a is not None and s.armed and not s.killed
        arrows = []
        if armed and a is not None:
            red = self._color((1.0, 0.31, 0.0))
            for T, q in ((a.T12_N, self._q_down), (a.T34_N, self._q_down), (a.T5_N, None)):
                q = q if q is not None else (self._q_down if T >= 0 else self._q_up)
                L = max(1e-4, THRUST_M_PER_N * abs(T))
                arrows.append(M.ArrowPrimitive(pose=self._pose(q=q), shaft_length=L, shaft_diameter=0.006,
                                               head_length=min(0.03, 0.35 * L), head_diameter=0.02, color=red))  # fmt: skip
        for frame, arrow in zip(("tilt_12", "tilt_34", "tail"), arrows or [None] * 3, strict=True):
            ents.append(
                self._entity(ts, frame, f"thrust_{frame}", arrows=[arrow] if arrow is not None else [])
            )
        f = s.folding
        margin = min(f.knee_margin, f.ankle_margin) if f is not None else None
        col = self._color(margin_color(margin))
        p_DE = s.p_DE_meas if s.p_DE_meas is not None else s.p_DE_cmd
        pts = []
        for leg in self._legs(s):
            pts += [self._pt(leg.hip_D), self._pt(leg.knee_D), self._pt(leg.knee_D), self._pt(leg.ankle_D)]
        ents.append(self._entity(ts, "delta", "arm", lines=[M.LinePrimitive(
            type=M.LinePrimitiveLineType.LineList, pose=self._pose(), thickness=0.006, scale_invariant=False,
            points=pts, color=col)], cylinders=[M.CylinderPrimitive(
            pose=self._pose(p_DE), size=self._vec((2 * self.params.delta.r_E, 2 * self.params.delta.r_E, 0.006)),
            bottom_scale=1.0, top_scale=1.0, color=col)]))  # fmt: skip
        ents.append(
            self._entity(
                ts,
                "ee",
                "ee",
                spheres=[
                    M.SpherePrimitive(
                        pose=self._pose(),
                        size=self._vec((0.024, 0.024, 0.024)),
                        color=self._color((0.16, 0.78, 0.47)),
                    )
                ],
            )
        )
        ents.append(
            self._entity(
                ts,
                "ee_ref",
                "ee_target",
                spheres=[
                    M.SpherePrimitive(
                        pose=self._pose(),
                        size=self._vec((0.032, 0.032, 0.032)),
                        color=self._color((1.0, 0.47, 0.0), 0.6),
                    )
                ],
            )
        )
        fd = s.contact.estimate_D
        n = math.sqrt(fd[0] ** 2 + fd[1] ** 2 + fd[2] ** 2)
        force = []
        if n >= CONTACT_MIN_N:
            # the arrow's +x onto the force's direction (in D, which ``ee`` shares)
            yaw = math.atan2(fd[1], fd[0])
            pitch = -math.asin(max(-1.0, min(1.0, fd[2] / n)))
            q = self._quat(_qmul(_q_axis(2, yaw), _q_axis(1, pitch)))
            L = FORCE_M_PER_N * n
            force.append(M.ArrowPrimitive(pose=self._pose(q=q), shaft_length=L, shaft_diameter=0.006,
                                          head_length=min(0.03, 0.35 * L), head_diameter=0.02, color=col))  # fmt: skip
        ents.append(self._entity(ts, "ee", "contact_force", arrows=force))
        return M.SceneUpdate(entities=ents).encode()  # fmt: skip

    # --- plots (JSON) ------------------------------------------------------------------------

    def plots(self, s: Snapshot, t_ns: int) -> list[tuple[str, bytes]]:
        """The typed plot channels' messages at ``s``: (topic, JSON)."""
        ts = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}
        c = s.contact
        fd = c.estimate_D
        sim = s.sim
        f = s.folding
        xyz = lambda p: None if p is None else {"x": p[0], "y": p[1], "z": p[2]}  # noqa: E731
        e = self._enc.encode
        return [
            ("/contact", e({"timestamp": ts, "frame_id": "delta", "estimate_N": c.estimate_N,
                            "force_D_N": xyz(fd), "true_N": sim.contact_true_N if sim else None,
                            "ft_sensor_N": sim.ft_sensor_N if sim else None})),
            ("/stiffness", e({"timestamp": ts, "stiffness_N_per_m": s.stiffness_N_per_m,
                              "target_N_per_m": s.stiffness_target_N_per_m, "arm_height_mm": s.arm_height_mm})),
            ("/ee", e({"timestamp": ts, "frame_id": "world", "ee_W": xyz(s.ee_W), "ee_ref_W": xyz(s.ee_ref_W),
                       "error_m": s.ee_error_m,
                       "error_mm": None if s.ee_error_m is None else s.ee_error_m * 1e3})),
            ("/folding", e({"timestamp": ts, "knee_margin": f.knee_margin if f else None,
                            "ankle_margin": f.ankle_margin if f else None,
                            "min_margin": min(f.knee_margin, f.ankle_margin) if f else None,
                            "load_N": f.load_N if f else None,
                            "compression_to_fold_mm": f.compression_to_fold_mm if f else None,
                            "level": s.alerts.folding.level if s.alerts.seq else (f.level if f else "ok")})),
        ]  # fmt: skip

    # --- the log -----------------------------------------------------------------------------

    def log(self, topic: str, data: Any, t_ns: int) -> bytes | None:
        """A ``foxglove.Log`` for a warning (``/warning``), an alert, or a safety transition
        (``/safety``); None for anything else."""
        M = self.M
        L = M.LogLevel
        if topic == "/warning" and isinstance(data, dict):
            sev = str(data.get("severity", "warning"))
            level = {"info": L.Info, "warning": L.Warning, "critical": L.Error}.get(sev, L.Warning)
            text, name = str(data.get("text", "")), "pliant.warnings"
        elif topic == "/safety" and isinstance(data, dict):
            to = str(data.get("to", ""))
            level = L.Info if to == "nominal" else L.Fatal if to == "killed" else L.Warning
            text = f"safety {data.get('from', '?')} -> {to}: {data.get('reason', '')}"
            name = "pliant.safety"
        elif topic == "/alert" and isinstance(data, dict):
            sev = str(data.get("severity", "warning"))
            level = {"info": L.Info, "warning": L.Warning, "critical": L.Error}.get(sev, L.Warning)
            text, name = f"[{data.get('source', '')}] {data.get('text', '')}", "pliant.alerts"
        else:
            return None
        return M.Log(
            timestamp=self._stamp(t_ns), level=level, message=text, name=name, file="", line=0
        ).encode()
