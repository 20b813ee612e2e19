"""One authority: who may move the robot, when, and what outranks what. The flight core's only
admission decision, taken on the control loop's thread just before a command is applied.

Every command carries its principal (:mod:`pliant.server.sessions`). In order:

1. **Always**: KILL, land, disarm, torque off, the kill reset (its own checks decide), resume,
   acknowledgements and diagnostics pass from any principal that may command, whoever holds control
   and whatever protection is in force. A KILL passes even without a principal: nothing may delay it.
2. **Protections outrank inputs**: while a protection is in force (the kill latch, any safety state
   but nominal, a commanded landing), the inputs its row of :data:`~pliant.server.safety.CONTRACT`
   refuses are refused with its name, from every path, the holder's included.
3. **The lock**: otherwise the principal must hold control (or nobody holds it and it is one that may
   command, see :meth:`~pliant.server.sessions.Sessions.may_command`): else 409, naming the holder.
4. **The resume gate**: a stream frame of a session gated by a protection that has since ended is
   refused until the session resumes.

A refusal is a :class:`~pliant.server.messages.Refusal` in the outcome: its ``kind`` (``principal``,
``control``, ``protection``, ``resume``, ``stale``), the protection's ``name`` and who (``by``).
"""

from __future__ import annotations

from pliant.server import messages as m
from pliant.server.safety import SafetyState, protection, refuses
from pliant.server.sessions import COMMANDING, Sessions

#: commands no protection and no lock refuses (from a principal that may command)
ALWAYS = (
    m.Kill,
    m.Land,
    m.DisarmMotors,
    m.ResetKill,
    m.AckAlert,
    m.ResetLoopStats,
)

ARM_TARGETS = (m.ArmTarget, m.ArmHeight, m.Stiffness)
BODY_TARGETS = (m.BodyTarget, m.Pitch, m.Yaw)


class Refused(Exception):
    """A command the authority refused: ``outcome`` says why."""

    def __init__(self, message: str, refusal: m.Refusal, status: int = 409) -> None:
        super().__init__(message)
        self.refusal = refusal
        self.status = status


def category(cmd: m.Command) -> str:
    """The contract's category of ``cmd`` ("" for those no state refuses)."""
    if isinstance(cmd, ARM_TARGETS):
        return "arm"
    if isinstance(cmd, BODY_TARGETS):
        return "body"
    if isinstance(cmd, m.EeTarget):
        return "body" if cmd.mode == "body" else "arm"
    if isinstance(cmd, (m.ArmMotors, m.Takeoff)):
        return "flight"
    if isinstance(cmd, m.Compensation) or (isinstance(cmd, m.ArmTorque) and cmd.enabled):
        return "config"
    return ""


def always(cmd: m.Command) -> bool:
    return isinstance(cmd, ALWAYS) or (isinstance(cmd, m.ArmTorque) and not cmd.enabled)


def in_force(state: SafetyState, landing: bool, killed: bool) -> str:
    """The protection in force now ("" when none)."""
    return protection(state, landing, killed)


def observe(sessions: Sessions, protection_name: str, before: str) -> str:
    """The protection in force is now ``protection_name`` (it was ``before``): one that begins (or
    takes another's place) gates every interactive session's stream. Returns the new one."""
    if protection_name and protection_name != before:
        sessions.gate_all(protection_name)
    return protection_name


def resume(sessions: Sessions, sid: int, protection_name: str) -> None:
    """An explicit resume of principal ``sid`` (raises :class:`Refused`): refused while a protection
    other than the teleop hold is in force (resume once it has ended), and a teleop hold that another
    principal holds control over is theirs to end (or take control). Otherwise the principal's stream
    may act again and a teleop hold it may end ends."""
    kind = sessions.kind_of(sid)
    if kind is None or kind not in COMMANDING:
        raise Refused(
            f"session {sid} cannot resume: not an open operator principal", m.Refusal(kind="principal")
        )
    if protection_name and protection_name != "teleop_hold":
        raise Refused(
            f"{protection_name} is in force: resume once it has ended",
            m.Refusal(kind="protection", name=protection_name),
        )
    h = sessions.holder
    if protection_name == "teleop_hold" and h and h != sid:
        raise Refused(
            f"the teleop hold is {sessions.who(h)}'s: take control to end it",
            m.Refusal(kind="control", by=h, by_label=sessions.label(h)),
        )
    sessions.resume(sid)


def caused_by(protection_name: str, by: str) -> m.Refusal:
    """A protection's refusal naming who caused it: ``by`` is ``label #id`` (Sessions.who)."""
    label, _, sid = by.rpartition(" #")
    if label and sid.isdigit():
        return m.Refusal(kind="protection", name=protection_name, by=int(sid), by_label=label)
    return m.Refusal(kind="protection", name=protection_name, by_label=by)


def check(
    cmd: m.Command,
    sessions: Sessions,
    protection_name: str,
    reason: str = "",
    gate: bool = True,
    by: str = "",
) -> None:
    """Raise :class:`Refused` unless ``cmd`` may be applied now (see the module's docstring);
    ``reason``: why the protection in force was entered (for the refusal's message). ``gate``
    False: not the resume gate (the channel reader's check before a latest-wins slot; the loop
    checks the gate when it applies). ``by``: who caused the protection in force (``label #id``)."""
    sid = cmd.session
    if isinstance(cmd, m.Kill):
        return
    kind = sessions.kind_of(sid)
    if kind is None:
        why = f"session {sid} is not open" if sid else "no principal: every command needs one"
        raise Refused(why, m.Refusal(kind="principal"), 409 if sid else 422)
    if kind not in COMMANDING:
        raise Refused(f"a {kind.value} can watch but not command", m.Refusal(kind="principal"), 403)
    if always(cmd):
        return
    holder = sessions.holder
    lock = sessions.may_command(sid)
    if isinstance(cmd, m.TeleopBeat):
        if not sessions.holds(sid):
            raise Refused(
                lock or f"{sessions.describe()}: take control first",
                m.Refusal(kind="control", by=holder, by_label=sessions.label(holder) if holder else ""),
            )
        return  # a heartbeat moves nothing
    cat = category(cmd)
    if protection_name and cat and refuses(protection_name, cat):
        why = f" ({reason})" if reason else ""
        raise Refused(
            f"{protection_name} is in force{why}: {cat} inputs are refused until it ends "
            "(see the safety contract, docs/safety.md)",
            caused_by(protection_name, by),
        )
    if lock is not None:
        raise Refused(
            lock, m.Refusal(kind="control", by=holder, by_label=sessions.label(holder) if holder else "")
        )
    if gate and cmd.stream and cat:
        gated = sessions.gated(sid)
        if gated:
            raise Refused(
                f"{gated} ended; this stream was going when it began: release the keys and press "
                'again, or send {"resume": true}, to resume',
                m.Refusal(kind="resume", name=gated),
            )
