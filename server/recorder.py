"""Flight records: every run writes MCAP files (readable in Foxglove) with the state snapshots, every
command with its outcome, warnings, safety transitions and the parameters.

Messages are JSON (``message_encoding="json"`` with a JSON schema per topic). The control loop only
hands an immutable record to a bounded queue (:meth:`FlightRecorder.record` never blocks and never
encodes); one writer thread encodes and writes. When the queue is full the record is dropped and
counted (the status shows it). The file is written unchunked and flushed every ``flush_s`` (0.5 s),
so a crash or a ``kill -9`` loses at most the last half second; a clean stop also writes MCAP's
summary and index.

Bounded on disk: a file that reaches ``file_max_bytes`` is closed and the run continues in the next
(``pliant-…-002.mcap``), and whenever the directory's records exceed ``dir_max_bytes`` the oldest
other records are deleted, each with a warning saying which and why. No secret is ever written: the
settings are recorded without the tokens.

**A write that fails is told once** (a full disk, a read-only remount, the directory or the file
removed: the last is found by the file's link count, as writes to a removed file still succeed): one
warning naming the directory, the error and the free space, and the recorder stops writing that
file (it stays readable up to its last whole message). From then on every record is dropped and
counted in ``dropped`` (with those written since the last successful flush, which the failure may
have lost), with no further log line. Every ``retry_s`` it tries to continue in a new part file,
the parameters at its head as in every file; when that works, one more warning says so and how
many records were dropped meanwhile. :meth:`FlightRecorder.room_s` estimates how many seconds of
flight record the directory still has room for (the take-off check in the loop uses it).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import shutil
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import msgspec

from pliant.server.messages import RecorderView

log = logging.getLogger("pliant.recorder")

TOPICS = {
    "/state": "pliant state snapshot (pliant.server.messages.Snapshot)",
    "/command": "an operator command: its message, and its outcome",
    "/warning": "a warning shown to the operator",
    "/safety": "a failsafe state transition",
    "/params": "the robot parameters and settings of this run (no secrets)",
    "/mission": "the running mission's progress and each step's outcome (from the web front)",
}


def _default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"cannot record {type(obj).__name__}")


_enc = msgspec.json.Encoder(enc_hook=_default)

#: MCAP's framing of one message record (opcode, length, channel, sequence, two times)
MESSAGE_OVERHEAD_BYTES = 31


def _open_file(path: Path) -> BinaryIO:
    return open(path, "wb")  # noqa: SIM115 - owned by the writer thread until close()


def free_bytes(directory: Path) -> int | None:
    """Free space on ``directory``'s filesystem for this user (None: the directory is gone)."""
    try:
        return shutil.disk_usage(directory).free
    except OSError:
        return None


def describe_free(directory: Path) -> str:
    free = free_bytes(directory)
    return "the directory is missing" if free is None else f"{free / 1e6:.1f} MB free"


