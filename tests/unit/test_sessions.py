"""Operator sessions, the lock and the holder's deadman (server/sessions.py)."""

import re

import pytest

from pliant.server.sessions import Sessions


def test_sessions_first_operator_holds_viewers_never():
    s = Sessions(deadman_s=0.5)
    v = s.open("viewer page", "viewer")
    assert s.holder == 0
    a = s.open("browser")
    b = s.open("teleop")
    assert s.holds(a) and not s.holds(b) and not s.holds(v)
    s.take(b)
    assert s.holds(b) and not s.holds(a)
    try:
        s.take(v)
    except PermissionError:
        pass
    else:
        raise AssertionError("a viewer took control")
    assert s.control_view().holder == b and s.control_view().sessions == 3


def test_sessions_deadman_is_the_holders_and_measured_from_receive_time():
    s = Sessions(deadman_s=0.5)
    h = s.open("teleop")
    other = s.open("teleop 2")
    assert s.poll(100.0) == (False, "")  # not live before the holder's first message
    assert s.feed(h, received=100.0)
    # the other session's messages are refused and keep nothing alive
    for t in (100.2, 100.4, 100.6):
        assert not s.feed(other, received=t)
    assert s.poll(100.49)[0] is False
    tripped, why = s.poll(100.51)
    assert tripped and "deadman" in why
    # no frame of the stream ends the hold, not even a fresh one: only a resume (a fresh action)
    s.feed(h, received=100.45)
    assert s.poll(100.52)[0]
    s.feed(h, received=100.60)
    assert s.poll(100.61)[0]
    s.resume(other)  # somebody else's resume does not end the holder's hold
    assert s.poll(100.62)[0]
    s.resume(h)
    assert s.poll(100.63) == (False, "")
    assert s.feed(h, received=100.64)  # and the deadman starts again with the next frame
    assert s.poll(101.2)[0]


def test_sessions_age_uses_the_newest_receive_time_not_arrival_order():
    s = Sessions(deadman_s=0.5)
    h = s.open("teleop")
    s.feed(h, received=10.0)
    s.feed(h, received=10.4)
    s.feed(h, received=10.2)  # processed late: it must not make the deadman older
    assert not s.poll(10.85)[0]
    assert s.poll(10.95)[0]


def test_sessions_holder_disconnect_is_an_immediate_hold_others_change_nothing():
    s = Sessions(deadman_s=0.5)
    h = s.open("teleop")
    other = s.open("teleop 2")
    s.feed(h, received=5.0)
    s.close(other)  # somebody else leaving changes nothing
    assert not s.poll(5.1)[0]
    s.close(h)
    tripped, why = s.poll(5.1)
    assert tripped and "disconnected" in why
    assert s.holder == 0
    # it stays tripped until a session is granted control
    assert s.poll(60.0)[0]
    s.open("teleop 3")
    assert not s.poll(60.1)[0]


def test_sessions_taking_control_ends_a_hold_and_starts_a_fresh_deadman():
    s = Sessions(deadman_s=0.5)
    h = s.open("teleop")
    s.feed(h, received=1.0)
    assert s.poll(2.0)[0]
    h2 = s.open("teleop 2")
    assert s.poll(2.1)[0]  # opening a session changes nothing while someone holds control
    s.take(h2)
    assert not s.poll(2.2)[0]
    assert s.feed(h2, received=2.3)
    assert s.poll(2.9)[0]  # the new holder's own silence trips it


def test_sessions_browser_holder_without_teleop_has_no_deadman():
    s = Sessions(deadman_s=0.5)
    b = s.open("browser")
    assert not s.poll(1e6)[0]
    s.close(b)  # not live: closing is no hold
    assert not s.poll(1e6)[0]


def test_sessions_keys_join_a_session_and_end_with_it():
    s = Sessions(deadman_s=0.5)
    closed: list[int] = []
    s.on_closed.append(closed.append)
    a = s.open("console", peer=2)
    b = s.open("console", peer=2)
    ka, kb = s.issue_key(a), s.issue_key(b)
    assert len(ka) == 43 and ka != kb  # 256 random bits, URL-safe base64
    assert (s.resolve(ka), s.resolve(kb)) == (a, b)
    assert s.resolve("") == 0 and s.resolve(ka[:-1]) == 0 and s.resolve(ka + "x") == 0
    s.close(a)
    assert s.resolve(ka) == 0 and s.resolve(kb) == b  # the key ends with its session only
    assert closed == [a]
    s.close(a)  # closing twice: one notice
    assert closed == [a]
    try:
        s.issue_key(a)
    except KeyError:
        pass
    else:
        raise AssertionError("a key for a closed session")


