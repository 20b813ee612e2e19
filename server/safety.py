"""Failsafes: a pure state machine, evaluated once per control tick.

``evaluate(state, inputs, config)`` returns the next state, the actions to take and, when the state
changes, the reason. The loop applies the actions through the controller and shows every transition
to every client. Priority (highest first):

===============  ===============================================  =======================================
state            entered when                                     actions
===============  ===============================================  =======================================
killed           a kill was requested (absorbing)                 motors off
link_landing     flight link lost for longer than link_hold_s     land (the autopilot's own failsafe also)
link_hold        flight link lost                                 hold the body where it is
arm_torque_off   a servo fault and the arm cannot move            torque off
arm_retract      a servo fault, the arm can still move            arm to its safest configuration
fold_retract     folding critical and auto-retract configured     back off, arm to mid-range
teleop_hold      teleop active and silent for deadman_s           hold the body, freeze the arm target
nominal          otherwise
===============  ===============================================  =======================================

``fold_retract`` and ``teleop_hold`` end by themselves (level back below critical for
``fold_clear_s``; an operator message). The link and servo states end when the link or servos are
healthy again; ``killed`` never ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class SafetyState(StrEnum):
    NOMINAL = "nominal"
    TELEOP_HOLD = "teleop_hold"
    FOLD_RETRACT = "fold_retract"
    ARM_RETRACT = "arm_retract"
    ARM_TORQUE_OFF = "arm_torque_off"
    LINK_HOLD = "link_hold"
    LINK_LANDING = "link_landing"
    KILLED = "killed"


@dataclass(frozen=True)
class SafetyConfig:
    deadman_s: float = 0.5
    link_hold_s: float = 3.0
    fold_auto_retract: bool = True
    fold_clear_s: float = 1.0


@dataclass(frozen=True)
class SafetyInputs:
    """What the loop knows at ``t_s``: ``link_lost_for_s`` (None when the link is up),
    ``servo_fault`` ("" when none) and whether the arm ``arm_can_move``, the folding ``fold_level``
    and for how long it has been below critical (``fold_clear_for_s``), the teleop session
    (``teleop_age_s``: None when no session), ``kill_requested`` and ``flying``."""

    t_s: float
    link_lost_for_s: float | None = None
    servo_fault: str = ""
    arm_can_move: bool = True
    fold_level: str = "ok"
    fold_clear_for_s: float = 0.0
    teleop_age_s: float | None = None
    kill_requested: bool = False
    flying: bool = True


@dataclass(frozen=True)
class SafetyActions:
    kill: bool = False
    land: bool = False
    hold_body: bool = False
    freeze_arm: bool = False
    retract_arm: bool = False
    back_off: bool = False
    torque_off: bool = False


_ACTIONS = {
    SafetyState.NOMINAL: SafetyActions(),
    SafetyState.TELEOP_HOLD: SafetyActions(hold_body=True, freeze_arm=True),
    SafetyState.FOLD_RETRACT: SafetyActions(retract_arm=True, back_off=True),
    SafetyState.ARM_RETRACT: SafetyActions(retract_arm=True),
    SafetyState.ARM_TORQUE_OFF: SafetyActions(torque_off=True),
    SafetyState.LINK_HOLD: SafetyActions(hold_body=True),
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
    if state == SafetyState.KILLED or x.kill_requested:
        return SafetyState.KILLED, "kill requested: motors off"
    if x.link_lost_for_s is not None:
        if x.link_lost_for_s >= cfg.link_hold_s and (x.flying or state == SafetyState.LINK_LANDING):
            return SafetyState.LINK_LANDING, f"flight link lost for {x.link_lost_for_s:.1f} s: landing"
        return SafetyState.LINK_HOLD, "flight link lost: holding position"
    if x.servo_fault:
        if not x.arm_can_move:
            return (
                SafetyState.ARM_TORQUE_OFF,
                f"arm servo fault ({x.servo_fault}), arm cannot move: torque off",
            )
        return SafetyState.ARM_RETRACT, f"arm servo fault ({x.servo_fault}): retracting the arm"
    if cfg.fold_auto_retract:
        if x.fold_level == "critical":
            return SafetyState.FOLD_RETRACT, "critical folding risk: backing off and retracting the arm"
        if state == SafetyState.FOLD_RETRACT and x.fold_clear_for_s < cfg.fold_clear_s:
            return SafetyState.FOLD_RETRACT, "waiting for the folding risk to clear"
    if x.teleop_age_s is not None and x.teleop_age_s > cfg.deadman_s:
        return (
            SafetyState.TELEOP_HOLD,
            f"teleop deadman: no operator message for {cfg.deadman_s:.1f} s; holding",
        )
    if state == SafetyState.TELEOP_HOLD:
        return SafetyState.NOMINAL, "teleop resumed"
    return SafetyState.NOMINAL, _recovered(state)


def _recovered(state: SafetyState) -> str:
    return {
        SafetyState.FOLD_RETRACT: "folding risk cleared",
        SafetyState.ARM_RETRACT: "arm servos healthy again",
        SafetyState.ARM_TORQUE_OFF: "arm servos healthy again",
        SafetyState.LINK_HOLD: "flight link back",
        SafetyState.LINK_LANDING: "flight link back",
    }.get(state, "nominal")
