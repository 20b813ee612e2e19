"""The flight core's alert list (server/alerts.py): what becomes an alert, the debounced joint-limit
caution, the shown folding level, battery thresholds with hysteresis, the journal's lines with their
severities, criticals latched until acknowledged; and the front's mirror (web/alerts.py)."""

import msgspec
import pytest

from pliant.control.folding import margin_level
from pliant.control.params import default_params
from pliant.server.alerts import AlertLog, BatteryThresholds
from pliant.server.messages import Snapshot
from pliant.web.alerts import AlertMirror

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
    f = d["folding"]
    f["knee_level"] = margin_level(f["knee_margin"], FP)  # as the core's snapshot builder says
    f["ankle_level"] = margin_level(f["ankle_margin"], FP)
    return msgspec.convert(d, Snapshot)


def joint_caution(seq: int) -> Snapshot:
    """The core's caution for a hip joint near its limit, with both fold margins wide open."""
    return snap(seq, folding={"level": "caution", "reason": "a hip joint is 1.0 deg from its limit"})


def feed(log: AlertLog, snaps, dt: float = 0.004, t0: float = 0.0) -> float:
    t = t0
    for s in snaps:
        log.update(s, t)
        t += dt
    return t


def texts(log: AlertLog) -> list[str]:
    return [a.text for a in log.since(0)]


def test_alerts_a_brief_joint_limit_caution_is_not_shown():
    log = AlertLog()
    feed(log, [snap(1)])
    t = feed(log, [joint_caution(i) for i in range(2, 6)], dt=0.05, t0=0.05)  # 0.2 s < debounce_s
    assert log.folding.level == "ok" and not log.folding.workspace
    feed(log, [snap(i) for i in range(6, 10)], dt=0.05, t0=t)
    assert not [a for a in log.since(0) if a.source == "folding"]


def test_alerts_a_lasting_joint_limit_caution_is_shown_and_clears_with_hysteresis():
    log = AlertLog()
    t = feed(log, [joint_caution(i) for i in range(1, 20)], dt=0.05)  # 0.95 s > debounce_s
    f = log.folding
    assert f.level == "caution" and f.workspace and f.knee_level == "ok" and f.ankle_level == "ok"
    (a,) = [a for a in log.since(0) if a.source == "folding"]
    assert a.severity == "warning" and "workspace" in a.text and not a.latched
    t = feed(log, [snap(i) for i in range(20, 30)], dt=0.05, t0=t)  # 0.5 s ok < clear_s: still shown
    assert log.folding.level == "caution"
    feed(log, [snap(i) for i in range(30, 60)], dt=0.05, t0=t)
    assert log.folding.level == "ok"
    # flickering back within realert_s does not raise it again
    feed(log, [joint_caution(i) for i in range(60, 80)], dt=0.05, t0=3.0)
    assert len([a for a in log.since(0) if a.source == "folding"]) == 1


def test_alerts_fold_margins_show_at_once_and_critical_is_remembered():
    log = AlertLog()
    m_caution = (FP.caution_margin + FP.critical_margin) / 2
    feed(log, [snap(1, folding={"level": "caution", "knee_margin": m_caution, "reason": "knee risk"})])
    assert log.folding.level == "caution" and log.folding.knee_level == "caution"
    feed(log, [snap(2, folding={"level": "critical", "knee_margin": FP.critical_margin / 2,
                                "reason": "knee fold at 3.9 N"})], t0=0.004)  # one tick, 4 ms  # fmt: skip
    assert log.folding.level == "critical"
    feed(log, [snap(3)], t0=0.008)
    assert log.folding.level == "ok"  # the bars and the level agree at once...
    assert log.folding.last_critical == "knee fold at 3.9 N"  # ...and the critical moment stays on screen
    sev = [(a.severity, a.source) for a in log.since(0)]
    assert ("warning", "folding") in sev and ("critical", "folding") in sev
    # the one-tick critical is latched, with its reason, until an operator acknowledges it
    (c,) = [a for a in log.since(0) if a.severity == "critical"]
    assert c.latched and "knee fold at 3.9 N" in c.text and log.view().latched == 1
    feed(log, [snap(i) for i in range(4, 400)], t0=0.012)  # 1.6 s later: still latched
    assert log.view().latched == 1
    assert log.acknowledge(c.seq, "console #3") == 1
    (c2,) = [a for a in log.since(c.seq) if a.severity == "critical"]
    assert not c2.latched and c2.acked_by == "console #3" and c2.replaces == c.seq and log.view().latched == 0
    assert log.acknowledge(c.seq, "console #3") == 0  # once


