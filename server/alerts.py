"""The alerts, kept by the flight core: one list for every client, with the true time of each event.

The control loop feeds :class:`AlertLog` every snapshot it builds (every tick: a critical level of a
single tick is seen) and the journal tells it every line, with its severity; the core sends each new
or changed alert to the web processes (:class:`~pliant.server.messages.AlertMsg`), which only mirror
them, so every screen shows the same alerts, a late joiner or a reloaded page included, and nothing in
the web front computes a level or a severity.

What becomes an alert, and with which severity:

* safety transitions: the landings and a servo fault's retract or torque-off ``critical``; a kill
  ``critical`` once, with who killed; the holds and the fold retract ``warning``, but a teleop hold
  (the deadman, every time the keys are released) ``info`` and its end no alert; the end of any
  other protection (back to nominal) ``info``;
* the folding level rising: ``critical`` (latched), ``warning`` for a caution;
* a servo fault ``critical``, the battery crossing its thresholds, a change of control holder
  ``info``; every journal line with its own severity (a routine mission step is ``info``, a mission
  abort a ``warning``).

**Latched criticals.** A critical alert stays *latched* until an operator acknowledges it
(:meth:`AlertLog.acknowledge`, ``POST /api/alerts/ack``): the acknowledgement is the core's, so it
holds on every screen and across reloads; "last critical" keeps the newest critical folding level.

Joint-limit and workspace cautions are debounced here: the monitor reports ``caution`` the moment a
hip joint is within ``joint_limit_caution`` of its limit, which ordinary moves do for a few ticks at a
time. Such a caution (one the knee and ankle margins do not explain) is shown only once it has lasted
:attr:`AlertLog.debounce_s`, and stays shown until it has been gone for :attr:`AlertLog.clear_s`. A
caution or critical level from the fold margins themselves is shown at once. The shown level is the
worst of the knee, ankle and workspace bars, so the bars' colours always agree with it.

A caution is not raised again within :attr:`AlertLog.realert_s` of the previous one (a critical level
always is). The same text again within :attr:`AlertLog.repeat_s` is folded into the first alert (its
``count`` grows).

Thread-safe: the loop thread feeds it, the channel readers acknowledge.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, cast

from pliant.control.folding import level_rank
from pliant.server.messages import AlertsView, AlertView, BatteryLevel, FoldingDisplayView, Snapshot

SEVERITIES = ("info", "warning", "critical")
Severity = Literal["info", "warning", "critical"]

#: safety states and the severity of entering them (killed: the kill's own alert, see _update_safety)
SAFETY_SEVERITY = {
    "nominal": "info",
    "teleop_hold": "warning",
    "fold_retract": "warning",
    "operator_hold": "warning",
    "link_hold": "warning",
    "arm_retract": "critical",
    "arm_torque_off": "critical",
    "shutdown_landing": "critical",
    "battery_landing": "critical",
    "operator_landing": "critical",
    "link_landing": "critical",
    "killed": "critical",
}


#: the severity of a safety transition's *alert*: as the state's, but a teleop hold is routine (the
#: deadman holds the robot whenever the keys are released: the status bar shows it, the alert list
#: says so as info), and its end (the operator pressing again) is no alert at all
ALERT_SEVERITY = {**SAFETY_SEVERITY, "teleop_hold": "info"}


@dataclass
class BatteryThresholds:
    """Battery warning levels (fraction remaining, flight time left). A 2 kg aerial manipulator
    needs its reserve to come back and land: warn early. ``hysteresis``: the fraction above a
    threshold the battery must return to before the level drops back (a sagging voltage under
    load must not flicker the alert)."""

    warn_fraction: float = 0.35
    critical_fraction: float = 0.20
    warn_time_s: float = 180.0
    critical_time_s: float = 60.0
    hysteresis: float = 0.02

    def level(self, remaining: float, time_left_s: float, previous: str = "ok") -> str:
        h = self.hysteresis if previous != "ok" else 0.0
        if remaining < self.critical_fraction + (h if previous == "critical" else 0.0) or (
            time_left_s < self.critical_time_s
        ):
            return "critical"
        if remaining < self.warn_fraction + h or time_left_s < self.warn_time_s:
            return "warning"
        return "ok"


@dataclass
class _Debounce:
    """A boolean that turns on after ``on_s`` of raw True and off after ``off_s`` of raw False."""

    on_s: float
    off_s: float
    value: bool = False
    _since: float | None = None

    def update(self, raw: bool, now: float) -> bool:
        if raw == self.value:
            self._since = None
            return self.value
        if self._since is None:
            self._since = now
        if now - self._since >= (self.on_s if raw else self.off_s):
            self.value = raw
            self._since = None
        return self.value


def battery_critical(level: str, voltage_V: float) -> bool:
    """What the battery failsafe acts on: the battery's level critical, from a reading (0 V is no
    battery telemetry yet: a flight controller's first second, before its first status)."""
    return level == "critical" and voltage_V > 0.0