class FlightRecorder:
    """Thread-safe: :meth:`record` from any thread; one writer thread owns the files."""

    def __init__(
        self,
        directory: str | Path,
        stem: str | None = None,
        flush_s: float = 0.5,
        max_queue: int = 4096,
        file_max_bytes: int = 256 * 1024 * 1024,
        dir_max_bytes: int = 2 * 1024 * 1024 * 1024,
        warn: Callable[[str], None] | None = None,
        retry_s: float = 1.0,
        open_file: Callable[[Path], BinaryIO] = _open_file,
    ) -> None:
        """``open_file``: how a record file is opened (tests give one whose disk fills up)."""
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.stem = stem or f"pliant-{time.strftime('%Y%m%d-%H%M%S')}"
        self.file_max_bytes = file_max_bytes
        self.dir_max_bytes = dir_max_bytes
        self._warn = warn or (lambda text: log.warning(text))
        self._flush_s = flush_s
        self._q: queue.Queue[tuple[str, int, Any] | None] = queue.Queue(maxsize=max_queue)
        self._closed = False
        self.written = 0
        self._dropped_queue = 0  # by record(): the queue was full
        self._dropped_write = 0  # by the writer thread: the disk refused them
        self.rate_hz = 0.0
        self.retry_s = retry_s
        self._open_file = open_file
        self.failure = ""  # why writing stopped ("" while writing)
        self.failures = 0  # how many times writing stopped (each told once)
        self._since_flush = 0  # records written since the last successful flush
        self._dropped_at_failure = 0
        self._state_bytes = 0.0  # a /state record's size on disk (running mean), for room_s
        self._run_bytes = 0  # bytes of this run's earlier files
        self.paths: list[Path] = []
        self._part = 0
        self._first: list[tuple[str, int, Any]] = []  # repeated at the head of every file (the params)
        try:
            self._open_next()
        except OSError as exc:  # a full or read-only disk at start: the same as in flight
            if not self.paths:
                self.paths.append(self.directory / f"{self.stem}.mcap")
            self._fail(exc)
        self._t = threading.Thread(target=self._run, name="pliant-recorder", daemon=True)
        self._t.start()

    @property
    def path(self) -> Path:
        return self.paths[-1]

    @property
    def dropped(self) -> int:
        """Records not written: the queue was full, or the disk refused them."""
        return self._dropped_queue + self._dropped_write

    def _open_next(self) -> None:
        from mcap.writer import Writer

        self._part += 1
        name = f"{self.stem}.mcap" if self._part == 1 else f"{self.stem}-{self._part:03d}.mcap"
        path = self.directory / name
        self._f = self._open_file(path)
        self.paths.append(path)
        self._w = Writer(self._f, use_chunking=False)
        self._w.start(profile="", library="pliant")
        self._channels: dict[str, int] = {}
        for topic, desc in TOPICS.items():
            sid = self._w.register_schema(
                name=topic.strip("/"),
                encoding="jsonschema",
                data=json.dumps({"type": "object", "description": desc}).encode(),
            )
            self._channels[topic] = self._w.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._f.flush()
        for topic, t, data in self._first:
            self._write(topic, t, data)

    def keep_at_head(self, topic: str, data: Any) -> None:
        """Record ``data`` now and again at the head of every later file of this run."""
        item = (topic, time.time_ns(), data)
        self._first.append(item)
        self.record(topic, data, item[1])

    def record(self, topic: str, data: Any, t_ns: int | None = None) -> bool:
        """Queue a message (a dict or a msgspec Struct, not modified afterwards). Never blocks; False
        (and counted) when the queue is full."""
        if self._closed:
            return False
        try:
            self._q.put_nowait((topic, time.time_ns() if t_ns is None else t_ns, data))
            return True
        except queue.Full:
            self._dropped_queue += 1
            return False

    def view(self) -> RecorderView:
        return RecorderView(
            path=str(self.path), written=self.written, dropped=self.dropped, rate_hz=self.rate_hz
        )

    def room_s(self, rate_hz: float, state_bytes: int) -> float | None:
        """Seconds of flight record (``/state`` at ``rate_hz``) the directory still has room for:
        the free space, or what is left under the directory's cap of this run's own files (the cap
        deletes older records, never this run's), whichever is less. ``state_bytes``: one state's
        encoded size, used until one has been written. None: no estimate (the directory is gone,
        then 0 is returned)."""
        free = free_bytes(self.directory)
        if free is None:
            return 0.0
        try:
            mine = self._run_bytes + os.fstat(self._f.fileno()).st_size
        except (OSError, ValueError, AttributeError):
            mine = self._run_bytes
        room = min(free, max(0, self.dir_max_bytes - mine))
        per = (self._state_bytes or state_bytes + MESSAGE_OVERHEAD_BYTES) * rate_hz
        return room / per if per > 0 else None

    def _write(self, topic: str, t: int, data: Any) -> None:
        payload = _enc.encode(data)
        self._w.add_message(self._channels[topic], log_time=t, publish_time=t, data=payload)
        if topic == "/state":
            n = len(payload) + MESSAGE_OVERHEAD_BYTES
            self._state_bytes = n if not self._state_bytes else 0.99 * self._state_bytes + 0.01 * n

    def _run(self) -> None:
        last_flush = time.monotonic()
        last_disk = 0.0
        last_retry = 0.0
        while True:
            try:
                item = self._q.get(timeout=self._flush_s)
            except queue.Empty:
                item = ()  # type: ignore[assignment]
            if item is None:
                break
            now = time.monotonic()
            if self.failure:
                if item:
                    self._dropped_write += 1
                if now - last_retry >= self.retry_s:
                    last_retry = now
                    self._resume()
                continue
            try:
                if item:
                    topic, t, data = item
                    self._write(topic, t, data)
                    self.written += 1
                    self._since_flush += 1
                if now - last_flush >= self._flush_s:
                    self._flush()
                    last_flush = now
                if self._f.tell() >= self.file_max_bytes:
                    self._finish_file()
                    self._run_bytes += self.path.stat().st_size
                    self._open_next()
                    self._enforce_cap()
                if now - last_disk >= 5.0:
                    last_disk = now
                    self._enforce_cap()
            except OSError as exc:  # the disk, not the record: told once, then dropped and counted
                self._fail(exc)
                last_retry = now
            except Exception:  # a record that cannot be encoded must not stop the recorder
                log.exception("flight record: write failed")
        if not self.failure:
            with contextlib.suppress(OSError):
                self._flush()

    def _flush(self) -> None:
        self._f.flush()
        if os.fstat(self._f.fileno()).st_nlink == 0:
            # writes to a removed file (or a file in a removed directory) succeed and go nowhere
            raise FileNotFoundError(f"{self.path.name} was removed")
        self._since_flush = 0

    def _fail(self, exc: OSError) -> None:
        """Writing stopped: abandon this file (readable up to its last whole message), count what
        it may have lost, and say so once."""
        self.failures += 1
        self.failure = exc.strerror or str(exc)
        self.written -= self._since_flush
        self._dropped_write += self._since_flush + 1
        self._since_flush = 0
        self._dropped_at_failure = self.dropped
        with contextlib.suppress(OSError, ValueError, AttributeError):
            self._f.close()
        with contextlib.suppress(OSError):
            self._run_bytes += self.path.stat().st_size
        self._warn(
            f"records: cannot write to {self.directory} ({self.failure}; {describe_free(self.directory)}): "
            "the flight record is not being written; records are dropped and counted "
            "(recorder.dropped) until writing works again, which is tried every "
            f"{self.retry_s:.0f} s"
        )

    def _resume(self) -> None:
        """Try to continue in a new part file; quietly give up until the next try if it fails."""
        part, n_paths = self._part, len(self.paths)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._open_next()
            self._flush()
        except OSError:
            with contextlib.suppress(OSError, ValueError):
                self._f.close()
            if len(self.paths) > n_paths:  # the new file was made: remove it, it holds a cut head
                with contextlib.suppress(OSError):
                    os.remove(self.paths.pop())
            self._part = part
            return
        lost = self.dropped - self._dropped_at_failure
        why = self.failure
        self.failure = ""
        self._warn(
            f"records: writing again to {self.path} ({why} before; {lost} more records dropped meanwhile, "
            f"{self.dropped} in all)"
        )

    def _finish_file(self) -> None:
        try:
            self._w.finish()
        finally:
            self._f.close()

    def _enforce_cap(self) -> None:
        """Delete the oldest records (never this run's open file) while the directory is over the cap."""
        files = sorted(self.directory.glob("pliant-*.mcap"), key=lambda p: (p.stat().st_mtime, p.name))
        files += sorted(self.directory.glob("pliant-*.tlog"), key=lambda p: p.stat().st_mtime)
        files.sort(key=lambda p: p.stat().st_mtime)
        total = sum(p.stat().st_size for p in files)
        for p in files:
            if total <= self.dir_max_bytes:
                break
            if p == self.path:
                continue
            size = p.stat().st_size
            try:
                os.remove(p)
            except OSError:
                continue
            total -= size
            self._warn(
                f"records: removed the oldest record {p.name} ({size / 1e6:.1f} MB) to keep "
                f"{self.directory} under its cap of {self.dir_max_bytes / 1e6:.0f} MB"
            )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        while True:  # the writer gets the stop marker even when the queue is full
            try:
                self._q.put(None, timeout=5)
                break
            except queue.Full:
                continue
        self._t.join(10)
        if not self.failure:
            try:
                self._finish_file()
            except OSError as exc:
                log.warning("flight record %s: could not finish it (%s)", self.path, exc.strerror or exc)
        log.info("flight record %s: %d messages, %d dropped", self.path, self.written, self.dropped)


