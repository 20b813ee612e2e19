"""Telemetry topics: the snapshot cut by concern, for scripts that want one thing at their own rate.

A topic is a typed record (a frozen ``msgspec.Struct``) whose fields are fields of
:class:`~pliant.server.messages.Snapshot` under the same names, with the same types and the same
descriptions: the snapshot stays the one definition (``_same`` reads each description from it, and a
unit test checks every type against it). Every topic starts with the same header (``seq``,
``boot_id``, ``t_s``, ``wall_time``, ``mono_time``), so a restart is as visible in a topic as in the
whole state.

On the wire: ``WS /ws/telemetry/{topic}?rate_hz=R`` (0.1-250), one JSON record per message, at most R
per second and only new ones; the client's ``stream(PoseTopic, rate_hz=5)`` yields them typed.

Topics, by name: ``pose`` (:class:`PoseTopic`: the body and the end effector in W, their
references), ``arm`` (:class:`ArmTopic`: the delta arm's references, joints, height, stiffness and
servos), ``contact`` (:class:`ContactTopic`: the contact force estimate and the folding monitor),
``safety`` (:class:`SafetyTopic`: phase, safety state, kill, control lock, deadman, links, alerts),
``mission`` (:class:`MissionTopic`: the running mission, None when none runs), ``battery``
(:class:`BatteryTopic`: the flight battery).
"""

from functools import cache
from operator import attrgetter
from typing import Annotated, Any, ClassVar, get_type_hints

import msgspec

from pliant.server import messages as m
from pliant.server.messages import Q4, V3


@cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls, include_extras=True)


def source_hint(path: str) -> Any:
    """The annotated type of the snapshot's field at ``path`` (dotted through its parts)."""
    cls: Any = m.Snapshot
    hint: Any = None
    for name in path.split("."):
        hint = _hints(cls)[name]
        cls = hint.__origin__ if hasattr(hint, "__metadata__") else hint
    return hint


def _same(path: str) -> msgspec.Meta:
    """The description of the snapshot's field at ``path``: a topic never words a field again."""
    hint = source_hint(path)
    metas = [x for x in getattr(hint, "__metadata__", ()) if isinstance(x, msgspec.Meta)]
    if not metas:
        raise TypeError(f"Snapshot.{path} has no description")
    return metas[0]


class Topic(msgspec.Struct, frozen=True, kw_only=True):
    """The header every topic starts with: which snapshot it was cut from."""

    #: the topic's name in ``/ws/telemetry/{name}``
    NAME: ClassVar[str] = ""
    #: field -> its dotted path in the snapshot, where the name differs
    SOURCES: ClassVar[dict[str, str]] = {}

    seq: Annotated[int, _same("seq")]
    boot_id: Annotated[str, _same("boot_id")]
    t_s: Annotated[float, _same("t_s")]
    wall_time: Annotated[float, _same("wall_time")]
    mono_time: Annotated[float, _same("mono_time")]


class PoseTopic(Topic, frozen=True, kw_only=True):
    """The body and the end effector in the world (W, NED: z down), with their references."""

    NAME: ClassVar[str] = "pose"

    phase: Annotated[m.PhaseName, _same("phase")]
    p_WB: Annotated[V3, _same("p_WB")]
    v_WB: Annotated[V3, _same("v_WB")]
    q_WB: Annotated[Q4, _same("q_WB")]
    euler_deg: Annotated[V3, _same("euler_deg")]
    p_WB_target: Annotated[V3, _same("p_WB_target")]
    body_ref: Annotated[V3, _same("body_ref")]
    pitch_ref_deg: Annotated[float, _same("pitch_ref_deg")]
    yaw_ref_deg: Annotated[float, _same("yaw_ref_deg")]
    ee_W: Annotated[V3 | None, _same("ee_W")]
    ee_ref_W: Annotated[V3, _same("ee_ref_W")]
    ee_error_m: Annotated[float | None, _same("ee_error_m")]