def _brank(level: str) -> int:
    return ("ok", "warning", "critical").index(level)


@dataclass
class AlertLog:
    """``on_alert`` is called (on the caller's thread, never blocking) with every new or changed
    alert: the core queues it for the web processes."""

    debounce_s: float = 0.5
    clear_s: float = 1.0
    realert_s: float = 5.0
    repeat_s: float = 10.0
    keep: int = 500
    battery: BatteryThresholds = field(default_factory=BatteryThresholds)
    on_alert: list[Callable[[AlertView], None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._alerts: deque[AlertView] = deque(maxlen=self.keep)
        self._seq = 0
        self._ws = _Debounce(self.debounce_s, self.clear_s)
        self.folding = FoldingDisplayView()
        self.battery_level = "ok"
        self._shown_level = "ok"
        self._last_level_alert: dict[str, float] = {}
        self._last_seq = -1
        self._safety: str | None = None
        self._holder: int | None = None
        self._servo_bad: tuple[int, ...] = ()
        self._view = AlertsView()

    # --- reading ---------------------------------------------------------------------------

    @property
    def seq(self) -> int:
        return self._seq

    def history(self) -> list[AlertView]:
        """Every alert kept, oldest first."""
        with self._lock:
            return list(self._alerts)

    def since(self, after: int, limit: int = 200) -> list[AlertView]:
        """Alerts with ``seq > after`` (oldest first), at most ``limit`` of the newest. An alert
        that changed (its count grew, it was acknowledged) comes again with a new ``seq``."""
        with self._lock:
            out = [a for a in self._alerts if a.seq > after]
        return out[-limit:]

    def view(self) -> AlertsView:
        """What every snapshot carries: the newest seq, the latched criticals, the shown levels."""
        return self._view

    # --- writing ---------------------------------------------------------------------------

    def _emit(self, a: AlertView) -> AlertView:
        for cb in list(self.on_alert):
            cb(a)
        return a

    def _refresh_view(self) -> None:
        latched = sum(1 for a in self._alerts if a.latched)
        self._view = AlertsView(
            seq=self._seq,
            latched=latched,
            folding=self.folding,
            battery=cast(BatteryLevel, self.battery_level),
        )

    def raise_(self, severity: str, source: str, text: str, t_wall: float | None = None) -> AlertView:
        """Add an alert (the same text within ``repeat_s`` counts into the previous one). A critical
        one is latched until acknowledged."""
        if severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {severity!r}")
        sev: Severity = severity  # type: ignore[assignment]  # checked just above
        t = time.time() if t_wall is None else t_wall
        text = text[:500]
        with self._lock:
            a: AlertView | None = None
            for old in reversed(self._alerts):
                if t - old.t_wall > self.repeat_s:
                    break
                if old.text == text and old.source == source and old.severity == severity:
                    self._alerts.remove(old)
                    self._seq += 1
                    a = AlertView(
                        seq=self._seq,
                        t_wall=old.t_wall,
                        t_last=t,
                        severity=sev,
                        source=source,
                        text=text,
                        count=old.count + 1,
                        latched=severity == "critical",
                    )
                    break
            if a is None:
                self._seq += 1
                a = AlertView(
                    seq=self._seq,
                    t_wall=t,
                    t_last=t,
                    severity=sev,
                    source=source,
                    text=text,
                    latched=severity == "critical",
                )
            self._alerts.append(a)
            self._refresh_view()
        return self._emit(a)

    def acknowledge(self, seq: int, by: str) -> int:
        """Acknowledge latched alert ``seq`` (0: every latched one) on behalf of ``by``; returns how
        many were acknowledged."""
        changed: list[AlertView] = []
        with self._lock:
            for i, a in enumerate(self._alerts):
                if a.latched and (seq == 0 or a.seq == seq):
                    self._seq += 1
                    b = AlertView(
                        seq=self._seq,
                        t_wall=a.t_wall,
                        t_last=a.t_last,
                        severity=a.severity,
                        source=a.source,
                        text=a.text,
                        count=a.count,
                        latched=False,
                        acked_by=by[:60],
                        acked_t=time.time(),
                        replaces=a.seq,
                    )
                    self._alerts[i] = b
                    changed.append(b)
            # keep the deque ordered by seq: acknowledged alerts move to the end
            if changed:
                rest = [a for a in self._alerts if a not in changed]
                self._alerts.clear()
                self._alerts.extend(rest + changed)
            self._refresh_view()
        for b in changed:
            self._emit(b)
        return len(changed)

    def journal_line(self, severity: str, text: str, t_wall: float) -> None:
        """A journal line (the journal's own severity). Safety transitions are their own alerts."""
        if text.startswith("safety ") or text.startswith("KILL:"):
            return
        self.raise_(severity, "core", text, t_wall)

    def update(self, s: Snapshot, now: float | None = None) -> None:
        """Feed one snapshot; ``now`` is a monotonic time (s) for the debounce (default: now)."""
        now = time.monotonic() if now is None else now
        if s.seq == self._last_seq:
            return
        self._last_seq = s.seq
        t = s.wall_time or time.time()
        self._update_folding(s, now, t)
        self._update_safety(s, t)
        self._update_battery(s, t)
        self._update_control(s, t)
        self._update_servos(s, t)
        with self._lock:
            self._refresh_view()

    def _update_folding(self, s: Snapshot, now: float, t: float) -> None:
        f = s.folding
        if f is None:
            self._ws.update(False, now)
            self.folding = FoldingDisplayView(
                last_critical=self.folding.last_critical, last_critical_t=self.folding.last_critical_t
            )
            return
        ml = max(f.knee_level, f.ankle_level, key=level_rank)
        # A caution the margins do not explain: a joint near its limit, the workspace boundary, a
        # singularity. Debounced (on after debounce_s, off after clear_s).
        ws = self._ws.update(f.level == "caution" and ml == "ok", now)
        level = ml if level_rank(ml) >= 1 else ("caution" if ws else "ok")
        last, last_t = self.folding.last_critical, self.folding.last_critical_t
        if level == "critical":
            last, last_t = f.reason, t
        self.folding = FoldingDisplayView(
            level=level,
            knee_level=f.knee_level,
            ankle_level=f.ankle_level,
            workspace=ws,
            reason=f.reason,
            last_critical=last,
            last_critical_t=last_t,
        )
        # Alerts on a rising shown level; a caution again only after realert_s.
        if level_rank(level) > level_rank(self._shown_level):
            lt = self._last_level_alert.get(level)
            if level == "critical" or lt is None or now - lt > self.realert_s:
                sev = "critical" if level == "critical" else "warning"
                cause = "workspace" if (level == "caution" and ml == "ok") else f.mode
                self.raise_(sev, "folding", f"folding {level} ({cause}): {f.reason}", t)
                self._last_level_alert[level] = now
        self._shown_level = level

    def _update_safety(self, s: Snapshot, t: float) -> None:
        st = s.safety.state
        if st != self._safety:
            routine_end = self._safety == "teleop_hold" and st == "nominal"
            if self._safety is not None and not routine_end:
                sev = ALERT_SEVERITY.get(st, "warning")
                if st == "killed":
                    text = f"KILLED: the motors are off ({s.safety.reason}); reset once landed and disarmed"
                else:
                    text = f"safety {st}" + (f": {s.safety.reason}" if s.safety.reason else "")
                self.raise_(sev, "safety", text, t)
            self._safety = st

    def _update_battery(self, s: Snapshot, t: float) -> None:
        b = s.battery
        lvl = self.battery.level(b.remaining, b.flight_time_remaining_s, self.battery_level)
        if _brank(lvl) > _brank(self.battery_level):
            self.raise_(
                "critical" if lvl == "critical" else "warning",
                "battery",
                f"battery {lvl}: {100 * b.remaining:.0f} %, {b.voltage_V:.1f} V, "
                f"{b.flight_time_remaining_s / 60:.1f} min of flight left",
                t,
            )
        self.battery_level = lvl

    def _update_control(self, s: Snapshot, t: float) -> None:
        c = s.control
        if self._holder is not None and c.holder != self._holder:
            if c.holder:
                who = f"{c.label} #{c.holder}"
                text = f"control: {who} took control" + (f" from #{self._holder}" if self._holder else "")
            else:
                text = f"control: #{self._holder} left; nobody holds control"
            self.raise_("info", "control", text, t)
        self._holder = c.holder

    def _update_servos(self, s: Snapshot, t: float) -> None:
        bad = tuple(i + 1 for i, x in enumerate(s.servos) if not x.ok)
        for i in bad:
            if i not in self._servo_bad:
                self.raise_("critical", "arm", f"arm servo {i} fault: {s.servos[i - 1].fault or 'fault'}", t)
        self._servo_bad = bad
