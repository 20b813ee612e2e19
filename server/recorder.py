"""Flight records: every run writes an MCAP file (readable in Foxglove) with the state snapshots,
the operator's commands, warnings, safety transitions and the parameters.

Messages are JSON (``message_encoding="json"`` with a JSON schema per topic). The file is written
unchunked and flushed to the operating system every ``flush_s`` (0.5 s), so a crash or a ``kill -9``
loses at most the last half second; a clean stop also writes MCAP's summary and index.
"""

from __future__ import annotations

import json
import logging
import queue
import struct
import threading
import time
from pathlib import Path
from typing import Any

from pliant.server.jsonsafe import json_safe

log = logging.getLogger("pliant.recorder")

TOPICS = {
    "/state": "pliant state snapshot (server/loop.py Snapshot)",
    "/command": "an operator command: name, arguments, outcome",
    "/warning": "a warning shown to the operator",
    "/safety": "a failsafe state transition",
    "/params": "the robot parameters of this run",
}


class FlightRecorder:
    """Thread-safe: ``record()`` from any thread; one writer thread owns the file."""

    def __init__(self, path: Path, flush_s: float = 0.5) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 - owned by the writer thread until close()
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
        self._q: queue.SimpleQueue[tuple[str, int, bytes] | None] = queue.SimpleQueue()
        self._flush_s = flush_s
        self._closed = False
        self.count = 0
        self._t = threading.Thread(target=self._run, name="pliant-recorder", daemon=True)
        self._t.start()

    def record(self, topic: str, data: dict[str, Any], t_ns: int | None = None) -> None:
        if self._closed:
            return
        t = time.time_ns() if t_ns is None else t_ns
        self._q.put((topic, t, json.dumps(json_safe(data), separators=(",", ":")).encode()))

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._q.get(timeout=self._flush_s)
            except queue.Empty:
                item = ()  # type: ignore[assignment]
            if item is None:
                break
            if item:
                topic, t, payload = item
                self._w.add_message(self._channels[topic], log_time=t, publish_time=t, data=payload)
                self.count += 1
            if time.monotonic() - last_flush >= self._flush_s:
                self._f.flush()
                last_flush = time.monotonic()
        self._f.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._t.join(5)
        try:
            self._w.finish()
        finally:
            self._f.close()
        log.info("flight record %s: %d messages", self.path, self.count)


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