class ArmTopic(Topic, frozen=True, kw_only=True):
    """The origami delta arm (D: the arm's base frame): references, joints, height and stiffness."""

    NAME: ClassVar[str] = "arm"

    p_DE_ref: Annotated[V3, _same("p_DE_ref")]
    p_DE_cmd: Annotated[V3, _same("p_DE_cmd")]
    p_DE_meas: Annotated[V3 | None, _same("p_DE_meas")]
    theta_meas: Annotated[V3, _same("theta_meas")]
    theta_cmd: Annotated[V3 | None, _same("theta_cmd")]
    arm_clamped: Annotated[bool, _same("arm_clamped")]
    arm_reason: Annotated[str, _same("arm_reason")]
    arm_height_mm: Annotated[float | None, _same("arm_height_mm")]
    stiffness_N_per_m: Annotated[float | None, _same("stiffness_N_per_m")]
    stiffness_target_N_per_m: Annotated[float, _same("stiffness_target_N_per_m")]
    compensate: Annotated[bool, _same("compensate")]
    arm_torque_enabled: Annotated[bool, _same("arm_torque_enabled")]
    servos: Annotated[tuple[m.ServoView, ...], _same("servos")]


class ContactTopic(Topic, frozen=True, kw_only=True):
    """Contact and folding: the force the robot estimates and how close the arm is to folding."""

    NAME: ClassVar[str] = "contact"
    SOURCES: ClassVar[dict[str, str]] = {"folding_display": "alerts.folding"}

    contact: Annotated[m.ContactView, _same("contact")]
    folding: Annotated[m.FoldingView | None, _same("folding")]
    folding_display: Annotated[m.FoldingDisplayView, _same("alerts.folding")]
    stiffness_N_per_m: Annotated[float | None, _same("stiffness_N_per_m")]
    arm_height_mm: Annotated[float | None, _same("arm_height_mm")]


class SafetyTopic(Topic, frozen=True, kw_only=True):
    """What may move the robot now: phase, the safety state, the kill, the control lock, the deadman,
    the links and the alerts' summary."""

    NAME: ClassVar[str] = "safety"

    phase: Annotated[m.PhaseName, _same("phase")]
    armed: Annotated[bool, _same("armed")]
    landed: Annotated[bool, _same("landed")]
    killed: Annotated[bool, _same("killed")]
    safety: Annotated[m.SafetyView, _same("safety")]
    control: Annotated[m.ControlView, _same("control")]
    teleop: Annotated[m.TeleopView, _same("teleop")]
    link: Annotated[m.LinkState, _same("link")]
    operator_link: Annotated[m.LinkView, _same("operator_link")]
    warnings: Annotated[tuple[str, ...], _same("warnings")]
    alerts: Annotated[m.AlertsView, _same("alerts")]


class MissionTopic(Topic, frozen=True, kw_only=True):
    """The mission the web front runs (its whole status and log: ``GET /api/missions/{id}``)."""

    NAME: ClassVar[str] = "mission"

    mission: Annotated[m.MissionView | None, _same("mission")]


class BatteryTopic(Topic, frozen=True, kw_only=True):
    """The flight battery."""

    NAME: ClassVar[str] = "battery"
    SOURCES: ClassVar[dict[str, str]] = {"battery_level": "alerts.battery"}

    phase: Annotated[m.PhaseName, _same("phase")]
    battery: Annotated[m.BatteryView, _same("battery")]
    battery_level: Annotated[m.BatteryLevel, _same("alerts.battery")]


#: name -> topic record
TOPICS: dict[str, type[Topic]] = {
    t.NAME: t for t in (PoseTopic, ArmTopic, ContactTopic, SafetyTopic, MissionTopic, BatteryTopic)
}


@cache
def _getters(topic: type[Topic]) -> tuple[tuple[str, Any], ...]:
    return tuple((f, attrgetter(topic.SOURCES.get(f, f))) for f in topic.__struct_fields__)


def cut(topic: type[Topic], s: m.Snapshot) -> Topic:
    """The topic's record of snapshot ``s``."""
    return topic(**{f: get(s) for f, get in _getters(topic)})


_enc = msgspec.json.Encoder()


def topic_json(topic: type[Topic], s: m.Snapshot) -> bytes:
    return _enc.encode(cut(topic, s))
