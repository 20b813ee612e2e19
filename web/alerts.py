"""The operator console's alerts: one list for every client, derived from the flight core's snapshots.

The web front feeds :class:`AlertLog` every snapshot it reads (about 20 per second); the console pages
read what is new (``GET /console/alerts?after=``) and the 3D view reads :attr:`AlertLog.folding`, so
every screen shows the same alerts and the same folding level, late joiners included.

What becomes an alert, and with which severity:

* safety transitions (``killed``, the landings, a servo fault's retract or torque-off are
  ``critical``; the holds and the fold retract ``warning``; a teleop hold and the return to
  nominal ``info``);
* the folding level rising (``critical`` / ``warning``), a kill, a servo fault, the battery
  crossing its thresholds, a change of control holder, and every new line of the core's journal
  (``warning``; ``critical`` for a kill).

Joint-limit and workspace cautions are debounced here, not in ``control/``: the core reports
``caution`` the moment a hip joint is within ``joint_limit_caution`` of its limit, which ordinary
moves do for a few ticks at a time. Such a caution (one the knee and ankle margins do not explain)
is shown only once it has lasted :attr:`AlertLog.debounce_s`, and stays shown until it has been gone
for :attr:`AlertLog.clear_s` (hysteresis). A caution or critical level from the fold margins
themselves is shown at once: it is a real load on the arm. The displayed level is therefore a
function of the two margin bars and one "workspace" bar, so the bars' colours always agree with it.

A folding alert is raised when the displayed level rises; a caution is not raised again within
:attr:`AlertLog.realert_s` of the previous one (a critical level always is). Other repeated alerts (the same text) within
:attr:`AlertLog.repeat_s` are folded into the first one (its ``count`` grows). Critical alerts are
acknowledged in each console (the acknowledgement is the operator's, per screen).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

from pliant.control.params import Params
from pliant.server.messages import Snapshot

SEVERITIES = ("info", "warning", "critical")

#: safety states and the severity of entering them
SAFETY_SEVERITY = {
    "nominal": "info",
    "teleop_hold": "info",
    "fold_retract": "warning",
    "operator_hold": "warning",
    "link_hold": "warning",
    "arm_retract": "critical",
    "arm_torque_off": "critical",
    "shutdown_landing": "critical",
    "operator_landing": "critical",
    "link_landing": "critical",
    "killed": "critical",
}


@dataclass
class Alert:
    """One alert. ``t_wall``: wall-clock time (s since the epoch) it was raised; ``count``: how many
    times the same alert came within ``repeat_s`` (shown as one)."""

    seq: int
    t_wall: float
    severity: str
    source: str
    text: str
    count: int = 1

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class FoldingDisplay:
    """The folding level every screen shows. ``level`` ok/caution/critical; ``margin_level`` from
    the knee and ankle margins alone (instant); ``workspace`` True while a (debounced) joint-limit or
    workspace caution is shown; ``reason`` the core's; ``last_critical`` the text and wall time of
    the last critical level (kept: a fold retract follows a critical level within about a second)."""

    level: str = "ok"
    margin_level: str = "ok"
    workspace: bool = False
    reason: str = ""
    last_critical: str = ""
    last_critical_t: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def margin_level(margin: float, caution: float, critical: float) -> str:
    """The level of one fold margin, with the core's thresholds (control/folding.py)."""
    if margin < critical:
        return "critical"
    if margin < caution:
        return "caution"
    return "ok"


def _rank(level: str) -> int:
    return ("ok", "caution", "critical").index(level) if level in ("ok", "caution", "critical") else 0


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


