"""The failsafe state machine, table-tested."""

import pytest

from pliant.server.safety import SafetyConfig, SafetyInputs, SafetyState, actions_of, evaluate

S = SafetyState
CFG = SafetyConfig(deadman_s=0.5, link_hold_s=3.0, fold_auto_retract=True, fold_clear_s=1.0)


def X(**kw):
    return SafetyInputs(t_s=0.0, **kw)


TABLE = [
    # (state, inputs, expected next state, reason contains)
    (S.NOMINAL, X(), S.NOMINAL, None),
    (S.NOMINAL, X(teleop_age_s=0.2), S.NOMINAL, None),
    (S.NOMINAL, X(teleop_age_s=0.6), S.TELEOP_HOLD, "deadman"),
    (S.TELEOP_HOLD, X(teleop_age_s=0.1), S.NOMINAL, "resumed"),
    (S.TELEOP_HOLD, X(teleop_age_s=None), S.NOMINAL, "resumed"),
    (S.NOMINAL, X(fold_level="caution"), S.NOMINAL, None),
    (S.NOMINAL, X(fold_level="critical"), S.FOLD_RETRACT, "critical folding"),
    (S.FOLD_RETRACT, X(fold_level="caution", fold_clear_for_s=0.5), S.FOLD_RETRACT, None),
    (S.FOLD_RETRACT, X(fold_level="ok", fold_clear_for_s=1.5), S.NOMINAL, "cleared"),
    (S.NOMINAL, X(servo_fault="overheating", arm_can_move=True), S.ARM_RETRACT, "overheating"),
    (S.NOMINAL, X(servo_fault="missing", arm_can_move=False), S.ARM_TORQUE_OFF, "torque off"),
    (S.ARM_RETRACT, X(), S.NOMINAL, "healthy"),
    (S.NOMINAL, X(link_lost_for_s=0.0), S.LINK_HOLD, "holding"),
    (S.LINK_HOLD, X(link_lost_for_s=2.9), S.LINK_HOLD, None),
    (S.LINK_HOLD, X(link_lost_for_s=3.1), S.LINK_LANDING, "landing"),
    (S.LINK_HOLD, X(link_lost_for_s=5.0, flying=False), S.LINK_HOLD, None),  # on the ground: no landing
    (S.LINK_LANDING, X(), S.NOMINAL, "link back"),
    # priorities: link over servo over folding over deadman
    (
        S.NOMINAL,
        X(link_lost_for_s=1.0, servo_fault="overload", fold_level="critical", teleop_age_s=9.0),
        S.LINK_HOLD,
        "link",
    ),
    (
        S.NOMINAL,
        X(servo_fault="overload", arm_can_move=False, fold_level="critical", teleop_age_s=9.0),
        S.ARM_TORQUE_OFF,
        "servo",
    ),
    (S.NOMINAL, X(fold_level="critical", teleop_age_s=9.0), S.FOLD_RETRACT, "folding"),
    # kill wins over everything and never ends
    (S.LINK_LANDING, X(kill_requested=True, link_lost_for_s=9.0), S.KILLED, "kill"),
    (S.KILLED, X(), S.KILLED, None),
]


@pytest.mark.parametrize("state, inputs, expected, reason", TABLE)
def test_safety_transition_table(state, inputs, expected, reason):
    new, act, why = evaluate(state, inputs, CFG)
    assert new == expected
    assert act == actions_of(expected)
    if reason is None:
        assert why is None or new != state
    else:
        assert why is not None and reason in why


def test_safety_fold_auto_retract_can_be_disabled():
    new, _, _ = evaluate(S.NOMINAL, X(fold_level="critical"), SafetyConfig(fold_auto_retract=False))
    assert new == S.NOMINAL


def test_safety_actions_match_the_documented_policy():
    assert actions_of(S.TELEOP_HOLD).hold_body and actions_of(S.TELEOP_HOLD).freeze_arm
    assert actions_of(S.LINK_HOLD).hold_body and not actions_of(S.LINK_HOLD).land
    assert actions_of(S.LINK_LANDING).land
    assert actions_of(S.ARM_RETRACT).retract_arm and not actions_of(S.ARM_RETRACT).torque_off
    assert actions_of(S.ARM_TORQUE_OFF).torque_off
    assert actions_of(S.FOLD_RETRACT).retract_arm and actions_of(S.FOLD_RETRACT).back_off
    assert actions_of(S.KILLED).kill
    assert actions_of(S.NOMINAL) == type(actions_of(S.NOMINAL))()


def test_safety_landing_continues_while_the_link_stays_lost():
    new, _, _ = evaluate(S.LINK_LANDING, X(link_lost_for_s=4.0, flying=False), CFG)
    assert new == S.LINK_LANDING
