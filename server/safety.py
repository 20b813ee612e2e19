"""Failsafes: a pure state machine, evaluated once per control tick in the flight core.

``evaluate(state, inputs, config)`` returns the next state, the actions to take on entering it and,
when the state changes, the reason. The supervisor (:mod:`pliant.server.supervisor`) gathers the
inputs, applies the actions once on entry, records every transition and shows it to every client.
Priority (highest first):

====================  =================================================  ===============================
state                 entered when                                       actions
====================  =================================================  ===============================
killed                a kill was requested (latched until a reset)       motors off
link_landing          flight link lost for longer than link_hold_s       land (the autopilot's own too)
operator_landing      operator link (web front) lost for
                      operator_hold_s + operator_land_s, in flight       land
shutdown_landing      SIGTERM/SIGINT in flight                           land, then the core exits
link_hold             flight link lost                                   hold the body where it is
arm_torque_off        a servo fault and the arm cannot move              torque off
arm_retract           a servo fault, the arm can still move              arm to its safest configuration
operator_hold         operator link silent for operator_hold_s, flying   hold the body where it is
fold_retract          folding critical and auto-retract configured       back off; centre arm, no longer
teleop_hold           the control holder's deadman tripped               hold the body where it is
nominal               otherwise
====================  =================================================  ===============================

``fold_retract`` ends by itself (level below critical for ``fold_clear_s``); ``teleop_hold`` when the
deadman is no longer tripped (the holder resumed, or another session took control, see
:mod:`pliant.server.sessions`). Link states end when the link is back; a landing that started goes on
to the ground. ``killed`` ends only with a reset on the ground (the loop clears the latch).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class SafetyState(StrEnum):
    NOMINAL = "nominal"
    TELEOP_HOLD = "teleop_hold"
    FOLD_RETRACT = "fold_retract"
    OPERATOR_HOLD = "operator_hold"
    ARM_RETRACT = "arm_retract"
    ARM_TORQUE_OFF = "arm_torque_off"
    LINK_HOLD = "link_hold"
    SHUTDOWN_LANDING = "shutdown_landing"
    OPERATOR_LANDING = "operator_landing"
    LINK_LANDING = "link_landing"
    KILLED = "killed"


@dataclass(frozen=True)
class SafetyConfig:
    link_hold_s: float = 3.0
    fold_auto_retract: bool = True
    fold_clear_s: float = 1.0
    operator_hold_s: float = 1.0  # PX4's offboard-loss timeout is 1 s by default (COM_OF_LOSS_T)
    operator_land_s: float = 10.0  # then hold this long for the front to come back, then land


@dataclass(frozen=True)
class SafetyInputs:
    """What the flight core knows at ``t_s``.

    ``link_lost_for_s``: the flight controller link (None when up). ``operator_lost_for_s``: the
    web front's channel (None when up). ``servo_fault`` ("" when none) and whether the arm
    ``arm_can_move``. ``fold_level`` and how long it has been below critical (``fold_clear_for_s``).
    ``teleop_tripped``: the control holder's deadman (with ``teleop_reason``). ``kill_requested``,
    ``shutdown_requested``, ``flying``."""

    t_s: float
    link_lost_for_s: float | None = None
    operator_lost_for_s: float | None = None
    servo_fault: str = ""
    arm_can_move: bool = True
    fold_level: str = "ok"
    fold_clear_for_s: float = 0.0
    teleop_tripped: bool = False
    teleop_reason: str = ""
    kill_requested: bool = False
    shutdown_requested: bool = False
    flying: bool = True


@dataclass(frozen=True)
class SafetyActions:
    kill: bool = False
    land: bool = False
    hold_body: bool = False
    retract_arm: bool = False
    back_off: bool = False
    torque_off: bool = False


_ACTIONS = {
    SafetyState.NOMINAL: SafetyActions(),
    SafetyState.TELEOP_HOLD: SafetyActions(hold_body=True),
    SafetyState.FOLD_RETRACT: SafetyActions(retract_arm=True, back_off=True),
    SafetyState.OPERATOR_HOLD: SafetyActions(hold_body=True),
    SafetyState.ARM_RETRACT: SafetyActions(retract_arm=True),
    SafetyState.ARM_TORQUE_OFF: SafetyActions(torque_off=True),
    SafetyState.LINK_HOLD: SafetyActions(hold_body=True),
    SafetyState.SHUTDOWN_LANDING: SafetyActions(land=True),
    SafetyState.OPERATOR_LANDING: SafetyActions(land=True),
    SafetyState.LINK_LANDING: SafetyActions(land=True),
    SafetyState.KILLED: SafetyActions(kill=True),
}


def actions_of(state: SafetyState) -> SafetyActions:
    return _ACTIONS[state]


def evaluate(
    state: SafetyState, x: SafetyInputs, cfg: SafetyConfig
) -> tuple[SafetyState, SafetyActions, str | None]:
    """Next state, its actions, and the reason if the state changed (else None)."""
    new, why = _target(state, x, cfg)
    return new, _ACTIONS[new], (why if new != state else None)


def _target(state: SafetyState, x: SafetyInputs, cfg: SafetyConfig) -> tuple[SafetyState, str]:
    if x.kill_requested:
        return SafetyState.KILLED, "kill requested: motors off"
    if state == SafetyState.KILLED:
        return SafetyState.NOMINAL, "kill reset on the ground"
    # A landing, once commanded, goes on in the controller even if its state ends (link back).
    if x.link_lost_for_s is not None:
        if x.link_lost_for_s >= cfg.link_hold_s and (x.flying or state == SafetyState.LINK_LANDING):
            return SafetyState.LINK_LANDING, f"flight link lost for {x.link_lost_for_s:.1f} s: landing"
        return SafetyState.LINK_HOLD, "flight link lost: holding position"
    op = x.operator_lost_for_s
    if op is not None and op >= cfg.operator_hold_s + cfg.operator_land_s:
        if x.flying or state == SafetyState.OPERATOR_LANDING:
            return SafetyState.OPERATOR_LANDING, f"operator link lost for {op:.1f} s: landing"
    if x.shutdown_requested and x.flying:
        return SafetyState.SHUTDOWN_LANDING, "shutting down in flight: landing first"
    if x.servo_fault:
        if not x.arm_can_move:
            return (
                SafetyState.ARM_TORQUE_OFF,
                f"arm servo fault ({x.servo_fault}), arm cannot move: torque off",
            )
        return SafetyState.ARM_RETRACT, f"arm servo fault ({x.servo_fault}): retracting the arm"
    if op is not None and op >= cfg.operator_hold_s and x.flying:
        return (
            SafetyState.OPERATOR_HOLD,
            f"operator link (web front) silent for {op:.1f} s: holding; landing after "
            f"{cfg.operator_land_s:.0f} s more",
        )
    if cfg.fold_auto_retract:
        if x.fold_level == "critical":
            return SafetyState.FOLD_RETRACT, "critical folding risk: backing off and retracting the arm"
        if state == SafetyState.FOLD_RETRACT and x.fold_clear_for_s < cfg.fold_clear_s:
            return SafetyState.FOLD_RETRACT, "waiting for the folding risk to clear"
    if x.teleop_tripped:
        return SafetyState.TELEOP_HOLD, x.teleop_reason or "teleop deadman: holding"
    if state == SafetyState.TELEOP_HOLD:
        return SafetyState.NOMINAL, "teleop resumed"
    return SafetyState.NOMINAL, _recovered(state)


def _recovered(state: SafetyState) -> str:
    return {
        SafetyState.FOLD_RETRACT: "folding risk cleared",
        SafetyState.ARM_RETRACT: "arm servos healthy again",
        SafetyState.ARM_TORQUE_OFF: "arm servos healthy again",
        SafetyState.LINK_HOLD: "flight link back",
        SafetyState.LINK_LANDING: "flight link back (landed)",
        SafetyState.OPERATOR_HOLD: "operator link back",
        SafetyState.OPERATOR_LANDING: "operator link back (landed)",
        SafetyState.SHUTDOWN_LANDING: "landed",
    }.get(state, "nominal")