def test_alerts_safety_transitions_kill_servo_and_control():
    log = AlertLog()
    feed(log, [snap(1)])
    feed(log, [snap(2, safety={"state": "teleop_hold", "reason": "teleop deadman"})], t0=1)
    feed(log, [snap(3, safety={"state": "killed", "reason": "operator"}, killed=True)], t0=2)
    feed(log, [snap(4, servos=[{"ok": False, "fault": "overload", "temperature_C": 60.0}] * 3,
                    control={"holder": 2})], t0=3)  # fmt: skip
    got = {(a.severity, a.source) for a in log.since(0)}
    assert ("info", "safety") in got  # a teleop hold: routine (the deadman whenever the keys are released)
    kills = [a for a in log.since(0) if a.severity == "critical" and "KILL" in a.text.upper()]
    assert len(kills) == 1 and "operator" in kills[0].text  # one kill, one critical, with its reason
    assert sum(1 for a in log.since(0) if a.source == "arm" and a.severity == "critical") == 3
    assert any(a.source == "control" and "#2" in a.text for a in log.since(0))


def test_alerts_battery_thresholds_have_hysteresis():
    b = BatteryThresholds()
    assert b.level(0.34, 600) == "warning" and b.level(0.5, 600) == "ok"
    assert b.level(0.19, 600) == "critical" and b.level(0.9, 30) == "critical"
    assert b.level(0.36, 600, previous="warning") == "warning"  # must recover past the margin
    assert b.level(0.38, 600, previous="warning") == "ok"
    log = AlertLog()
    feed(log, [snap(i, battery={"remaining": r}) for i, r in enumerate((0.5, 0.34, 0.36, 0.34, 0.19), 1)])
    bat = [a.severity for a in log.since(0) if a.source == "battery"]
    assert bat == ["warning", "critical"]


def test_alerts_journal_lines_with_their_severity_and_the_true_time():
    log = AlertLog()
    log.journal_line("info", "mission m1 step 1 takeoff: done", 100.0)
    log.journal_line("warning", "mission m1 aborted: folding critical", 101.0)
    log.journal_line("warning", "KILL: motors stopped (x)", 102.0)  # the safety transition tells it
    log.journal_line("warning", "safety nominal -> killed: x", 102.0)
    got = [(a.severity, a.text, a.t_wall) for a in log.since(0) if a.source == "core"]
    assert got == [
        ("info", "mission m1 step 1 takeoff: done", 100.0),
        ("warning", "mission m1 aborted: folding critical", 101.0),
    ]


def test_alerts_the_same_alert_repeated_is_counted_once():
    log = AlertLog()
    for i in range(3):
        log.raise_("warning", "core", "the same", t_wall=100.0 + i)
    (a,) = log.since(0)
    assert a.count == 3 and a.t_wall == 100.0
    assert log.since(a.seq) == []
    with pytest.raises(ValueError):
        log.raise_("loud", "core", "x")


def test_alerts_the_mirror_keeps_what_the_core_said_and_replaces_changed_alerts():
    log = AlertLog()
    mirror = AlertMirror()
    log.on_alert.append(mirror.put)
    a = log.raise_("critical", "folding", "folding critical (knee)", t_wall=5.0)
    log.raise_("info", "control", "control: console #2 took control", t_wall=6.0)
    assert [x.seq for x in mirror.latched()] == [a.seq]
    log.acknowledge(0, "script (HTTP) #1")
    assert mirror.latched() == [] and len(mirror.since(0)) == 2
    (acked,) = [x for x in mirror.since(0) if x.severity == "critical"]
    assert acked.acked_by == "script (HTTP) #1" and acked.t_wall == 5.0
    assert mirror.seq == log.seq
