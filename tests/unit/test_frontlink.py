"""The core's channel reader (server/frontlink.py): the deadman's clock is the frame's receive time,
stale frames never act, the authority before the latest-wins slots, KILL at once, and a mission
never opened into a protection."""

from __future__ import annotations

import itertools
import time

import pytest

from pliant.control.params import default_params
from pliant.hardware.sim import SimArm, SimConfig, SimFlight, Simulator
from pliant.server import messages as m
from pliant.server.controller import Controller, Phase
from pliant.server.frontlink import FrontLink
from pliant.server.inbox import Inbox
from pliant.server.journal import Journal
from pliant.server.sessions import Sessions

DEADMAN_S = 0.5
_ids = itertools.count(1)


@pytest.fixture
def core():
    P = default_params()
    sim = Simulator(P, SimConfig(seed=0))
    ctl = Controller(P, SimFlight(sim), SimArm(sim), phase=Phase.FLYING)
    sessions = Sessions(DEADMAN_S)
    inbox = Inbox()
    link = FrontLink(ctl, sessions, inbox, Journal(), welcome=lambda: None, supervise=False)  # type: ignore[arg-type]
    answers: list[m.Outcome] = []
    link.answer = lambda cmd, o: answers.append(o)  # type: ignore[method-assign]
    link.route_answer = link.answer
    yield ctl, sessions, inbox, link, answers
    link.close()


def frame(sid: int, received: float, **kw) -> m.ArmTarget:
    return m.ArmTarget(
        id=next(_ids), deadline=received + DEADMAN_S, session=sid, stream=True, received=received,
        p_DE=(0.0, 0.0, 0.14), **kw,
    )  # fmt: skip


def test_frontlink_the_deadman_runs_from_the_frames_receive_time_not_its_processing(core):
    _, sessions, inbox, link, answers = core
    sid = sessions.open("teleop", "teleop")
    rx = time.monotonic() - 0.4  # received 0.4 s ago (a busy core reads it late): still fresh
    link._handle(frame(sid, rx), 1)
    assert not answers and inbox.take()[0]  # admitted into its slot
    assert not sessions.poll(rx + DEADMAN_S - 0.01)[0]
    # measured from when it was received: 0.5 s after rx, not after the core read it
    assert sessions.poll(rx + DEADMAN_S + 0.05)[0]


def test_frontlink_a_stale_frame_neither_feeds_nor_acts(core):
    _, sessions, inbox, link, answers = core
    sid = sessions.open("teleop", "teleop")
    old = time.monotonic() - DEADMAN_S - 0.1  # it waited longer than the deadman time
    link._handle(frame(sid, old), 1)
    (o,) = answers
    assert not o.ok and o.refusal is not None and o.refusal.kind == "stale"
    assert inbox.take() == ([], [])
    assert not sessions.teleop_view(time.monotonic()).active  # it fed nothing
    # a stale resume ends no hold either
    sessions.feed(sid, time.monotonic())
    assert sessions.poll(time.monotonic() + 1.0)[0]
    link._handle(m.Resume(id=next(_ids), deadline=1e12, session=sid, stream=True, received=old), 1)
    assert answers[-1].refusal.kind == "stale" and inbox.take() == ([], [])


def test_frontlink_refused_targets_never_take_the_holders_slot(core):
    _, sessions, inbox, link, answers = core
    a = sessions.open("console", "console")  # holds control
    b = sessions.open("teleop", "teleop")
    now = time.monotonic()
    link._handle(frame(a, now), 1)
    link._handle(frame(b, now), 1)  # not the holder: refused before the slot
    (o,) = answers
    assert o.refusal.kind == "control" and o.refusal.by == a
    targets, _ = inbox.take()
    assert [t.session for t in targets] == [a]


def test_frontlink_gated_or_protected_frames_feed_no_deadman(core):
    _, sessions, inbox, link, answers = core
    sid = sessions.open("teleop", "teleop")
    sessions.gate_all("fold_retract")
    link._handle(frame(sid, time.monotonic()), 1)  # the loop refuses it (the gate): no deadman
    assert not sessions.teleop_view(time.monotonic()).active
    # a resume sent with the frame comes first (the reader handles it at once, in order)
    link._handle(
        m.Resume(id=next(_ids), deadline=1e12, session=sid, stream=True, received=time.monotonic()), 1
    )
    assert answers[-1].ok and not sessions.gated(sid)
    link.protection = lambda: "operator_hold"
    link._handle(frame(sid, time.monotonic()), 1)  # refused now, by the protection, before its slot
    assert answers[-1].refusal.kind == "protection" and answers[-1].refusal.name == "operator_hold"
    assert not sessions.teleop_view(time.monotonic()).active
    link._handle(
        m.Resume(id=next(_ids), deadline=1e12, session=sid, stream=True, received=time.monotonic()), 1
    )
    assert answers[-1].refusal.kind == "protection"  # resume once it has ended


def test_frontlink_kill_at_once_even_without_a_principal(core):
    ctl, sessions, inbox, link, answers = core
    link._handle(m.Kill(id=next(_ids), deadline=1e12, reason="test"), 1)
    assert ctl.phase == Phase.KILLED and answers[-1].ok
    assert "an unnamed principal" in ctl.kill_switch.reason


def test_frontlink_a_mission_never_opens_into_a_protection_or_without_control(core):
    ctl, sessions, inbox, link, answers = core
    console = sessions.open("console", "console")
    script = sessions.open("script (HTTP)", "script")
    o = link._session_op(m.OpenSession(id=1, deadline=1e12, label="mission", role="mission", session=script))
    assert not o.ok and o.refusal.kind == "control" and o.refusal.by == console
    link.protection = lambda: "teleop_hold"
    link.protection_reason = lambda: "teleop deadman: holding"
    o = link._session_op(m.OpenSession(id=2, deadline=1e12, label="mission", role="mission", session=console))
    assert not o.ok and o.refusal.kind == "protection" and o.refusal.name == "teleop_hold"
    link.protection = lambda: ""
    o = link._session_op(m.OpenSession(id=3, deadline=1e12, label="mission", role="mission", session=console))
    assert o.ok and sessions.holder == o.applied.session
    sessions.close(int(o.applied.session))  # the mission ends: its starter has control back
    assert sessions.holder == console
