"""The console's alert log (web/alerts.py): what becomes an alert, the debounced joint-limit caution,
the displayed folding level, battery thresholds with hysteresis, the core's journal lines."""

import msgspec
import pytest

from pliant.control.params import default_params
from pliant.server.messages import Snapshot
from pliant.web.alerts import AlertLog, BatteryThresholds, _overlap

P = default_params()
FP = P.folding


def snap(seq: int, **over) -> Snapshot:
    d = {
        "seq": seq, "t_s": seq * 0.05, "wall_time": 1000.0 + seq * 0.05, "mono_time": seq * 0.05,
        "phase": "flying", "armed": True, "landed": False, "link": "ok",
        "p_WB": (0, 0, -1), "v_WB": (0, 0, 0), "q_WB": (1, 0, 0, 0), "euler_deg": (0, 0, 0),
        "body_ref": (0, 0, -1), "p_WB_target": (0, 0, -1), "pitch_ref_deg": 0.0, "yaw_ref_deg": 0.0,
        "compensate": True, "p_DE_ref": (0, 0, 0.1375), "p_DE_cmd": (0, 0, 0.1375),
        "p_DE_meas": (0, 0, 0.1375), "theta_meas": (0.5, 0.5, 0.5), "theta_cmd": None,
        "arm_clamped": False, "arm_reason": "", "ee_W": (0.3, 0, -1), "ee_ref_W": (0.3, 0, -1),
        "stiffness_N_per_m": 160.0, "stiffness_target_N_per_m": 160.0, "arm_height_mm": 137.5,
            "ee_error_m": 0.0, "mission": None,
        "folding": {"level": "ok", "knee_margin": 1.0, "ankle_margin": 1.0, "mode": "knee", "load_N": 0.0,
                    "knee_force_N": 4.0, "ankle_force_N": 2.0, "compression_to_fold_mm": 20.0, "reason": "fine"},
        "contact": {"estimate_N": 0.0, "estimate_D": (0, 0, 0)}, "actuators": None,
        "battery": {"voltage_V": 16.4, "remaining": 0.9, "flight_time_remaining_s": 600.0},
        "servos": [{"ok": True, "fault": "", "temperature_C": 30.0}] * 3,
        "loop": {"rate_hz": 250.0, "ticks": seq, "period_mean_ms": 4.0, "jitter_p50_ms": 0.1,
                 "jitter_p99_ms": 0.5, "jitter_max_ms": 1.0, "overruns": 0, "tick_cost_p50_ms": 0.5},
        "teleop": {"active": False, "deadman_tripped": False}, "warnings": (),
        "safety": {"state": "nominal", "reason": ""}, "error": "", "sim": None, "devices": None,
        "arm_torque_enabled": True, "killed": False,
        "control": {"holder": 1, "label": "console", "since": None, "sessions": 1},
        "recorder": None, "operator_link": {"up": True, "age_s": 0.0, "restarts": 0},
    }  # fmt: skip
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    return msgspec.convert(d, Snapshot)


def joint_caution(seq: int) -> Snapshot:
    """The core's caution for a hip joint near its limit, with both fold margins wide open."""
    return snap(seq, folding={"level": "caution", "reason": "a hip joint is 1.0 deg from its limit"})


def feed(log: AlertLog, snaps, dt: float = 0.05, t0: float = 0.0) -> float:
    t = t0
    for s in snaps:
        log.update(s, t)
        t += dt
    return t


def texts(log: AlertLog) -> list[str]:
    return [a.text for a in log.since(0)]


def test_alerts_a_brief_joint_limit_caution_is_not_shown():
    log = AlertLog(P)
    feed(log, [snap(1)])
    t = feed(log, [joint_caution(i) for i in range(2, 6)], t0=0.05)  # 0.2 s < debounce_s
    assert log.folding.level == "ok" and not log.folding.workspace
    feed(log, [snap(i) for i in range(6, 10)], t0=t)
    assert not [a for a in log.since(0) if a.source == "folding"]


def test_alerts_a_lasting_joint_limit_caution_is_shown_and_clears_with_hysteresis():
    log = AlertLog(P)
    t = feed(log, [joint_caution(i) for i in range(1, 20)])  # 0.95 s > debounce_s
    assert log.folding.level == "caution" and log.folding.workspace and log.folding.margin_level == "ok"
    (a,) = [a for a in log.since(0) if a.source == "folding"]
    assert a.severity == "warning" and "workspace" in a.text
    t = feed(log, [snap(i) for i in range(20, 30)], t0=t)  # 0.5 s ok < clear_s: still shown
    assert log.folding.level == "caution"
    feed(log, [snap(i) for i in range(30, 60)], t0=t)
    assert log.folding.level == "ok"
    # flickering back within realert_s does not raise it again
    feed(log, [joint_caution(i) for i in range(60, 80)], t0=3.0)
    assert len([a for a in log.since(0) if a.source == "folding"]) == 1


