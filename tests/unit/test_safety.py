"""The failsafe state machine, table-tested against the policy in server/safety.py's docstring."""

import pytest

from pliant.server.safety import SafetyConfig, SafetyInputs, SafetyState, actions_of, evaluate

S = SafetyState
CFG = SafetyConfig(
    link_hold_s=3.0, fold_auto_retract=True, fold_clear_s=1.0, operator_hold_s=1.0, operator_land_s=10.0
)


def X(**kw):
    return SafetyInputs(t_s=0.0, **kw)


TABLE = [
    # (state, inputs, expected next state, reason contains)
    (S.NOMINAL, X(), S.NOMINAL, None),
    (S.NOMINAL, X(teleop_tripped=True, teleop_reason="teleop deadman: no message"), S.TELEOP_HOLD, "deadman"),
    (S.TELEOP_HOLD, X(teleop_tripped=True), S.TELEOP_HOLD, None),
    (S.TELEOP_HOLD, X(teleop_tripped=False), S.NOMINAL, "ended"),
    (S.NOMINAL, X(teleop_tripped=True, flying=False), S.NOMINAL, None),  # on the ground: no hold
    (S.TELEOP_HOLD, X(teleop_tripped=True, flying=False), S.NOMINAL, "on the ground"),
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
    (S.LINK_LANDING, X(link_lost_for_s=4.0, flying=False), S.LINK_LANDING, None),  # landed: stays until back
    (S.LINK_LANDING, X(), S.NOMINAL, "link back"),
    # the operator link (web front): hold after operator_hold_s, land after operator_land_s more
    (S.NOMINAL, X(operator_lost_for_s=0.5), S.NOMINAL, None),
    (S.NOMINAL, X(operator_lost_for_s=1.2), S.OPERATOR_HOLD, "operator link"),
    (S.NOMINAL, X(operator_lost_for_s=1.2, flying=False), S.NOMINAL, None),  # on the ground: nothing to hold
    (S.OPERATOR_HOLD, X(operator_lost_for_s=10.9), S.OPERATOR_HOLD, None),
    (S.OPERATOR_HOLD, X(operator_lost_for_s=11.1), S.OPERATOR_LANDING, "landing"),
    (S.OPERATOR_LANDING, X(operator_lost_for_s=20.0, flying=False), S.OPERATOR_LANDING, None),
    (S.OPERATOR_HOLD, X(), S.NOMINAL, "operator link back"),
    # SIGTERM in flight: land first; once down, nominal (the core exits)
    (S.NOMINAL, X(shutdown_requested=True), S.SHUTDOWN_LANDING, "landing first"),
    (S.SHUTDOWN_LANDING, X(shutdown_requested=True), S.SHUTDOWN_LANDING, None),
    (S.SHUTDOWN_LANDING, X(shutdown_requested=True, flying=False), S.NOMINAL, "landed"),
    (S.NOMINAL, X(shutdown_requested=True, flying=False), S.NOMINAL, None),
    # the battery critical in flight: land; the landing goes on if the voltage recovers; once down, nominal
    (
        S.NOMINAL,
        X(battery_critical=True, battery_text="18 %, 14.1 V"),
        S.BATTERY_LANDING,
        "battery critical (18 %",
    ),
    (S.BATTERY_LANDING, X(battery_critical=False), S.BATTERY_LANDING, None),
    (S.BATTERY_LANDING, X(battery_critical=True, flying=False), S.NOMINAL, "charge or replace"),
    (S.NOMINAL, X(battery_critical=True, flying=False), S.NOMINAL, None),  # on the ground: arming is refused
    (
        S.NOMINAL,
        X(battery_critical=True, fold_level="critical", servo_fault="overload"),
        S.BATTERY_LANDING,
        "battery",
    ),
    (S.NOMINAL, X(battery_critical=True, shutdown_requested=True), S.SHUTDOWN_LANDING, "shutting down"),
    (
        S.NOMINAL,
        X(battery_critical=True, link_lost_for_s=0.5),
        S.LINK_HOLD,
        "link",
    ),  # no landing without a link
    # priorities: flight link > operator landing > shutdown > battery > servo > operator hold > folding > deadman
    (
        S.NOMINAL,
        X(link_lost_for_s=1.0, servo_fault="overload", fold_level="critical", teleop_tripped=True),
        S.LINK_HOLD,
        "link",
    ),  # fmt: skip
    (
        S.NOMINAL,
        X(operator_lost_for_s=12.0, servo_fault="overload", shutdown_requested=True),
        S.OPERATOR_LANDING,
        "operator",
    ),  # fmt: skip
    (S.NOMINAL, X(shutdown_requested=True, servo_fault="overload"), S.SHUTDOWN_LANDING, "shutting down"),
    (
        S.NOMINAL,
        X(servo_fault="overload", arm_can_move=False, operator_lost_for_s=2.0),
        S.ARM_TORQUE_OFF,
        "servo",
    ),
    (
        S.NOMINAL,
        X(operator_lost_for_s=2.0, fold_level="critical", teleop_tripped=True),
        S.OPERATOR_HOLD,
        "operator",
    ),
    (S.NOMINAL, X(fold_level="critical", teleop_tripped=True), S.FOLD_RETRACT, "folding"),
    # kill wins over everything; it ends only when the latch is reset (kill_requested false)
    (S.LINK_LANDING, X(kill_requested=True, link_lost_for_s=9.0), S.KILLED, "kill"),
    (S.KILLED, X(kill_requested=True), S.KILLED, None),
    (S.KILLED, X(flying=False), S.NOMINAL, "reset"),
]


