"""The one channel between the flight core and the web front: a SOCK_SEQPACKET Unix socket pair.

Why this mechanism (measured in ``make bench``, "channel"):

* ``socketpair(AF_UNIX, SOCK_SEQPACKET)`` keeps message boundaries, is reliable and ordered, and
  has no name in the filesystem or the network: the core creates the pair and the front inherits
  its end, so no other process can connect (nothing listens);
* one message per ``send``, atomic, so any thread may send without a lock;
* a full buffer never blocks the control loop: the loop never touches the socket (the core's sender
  thread does), snapshots are sent without blocking and dropped when the front is not reading
  (latest wins), and outcomes wait with a timeout.

Messages are :mod:`pliant.server.messages` records encoded as MessagePack.
"""

from __future__ import annotations

import contextlib
import errno
import select
import socket
import time

#: largest message either side accepts (a snapshot is ~3 KB; the front's settings ~4 KB)
MAX_MESSAGE_BYTES = 256 * 1024


class ChannelClosed(ConnectionError):
    """The other side closed the channel (its process exited)."""


class Channel:
    """One end of the channel. ``recv`` is for one reader thread; ``send`` is safe from any thread."""

    def __init__(self, sock: socket.socket) -> None:
        if sock.type != socket.SOCK_SEQPACKET:
            raise ValueError("the channel needs a SOCK_SEQPACKET socket")
        sock.setblocking(True)
        self.sock = sock
        self.sent = 0
        self.dropped = 0
        self._closed = False

    @classmethod
    def pair(cls) -> tuple[Channel, Channel]:
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        return cls(a), cls(b)

    @classmethod
    def from_fd(cls, fd: int) -> Channel:
        return cls(socket.socket(fileno=fd))

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def closed(self) -> bool:
        return self._closed

    def send(self, data: bytes, timeout_s: float | None = 0.0) -> bool:
        """Send one message. ``timeout_s`` 0: never block (False if the buffer is full); None: block;
        otherwise wait up to that long. Raises :class:`ChannelClosed` when the peer is gone."""
        if len(data) > MAX_MESSAGE_BYTES:
            raise ValueError(f"channel message of {len(data)} bytes over {MAX_MESSAGE_BYTES}")
        t_end = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            try:
                self.sock.send(data, socket.MSG_DONTWAIT)
                self.sent += 1
                return True
            except BlockingIOError:
                pass
            except (BrokenPipeError, ConnectionResetError, OSError) as exc:
                if isinstance(exc, OSError) and exc.errno not in (errno.EPIPE, errno.ECONNRESET, errno.EBADF,
                                                                  errno.ENOTCONN):  # fmt: skip
                    raise
                self._closed = True
                raise ChannelClosed("channel closed by the other side") from None
            if t_end is not None:
                left = t_end - time.monotonic()
                if left <= 0:
                    self.dropped += 1
                    return False
            else:
                left = None
            try:
                select.select([], [self.sock], [], left)
            except (OSError, ValueError):
                self._closed = True
                raise ChannelClosed("channel closed") from None

    def recv(self, timeout_s: float | None = None) -> bytes | None:
        """The next message, or None on timeout. Raises :class:`ChannelClosed` at end of stream."""
        if timeout_s is not None:
            try:
                r, _, _ = select.select([self.sock], [], [], timeout_s)
            except (OSError, ValueError):
                self._closed = True
                raise ChannelClosed("channel closed") from None
            if not r:
                return None
        try:
            data = self.sock.recv(MAX_MESSAGE_BYTES)
        except (ConnectionResetError, OSError):
            self._closed = True
            raise ChannelClosed("channel closed") from None
        if not data:
            self._closed = True
            raise ChannelClosed("channel closed by the other side")
        return data

    def close(self) -> None:
        self._closed = True
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            self.sock.close()
