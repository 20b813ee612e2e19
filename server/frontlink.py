"""The flight core's end of the channel to the web front: a reader thread and a sender thread.

The reader handles each message the moment it arrives, off the control loop: a :class:`Kill` cuts
the motors at once; session operations go to :class:`~pliant.server.sessions.Sessions`; a target
from a session that does not hold control is refused (409) and feeds nothing; the holder's valid
messages feed its deadman with their receive time; targets go into their latest-wins slot (the one
replaced is answered ``superseded``) and discrete commands into the bounded queue (full: 503).

The sender owns every write to the socket: outcomes first (each waits up to ``outcome_timeout_s``
for room), then the latest snapshot (never waits; dropped when the front is not reading). The loop
only queues.

A silent channel is an operator-link loss (:meth:`lost_for`); when the front process dies the
channel closes, its sessions end, and a restarted front attaches a new channel (:meth:`attach`).

There is one link per web process (*peer*): the front (peer 1: the API, the UI, snapshots, missions,
the operator-link supervision) and the teleop gateway (peer 2: ``/ws/teleop`` only). Each peer's
command ids lie in its own range (``id_base`` in its welcome), so the core routes an outcome to the
process that sent the command (:func:`peer_of_id`); a session belongs to the peer that opened it, and
a refusal notice for a session's page goes to that peer (:class:`~pliant.server.messages.PageNotice`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import msgspec

from pliant.server import authority
from pliant.server import messages as m
from pliant.server.channel import Channel, ChannelClosed
from pliant.server.controller import Controller
from pliant.server.inbox import Inbox, superseded
from pliant.server.journal import Journal
from pliant.server.sessions import Sessions

log = logging.getLogger("pliant.core")


def _finite(msg: m.Target) -> bool:
    """Every number of a target is finite (a NaN target does not prove the operator alive)."""
    for name in msg.__struct_fields__:
        v = getattr(msg, name)
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if isinstance(x, float) and not math.isfinite(x):
                return False
    return True


BEAT_PERIOD_S = 0.1  # the front's heartbeat period (web/link.py sends it)

#: the size of each peer's command-id range: peer p's ids are p * ID_SPAN + 1, + 2, ...
ID_SPAN = 1 << 40


def peer_of_id(cid: int) -> int:
    return cid // ID_SPAN


class FrontLink:
    def __init__(
        self,
        controller: Controller,
        sessions: Sessions,
        inbox: Inbox,
        journal: Journal,
        welcome: Callable[[], m.Welcome],
        outcome_timeout_s: float = 0.5,
        max_pending: int = 10000,
        supervise: bool = True,
        peer: int = 1,
    ) -> None:
        self.supervise = supervise
        self.peer = peer
        self.id_base = peer * ID_SPAN
        #: where a page notice for a session goes (the core routes it to the session's peer), and
        #: where an outcome goes (the peer that sent the command: a target this peer's command
        #: supersedes may be another peer's)
        self.route_notice: Callable[[m.PageNotice], None] = self.push
        self.route_answer: Callable[[m.Command, m.Outcome], None] = self.answer
        self.controller = controller
        self.sessions = sessions
        self.inbox = inbox
        self.journal = journal
        self._welcome = welcome
        self.outcome_timeout_s = outcome_timeout_s
        self._chan: Channel | None = None
        self._gen = 0
        self._cond = threading.Condition()
        self._pending: deque[m.Outcome | m.PageNotice | m.SessionClosed | m.AlertMsg] = deque(
            maxlen=max_pending
        )
        self._snap: m.Snapshot | None = None
        self._stop = False
        self.last_beat: float | None = None
        self.up = False
        self.attaches = 0
        self.hello = threading.Event()
        self.ready = threading.Event()
        self.front_pid = 0
        self.peer_priority = ""
        self.dropped_outcomes = 0
        self.dropped_snapshots = 0
        self.malformed = 0
        self.mission: m.MissionView | None = None
        #: the protection in force ("" when none) and its reason (the core wires its supervisor in)
        self.protection: Callable[[], str] = lambda: ""
        #: the alerts a web process that says hello gets first (the core wires its alert list in)
        self.alert_history: Callable[[], list[m.AlertView]] = list
        self.protection_reason: Callable[[], str] = lambda: ""
        self.protection_by: Callable[[], str] = lambda: ""  # who caused it (refusals name it)
        self._sender = threading.Thread(target=self._send_loop, name="pliant-core-sender", daemon=True)
        self._sender.start()

    # --- attaching fronts --------------------------------------------------------------------

    def attach(self, chan: Channel) -> None:
        """A (new) front's channel; the previous one, if any, is closed."""
        with self._cond:
            old, self._chan = self._chan, chan
            self._gen += 1
            gen = self._gen
            self.attaches += 1
            self.hello.clear()
            self.ready.clear()
        if old is not None:
            old.close()
        threading.Thread(
            target=self._read_loop, args=(chan, gen), name=f"pliant-core-reader-{gen}", daemon=True
        ).start()

    def close(self) -> None:
        with self._cond:
            self._stop = True
            chan, self._chan = self._chan, None
            self._cond.notify_all()
        if chan is not None:
            chan.close()
        self._sender.join(2.0)

    @property
    def restarts(self) -> int:
        return max(0, self.attaches - 1)

    def lost_for(self, now: float) -> float | None:
        """Seconds the operator link has been silent (None: healthy, no front ever attached, or not
        supervised: a front in the core's own process cannot die apart from it)."""
        if self.last_beat is None or not self.supervise:
            return None
        age = now - self.last_beat
        return age if (age > 3 * BEAT_PERIOD_S or not self.up) else None

    def view(self, now: float) -> m.LinkView:
        age = None if self.last_beat is None else now - self.last_beat
        return m.LinkView(up=self.up, age_s=age, restarts=self.restarts)

    # --- the loop's outputs (never block) -----------------------------------------------------

    def publish(self, snap: m.Snapshot) -> None:
        with self._cond:
            self._snap = snap
            self._cond.notify()

    def answer(self, cmd: m.Command, o: m.Outcome) -> None:
        """Record the command with its outcome (exactly once) and queue the outcome for the front."""
        self.journal.record(
            "/command",
            {
                "name": type(cmd).__name__,
                "command": cmd,
                "ok": o.ok,
                "status": o.status,
                "message": o.message,
                "warnings": o.warnings,
                "applied": o.applied,
                "superseded": o.superseded,
            },
        )
        self._queue(o)

    def push(self, msg: m.PageNotice | m.SessionClosed | m.AlertMsg) -> None:
        """Queue a message for this peer (never blocks)."""
        self._queue(msg)

    def _queue(self, msg: m.Outcome | m.PageNotice | m.SessionClosed | m.AlertMsg) -> None:
        with self._cond:
            if self._chan is None:
                return
            if len(self._pending) == self._pending.maxlen:
                self.dropped_outcomes += 1
            self._pending.append(msg)
            self._cond.notify()

    # --- threads -----------------------------------------------------------------------------

    def _send_loop(self) -> None:
        while True:
            with self._cond:
                while not self._stop and not self._pending and self._snap is None:
                    self._cond.wait()
                if self._stop:
                    return
                outs = list(self._pending)
                self._pending.clear()
                snap, self._snap = self._snap, None
                chan = self._chan
            if chan is None or chan.closed:
                continue  # nobody to tell: outcomes of a front that went away are moot
            try:
                # The snapshot first: when the front gets a command's outcome, it already has the
                # state of the tick that applied it (read-your-writes for the API).
                if snap is not None and not chan.send(m.encode(m.SnapshotMsg(snapshot=snap)), timeout_s=0.0):
                    self.dropped_snapshots += 1
                for o in outs:
                    if not chan.send(m.encode(o), timeout_s=self.outcome_timeout_s):
                        self.dropped_outcomes += 1
            except ChannelClosed:
                pass

    def _read_loop(self, chan: Channel, gen: int) -> None:
        try:
            while True:
                data = chan.recv()
                if data is None:
                    continue
                try:
                    msg = m.decode_front(data)
                except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                    self.malformed += 1
                    if self.malformed in (1, 10, 100) or self.malformed % 1000 == 0:
                        log.warning("malformed channel message (%d so far): %s", self.malformed, exc)
                    continue
                self._handle(msg, gen)
        except ChannelClosed:
            pass
        finally:
            with self._cond:
                current = gen == self._gen
            if current:
                self.up = False
                if self.peer == 1:
                    self.mission = None  # missions run in the front: gone with it
                self.sessions.close_peer(self.peer)
                self.journal.warn(
                    "operator link: the web front went away"
                    if self.peer == 1
                    else "the teleop gateway went away: its sessions ended"
                )

    def _handle(self, msg: m.Message, gen: int) -> None:
        now = time.monotonic()
        if isinstance(msg, m.Beat):
            self.last_beat = now
            return
        if isinstance(msg, m.Hello):
            self.front_pid = msg.pid
            self.last_beat = now
            self.up = True
            chan = self._chan
            if chan is not None:
                welcome = msgspec.structs.replace(self._welcome(), id_base=self.id_base)
                chan.send(m.encode(welcome), timeout_s=1.0)
                for a in self.alert_history():  # the core's alert list, for the new process's mirror
                    self.push(m.AlertMsg(alert=a))
            self.hello.set()
            return
        if isinstance(msg, m.MissionUpdate):
            self.last_beat = now
            if msg.mission != self.mission:
                self.mission = msg.mission
                self.journal.record("/mission", {"mission": msg.mission})
            return
        if isinstance(msg, m.Notice):
            self.last_beat = now
            self.journal.say(msg.severity, msg.text[:500])
            return
        if isinstance(msg, m.PageNotice):
            self.last_beat = now
            self.route_notice(msg)
            return
        if isinstance(msg, m.Ready):
            self.last_beat = now
            self.peer_priority = msg.priority
            self.ready.set()
            return
        assert isinstance(msg, m.Command)
        self.last_beat = now  # any message proves the front alive
        if isinstance(msg, m.Kill):
            # who killed: the session of the key it came with (a console page's), else its principal
            sid = self.sessions.resolve(msg.key) or (msg.session if self.sessions.exists(msg.session) else 0)
            who = self.sessions.who(sid) if sid else "an unnamed principal"
            if self.controller.kill(f"{msg.reason}; by {who}"):
                self.journal.warn(f"KILL: motors stopped ({msg.reason}; by {who})")
                self.answer(msg, m.Outcome(id=msg.id, ok=True, message="killed: motors stopped"))
            else:  # a second copy (the console sends each kill two ways): one kill, one record
                self.answer(msg, m.Outcome(id=msg.id, ok=True, message="killed already: motors stopped"))
            return
        if msg.stream and msg.received and now - msg.received > self.sessions.deadman_s:
            # a frame that waited (a stopped or starved web process, a full socket): it proves no
            # operator alive now, ends no hold and is never applied
            self.answer(
                msg,
                m.Outcome(
                    id=msg.id,
                    ok=False,
                    status=409,
                    message=f"stale: received {now - msg.received:.2f} s ago, older than the deadman time "
                    f"({self.sessions.deadman_s:.2f} s); not applied",
                    refusal=m.Refusal(kind="stale"),
                ),
            )
            return
        if isinstance(msg, m.SESSION_OPS):
            self.answer(msg, self._session_op(msg))
            return
        if isinstance(msg, m.Target) and not isinstance(msg, m.TeleopBeat):
            # The authority before the latest-wins slot: a target refused now must not take another's
            # place (the loop checks again, the resume gate included, when it applies).
            try:
                prot = self.protection_now()
                authority.check(
                    msg,
                    self.sessions,
                    prot,
                    self.protection_reason() if prot else "",
                    gate=False,
                    by=self.protection_by(),
                )
            except authority.Refused as exc:
                self.answer(
                    msg,
                    m.Outcome(id=msg.id, ok=False, status=exc.status, message=str(exc), refusal=exc.refusal),
                )
                return
        if isinstance(msg, m.Target):
            # Only a frame the core may apply proves the holder alive: not one of a stream waiting to
            # resume, nor one sent while a protection holds the robot (its deadman rests meanwhile).
            if (
                msg.stream
                and _finite(msg)
                and not self.sessions.gated(msg.session)
                and not self.protection_now()
            ):
                self.sessions.feed(msg.session, msg.received or now)
            old = self.inbox.put_target(msg)
            if old is not None:
                self.route_answer(old, superseded(old))
            return
        if not self.inbox.put_command(msg):
            self.answer(
                msg, m.Outcome(id=msg.id, ok=False, status=503, message="command queue full: not applied")
            )

    def _session_op(self, msg: m.Command) -> m.Outcome:
        s = self.sessions
        if isinstance(msg, m.OpenSession):
            if msg.role == "mission":
                why = self.open_mission_refusal(msg.session)
                if why is not None:
                    return m.Outcome(id=msg.id, ok=False, status=409, message=why[0], refusal=why[1])
            sid = s.open(msg.label, msg.role, peer=self.peer, on_behalf=msg.session)
            key = s.issue_key(sid) if msg.key else None
            return m.Outcome(id=msg.id, ok=True, applied=m.Applied(session=sid, holder=s.holder, key=key))
        if isinstance(msg, m.ResolveKey):
            return m.Outcome(id=msg.id, ok=True, applied=m.Applied(session=s.resolve(msg.key)))
        if isinstance(msg, m.CloseSession):
            s.close(msg.session, release=msg.release)
            return m.Outcome(id=msg.id, ok=True, applied=m.Applied(holder=s.holder))
        if isinstance(msg, m.Resume):
            try:
                authority.resume(s, msg.session, self.protection_now())
            except authority.Refused as exc:
                return m.Outcome(
                    id=msg.id, ok=False, status=exc.status, message=str(exc), refusal=exc.refusal
                )
            return m.Outcome(id=msg.id, ok=True, message="resumed", applied=m.Applied(session=msg.session))
        if isinstance(msg, m.ReleaseControl):
            if not s.release(msg.session):
                return m.Outcome(
                    id=msg.id, ok=False, status=409, message=f"{s.who(msg.session)} does not hold control",
                    refusal=m.Refusal(kind="control", by=s.holder, by_label=s.label(s.holder) if s.holder else ""),
                )  # fmt: skip
            return m.Outcome(
                id=msg.id, ok=True, message="control released: nobody holds it", applied=m.Applied(holder=0)
            )
        try:
            s.take(msg.session)
        except (KeyError, PermissionError) as exc:
            return m.Outcome(
                id=msg.id,
                ok=False,
                status=409,
                message=str(exc).strip("'"),
                refusal=m.Refusal(kind="principal"),
            )
        return m.Outcome(id=msg.id, ok=True, message=s.describe(), applied=m.Applied(holder=s.holder))

    def protection_now(self) -> str:
        """The protection in force (the supervisor's, and the kill latch read now)."""
        return self.protection() or ("killed" if self.controller.kill_switch.latched else "")

    def open_mission_refusal(self, starter: int) -> tuple[str, m.Refusal] | None:
        """Why principal ``starter`` may not start a mission now (None: it may). A mission never
        starts into a protection: it is refused with the protection's name."""
        prot = self.protection_now()
        if prot:
            return (
                f"{prot} is in force: a mission never starts into it ({self.protection_reason()})",
                authority.caused_by(prot, self.protection_by()),
            )
        why = self.sessions.may_command(starter)
        if why is not None:
            h = self.sessions.holder
            return why, m.Refusal(kind="control", by=h, by_label=self.sessions.label(h) if h else "")
        return None