@pytest.mark.parametrize("state, inputs, expected, reason", TABLE)
def test_safety_transition_table(state, inputs, expected, reason):
    new, act, why = evaluate(state, inputs, CFG)
    assert new == expected
    assert act == actions_of(expected)
    if new == state:
        assert why is None
    else:
        assert why is not None and reason is not None and reason in why, why


def test_safety_fold_auto_retract_can_be_disabled():
    new, _, _ = evaluate(S.NOMINAL, X(fold_level="critical"), SafetyConfig(fold_auto_retract=False))
    assert new == S.NOMINAL


def test_safety_battery_failsafe_can_be_only_a_warning():
    new, _, _ = evaluate(S.NOMINAL, X(battery_critical=True), SafetyConfig(battery_land=False))
    assert new == S.NOMINAL


def test_safety_actions_match_the_documented_policy():
    """The actions table, state by state, as the module docstring documents it."""
    expect = {
        S.NOMINAL: set(),
        S.TELEOP_HOLD: {"hold_body"},
        S.FOLD_RETRACT: {"retract_arm", "back_off"},
        S.OPERATOR_HOLD: {"hold_body"},
        S.ARM_RETRACT: {"retract_arm"},
        S.ARM_TORQUE_OFF: {"torque_off"},
        S.LINK_HOLD: {"hold_body"},
        S.SHUTDOWN_LANDING: {"land"},
        S.BATTERY_LANDING: {"land"},
        S.OPERATOR_LANDING: {"land"},
        S.LINK_LANDING: {"land"},
        S.KILLED: {"kill"},
    }
    assert set(expect) == set(S)
    for state, on in expect.items():
        a = actions_of(state)
        got = {k for k, v in vars(a).items() if v}
        assert got == on, state


def test_safety_a_retract_off_a_surface_never_extends_the_arm():
    """Backing off a surface (fold retract) the arm may shorten, never lengthen: centring a low arm
    (the soft push sits at 86-92 mm, mid-range is 137.5 mm) would push the plate into the wall while
    the body has only begun to back off. Without contact (a servo fault) it goes to mid-range."""
    from pliant.server.supervisor import Supervisor

    home = (0.0, 0.0, 0.1375)
    sup = Supervisor.__new__(Supervisor)  # only the geometry of the decision
    sup.home = home
    assert sup.retract_target((0.01, -0.02, 0.09), in_contact=True) == (0.0, 0.0, 0.09)
    assert sup.retract_target((0.01, -0.02, 0.18), in_contact=True) == home
    assert sup.retract_target((0.01, -0.02, 0.09), in_contact=False) == home
    acts = actions_of(SafetyState.FOLD_RETRACT)
    assert acts.retract_arm and acts.back_off  # the fold retract is the in-contact case


def test_safety_config_defaults_are_the_servers_settings():
    """One set of defaults: the state machine's are the server's settings' (the core builds the
    config from the settings; a test or a tool building it bare gets the same policy)."""
    from pliant.server.settings import Settings

    s, c = Settings(), SafetyConfig()
    assert (c.link_hold_s, c.operator_hold_s, c.operator_land_s, c.fold_auto_retract) == (
        s.link_hold_s,
        s.operator_hold_s,
        s.operator_land_s,
        s.fold_auto_retract,
    )
    assert c.battery_land is (s.battery_failsafe == "land")
    assert c.fold_clear_s == 1.0  # the folding level below critical this long ends a retract


def test_safety_protection_in_force_kill_first_then_the_state_then_a_landing():
    from pliant.server.safety import protection

    assert protection(S.NOMINAL, landing=False, killed=False) == ""
    assert protection(S.NOMINAL, landing=True, killed=False) == "landing"
    assert protection(S.FOLD_RETRACT, landing=True, killed=False) == "fold_retract"
    assert protection(S.BATTERY_LANDING, landing=False, killed=False) == "battery_landing"
    assert protection(S.FOLD_RETRACT, landing=True, killed=True) == "killed"


def test_safety_a_deadman_without_a_reason_still_says_why():
    _, _, why = evaluate(S.NOMINAL, X(teleop_tripped=True), CFG)
    assert why == "teleop deadman: holding"
