"""The telemetry topics are the snapshot cut by concern: every field is a snapshot field with the same
type and the same description (one definition), every topic carries the restart header, and a cut
copies the snapshot's values."""

from __future__ import annotations

import typing

import msgspec
import pytest

from pliant.server import messages as m
from pliant.server import topics as t

HEADER = ("seq", "boot_id", "t_s", "wall_time", "mono_time")


def _bare(hint: object) -> object:
    return typing.get_args(hint)[0] if hasattr(hint, "__metadata__") else hint


def _description(hint: object) -> str:
    return next(x.description for x in hint.__metadata__ if isinstance(x, msgspec.Meta))  # type: ignore[attr-defined]


@pytest.mark.parametrize("topic", list(t.TOPICS.values()), ids=list(t.TOPICS))
def test_topics_every_field_is_the_snapshots_own(topic):
    hints = typing.get_type_hints(topic, include_extras=True)
    assert topic.__struct_fields__[: len(HEADER)] == HEADER
    for f in topic.__struct_fields__:
        src = t.source_hint(topic.SOURCES.get(f, f))
        assert _bare(hints[f]) == _bare(src), f"{topic.__name__}.{f}"
        assert _description(hints[f]) == _description(src), f"{topic.__name__}.{f}"


def test_topics_names_and_routes_are_one_table():
    assert set(t.TOPICS) == {"pose", "arm", "contact", "safety", "mission", "battery"}
    assert all(cls.NAME == name for name, cls in t.TOPICS.items())


def test_topics_a_source_that_is_not_in_the_snapshot_is_an_error_at_definition():
    with pytest.raises(KeyError):
        t.source_hint("p_WB_typo")
    with pytest.raises(KeyError):
        t.source_hint("alerts.nothing")


def _snapshot() -> m.Snapshot:
    """A snapshot with distinct values in the fields the topics cut (converted from JSON-like data,
    the way a client receives it)."""
    return msgspec.convert(
        {
            "seq": 42, "boot_id": "b00t", "t_s": 12.5, "wall_time": 1.7e9, "mono_time": 345.0,
            "phase": "flying", "armed": True, "landed": False, "link": "ok",
            "p_WB": [0.1, 0.2, -1.0], "v_WB": [0.01, 0.0, 0.0], "q_WB": [1.0, 0.0, 0.0, 0.0],
            "euler_deg": [0.0, 10.0, 0.0], "body_ref": [0.1, 0.2, -1.0], "p_WB_target": [0.1, 0.2, -1.1],
            "pitch_ref_deg": 10.0, "yaw_ref_deg": 0.0, "compensate": True,
            "p_DE_ref": [0.0, 0.0, 0.14], "p_DE_cmd": [0.0, 0.0, 0.141], "p_DE_meas": [0.0, 0.0, 0.139],
            "theta_meas": [0.5, 0.5, 0.5], "theta_cmd": [0.51, 0.5, 0.5], "arm_clamped": False,
            "arm_reason": "", "ee_W": [0.3, 0.2, -0.9], "ee_ref_W": [0.3, 0.2, -0.91],
            "stiffness_N_per_m": 150.0, "stiffness_target_N_per_m": 160.0, "arm_height_mm": 139.0,
            "ee_error_m": 0.01,
            "folding": {"level": "caution", "knee_margin": 0.4, "ankle_margin": 0.6, "mode": "knee",
                        "load_N": 2.0, "knee_force_N": 4.0, "ankle_force_N": 2.5,
                        "compression_to_fold_mm": 5.0, "reason": "near the knee fold"},
            "contact": {"estimate_N": 1.9, "estimate_D": [0.0, 0.1, -1.9]},
            "actuators": None,
            "battery": {"voltage_V": 15.8, "remaining": 0.7, "flight_time_remaining_s": 400.0},
            "servos": [{"ok": True, "fault": "", "temperature_C": 40.0}] * 3,
            "loop": {"rate_hz": 250.0, "ticks": 100, "period_mean_ms": 4.0, "jitter_p50_ms": 0.1,
                     "jitter_p99_ms": 0.5, "jitter_max_ms": 1.0, "overruns": 0, "tick_cost_p50_ms": 0.3},
            "teleop": {"active": True, "deadman_tripped": False, "session": 3},
            "warnings": ["a warning"], "safety": {"state": "nominal", "reason": ""}, "error": "",
            "sim": None, "devices": None, "arm_torque_enabled": True, "killed": False,
            "control": {"holder": 3, "label": "teleop", "since": None, "sessions": 2},
            "recorder": None, "operator_link": {"up": True, "age_s": 0.01, "restarts": 0},
            "mission": {"id": "m1", "name": "inspect", "state": "running", "step_index": 2,
                        "step_type": "push", "progress": 0.5, "message": "pushing"},
            "alerts": {"seq": 5, "latched": 1, "folding": {"level": "caution", "reason": "knee"},
                       "battery": "warning"},
        },
        m.Snapshot,
    )  # fmt: skip


@pytest.mark.parametrize("topic", list(t.TOPICS.values()), ids=list(t.TOPICS))
def test_topics_a_cut_copies_the_snapshots_values_and_round_trips_as_json(topic):
    s = _snapshot()
    rec = t.cut(topic, s)
    for f in topic.__struct_fields__:
        want = s
        for part in topic.SOURCES.get(f, f).split("."):
            want = getattr(want, part)
        assert getattr(rec, f) == want, f
    assert msgspec.json.decode(t.topic_json(topic, s), type=topic) == rec
    assert (rec.seq, rec.boot_id) == (42, "b00t")
