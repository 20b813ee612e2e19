"""Failsafes: a pure state machine, evaluated once per control tick in the flight core.

``evaluate(state, inputs, config)`` returns the next state, the actions to take on entering it and,
when the state changes, the reason. The supervisor (:mod:`pliant.server.supervisor`) gathers the
inputs, applies the actions once on entry, records every transition and shows it to every client.
Priority, highest first: killed, link_landing, operator_landing, shutdown_landing, battery_landing,
link_hold, arm_torque_off, arm_retract, operator_hold, fold_retract, teleop_hold, nominal.

:data:`CONTRACT` is the written contract of every state: what enters it, what ends it, what the
operator or a script does to resume, and which inputs are refused meanwhile (every path alike:
:mod:`pliant.server.authority` applies it). ``docs/safety.md`` is generated from it (``pliant
safety table``) and a test checks the two agree and that the code behaves as the table says.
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
    BATTERY_LANDING = "battery_landing"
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
    #: land when the battery is critical in flight (PX4 lands or returns at its critical level too;
    #: False: the battery only warns)
    battery_land: bool = True


@dataclass(frozen=True)
class SafetyInputs:
    """What the flight core knows at ``t_s``.

    ``link_lost_for_s``: the flight controller link (None when up). ``operator_lost_for_s``: the
    web front's channel (None when up). ``servo_fault`` ("" when none) and whether the arm
    ``arm_can_move``. ``fold_level`` and how long it has been below critical (``fold_clear_for_s``).
    ``teleop_tripped``: the control holder's deadman (with ``teleop_reason``). ``kill_requested``,
    ``shutdown_requested``, ``flying``. ``battery_critical``: the battery at its critical level
    (the alerts' thresholds, :class:`pliant.server.alerts.BatteryThresholds`: fraction or flight
    time left), with ``battery_text`` saying how much is left."""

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
    battery_critical: bool = False
    battery_text: str = ""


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
    SafetyState.BATTERY_LANDING: SafetyActions(land=True),
    SafetyState.OPERATOR_LANDING: SafetyActions(land=True),
    SafetyState.LINK_LANDING: SafetyActions(land=True),
    SafetyState.KILLED: SafetyActions(kill=True),
}


#: what inputs are, for the contract: ``arm`` (arm targets: arm position, height, stiffness, an
#: end-effector target the arm reaches), ``body`` (body position, pitch, yaw, an end-effector target the
#: body reaches), ``flight`` (arm the motors, take off), ``config`` (compensation, torque on, the kill
#: reset). Kill, land, disarm, torque off, resume and acknowledgements are never refused by a state.
CATEGORIES = ("arm", "body", "flight", "config")
MOVES = frozenset({"arm", "body", "flight"})


@dataclass(frozen=True)
class StateContract:
    """One row of the safety contract (docs/safety.md)."""

    enters: str
    ends: str
    resume: str
    refuses: frozenset[str]
    actions: str


_RESUME_STREAM = (
    "streams (the console's keys, a teleop socket) resume on a fresh action once it has ended: keys "
    'released and pressed again, or `{"resume": true}` / `POST /api/control/resume`; single commands '
    "(HTTP, clicks, the gizmo) act again at once"
)

CONTRACT: dict[str, StateContract] = {
    SafetyState.NOMINAL: StateContract(
        "none of the below",
        "-",
        "-",
        frozenset(),
        "none; the control holder (or, when nobody holds control, a script) commands",
    ),
    SafetyState.TELEOP_HOLD: StateContract(
        "in flight, the control holder's teleop deadman tripped: no fresh stream frame for `deadman_s`, "
        "or its connection lost while teleoperating",
        "the holder resumes, releases control or loses it (another takes control); a landing or "
        "touching down, a disarm, a kill",
        'the holder: release the keys and press again (the console), or `{"resume": true}` / '
        "`POST /api/control/resume`; another operator: take control",
        MOVES,
        "hold the body where it is",
    ),
    SafetyState.FOLD_RETRACT: StateContract(
        "folding critical (with `fold_auto_retract`), even for one tick",
        "the folding level below critical for `fold_clear_s`",
        _RESUME_STREAM,
        MOVES,
        "back off the surface; arm to mid-range height, centred, never extending",
    ),
    SafetyState.OPERATOR_HOLD: StateContract(
        "in flight, the web front silent for `operator_hold_s`",
        "the web front answers again (or, after `operator_land_s` more, operator_landing)",
        _RESUME_STREAM,
        MOVES,
        "hold the body where it is",
    ),
    SafetyState.ARM_RETRACT: StateContract(
        "an arm servo fault (overheating, voltage) with the arm still able to move",
        "every servo healthy again",
        _RESUME_STREAM,
        frozenset({"arm", "flight"}),
        "arm to its safest configuration at reduced torque; the body still obeys",
    ),
    SafetyState.ARM_TORQUE_OFF: StateContract(
        "an arm servo fault the arm cannot move with",
        "every servo healthy again",
        _RESUME_STREAM,
        frozenset({"arm", "flight", "config"}),
        "arm torque off; the body still obeys",
    ),
    SafetyState.LINK_HOLD: StateContract(
        "the flight controller's link lost",
        "the link back (or, after `link_hold_s` in flight, link_landing)",
        _RESUME_STREAM,
        MOVES | {"config"},
        "hold the body where it is",
    ),
    SafetyState.SHUTDOWN_LANDING: StateContract(
        "SIGTERM or SIGINT in flight",
        "on the ground (then the server exits)",
        "none: the server stops",
        MOVES | {"config"},
        "land",
    ),
    SafetyState.BATTERY_LANDING: StateContract(
        "the battery critical in flight (`battery_failsafe` land: below its critical fraction or "
        "flight time left)",
        "on the ground (arming and take-off stay refused while the battery is critical)",
        "charge or replace the battery; arm and take off again; " + _RESUME_STREAM,
        MOVES | {"config"},
        "land",
    ),
    SafetyState.OPERATOR_LANDING: StateContract(
        "the web front silent for `operator_hold_s` + `operator_land_s` in flight",
        "on the ground with the web front back",
        _RESUME_STREAM + "; arm and take off again",
        MOVES | {"config"},
        "land",
    ),
    SafetyState.LINK_LANDING: StateContract(
        "the flight controller's link lost for `link_hold_s` in flight",
        "the link back (on the ground)",
        _RESUME_STREAM + "; arm and take off again",
        MOVES | {"config"},
        "land",
    ),
    SafetyState.KILLED: StateContract(
        "KILL from any operator path (HTTP, the console, a teleop socket, the Python client)",
        "`POST /api/vehicle/reset` on the ground with the motors disarmed",
        "reset the kill, arm, take off; " + _RESUME_STREAM,
        MOVES | {"config"},
        "motors off at once (latched)",
    ),
    # not a safety state: the phase of a landing the operator (or a mission) commanded
    "landing": StateContract(
        "a land command (any operator principal), in flight",
        "on the ground",
        "arm and take off again; " + _RESUME_STREAM,
        MOVES | {"config"},
        "descend at the climb rate; the references reset on the ground",
    ),
}


def protection(state: SafetyState, landing: bool, killed: bool) -> str:
    """The protection in force ("" when none): the kill latch first, then the safety state, then a
    commanded landing."""
    if killed:
        return SafetyState.KILLED.value
    if state != SafetyState.NOMINAL:
        return state.value
    return "landing" if landing else ""


def refuses(protection_name: str, category: str) -> bool:
    """Whether ``category`` inputs are refused while ``protection_name`` is in force."""
    c = CONTRACT.get(protection_name)
    return c is not None and category in c.refuses


def contract_markdown() -> str:
    """The contract as the Markdown table of docs/safety.md."""
    rows = [
        "| state | entered when | ends when | to resume | refused meanwhile | actions on entry |",
        "|---|---|---|---|---|---|",
    ]
    for name, c in CONTRACT.items():
        ref = ", ".join(k for k in CATEGORIES if k in c.refuses) or "nothing"
        rows.append(f"| `{name}` | {c.enters} | {c.ends} | {c.resume} | {ref} | {c.actions} |")
    return "\n".join(rows) + "\n"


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
    if cfg.battery_land and x.flying and (x.battery_critical or state == SafetyState.BATTERY_LANDING):
        # once begun, the landing goes on if a sagging voltage recovers under the lighter load
        return SafetyState.BATTERY_LANDING, "battery critical" + (
            f" ({x.battery_text})" if x.battery_text else ""
        ) + ": landing"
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
    if x.teleop_tripped and x.flying:
        return SafetyState.TELEOP_HOLD, x.teleop_reason or "teleop deadman: holding"
    if state == SafetyState.TELEOP_HOLD:
        return SafetyState.NOMINAL, "teleop hold ended" + ("" if x.flying else " (on the ground)")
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
        SafetyState.BATTERY_LANDING: "landed on a critical battery: charge or replace it before flight",
    }.get(state, "nominal")