def test_sessions_a_peer_going_away_ends_its_sessions_only():
    s = Sessions(deadman_s=0.5)
    front_browser = s.open("browser", peer=1)  # holds control first
    gw_teleop = s.open("teleop", peer=2)
    gw_console = s.open("console", peer=2)
    s.take(gw_teleop)
    assert s.feed(gw_teleop, received=10.0)  # live
    assert (s.peer_of(front_browser), s.peer_of(gw_teleop)) == (1, 2)
    closed: list[int] = []
    s.on_closed.append(closed.append)
    s.close_peer(2)
    assert sorted(closed) == [gw_teleop, gw_console]
    assert s.exists(front_browser) and not s.exists(gw_teleop) and not s.exists(gw_console)
    tripped, why = s.poll(10.01)  # the holder's socket went with its process: an immediate hold
    assert tripped and "disconnected" in why
    assert s.holder == 0


def test_sessions_a_mission_hands_control_back_to_its_starter_only():
    s = Sessions(deadman_s=0.5)
    a = s.open("console", "console")  # holds control
    b = s.open("teleop", "teleop")
    mission = s.open("mission m1", "mission", on_behalf=a)
    assert s.holds(mission) and s.may_command(a) is not None and "mission" in s.may_command(a)
    s.close(b)  # somebody else leaving changes nothing for the mission
    s.close(mission)
    assert s.holder == a  # back to its starter
    m2 = s.open("mission m2", "mission", on_behalf=a)
    s.close(a)  # the starter left while it ran: the mission ends to nobody
    s.close(m2)
    assert s.holder == 0


def test_sessions_nobody_feeds_a_deadman_without_holding_control():
    s = Sessions(deadman_s=0.5)
    assert not s.feed(0, 1.0)  # no principal, nobody holding: nothing becomes live
    assert not s.teleop_view(1.0).active and not s.poll(5.0)[0]
    h = s.open("teleop", "teleop")
    assert s.feed(h, 10.0) and not s.tripped
    assert s.poll(10.6)[0] and s.tripped  # the property the supervisor reads for the hold's end
    s.resume(h)
    assert not s.tripped


def test_sessions_labels_refusal_texts_and_who_moved_last():
    s = Sessions(deadman_s=0.5)
    assert s.label(999) == "?" and s.who(0) == "nobody"
    assert "no principal" in s.may_command(0) and "not open" in s.may_command(999)
    assert s.control_view().last_by == 0 and s.control_view().last_by_label == ""
    a = s.open("console", "console")
    b = s.open("teleop", "teleop")
    assert s.label(a) == "console" and s.who(b) == f"teleop #{b}"
    why = s.may_command(b)
    assert "take control first" in why and "mission" not in why  # a console holds it, not a mission
    s.note_applied(a)
    assert (s.control_view().last_by, s.control_view().last_by_label) == (a, "console")
    assert s.label(s.open("x" * 100, "viewer")) == "x" * 60  # labels are bounded for every screen
    loose = s.open("teleop without a web process")  # no peer given: no web process owns it
    s.close_peer(1)
    assert s.exists(loose)


def test_sessions_lock_events_descriptions_and_the_deadmans_age():
    s = Sessions(deadman_s=0.5)
    assert s.describe() == "nobody holds control"
    a = s.open("console", "console")
    b = s.open("teleop", "teleop")
    assert s.describe().startswith(f"control is held by console #{a} since ")
    s.take(b)
    mission = s.open("mission m1", "mission", on_behalf=b)
    assert [(e.kind, e.session, e.by) for e in s.events] == [
        ("granted", a, None),
        ("taken_over", b, a),
        ("taken_over", mission, b),
    ]
    assert "abort it first" in s.may_command(b)  # a mission holds it: how to get it back
    s.close(mission)
    assert s.holds(b) and s.events[-1].kind == "returned"
    assert s.teleop_view(3.0).age_s is None  # idle: no age
    s.feed(b, 10.0)
    assert s.teleop_view(10.2).age_s == pytest.approx(0.2)


def test_sessions_a_clean_close_releases_and_ends_the_hold_a_lost_one_holds():
    s = Sessions(deadman_s=0.5)
    h = s.open("teleop", "teleop")
    s.feed(h, 1.0)
    assert s.poll(2.0)[0]  # silence: the hold is on
    s.close(h, release=True)  # the holder leaves cleanly: it released control, the hold ends
    assert not s.poll(2.1)[0] and s.holder == 0
    h2 = s.open("teleop", "teleop")
    s.feed(h2, 3.0)
    s.close(h2)  # lost while teleoperating: a hold nobody holds control over
    assert s.poll(3.1)[0] and s.holder == 0


def test_sessions_ids_start_at_one_a_holders_take_ends_its_hold_and_the_view_says_it():
    s = Sessions(deadman_s=0.5)
    h = s.open("teleop", "teleop")
    assert h == 1  # 0 means "no principal": no session is ever 0
    assert re.fullmatch(r"control is held by teleop #1 since \d\d:\d\d:\d\d", s.describe())
    s.feed(h, 1.0)
    v = s.teleop_view(1.1)
    assert v.active and not v.deadman_tripped
    s.take(h)  # holding already: a live stream goes on
    assert s.teleop_view(1.2).active and not s.poll(1.2)[0]
    assert s.poll(2.0)[0] and s.teleop_view(2.0).deadman_tripped
    s.take(h)  # the holder taking control again ends its own hold
    assert not s.poll(2.1)[0] and not s.teleop_view(2.1).deadman_tripped