def test_alerts_fold_margins_show_at_once_and_critical_is_remembered():
    log = AlertLog(P)
    m_caution = (FP.caution_margin + FP.critical_margin) / 2
    feed(log, [snap(1, folding={"level": "caution", "knee_margin": m_caution, "reason": "knee risk"})])
    assert log.folding.level == "caution" and log.folding.margin_level == "caution"
    feed(log, [snap(2, folding={"level": "critical", "knee_margin": FP.critical_margin / 2,
                                "reason": "knee fold at 3.9 N"})], t0=0.05)  # fmt: skip
    assert log.folding.level == "critical"
    feed(log, [snap(3)], t0=0.1)
    assert log.folding.level == "ok"  # the bars and the level agree at once...
    assert log.folding.last_critical == "knee fold at 3.9 N"  # ...and the critical moment stays on screen
    sev = [(a.severity, a.source) for a in log.since(0)]
    assert ("warning", "folding") in sev and ("critical", "folding") in sev


def test_alerts_safety_transitions_kill_servo_and_control():
    log = AlertLog(P)
    feed(log, [snap(1)])
    feed(log, [snap(2, safety={"state": "teleop_hold", "reason": "teleop deadman"})], t0=1)
    feed(log, [snap(3, safety={"state": "killed", "reason": "operator"}, killed=True)], t0=2)
    feed(log, [snap(4, servos=[{"ok": False, "fault": "overload", "temperature_C": 60.0}] * 3,
                    control={"holder": 2})], t0=3)  # fmt: skip
    got = {(a.severity, a.source) for a in log.since(0)}
    assert ("info", "safety") in got  # a teleop hold is ordinary
    assert ("critical", "safety") in got and ("critical", "vehicle") in got
    assert sum(1 for a in log.since(0) if a.source == "arm" and a.severity == "critical") == 3
    assert any(a.source == "control" and "#2" in a.text for a in log.since(0))


def test_alerts_battery_thresholds_have_hysteresis():
    b = BatteryThresholds()
    assert b.level(0.34, 600) == "warning" and b.level(0.5, 600) == "ok"
    assert b.level(0.19, 600) == "critical" and b.level(0.9, 30) == "critical"
    assert b.level(0.36, 600, previous="warning") == "warning"  # must recover past the margin
    assert b.level(0.38, 600, previous="warning") == "ok"
    log = AlertLog(P)
    feed(log, [snap(i, battery={"remaining": r}) for i, r in enumerate((0.5, 0.34, 0.36, 0.34, 0.19), 1)])
    bat = [a.severity for a in log.since(0) if a.source == "battery"]
    assert bat == ["warning", "critical"]


def test_alerts_new_journal_lines_only_once():
    log = AlertLog(P)
    feed(log, [snap(1, warnings=("12:00:00 old news",))])
    feed(log, [snap(2, warnings=("12:00:00 old news", "12:00:01 arm target clamped by 3 mm"))], t0=1)
    feed(log, [snap(3, warnings=("12:00:01 arm target clamped by 3 mm", "12:00:02 KILL: motors stopped (x)",
                                 "12:00:02 safety nominal -> killed: x"))], t0=2)  # fmt: skip
    got = [(a.severity, a.text) for a in log.since(0) if a.source == "core"]
    assert got == [("warning", "arm target clamped by 3 mm"), ("critical", "KILL: motors stopped (x)")]


def test_alerts_the_same_alert_repeated_is_counted_once():
    log = AlertLog(P)
    for i in range(3):
        log.raise_("warning", "core", "the same", t_wall=100.0 + i)
    (a,) = log.since(0)
    assert a.count == 3 and a.t_wall == 100.0
    assert log.since(a.seq) == []
    with pytest.raises(ValueError):
        log.raise_("loud", "core", "x")


def test_alerts_overlap_of_a_bounded_journal():
    assert _overlap(("a", "b", "c"), ("b", "c", "d")) == 2
    assert _overlap(("a",), ("b",)) == 0
    assert _overlap((), ("a",)) == 0
