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
"""

from __future__ import annotations

import json
import logging
import os
import queue
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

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
    ) -> None:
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
        self.dropped = 0
        self.rate_hz = 0.0
        self.paths: list[Path] = []
        self._part = 0
        self._first: list[tuple[str, int, Any]] = []  # repeated at the head of every file (the params)
        self._open_next()
        self._t = threading.Thread(target=self._run, name="pliant-recorder", daemon=True)
        self._t.start()

    @property
    def path(self) -> Path:
        return self.paths[-1]

    def _open_next(self) -> None:
        from mcap.writer import Writer

        self._part += 1
        name = f"{self.stem}.mcap" if self._part == 1 else f"{self.stem}-{self._part:03d}.mcap"
        path = self.directory / name
        self._f = open(path, "wb")  # noqa: SIM115 - owned by the writer thread until close()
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
        self.paths.append(path)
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
            self.dropped += 1
            return False

    def view(self) -> RecorderView:
        return RecorderView(
            path=str(self.path), written=self.written, dropped=self.dropped, rate_hz=self.rate_hz
        )

    def _write(self, topic: str, t: int, data: Any) -> None:
        payload = _enc.encode(data)
        self._w.add_message(self._channels[topic], log_time=t, publish_time=t, data=payload)

    def _run(self) -> None:
        last_flush = time.monotonic()
        last_disk = 0.0
        while True:
            try:
                item = self._q.get(timeout=self._flush_s)
            except queue.Empty:
                item = ()  # type: ignore[assignment]
            if item is None:
                break
            try:
                if item:
                    topic, t, data = item
                    self._write(topic, t, data)
                    self.written += 1
                now = time.monotonic()
                if now - last_flush >= self._flush_s:
                    self._f.flush()
                    last_flush = now
                if self._f.tell() >= self.file_max_bytes:
                    self._finish_file()
                    self._open_next()
                    self._enforce_cap()
                if now - last_disk >= 5.0:
                    last_disk = now
                    self._enforce_cap()
            except Exception:  # a record that cannot be written must not stop the recorder
                log.exception("flight record: write failed")
        self._f.flush()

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
        self._finish_file()
        log.info("flight record %s: %d messages, %d dropped", self.path, self.written, self.dropped)


class RecordError(ValueError):
    """The file is not a pliant flight record (not MCAP, or unreadable)."""


MCAP_MAGIC = b"\x89MCAP0\r\n"


def read_record(path: str | Path) -> list[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time_ns, message) of every message, in file order. Works on files cut short by a
    crash (no summary): it reads the records sequentially. Raises RecordError for a file that is
    not MCAP at all."""
    from mcap.exceptions import McapError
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
                kind = type(rec).__name__
                if kind == "Channel":
                    channels[rec.id] = rec.topic
                elif kind == "Message":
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
