"""Operator sessions as one web process sees them: the pages whose socket is here, the connections
that joined a session by its key, and the key lookups.

A console page's session socket (``/ws/teleop?client=console``) may be in the teleop gateway while
its 3D view and clicks arrive at the front, so nothing here is the truth: the flight core's
:class:`~pliant.server.sessions.Sessions` holds the sessions and their keys. This process asks the
core which session a key belongs to (:meth:`PageSessions.resolve`, one channel round trip), is told
when a session ends (a :class:`~pliant.server.messages.SessionClosed` from the core, whichever process
held the socket) and sends a page notice through the core to whichever process holds that page's
socket (:meth:`PageSessions.push`).

Lives on this process's event loop: the link's callbacks (its reader thread) hop onto it.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable
from typing import Any

import msgspec

from pliant.server import messages as m
from pliant.web.link import CoreLink

log = logging.getLogger("pliant.front")

#: session ids closed lately, remembered so that a connection joining one just after its end
#: ends at once (ids are never reused, so this only has to outlast a key lookup's round trip)
RECENTLY_CLOSED = 4096


class PageSessions:
    def __init__(self, link: CoreLink, loop: asyncio.AbstractEventLoop) -> None:
        self._link = link
        self._sockets: dict[int, Callable[[dict[str, Any]], None]] = {}
        self._joined: dict[int, list[asyncio.Event]] = {}
        self._gone: deque[int] = deque(maxlen=RECENTLY_CLOSED)
        self._gone_set: set[int] = set()

        def hop(fn: Callable[..., None]) -> Callable[..., None]:
            """``fn`` run on this process's event loop (the link calls from its reader thread)."""

            def call(*a: Any) -> None:
                loop.call_soon_threadsafe(fn, *a)

            return call

        link.on_page_notice.append(hop(self._deliver))
        link.on_session_closed.append(hop(self._closed))
        link.on_close.append(hop(self.end_all))

    # --- the page sockets in this process ------------------------------------------------------

    def register(self, session: int, push: Callable[[dict[str, Any]], None]) -> None:
        """``session``'s page socket is in this process; ``push`` sends it a message."""
        self._sockets[session] = push

    def unregister(self, session: int) -> None:
        self._sockets.pop(session, None)

    def push(self, session: int, note: m.PageNote) -> None:
        """Tell ``session``'s page something (a refusal the 3D view's proxy made), through the core
        to whichever web process holds that page's socket."""
        self._link.send(m.PageNotice(session=session, note=note))

    def _deliver(self, n: m.PageNotice) -> None:
        push = self._sockets.get(n.session)
        if push is None:
            return
        try:
            push({"notice": msgspec.to_builtins(n.note)})
        except Exception:  # noqa: BLE001 - a closing socket
            log.debug("page notice for session %d not delivered", n.session)

    # --- joining a session by its key ----------------------------------------------------------

    async def resolve(self, key: str | None) -> int:
        """The open session ``key`` belongs to (0: none, ended, or the core did not answer)."""
        if not key:
            return 0
        o = await self._link.call(m.ResolveKey, key=key[:100])
        return int(o.applied.session or 0) if o.ok else 0

    def attach(self, session: int) -> asyncio.Event:
        """A connection joining ``session``; the event is set when the session ends."""
        ev = asyncio.Event()
        if session in self._gone_set or self._link.closed.is_set():
            ev.set()
        else:
            self._joined.setdefault(session, []).append(ev)
        return ev

    def detach(self, session: int, ev: asyncio.Event) -> None:
        evs = self._joined.get(session)
        if evs is not None and ev in evs:
            evs.remove(ev)
            if not evs:
                del self._joined[session]

    def _closed(self, session: int) -> None:
        if len(self._gone) == self._gone.maxlen:
            self._gone_set.discard(self._gone[0])
        self._gone.append(session)
        self._gone_set.add(session)
        self._sockets.pop(session, None)
        for ev in self._joined.pop(session, []):
            ev.set()

    def end_all(self) -> None:
        """The core went away: every joined connection ends."""
        for sid in list(self._joined):
            self._closed(sid)