@dataclass
class AlertLog:
    """Thread-safe: the front's alert task writes, HTTP routes and the 3D view read."""

    params: Params
    debounce_s: float = 0.5
    clear_s: float = 1.0
    realert_s: float = 5.0
    repeat_s: float = 10.0
    keep: int = 500
    battery: BatteryThresholds = field(default_factory=BatteryThresholds)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._alerts: deque[Alert] = deque(maxlen=self.keep)
        self._seq = 0
        self._ws = _Debounce(self.debounce_s, self.clear_s)
        self.folding = FoldingDisplay()
        self.battery_level = "ok"
        self._shown_level = "ok"
        self._last_level_alert: dict[str, float] = {}
        self._last_seq = -1
        self._safety: str | None = None
        self._holder: int | None = None
        self._killed = False
        self._servo_bad: tuple[int, ...] = ()
        self._journal: tuple[str, ...] | None = None

    # --- reading ---------------------------------------------------------------------------

    @property
    def seq(self) -> int:
        return self._seq

    def since(self, after: int, limit: int = 200) -> list[Alert]:
        """Alerts with ``seq > after`` (oldest first), at most ``limit`` of the newest. An alert
        whose count grew is returned again with its new count."""
        with self._lock:
            out = [a for a in self._alerts if a.seq > after]
        return out[-limit:]

    # --- writing ---------------------------------------------------------------------------

    def raise_(self, severity: str, source: str, text: str, t_wall: float | None = None) -> Alert:
        """Add an alert (the same text within ``repeat_s`` counts into the previous one)."""
        if severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {severity!r}")
        t = time.time() if t_wall is None else t_wall
        with self._lock:
            for a in reversed(self._alerts):
                if t - a.t_wall > self.repeat_s:
                    break
                if a.text == text and a.source == source and a.severity == severity:
                    self._alerts.remove(a)
                    self._seq += 1
                    b = Alert(self._seq, a.t_wall, severity, source, text, a.count + 1)
                    self._alerts.append(b)
                    return b
            self._seq += 1
            a = Alert(self._seq, t, severity, source, text[:500])
            self._alerts.append(a)
            return a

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
        self._update_journal(s, t)

    def _update_folding(self, s: Snapshot, now: float, t: float) -> None:
        fp = self.params.folding
        f = s.folding
        if f is None:
            self._ws.update(False, now)
            self.folding = FoldingDisplay(
                last_critical=self.folding.last_critical, last_critical_t=self.folding.last_critical_t
            )
            return
        ml = margin_level(min(f.knee_margin, f.ankle_margin), fp.caution_margin, fp.critical_margin)
        # A caution the margins do not explain: a joint near its limit, the workspace boundary,
        # a singularity. Debounced (on after debounce_s, off after clear_s).
        ws = self._ws.update(f.level == "caution" and ml == "ok", now)
        level = ml if _rank(ml) >= 1 else ("caution" if ws else "ok")
        last, last_t = self.folding.last_critical, self.folding.last_critical_t
        if level == "critical":
            last, last_t = f.reason, t
        self.folding = FoldingDisplay(level, ml, ws, f.reason, last, last_t)
        # Alerts on a rising displayed level; the same level again only after realert_s clear.
        if _rank(level) > _rank(self._shown_level):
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
            if self._safety is not None:
                sev = SAFETY_SEVERITY.get(st, "warning")
                text = f"safety {st}" + (f": {s.safety.reason}" if s.safety.reason else "")
                self.raise_(sev, "safety", text, t)
            self._safety = st
        if s.killed and not self._killed:
            self.raise_(
                "critical", "vehicle", "KILLED: the motors are off (reset once landed and disarmed)", t
            )
        self._killed = s.killed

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

    def _update_journal(self, s: Snapshot, t: float) -> None:
        cur = s.warnings
        prev = self._journal
        self._journal = cur
        if prev is None:
            return  # what was already there when the front started is history, not news
        k = _overlap(prev, cur)
        for line in cur[k:]:
            text = line[9:] if len(line) > 9 and line[2] == ":" and line[8] == " " else line
            if text.startswith("safety "):
                continue  # the transition is its own alert
            sev = "critical" if text.startswith("KILL") else "warning"
            self.raise_(sev, "core", text, t)


def _brank(level: str) -> int:
    return ("ok", "warning", "critical").index(level)


def _overlap(prev: tuple[str, ...], cur: tuple[str, ...]) -> int:
    """The length of the longest suffix of ``prev`` that is a prefix of ``cur`` (the journal is a
    bounded deque: old lines leave at the front, new ones come at the end)."""
    for k in range(min(len(prev), len(cur)), 0, -1):
        if prev[-k:] == cur[:k]:
            return k
    return 0
