"""The safety supervisor: gathers the failsafe inputs each tick, evaluates the state machine
(:mod:`pliant.server.safety`) and applies the new state's actions once, on entry, through the
controller. Every transition is recorded with its reason and shown to every client."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, cast

from pliant.server import authority
from pliant.server.alerts import SAFETY_SEVERITY, battery_critical
from pliant.server.controller import Controller, Phase, TickResult
from pliant.server.messages import SafetyView, Severity
from pliant.server.safety import (
    SafetyActions,
    SafetyConfig,
    SafetyInputs,
    SafetyState,
    evaluate,
    protection,
)
from pliant.server.sessions import Sessions

V3 = tuple[float, float, float]
FLYING = (Phase.FLYING, Phase.TAKEOFF, Phase.LANDING)


class Supervisor:
    def __init__(
        self,
        controller: Controller,
        sessions: Sessions,
        config: SafetyConfig,
        home: V3,
        record: Callable[[str, dict[str, Any]], None],
        warn: Callable[[str], None],
        operator_lost_for: Callable[[float], float | None],
        back_off_m: float = 0.2,
        retract_torque_fraction: float = 0.3,
        battery_level: Callable[[], str] = lambda: "ok",
    ) -> None:
        """``battery_level``: the battery's level now ("ok", "warning", "critical": the alerts'
        thresholds with their hysteresis, one definition for the alert and the failsafe)."""
        self.c = controller
        self.sessions = sessions
        self.config = config
        self.home = home
        self._record = record
        self._warn = warn
        self._operator_lost_for = operator_lost_for
        self.back_off_m = back_off_m
        self.retract_torque_fraction = retract_torque_fraction
        self.battery_level = battery_level
        self.state = SafetyState.NOMINAL
        self.reason = ""
        self.log: deque[tuple[float, str, str, str]] = deque(maxlen=200)
        self.shutdown_requested = False
        self._link_lost_since: float | None = None
        self._fold_clear_since: float | None = None
        self._in_force = ""

    def view(self) -> SafetyView:
        return SafetyView(
            state=self.state.value,
            reason=self.reason,
            severity=cast(Severity, SAFETY_SEVERITY.get(self.state.value, "warning")),
        )

    def protection(self) -> str:
        """The protection in force now ("" when none): the kill latch (read now, from any thread's
        kill), the safety state, a commanded landing. What the authority refuses inputs by."""
        c = self.c
        st = self.state
        if st == SafetyState.TELEOP_HOLD and not self.sessions.tripped:
            st = SafetyState.NOMINAL  # ended now (a resume, a take-over): the next tick records it
        return protection(st, c.phase == Phase.LANDING, c.kill_switch.latched)

    def protection_by(self) -> str:
        """Who caused the protection in force, ``label #id`` (a commanded landing's principal, a
        kill's), or "" (a failsafe, or none): refusals name it."""
        c = self.c
        if c.kill_switch.latched:
            _, sep, who = c.kill_switch.reason.rpartition("; by ")
            return who if sep else ""
        if self.state == SafetyState.NOMINAL and c.phase == Phase.LANDING:
            return c.landing_by
        return ""

    def protection_reason(self) -> str:
        c = self.c
        if c.kill_switch.latched:
            return f"killed ({c.kill_switch.reason})"
        if self.state != SafetyState.NOMINAL:
            return self.reason
        if c.phase == Phase.LANDING:
            return f"landing, commanded by {c.landing_by or 'the core'}"
        return ""

    def inputs(self, now: float, last: TickResult | None) -> SafetyInputs:
        link_lost = None
        servo_fault = ""
        if last is not None:
            if last.vehicle.link.value == "lost":
                self._link_lost_since = self._link_lost_since or now
                link_lost = now - self._link_lost_since
            else:
                self._link_lost_since = None
            bad = [s.fault or "fault" for s in last.arm.servos if not s.ok]
            servo_fault = ", ".join(sorted(set(bad)))
        fold_level = "ok"
        if last is not None and last.out is not None and last.out.folding is not None:
            fold_level = last.out.folding.level
        if fold_level == "critical":
            self._fold_clear_since = None
        elif self._fold_clear_since is None:
            self._fold_clear_since = now
        tripped, why = self.sessions.poll(now)
        phase = self.c.phase
        battery_text = ""
        battery_V = 0.0
        if last is not None:
            battery_V = last.vehicle.battery_V
            battery_text = f"{100 * last.vehicle.battery_remaining:.0f} %, {last.vehicle.battery_V:.1f} V"
        return SafetyInputs(
            t_s=now,
            link_lost_for_s=link_lost,
            operator_lost_for_s=self._operator_lost_for(now),
            servo_fault=servo_fault,
            arm_can_move=not servo_fault
            or all(f in ("overheating", "voltage") for f in servo_fault.split(", ")),
            fold_level=fold_level,
            fold_clear_for_s=(now - self._fold_clear_since) if self._fold_clear_since is not None else 0.0,
            teleop_tripped=tripped,
            teleop_reason=why,
            kill_requested=phase == Phase.KILLED,
            shutdown_requested=self.shutdown_requested,
            flying=phase in FLYING,
            battery_critical=battery_critical(self.battery_level(), battery_V),
            battery_text=battery_text,
        )

    def step(self, now: float, last: TickResult | None) -> None:
        """Evaluate and, on a transition, record it and apply the new state's actions. A protection
        that begins gates every interactive session's stream (it resumes on a fresh action only);
        on the ground no teleop hold survives (landed, disarmed)."""
        if self.c.phase not in FLYING:
            self.sessions.clear_trip()
        self._step(now, last)
        self._in_force = authority.observe(self.sessions, self.protection(), self._in_force)

    def _step(self, now: float, last: TickResult | None) -> None:
        new, act, why = evaluate(self.state, self.inputs(now, last), self.config)
        if why is None:
            return
        if new == SafetyState.KILLED:
            why = f"kill requested: motors off ({self.c.kill_switch.reason or 'kill'})"
        old = self.state
        self.state = new
        self.reason = why
        self.log.append((time.time(), old.value, new.value, why))
        self._record("/safety", {"from": old.value, "to": new.value, "reason": why, "t_mono": now})
        self._warn(f"safety {old.value} -> {new.value}: {why}")
        if old == SafetyState.ARM_RETRACT and new != SafetyState.ARM_RETRACT:
            limit = getattr(self.c.arm, "limit_torque", None)
            if limit is not None:
                limit(1.0)  # the retract's torque limit ends with it
        self.apply(act)

    def retract_target(self, p_DE: tuple[float, ...], in_contact: bool) -> tuple[float, float, float]:
        """Where a retract sends the arm: centred laterally, at mid-range height (``home``). Backing
        off a surface (``in_contact``) it never extends the arm: below mid-range, centring would push
        the plate 5 cm further into the wall while the body has only begun to back off, the very
        compression that folds the ankle (tests/integration/test_missions.py, the soft push)."""
        h = self.home
        z = min(h[2], p_DE[2]) if in_contact else h[2]
        return (h[0], h[1], z)

    def apply(self, act: SafetyActions) -> None:
        c = self.c
        if act.kill:
            return  # the kill switch already cut the motors (it is why we are here)
        vs = c.flight.read_state()
        if act.land and c.phase in (Phase.FLYING, Phase.TAKEOFF):
            c.land(by=f"the {self.state.value} failsafe")
        if act.hold_body and c.phase == Phase.FLYING:
            c.set_targets(p_WB=vs.p_WB)
        if act.back_off and c.phase == Phase.FLYING:
            yaw = c.targets.yaw
            p = vs.p_WB
            d = self.back_off_m
            c.set_targets(p_WB=(p[0] - d * math.cos(yaw), p[1] - d * math.sin(yaw), p[2]))
        if act.retract_arm:
            before = c.targets.p_DE
            c.set_targets(p_DE=self.retract_target(before, act.back_off))
            if c.targets.p_DE != before:
                c.note_arm_ref(
                    "safety", f"the core's {self.state.value} protection reset the arm ({self.reason})"
                )
            limit = getattr(c.arm, "limit_torque", None)
            if limit is not None and self.state == SafetyState.ARM_RETRACT:
                limit(self.retract_torque_fraction)
        if act.torque_off:
            c.arm.set_torque(False)
