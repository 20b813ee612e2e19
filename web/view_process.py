"""The 3D view in a process of its own: ``python -m pliant.web.view_process --fd N``.

viser serialises and compresses every scene message once per browser (its per-client message
producer) on its own thread. In the web front that thread took more of the interpreter than the
front's event loop did (a profile under the bench's load: viser's thread 40 % of the front's samples,
the event loop 23 %), and every millisecond it held the interpreter lock was a millisecond the
operator's requests waited. Here it has an interpreter, and a CPU, of its own.

The front stays the only door: the browser reaches viser through the front's authenticating proxy
(``/viser``, which checks the credential, names the connection's role and session and drops the
frames a viewer may not send), and the view's gizmo drags come back to the front as commands of the
front's own UI principal, so the flight core sees the same peer and the same sessions as before.
Between the two, one socket pair, framed (``!IB``: length, kind):

* front to view: ``S`` a snapshot (the core's JSON, at the view's rate), ``R`` a command's outcome,
  ``F`` a refusal for one session's browsers (the proxy dropped its frame), ``Q`` quit;
* view to front: ``H`` hello (viser's loopback port and the proxy's secret), ``U`` the view-only GUI
  elements (each browser's camera follow, reset view: the proxy passes their clicks from anybody),
  ``C`` a command (an end-effector target from a browser's gizmo).

The view exits when the front's end closes; the front starts it again if it dies (a new port and
secret: new browser connections go there, open ones see the 3D view reconnect).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from pliant.server import messages as m

log = logging.getLogger("pliant.view")

_HEAD = struct.Struct("!IB")
#: a frame's payload at most (a snapshot is ~10 kB; the bound keeps a confused peer from allocating GBs)
MAX_FRAME_BYTES = 8 << 20


def _send(sock: socket.socket, lock: threading.Lock, kind: bytes, payload: bytes) -> None:
    with lock:
        sock.sendall(_HEAD.pack(len(payload), kind[0]) + payload)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise EOFError("the other end closed")
        buf += chunk
    return bytes(buf)


def _recv(sock: socket.socket) -> tuple[bytes, bytes]:
    n, kind = _HEAD.unpack(_recv_exact(sock, _HEAD.size))
    if n > MAX_FRAME_BYTES:
        raise EOFError(f"frame of {n} bytes: the other end is confused")
    return bytes([kind]), _recv_exact(sock, n)


# --- the front's side ------------------------------------------------------------------------


class ViewProcess:
    """The front's handle on the 3D view's process: what the proxy needs (``port``, ``proxy_secret``,
    ``view_uuids``, :meth:`refused`), the snapshots it forwards, the commands it carries out."""

    RATE_HZ = 20.0  # the view's refresh (web/ui.py draws at this rate)

    def __init__(
        self,
        commands: Any,
        latest_json: Callable[[], tuple[int, bytes] | None],
        params_path: str = "",
        port: int = 0,
        start_timeout_s: float = 60.0,
    ) -> None:
        """``commands``: the front's commands of its UI origin (``.sync.set_ee_target``);
        ``latest_json()``: the newest snapshot's (seq, JSON) or None before the first."""
        self.commands = commands
        self.latest_json = latest_json
        self.params_path = params_path
        self.want_port = port
        self.start_timeout_s = start_timeout_s
        self.port = 0
        self.proxy_secret = ""
        self.view_uuids: frozenset[str] = frozenset()
        self.restarts = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()  # one writer at a time on the socket
        self._sock: socket.socket | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._ready = threading.Event()
        self._spawn()
        self._thread = threading.Thread(target=self._supervise, name="pliant-view-link", daemon=True)
        self._thread.start()
        if not self._ready.wait(start_timeout_s):
            self.stop()
            raise RuntimeError("the 3D view's process did not start")

    def _spawn(self) -> None:
        ours, theirs = socket.socketpair()
        argv = [sys.executable, "-m", "pliant.web.view_process", "--fd", str(theirs.fileno())]
        if self.params_path:
            argv += ["--params", self.params_path]
        if self.want_port and not self.restarts:
            argv += ["--port", str(self.want_port)]
        # only its end of the pair: never the front's listening socket or its channel to the core
        self._proc = subprocess.Popen(argv, pass_fds=(theirs.fileno(),), close_fds=True)
        theirs.close()
        self._sock = ours

    def _supervise(self) -> None:
        while not self._stop.is_set():
            sock = self._sock
            assert sock is not None
            fwd = threading.Thread(target=self._forward, args=(sock,), name="pliant-view-fwd", daemon=True)
            fwd.start()
            try:
                self._read(sock)
            except (EOFError, OSError) as exc:
                if not self._stop.is_set():
                    log.warning("the 3D view's process went away (%s): starting it again", exc)
            with contextlib.suppress(OSError):
                sock.close()
            self.port, self.proxy_secret, self.view_uuids = 0, "", frozenset()  # until the next hello
            if self._stop.is_set():
                return
            self._reap()
            self._stop.wait(1.0)  # a back-off: a view that dies at once does not spin
            if self._stop.is_set():
                return
            self.restarts += 1
            self._spawn()

    def _read(self, sock: socket.socket) -> None:
        while True:
            kind, data = _recv(sock)
            if kind == b"H":
                hello = json.loads(data)
                self.port, self.proxy_secret = int(hello["port"]), str(hello["secret"])
                self._ready.set()
            elif kind == b"U":
                self.view_uuids = frozenset(json.loads(data))
            elif kind == b"C":
                req = json.loads(data)
                threading.Thread(
                    target=self._command, args=(sock, req), name="pliant-view-cmd", daemon=True
                ).start()

    def _command(self, sock: socket.socket, req: dict[str, Any]) -> None:
        from pliant.web.commands import CommandError

        out: dict[str, Any] = {"id": req["id"]}
        try:
            p = req["p_WE"]
            if not (isinstance(p, list) and len(p) == 3 and all(isinstance(x, (int, float)) for x in p)):
                raise CommandError("the 3D view sent a malformed target")
            res = self.commands.sync.set_ee_target(
                tuple(float(x) for x in p), str(req.get("mode", "auto")), session=int(req.get("session", 0))
            )
            out.update(ok=True, warnings=list(res.warnings))
        except CommandError as exc:
            out.update(ok=False, error=str(exc), status=exc.status)
        except Exception as exc:  # noqa: BLE001 - the view must hear an answer
            out.update(ok=False, error=f"the command failed: {exc}", status=500)
        with contextlib.suppress(OSError):
            _send(sock, self._lock, b"R", json.dumps(out).encode())

    def _forward(self, sock: socket.socket) -> None:
        """The newest snapshot at the view's rate (only a new one)."""
        period = 1.0 / self.RATE_HZ
        last = -1
        while not self._stop.is_set() and self._sock is sock:
            t0 = time.monotonic()
            try:
                cur = self.latest_json()
                if cur is not None and cur[0] != last:
                    last = cur[0]
                    _send(sock, self._lock, b"S", cur[1])
            except OSError:
                return
            except Exception:  # noqa: BLE001 - no state yet, or one bad snapshot
                pass
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def refused(self, session: int, why: str) -> None:
        """The proxy dropped a gizmo or GUI frame from a browser of ``session``: tell its browsers."""
        sock = self._sock
        if sock is None:
            return
        with contextlib.suppress(OSError):
            _send(sock, self._lock, b"F", json.dumps({"session": session, "why": why}).encode())

    @property
    def pid(self) -> int:
        return self._proc.pid if self._proc is not None else 0

    def _reap(self) -> None:
        p = self._proc
        if p is None:
            return
        try:
            p.wait(2.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(2.0)

    def stop(self) -> None:
        self._stop.set()
        sock = self._sock
        if sock is not None:
            with contextlib.suppress(OSError):
                _send(sock, self._lock, b"Q", b"")
        self._reap()
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()
        if threading.current_thread() is not self._thread and self._thread.is_alive():
            self._thread.join(3.0)


# --- the view's side -------------------------------------------------------------------------


class _BridgeLink:
    """What the view needs of a link: the newest snapshot the front forwarded."""

    def __init__(self) -> None:
        self._snap: m.Snapshot | None = None

    def snapshot(self) -> m.Snapshot:
        s = self._snap
        if s is None:
            from pliant.web.link import CoreUnavailable

            raise CoreUnavailable("no state from the web front yet")
        return s


class _BridgeCommands:
    """The view's commands: carried out by the front (its UI principal), answered here."""

    def __init__(self, sock: socket.socket, lock: threading.Lock) -> None:
        self._sock = sock
        self._lock = lock
        self._ids = iter(range(1, 1 << 62))
        self._waiting: dict[int, tuple[threading.Event, list[dict[str, Any]]]] = {}
        self.sync = self

    def set_ee_target(self, p_WE: Any, mode: str = "auto", session: int = 0) -> Any:
        from pliant.web.commands import CommandError, CommandResult

        k = next(self._ids)
        ev, box = threading.Event(), list[dict[str, Any]]()
        self._waiting[k] = (ev, box)
        req = {"id": k, "p_WE": [float(x) for x in p_WE], "mode": mode, "session": session}
        try:
            _send(self._sock, self._lock, b"C", json.dumps(req).encode())
            if not ev.wait(10.0):
                raise CommandError("the web front did not answer the 3D view's command", 503)
        finally:
            self._waiting.pop(k, None)
        out = box[0]
        if not out.get("ok"):
            raise CommandError(str(out.get("error", "refused")), int(out.get("status", 409)))
        return CommandResult(warnings=list(out.get("warnings", [])))

    def answered(self, out: dict[str, Any]) -> None:
        w = self._waiting.get(int(out.get("id", 0)))
        if w is not None:
            w[1].append(out)
            w[0].set()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pliant.web.view_process")
    ap.add_argument("--fd", type=int, required=True, help="its end of the socket pair to the web front")
    ap.add_argument("--params", default="", help="the parameter file (default: the built-in parameters)")
    ap.add_argument("--port", type=int, default=0, help="viser's loopback port (0: any free port)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    import asyncio

    from pliant.control.params import default_params, load_params
    from pliant.web.ui import OperatorUI

    # The front decides when its view ends (its end of the pair closes, or it says Q): a SIGTERM or
    # SIGINT sent to the whole process group must not kill the view first, for the front to start again.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Below the front (which the operator's requests wait on), at the ordinary priority: the
    # front's own nice (-3) is inherited, and lowering one's own priority needs no privilege.
    with contextlib.suppress(OSError):
        if os.getpriority(os.PRIO_PROCESS, 0) < 0:
            os.setpriority(os.PRIO_PROCESS, 0, 0)
    sock = socket.socket(fileno=a.fd)
    lock = threading.Lock()
    params = load_params(a.params) if a.params else default_params()
    link = _BridgeLink()
    commands = _BridgeCommands(sock, lock)
    try:
        while link._snap is None:  # the first snapshot before the first frame is drawn
            kind, data = _recv(sock)
            if kind == b"S":
                link._snap = m.snapshot_from_json(data)
            elif kind == b"Q":
                return 0
    except (EOFError, OSError):
        return 0
    ui = OperatorUI(commands, link, params, None, asyncio.new_event_loop(), port=a.port, panels=False)  # type: ignore[arg-type]
    _send(sock, lock, b"H", json.dumps({"port": ui.port, "secret": ui.proxy_secret}).encode())
    shown: frozenset[str] = frozenset()
    gc.collect()
    gc.freeze()  # the start-up heap out of the collector's reach (as in the front)
    try:
        while True:
            if ui.view_uuids != shown:
                shown = ui.view_uuids
                _send(sock, lock, b"U", json.dumps(sorted(shown)).encode())
            if not select.select([sock], [], [], 0.1)[0]:
                continue
            kind, data = _recv(sock)  # a whole frame: the front writes each in one sendall
            if kind == b"S":
                link._snap = m.snapshot_from_json(data)
            elif kind == b"R":
                commands.answered(json.loads(data))
            elif kind == b"F":
                f = json.loads(data)
                ui.refused(int(f["session"]), str(f["why"]))
            elif kind == b"Q":
                break
    except (EOFError, OSError):
        pass  # the front went away: so does its view
    finally:
        ui.stop()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