class RecordError(ValueError):
    """The file is not a pliant flight record (not MCAP, or unreadable)."""


MCAP_MAGIC = b"\x89MCAP0\r\n"


def read_record(path: str | Path) -> list[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time_ns, message) of every message, in file order. Works on files cut short by a
    crash (no summary): it reads the records sequentially. Raises RecordError for a file that is
    not MCAP at all."""
    from mcap.exceptions import McapError
    from mcap.records import Channel as McapChannel
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader

    out = []
    channels: dict[int, str] = {}
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RecordError(f"cannot read {path}: {exc.strerror}") from None
    if head != MCAP_MAGIC:
        raise RecordError(f"{path} is not an MCAP file (no MCAP magic at its start)")
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, McapChannel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, McapMessage):
                    out.append((channels.get(rec.channel_id, "?"), rec.log_time, json.loads(rec.data)))
        except (McapError, EOFError, ValueError, json.JSONDecodeError, struct.error):
            pass  # a record cut by the crash: everything before it is kept
    return out


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, list | tuple) and len(v) <= 16 and all(not isinstance(e, dict | list) for e in v):
            for i, e in enumerate(v):
                out[f"{key}[{i}]"] = e
        else:
            out[key] = json.dumps(v) if isinstance(v, list | tuple) else v
    return out


def export_csv(path: str | Path, out_dir: str | Path) -> dict[str, Path]:
    """One CSV table per topic (``state.csv``, ``command.csv``, ...) with flattened columns."""
    import csv

    msgs = read_record(path)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    by_topic: dict[str, list[dict[str, Any]]] = {}
    for topic, t, m in msgs:
        row = {"log_time_s": t / 1e9, **flatten(m)}
        by_topic.setdefault(topic, []).append(row)
    files = {}
    for topic, rows in by_topic.items():
        cols: list[str] = []
        seen = set()
        for r in rows:
            for k in r:
                if k not in seen:
                    seen.add(k)
                    cols.append(k)
        p = out_dir / f"{topic.strip('/').replace('/', '_')}.csv"
        with open(p, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)
        files[topic] = p
    return files
