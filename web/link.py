"""The web front's end of the channel to the flight core: commands with outcomes, and the latest
snapshot. The front holds no robot state: everything it shows comes from :meth:`CoreLink.snapshot`
and every change goes out as a command.

Every command gets an id and a deadline (``time.monotonic()`` + its timeout). The core never applies
a command after its deadline; the caller waits a little longer (``GRACE_S``) for the core's
outcome and, if none comes, reports that the core did not answer and that the command will not be
applied after its deadline.

The heartbeat (:class:`~pliant.server.messages.Beat`, every 0.1 s) is sent from the front's event
loop, so a stalled event loop is an operator-link loss to the core, as a dead process is.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import itertools
import logging
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec

from pliant import __version__
from pliant.server import messages as m
from pliant.server.channel import Channel, ChannelClosed
from pliant.web.alerts import AlertMirror

log = logging.getLogger("pliant.front")

GRACE_S = 0.5
BEAT_S = 0.1


class CoreUnavailable(ConnectionError):
    """The flight core's channel is closed."""


class CoreLink:
    def __init__(self, chan: Channel) -> None:
        self.chan = chan
        self._ids = itertools.count(1)
        self._pending: dict[int, concurrent.futures.Future[m.Outcome]] = {}
        self._plock = threading.Lock()
        self._snap: m.Snapshot | None = None
        self._snap_json: tuple[int, bytes] = (-1, b"")
        self._snap_cond = threading.Condition()
        self.welcome: m.Welcome | None = None
        self._welcome_ev = threading.Event()
        self.closed = threading.Event()
        self.on_close: list[Callable[[], None]] = []
        #: called on the reader thread: a notice for a session's page, a session that ended
        self.on_page_notice: list[Callable[[m.PageNotice], None]] = []
        self.on_session_closed: list[Callable[[int], None]] = []
        #: the core's alerts, mirrored (the core sends its list after the welcome, then each change)
        self.alerts = AlertMirror()
        self.malformed = 0
        self.priority = "normal priority"  # what this web process got from the OS (told with Ready)
        self._reader = threading.Thread(target=self._read, name="pliant-front-reader", daemon=True)

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self, timeout_s: float = 10.0) -> m.Welcome:
        """Say hello and wait for the core's welcome (its settings and tokens)."""
        self._reader.start()
        self.chan.send(m.encode(m.Hello(pid=os.getpid(), version=__version__)), timeout_s=timeout_s)
        if not self._welcome_ev.wait(timeout_s) or self.welcome is None:
            raise CoreUnavailable("the flight core did not answer the web front's hello")
        return self.welcome

    def ready(self) -> None:
        self.send(m.Ready(pid=os.getpid(), priority=self.priority))

    async def beat_forever(self) -> None:
        """The heartbeat, from the event loop it proves alive. A stalled event loop is logged (the
        core holds the robot after ``operator_hold_s`` of silence)."""
        last = time.monotonic()
        self.worst_loop_lag_s = 0.0
        while not self.closed.is_set():
            if not self.send(m.Beat(t=time.monotonic())):
                log.warning("heartbeat not sent: the channel to the flight core is full")
            await asyncio.sleep(BEAT_S)
            now = time.monotonic()
            lag = now - last - BEAT_S
            last = now
            if lag > self.worst_loop_lag_s:
                self.worst_loop_lag_s = lag
            if lag > 0.3:
                log.warning("the web front's event loop stalled for %.2f s", lag)

    def close(self) -> None:
        self.chan.close()
        self.closed.set()

    @property
    def up(self) -> bool:
        return not self.closed.is_set()

    # --- snapshots ---------------------------------------------------------------------------

    def snapshot(self) -> m.Snapshot:
        s = self._snap
        if s is None:
            raise CoreUnavailable("no state from the flight core yet")
        return s

    def snapshot_json(self) -> bytes:
        """The latest snapshot as JSON, encoded once per snapshot and shared by every reader."""
        s = self.snapshot()
        seq, data = self._snap_json
        if seq != s.seq:
            data = m.snapshot_json(s)
            self._snap_json = (s.seq, data)
        return data

    def wait_snapshot(self, after_seq: int, timeout: float = 1.0) -> m.Snapshot:
        with self._snap_cond:
            self._snap_cond.wait_for(lambda: self._snap is not None and self._snap.seq > after_seq, timeout)
        return self.snapshot()

    # --- commands ----------------------------------------------------------------------------

    def next_id(self) -> int:
        return next(self._ids)

    def send(self, msg: m.Message) -> bool:
        """Send without ever blocking the caller (an event loop); False if the core is not reading."""
        if self.closed.is_set():
            return False
        try:
            return self.chan.send(m.encode(msg), timeout_s=0.0)
        except ChannelClosed:
            self._closed()
            return False

    def submit(
        self, cls: type[m.Command], timeout_s: float = 2.0, **fields: Any
    ) -> tuple[m.Command, concurrent.futures.Future[m.Outcome]]:
        """Build and send command ``cls(**fields)``; the future resolves to its outcome."""
        cid = self.next_id()
        fut: concurrent.futures.Future[m.Outcome] = concurrent.futures.Future()
        cmd = cls(id=cid, deadline=time.monotonic() + timeout_s, **fields)
        with self._plock:
            self._pending[cid] = fut
        if self.closed.is_set():
            fut.set_result(_unavailable(cid, "the flight core is not connected"))
        elif not self.send(cmd):
            with self._plock:
                self._pending.pop(cid, None)
            fut.set_result(_unavailable(cid, "the flight core is not reading commands (channel full)"))
        return cmd, fut

    def _timed_out(self, cmd: m.Command, timeout_s: float) -> m.Outcome:
        with self._plock:
            self._pending.pop(cmd.id, None)
        return m.Outcome(
            id=cmd.id,
            ok=False,
            status=503,
            message=f"the flight core did not answer within {timeout_s:.1f} s; the command is never applied "
            "after its deadline",
        )

    async def call(self, cls: type[m.Command], timeout_s: float = 2.0, **fields: Any) -> m.Outcome:
        cmd, fut = self.submit(cls, timeout_s, **fields)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout_s + GRACE_S)
        except TimeoutError:
            return self._timed_out(cmd, timeout_s)

    def call_sync(self, cls: type[m.Command], timeout_s: float = 2.0, **fields: Any) -> m.Outcome:
        """For threads (viser's callbacks); never call it on the event loop."""
        cmd, fut = self.submit(cls, timeout_s, **fields)
        try:
            return fut.result(timeout_s + GRACE_S)
        except concurrent.futures.TimeoutError:
            return self._timed_out(cmd, timeout_s)

    # --- the reader --------------------------------------------------------------------------

    def _read(self) -> None:
        try:
            while True:
                data = self.chan.recv()
                if data is None:
                    continue
                try:
                    msg = m.decode_core(data)
                except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                    self.malformed += 1
                    log.warning("malformed message from the core: %s", exc)
                    continue
                if isinstance(msg, m.SnapshotMsg):
                    self._snap = msg.snapshot
                    with self._snap_cond:
                        self._snap_cond.notify_all()
                elif isinstance(msg, m.Outcome):
                    with self._plock:
                        fut = self._pending.pop(msg.id, None)
                    if fut is not None and not fut.done():
                        fut.set_result(msg)
                elif isinstance(msg, m.AlertMsg):
                    self.alerts.put(msg.alert)
                elif isinstance(msg, m.SessionClosed):
                    _each(self.on_session_closed, msg.session)
                elif isinstance(msg, m.PageNotice):
                    _each(self.on_page_notice, msg)
                elif isinstance(msg, m.Welcome):
                    self._ids = itertools.count(msg.id_base + 1)  # this process's id range
                    self.welcome = msg
                    self._welcome_ev.set()
        except ChannelClosed:
            pass
        finally:
            self._closed()

    def _closed(self) -> None:
        if self.closed.is_set():
            return
        self.closed.set()
        with self._plock:
            pending, self._pending = self._pending, {}
        for cid, fut in pending.items():
            if not fut.done():
                fut.set_result(_unavailable(cid, "the flight core went away before answering"))
        for cb in list(self.on_close):
            try:
                cb()
            except Exception:  # noqa: BLE001
                log.exception("on_close callback failed")


def _each(callbacks: list[Callable[[Any], None]], arg: Any) -> None:
    for cb in list(callbacks):
        try:
            cb(arg)
        except Exception:  # noqa: BLE001 - one consumer's bug must not stop the reader
            log.exception("channel callback failed")


def _unavailable(cid: int, why: str) -> m.Outcome:
    return m.Outcome(id=cid, ok=False, status=503, message=f"not applied: {why}")
