"""Latest-wins target slots and the bounded command queue (server/inbox.py)."""

from pliant.server import messages as m
from pliant.server.inbox import Inbox, expired


def _arm(i, z, deadline=10.0):
    return m.ArmTarget(id=i, deadline=deadline, p_DE=(0.0, 0.0, z))


def test_inbox_latest_target_wins_and_the_replaced_one_is_returned():
    box = Inbox()
    assert box.put_target(_arm(1, 0.10)) is None
    old = box.put_target(_arm(2, 0.12))
    assert old is not None and old.id == 1
    box.put_target(m.BodyTarget(id=3, deadline=10.0, p_WB=(0.0, 0.0, -1.0)))
    box.put_target(m.ArmHeight(id=4, deadline=10.0, height_mm=150.0))  # same slot as ArmTarget
    targets, cmds = box.take()
    assert [t.id for t in targets] == [4, 3]  # arm before body, one per slot
    assert cmds == []
    assert box.take() == ([], [])


def test_inbox_a_backlog_cannot_replay_stale_targets():
    box = Inbox()
    for i in range(1000):
        box.put_target(_arm(i, 0.10 + i * 1e-5))
    targets, _ = box.take()
    assert [t.id for t in targets] == [999]
    assert box.superseded == 999


def test_inbox_commands_keep_order_and_are_bounded():
    box = Inbox(max_commands=3)
    for i in range(3):
        assert box.put_command(m.Land(id=i, deadline=1.0))
    assert not box.put_command(m.Land(id=99, deadline=1.0))
    _, cmds = box.take()
    assert [c.id for c in cmds] == [0, 1, 2]
    assert box.refused == 1


def test_inbox_teleop_beats_are_per_session_and_pitch_yaw_separate():
    box = Inbox()
    box.put_target(m.TeleopBeat(id=1, deadline=1.0, session=1))
    box.put_target(m.TeleopBeat(id=2, deadline=1.0, session=2))
    box.put_target(m.Pitch(id=3, deadline=1.0, pitch_deg=5.0))
    box.put_target(m.Yaw(id=4, deadline=1.0, yaw_deg=90.0))
    targets, _ = box.take()
    assert sorted(t.id for t in targets) == [1, 2, 3, 4]


def test_inbox_expired_outcome_says_not_applied():
    o = expired(_arm(7, 0.1, deadline=1.0), now=1.25)
    assert not o.ok and o.status == 503 and o.id == 7 and "never be applied" in o.message
