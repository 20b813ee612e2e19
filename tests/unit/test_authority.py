"""The one authority (server/authority.py, server/sessions.py) against the written contract.

* docs/safety.md's table is the code's table;
* every protection refuses exactly the inputs its row names, from every principal, the holder's
  included; what is always allowed passes whatever is in force;
* a stateful property test interleaves principals of every kind (console pages, teleop sockets,
  scripts, missions, viewers), their streams and single commands, take-overs, releases, clean and
  lost connections, page reloads, protections beginning and ending, deadman silences and kills,
  against a reference model written from the contract (docs/safety.md), not from the code.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from pliant.control.params import default_params
from pliant.hardware.sim import SimArm, SimConfig, SimFlight, Simulator
from pliant.server import authority
from pliant.server import messages as m
from pliant.server.commands import CommandError, CommandProcessor
from pliant.server.controller import Controller, Phase
from pliant.server.frontlink import FrontLink
from pliant.server.inbox import Inbox
from pliant.server.journal import Journal
from pliant.server.safety import CONTRACT, contract_markdown
from pliant.server.sessions import Sessions
from pliant.server.settings import Settings

DOC = Path(__file__).resolve().parents[2] / "docs" / "safety.md"
DEADMAN_S = 0.5
_ids = itertools.count(1)

#: one command of each category, and the ones that are always allowed
SAMPLES = {
    "arm": lambda sid, stream=False: m.ArmTarget(
        id=next(_ids), deadline=1e12, session=sid, stream=stream, p_DE=(0.0, 0.0, 0.14)
    ),  # fmt: skip
    "body": lambda sid, stream=False: m.BodyTarget(
        id=next(_ids), deadline=1e12, session=sid, stream=stream, p_WB=(0.0, 0.0, -1.0)
    ),  # fmt: skip
    "flight": lambda sid, stream=False: m.Takeoff(id=next(_ids), deadline=1e12, session=sid),
    "config": lambda sid, stream=False: m.Compensation(
        id=next(_ids), deadline=1e12, session=sid, stream=stream, enabled=True
    ),  # fmt: skip
}
ALWAYS = [
    lambda sid: m.Kill(id=next(_ids), deadline=1e12, session=sid),
    lambda sid: m.Land(id=next(_ids), deadline=1e12, session=sid),
    lambda sid: m.DisarmMotors(id=next(_ids), deadline=1e12, session=sid),
    lambda sid: m.ArmTorque(id=next(_ids), deadline=1e12, session=sid, enabled=False),
    lambda sid: m.ResetKill(id=next(_ids), deadline=1e12, session=sid),
    lambda sid: m.AckAlert(id=next(_ids), deadline=1e12, session=sid),
]


def refusal(cmd: m.Command, sessions: Sessions, prot: str) -> m.Refusal | None:
    try:
        authority.check(cmd, sessions, prot)
    except authority.Refused as exc:
        return exc.refusal
    return None


def test_authority_the_docs_table_is_the_codes():
    text = DOC.read_text(encoding="utf-8")
    start, end = text.index("<!-- contract:begin -->\n"), text.index("<!-- contract:end -->")
    assert text[start + len("<!-- contract:begin -->\n") : end] == contract_markdown()
    for name in CONTRACT:
        assert f"| `{name}` |" in text


@pytest.mark.parametrize("prot", [p for p in CONTRACT if p != "nominal"])
def test_authority_each_protection_refuses_what_its_row_says_from_every_principal(prot):
    s = Sessions(DEADMAN_S)
    holder = s.open("console", "console")
    script = s.open("script (HTTP)", "script")
    teleop = s.open("teleop", "teleop")
    row = CONTRACT[prot]
    for cat, make in SAMPLES.items():
        for sid in (holder, script, teleop):
            r = refusal(make(sid), s, prot)
            if cat in row.refuses:
                assert r is not None and r.kind == "protection" and r.name == prot, (prot, cat, sid)
            elif sid == holder:
                assert r is None, (prot, cat, r)
            else:  # not refused by the protection: the lock decides (the console holds control)
                assert r is not None and r.kind == "control" and r.by == holder
    for make in ALWAYS:
        for sid in (holder, script, teleop):
            assert refusal(make(sid), s, prot) is None, (prot, make(sid))


def test_authority_no_principal_no_command_but_kill():
    s = Sessions(DEADMAN_S)
    viewer = s.open("viewer", "viewer")
    for cat, make in SAMPLES.items():
        r = refusal(make(0), s, "")
        assert r is not None and r.kind == "principal", cat
        r = refusal(make(viewer), s, "")
        assert r is not None and r.kind == "principal", cat
        r = refusal(make(999), s, "")  # a session that is not open
        assert r is not None and r.kind == "principal", cat
    assert refusal(m.Kill(id=1, deadline=1e12, session=0), s, "") is None  # nothing may delay a kill
    with pytest.raises(authority.Refused) as e:
        authority.check(m.Land(id=2, deadline=1e12, session=viewer), s, "")
    assert e.value.status == 403


# --- the stateful test ---------------------------------------------------------------------------

INTERACTIVE = ("console", "teleop")
COMMANDING = ("console", "teleop", "script", "mission")
PROTECTIONS = [p for p in CONTRACT if p not in ("nominal", "teleop_hold")]


class Model:
    """The contract, as docs/safety.md states it, with nothing taken from the code."""

    def __init__(self) -> None:
        self.kind: dict[int, str] = {}
        self.on_behalf: dict[int, int] = {}
        self.holder = 0
        self.gated: set[int] = set()
        self.dm = "idle"  # the holder's deadman: idle, live, tripped
        self.forced = ""  # a protection other than the teleop hold
        self.flying = True

    def protection(self) -> str:
        if self.forced:
            return self.forced
        return "teleop_hold" if self.dm == "tripped" and self.flying else ""

    def begin(self, before: str) -> None:
        now = self.protection()
        if now and now != before:
            self.gated = {s for s, k in self.kind.items() if k in INTERACTIVE}
            if self.dm == "live":
                self.dm = "idle"

    def may_command(self, sid: int) -> bool:
        k = self.kind.get(sid)
        return k in COMMANDING and (self.holder == sid or (self.holder == 0 and k != "mission"))

    def open(self, sid: int, kind: str, starter: int = 0) -> None:
        self.kind[sid] = kind
        if kind in INTERACTIVE and not self.holder:
            self.holder, self.dm = sid, "idle"
        if kind == "mission":
            self.on_behalf[sid] = starter
            self.holder, self.dm = sid, "idle"

    def close(self, sid: int, clean: bool) -> None:
        kind = self.kind.pop(sid)
        self.gated.discard(sid)
        if self.holder == sid:
            if kind == "mission":
                back = self.on_behalf.get(sid, 0)
                self.holder = back if back in self.kind else 0
                self.dm = "idle"
            else:  # the contract: releasing control ends the hold; a lost connection holds
                if clean:
                    self.dm = "idle"
                elif self.dm == "live":
                    self.dm = "tripped"
                self.holder = 0
        for k, v in list(self.on_behalf.items()):
            if v == sid:
                self.on_behalf[k] = 0
        self.on_behalf.pop(sid, None)

    def send(self, sid: int, cat: str, stream: bool) -> str:
        """The refusal kind expected ("" when applied)."""
        kind = self.kind.get(sid)
        if kind not in COMMANDING:
            return "principal"
        prot = self.protection()
        if prot and cat in CONTRACT[prot].refuses:
            return "protection"
        if not self.may_command(sid):
            return "control"
        if stream and sid in self.gated:
            return "resume"
        if stream and self.holder == sid and self.dm != "tripped":
            self.dm = "live"
        return ""


class AuthorityMachine(RuleBasedStateMachine):
    @initialize()
    def setup(self) -> None:
        P = default_params()
        sim = Simulator(P, SimConfig(seed=0))
        self.ctl = Controller(P, SimFlight(sim), SimArm(sim), phase=Phase.FLYING)
        self.s = Sessions(DEADMAN_S)
        self.forced = ""
        self.now = 1000.0
        self.proc = CommandProcessor(self.ctl, P, Settings(), self.s, protection=self._protection)
        # resume and release are the channel reader's (in order with the frames that follow them)
        self.link = FrontLink(self.ctl, self.s, Inbox(), Journal(), welcome=lambda: None, supervise=False)  # type: ignore[arg-type]
        self.link.protection = self._protection
        self.model = Model()
        self.in_force = ""

    def _protection(self) -> str:
        if self.forced:
            return self.forced
        tripped, _ = self.s.poll(self.now)
        return "teleop_hold" if tripped else ""

    def _observe(self, before_model: str) -> None:
        self.in_force = authority.observe(self.s, self._protection(), self.in_force)
        self.model.begin(before_model)

    def _open_ids(self, kinds: tuple[str, ...] = COMMANDING + ("viewer",)) -> list[int]:
        return sorted(sid for sid, k in self.model.kind.items() if k in kinds)

    # --- principals ------------------------------------------------------------------------

    @rule(kind=st.sampled_from(["console", "teleop", "script", "viewer"]))
    def open_session(self, kind: str) -> None:
        before = self.model.protection()
        sid = self.s.open(kind, kind)
        self.model.open(sid, kind)
        self._observe(before)

    @precondition(lambda self: self.model.kind)
    @rule(data=st.data())
    def start_mission(self, data: st.DataObject) -> None:
        starter = data.draw(st.sampled_from(self._open_ids()))
        before = self.model.protection()
        may = self.model.may_command(starter) and not self.model.protection()
        # what the core checks before it opens a mission's principal (server/frontlink.py)
        why = self.s.may_command(starter)
        prot = self._protection()
        assert (why is None and not prot) == may, (starter, why, prot)
        if may:
            sid = self.s.open("mission", "mission", on_behalf=starter)
            self.model.open(sid, "mission", starter)
        self._observe(before)

    @precondition(lambda self: self.model.kind)
    @rule(data=st.data(), clean=st.booleans())
    def close_session(self, data: st.DataObject, clean: bool) -> None:
        """A socket closes (cleanly, or the connection is lost); a page reload is a close and an
        open; a mission ends."""
        sid = data.draw(st.sampled_from(self._open_ids()))
        before = self.model.protection()
        self.s.close(sid, release=clean)
        self.model.close(sid, clean)
        self._observe(before)

    @precondition(lambda self: self.model.kind)
    @rule(data=st.data())
    def take_control(self, data: st.DataObject) -> None:
        sid = data.draw(st.sampled_from(self._open_ids()))
        before = self.model.protection()
        kind = self.model.kind[sid]
        try:
            self.s.take(sid)
            took = True
        except PermissionError:
            took = False
        assert took == (kind in ("console", "teleop", "script"))
        if took and self.model.holder == sid:  # it holds already: only a hold of its own ends
            if self.model.dm == "tripped":
                self.model.dm = "idle"
        elif took:
            self.model.holder, self.model.dm = sid, "idle"
        self._observe(before)

    @precondition(lambda self: self.model.kind)
    @rule(data=st.data())
    def release_control(self, data: st.DataObject) -> None:
        sid = data.draw(st.sampled_from(self._open_ids()))
        before = self.model.protection()
        ok = self.link._session_op(m.ReleaseControl(id=next(_ids), deadline=1e12, session=sid)).ok
        expect = self.model.kind[sid] in COMMANDING and self.model.holder == sid
        assert ok == expect
        if expect:
            self.model.holder, self.model.dm = 0, "idle"
        self._observe(before)

    @precondition(lambda self: self.model.kind)
    @rule(data=st.data())
    def resume(self, data: st.DataObject) -> None:
        sid = data.draw(st.sampled_from(self._open_ids()))
        before = self.model.protection()
        ok = self.link._session_op(m.Resume(id=next(_ids), deadline=1e12, session=sid, stream=True)).ok
        md = self.model
        prot = md.protection()
        expect = md.kind[sid] in COMMANDING and (
            not prot or (prot == "teleop_hold" and (md.holder in (0, sid)))
        )
        assert ok == expect, (sid, prot, md.holder)
        if expect:
            md.gated.discard(sid)
            if md.dm == "tripped" and md.holder in (0, sid):
                md.dm = "idle"
        self._observe(before)

    # --- inputs ----------------------------------------------------------------------------

    def _apply(self, cmd: m.Command) -> bool:
        try:
            self.proc.apply(cmd)
        except CommandError:
            return False
        return True

    @precondition(lambda self: self.model.kind)
    @rule(data=st.data(), cat=st.sampled_from(["arm", "body", "config"]), stream=st.booleans())
    def send(self, data: st.DataObject, cat: str, stream: bool) -> None:
        sid = data.draw(st.sampled_from(self._open_ids()))
        cmd = SAMPLES[cat](sid, stream)
        before = self.model.protection()
        got = refusal(cmd, self.s, self._protection())
        if got is None and stream:
            self.s.feed(sid, self.now)  # what the core's channel reader does with an admitted frame
        expect = self.model.send(sid, cat, stream)
        assert (got.kind if got is not None else "") == expect, (cmd, got, self.model.__dict__)
        self._observe(before)

    @rule(dt=st.sampled_from([0.1, DEADMAN_S + 0.1]))
    def time_passes(self, dt: float) -> None:
        before = self.model.protection()
        self.now += dt
        if dt > DEADMAN_S and self.model.dm == "live":
            self.model.dm = "tripped"
        self._observe(before)

    @rule(name=st.sampled_from(PROTECTIONS))
    def protection_begins(self, name: str) -> None:
        before = self.model.protection()
        self.forced = self.model.forced = name
        self._observe(before)

    @rule()
    def protection_ends(self) -> None:
        before = self.model.protection()
        self.forced = self.model.forced = ""
        self._observe(before)

    @rule()
    def touch_down(self) -> None:
        """On the ground (landed, disarmed, the kill reset): no teleop hold survives."""
        before = self.model.protection()
        self.s.clear_trip()
        if self.model.dm == "tripped":
            self.model.dm = "idle"
        self._observe(before)

    # --- the contract holds ----------------------------------------------------------------

    def teardown(self) -> None:
        self.link.close()

    @invariant()
    def same_truth(self) -> None:
        md = self.model
        assert self.s.holder == md.holder
        assert self._protection() == md.protection()
        tripped, _ = self.s.poll(self.now)
        assert tripped == (md.dm == "tripped")
        assert self.s.teleop_view(self.now).active == (md.dm != "idle")
        for sid in md.kind:
            assert bool(self.s.gated(sid)) == (sid in md.gated), sid

    @invariant()
    def always_allowed_always_pass(self) -> None:
        for sid in self._open_ids(COMMANDING):
            for make in ALWAYS:
                assert refusal(make(sid), self.s, self._protection()) is None


AuthorityMachine.TestCase.settings = settings(
    max_examples=int(__import__("os").environ.get("PLIANT_SM_EXAMPLES", "150")),
    stateful_step_count=40,
    deadline=None,
)
test_authority_contract_state_machine = AuthorityMachine.TestCase


def test_authority_heartbeats_are_the_holders_alone():
    s = Sessions(DEADMAN_S)
    holder = s.open("console", "console")
    other = s.open("teleop", "teleop")
    beat = lambda sid: m.TeleopBeat(id=next(_ids), deadline=1e12, session=sid, stream=True)  # noqa: E731
    assert refusal(beat(holder), s, "") is None
    r = refusal(beat(other), s, "")
    assert r is not None and r.kind == "control" and r.by == holder and r.by_label == "console"
    with pytest.raises(authority.Refused) as e:  # and the lock's refusal names the holder too
        authority.check(SAMPLES["body"](other), s, "")
    assert e.value.refusal.by_label == "console" and "console #" in str(e.value)
    assert refusal(beat(holder), s, "fold_retract") is None  # a beat moves nothing: no protection refuses it
    s.gate_all("fold_retract")
    assert refusal(beat(holder), s, "") is None  # nor does the resume gate


def test_authority_categories_and_what_an_arm_fault_still_lets_through():
    s = Sessions(DEADMAN_S)
    sid = s.open("script (HTTP)", "script")
    ee = lambda mode: m.EeTarget(id=next(_ids), deadline=1e12, session=sid, p_WE=(0.3, 0.0, -1.0), mode=mode)  # noqa: E731
    assert [authority.category(ee(x)) for x in ("body", "arm", "auto")] == ["body", "arm", "arm"]
    assert authority.category(m.ArmTorque(id=1, deadline=1e12, enabled=False)) == ""
    assert authority.category(m.ArmTorque(id=1, deadline=1e12, enabled=True)) == "config"
    assert authority.category(m.Compensation(id=1, deadline=1e12, enabled=False)) == "config"
    assert authority.category(m.Land(id=1, deadline=1e12)) == ""
    # a servo fault's retract: the arm is the core's, the body still obeys
    assert refusal(ee("body"), s, "arm_retract") is None
    for mode in ("arm", "auto"):
        r = refusal(ee(mode), s, "arm_retract")
        assert r is not None and r.name == "arm_retract"


def test_authority_the_resume_gate_is_for_streams_only():
    s = Sessions(DEADMAN_S)
    sid = s.open("console", "console")
    s.gate_all("fold_retract")
    r = refusal(SAMPLES["arm"](sid, True), s, "")
    assert r is not None and r.kind == "resume" and r.name == "fold_retract"
    assert refusal(SAMPLES["arm"](sid, False), s, "") is None  # a click: a fresh action
    authority.check(SAMPLES["arm"](sid, True), s, "", gate=False)  # the reader's check skips the gate
    # a resume outside any protection, from someone who does not hold control: its own gate ends
    other = s.open("teleop", "teleop")
    s.gate_all("fold_retract")
    authority.resume(s, other, "")
    assert not s.gated(other) and s.gated(sid)
    with pytest.raises(authority.Refused) as e:  # during a hold the holder's own: not another's
        s.feed(sid, 1.0)
        s.poll(5.0)
        authority.resume(s, other, "teleop_hold")
    assert e.value.refusal.kind == "control" and e.value.refusal.by == sid


def test_authority_a_heartbeat_when_nobody_holds_control_says_so():
    s = Sessions(DEADMAN_S)
    script = s.open("script (HTTP)", "script")  # a script never holds control by itself
    with pytest.raises(authority.Refused) as e:
        authority.check(m.TeleopBeat(id=1, deadline=1e12, session=script, stream=True), s, "")
    assert "nobody holds control: take control first" in str(e.value)
    assert e.value.refusal.by == 0 and e.value.refusal.by_label == ""


def test_authority_resume_and_commands_need_an_open_operator_principal():
    s = Sessions(DEADMAN_S)
    viewer = s.open("viewer", "viewer")
    for sid in (0, 999, viewer):
        with pytest.raises(authority.Refused) as e:
            authority.resume(s, sid, "")
        assert e.value.refusal.kind == "principal"
    with pytest.raises(authority.Refused) as e:
        authority.check(SAMPLES["arm"](0), s, "")
    assert "no principal" in str(e.value) and e.value.status == 422
    with pytest.raises(authority.Refused) as e:
        authority.check(SAMPLES["arm"](999), s, "")
    assert "not open" in str(e.value) and e.value.status == 409
