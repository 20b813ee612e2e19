"""Flight records: every run writes MCAP files in Foxglove's well-known schemas (docs/foxglove.md):
the state snapshots, every command with its outcome, warnings, safety transitions and the
parameters as JSON with a JSON schema each, and from the states the frame tree, the 3D scene, the
plot channels and the log (server/foxglove_channels.py).

The control loop only hands an immutable record to a bounded queue (:meth:`FlightRecorder.record`
never blocks and never encodes); one writer thread encodes, converts and writes. When the queue is
full the record is dropped and counted (the status shows it). The file is chunked and compressed
(zstd), and every ``flush_s`` (0.5 s) the chunk in progress is closed and flushed, so a crash or a
``kill -9`` loses at most the last half second; a clean stop also writes MCAP's summary and index.
``written`` counts the records on disk (at each flush). :func:`read_record` reads records of this
format and of the first one (JSON only, unchunked); :func:`convert_record` rewrites the first
format in this one.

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

from pliant.control.params import Params
from pliant.server.messages import RecorderView, Snapshot

log = logging.getLogger("pliant.recorder")

#: pliant's own topics (JSON); the Foxglove channels derived from them are in server/foxglove_channels.py
TOPICS = {
    "/state": "pliant state snapshot (pliant.server.messages.Snapshot)",
    "/command": "an operator command: its message, and its outcome",
    "/warning": "a warning shown to the operator",
    "/safety": "a failsafe state transition",
    "/alert": "an alert of the core's list, new or changed (pliant.server.messages.AlertView)",
    "/params": "the robot parameters and settings of this run (no secrets)",
    "/mission": "the running mission's progress and each step's outcome (from the web front)",
}
#: derived channels' rates (Hz, at most; of the recorded states): the frame tree with the plot
#: channels, and the moving scene (the recorder's cost on the flight core: docs/foxglove.md)
TF_HZ = 25.0
SCENE_HZ = 10.0


def _default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"cannot record {type(obj).__name__}")


_enc = msgspec.json.Encoder(enc_hook=_default)

#: MCAP's framing of one message record (opcode, length, channel, sequence, two times)
MESSAGE_OVERHEAD_BYTES = 31


def _open_file(path: Path) -> BinaryIO:
    return open(path, "wb")  # noqa: SIM115 - owned by the writer thread until close()


class RecordWriter:
    """One record file in Foxglove's schemas (server/foxglove_channels.py): every pliant topic as
    JSON with its JSON schema, and from each ``/state`` the frame tree (at most ``tf_hz``), the moving
    scene (at most ``scene_hz``) and the plot channels (with the frame tree); warnings and safety transitions
    also as ``foxglove.Log``. The static scene is written at the head and whenever it changes (the
    wall). Chunked with zstd; :meth:`flush` closes the chunk, so a crash loses at most what came
    after the last flush. Not thread-safe (one owner)."""

    def __init__(
        self, f: BinaryIO, params: Params | None = None, tf_hz: float = TF_HZ, scene_hz: float = SCENE_HZ
    ) -> None:
        from mcap.writer import CompressionType, Writer

        from pliant.control.params import default_params
        from pliant.server.foxglove_channels import RECORD_FORMAT, FoxgloveConverter, channel_specs

        self._f = f
        # chunks are cut by flush() (every flush_s), never by size first
        self._w = Writer(f, chunk_size=64 * 1024 * 1024, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="pliant")
        self._w.add_metadata("pliant.record", {"format": RECORD_FORMAT})
        self.conv = FoxgloveConverter(params or default_params())
        self._channels: dict[str, int] = {}
        for spec in channel_specs().values():
            sid = self._w.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_data)
            self._channels[spec.topic] = self._w.register_channel(
                spec.topic, spec.encoding, sid, metadata=spec.metadata
            )
        self._tf_every_ns = int(1e9 / tf_hz)
        self._scene_every_ns = int(1e9 / scene_hz)
        self._next_tf = self._next_scene = 0
        self._static_key: Any = ()
        self.states = 0  # /state messages written

    def _add(self, topic: str, t: int, data: bytes) -> None:
        self._w.add_message(self._channels[topic], log_time=t, publish_time=t, data=data)

    def write(self, topic: str, t: int, data: Any, strict: bool = False) -> int:
        """Write one pliant message (and what derives from it); returns the JSON payload's size. A
        ``/state`` that is not a :class:`Snapshot` (a converted record's dict) is read as one; one
        that is not one at all is written as it is, with nothing derived (``strict``: raises
        ``msgspec.ValidationError`` instead)."""
        snap = data
        if topic == "/state" and not isinstance(data, Snapshot):
            try:
                snap = msgspec.convert(data, Snapshot)
            except msgspec.ValidationError:
                if strict:
                    raise
                snap = None
        payload = _enc.encode(data)
        self._add(topic, t, payload)
        if topic == "/state":
            self.states += 1
            if snap is not None:
                self._derive(snap, t)
        else:
            log_msg = self.conv.log(topic, data, t)
            if log_msg is not None:
                self._add("/log", t, log_msg)
        return len(payload)

    def _derive(self, s: Snapshot, t: int) -> None:
        c = self.conv
        surf = s.sim.surface if s.sim is not None else None
        key = (surf.point_W, surf.normal_W) if surf is not None else None
        if key != self._static_key:
            self._static_key = key
            self._add("/scene/static", t, c.static_scene(s, t))
        if t >= self._next_tf:  # the frame tree and the plots, at the same rate
            self._next_tf = t + self._tf_every_ns
            self._add("/tf", t, c.frame_transforms(s, t))
            for topic, payload in c.plots(s, t):
                self._add(topic, t, payload)
        if t >= self._next_scene:
            self._next_scene = t + self._scene_every_ns
            self._add("/scene", t, c.scene(s, t))

    def flush(self) -> None:
        """Close the chunk in progress and flush the file."""
        self._w.flush()

    def finish(self) -> None:
        """The summary and index (a clean stop)."""
        self._w.finish()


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
        params: Params | None = None,
        tf_hz: float = TF_HZ,
        scene_hz: float = SCENE_HZ,
    ) -> None:
        """``open_file``: how a record file is opened (tests give one whose disk fills up);
        ``params``: the robot whose frames and scene are drawn (default: the shipped parameters)."""
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.stem = stem or f"pliant-{time.strftime('%Y%m%d-%H%M%S')}"
        self.file_max_bytes = file_max_bytes
        self.dir_max_bytes = dir_max_bytes
        self._warn = warn or (lambda text: log.warning(text))
        self._flush_s = flush_s
        self._q: queue.Queue[tuple[str, int, Any] | None] = queue.Queue(maxsize=max_queue)
        self._closed = False
        self.written = 0  # records on disk (counted at each flush: a chunk reaches the file then)
        self._dropped_queue = 0  # by record(): the queue was full
        self._dropped_write = 0  # by the writer thread: the disk refused them
        self.rate_hz = 0.0
        self.retry_s = retry_s
        self._open_file = open_file
        self._params = params
        self._rates = (tf_hz, scene_hz)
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
        self._part += 1
        name = f"{self.stem}.mcap" if self._part == 1 else f"{self.stem}-{self._part:03d}.mcap"
        path = self.directory / name
        self._f = self._open_file(path)
        self.paths.append(path)
        self._w = RecordWriter(self._f, self._params, *self._rates)
        self._w.flush()
        self._flushed_at = (self._f.tell(), 0)
        for topic, t, data in self._first:
            self._write(topic, t, data)

    def keep_at_head(self, topic: str, data: Any, t_ns: int | None = None) -> None:
        """Record ``data`` now and again at the head of every later file of this run."""
        item = (topic, time.time_ns() if t_ns is None else t_ns, data)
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
        self._w.write(topic, t, data)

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
        self._w.flush()
        if os.fstat(self._f.fileno()).st_nlink == 0:
            # writes to a removed file (or a file in a removed directory) succeed and go nowhere
            raise FileNotFoundError(f"{self.path.name} was removed")
        self.written += self._since_flush
        self._since_flush = 0
        # a /state's share of the disk, with everything derived from it (for room_s)
        size, states = self._f.tell(), self._w.states
        size0, states0 = self._flushed_at
        if states > states0:
            n = (size - size0) / (states - states0)
            self._state_bytes = n if not self._state_bytes else 0.9 * self._state_bytes + 0.1 * n
        self._flushed_at = (size, states)

    def _fail(self, exc: OSError) -> None:
        """Writing stopped: abandon this file (readable up to its last whole message), count what
        it may have lost, and say so once."""
        self.failures += 1
        self.failure = exc.strerror or str(exc)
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
    """(topic, log_time_ns, message) of every pliant message (the JSON channels: ``/state``,
    ``/command``, ``/warning``, ``/safety``, ``/params``, ``/mission`` and, in a record of the
    Foxglove format, the plot channels), in file order. Reads both formats: the first (JSON only,
    unchunked) and the Foxglove one (chunked; its protobuf channels are left out here, read them with
    the ``mcap`` reader). Works on files cut short by a crash (no summary): it reads the records
    sequentially. Raises RecordError for a file that is not MCAP at all."""
    from mcap.exceptions import McapError
    from mcap.records import Channel as McapChannel
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import StreamReader

    out = []
    channels: dict[int, str] = {}
    json_channels: set[int] = set()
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
                    if rec.message_encoding == "json":
                        json_channels.add(rec.id)
                elif isinstance(rec, McapMessage) and rec.channel_id in json_channels:
                    out.append((channels[rec.channel_id], rec.log_time, json.loads(rec.data)))
        except (McapError, EOFError, ValueError, json.JSONDecodeError, struct.error, KeyError):
            pass  # a record cut by the crash: everything before it is kept
    return out


def record_format(path: str | Path) -> str:
    """``"foxglove-1"`` for a record in Foxglove's schemas, ``"json-1"`` for the first format
    (pliant's own JSON only). Raises RecordError for a file that is not MCAP."""
    from mcap.exceptions import McapError
    from mcap.records import Channel as McapChannel
    from mcap.records import Message as McapMessage
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    try:
        with open(path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise RecordError(f"{path} is not an MCAP file (no MCAP magic at its start)")
            f.seek(0)
            try:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Metadata) and rec.name == "pliant.record":
                        return rec.metadata.get("format", "foxglove-1")
                    if isinstance(rec, McapChannel) and rec.topic == "/tf":
                        return "foxglove-1"
                    if isinstance(rec, McapMessage):
                        break  # the first format's head holds no metadata
            except (McapError, EOFError, ValueError, struct.error):
                pass
    except OSError as exc:
        raise RecordError(f"cannot read {path}: {exc.strerror}") from None
    return "json-1"


def convert_record(old: str | Path, new: str | Path, params: Params | None = None) -> int:
    """Rewrite a record of the first format (``old``) in the Foxglove format (``new``, which must
    not exist): every message kept, with its log time, and the frame tree, scene, plots and log
    derived from its states with ``params`` (the robot that flew: default the shipped parameters).
    Returns the number of pliant messages written. Raises RecordError for a file that is not a
    record, is already in the new format, or whose states are not this version's snapshots."""
    fmt = record_format(old)
    if fmt != "json-1":
        raise RecordError(f"{old} is already in the Foxglove format ({fmt})")
    msgs = read_record(old)
    new = Path(new)
    if new.exists():
        raise RecordError(f"{new} exists: give a new file name")
    n = 0
    with open(new, "xb") as f:
        w = RecordWriter(f, params)
        try:
            for topic, t, data in msgs:
                try:
                    w.write(topic, t, data, strict=True)
                except msgspec.ValidationError as exc:
                    raise RecordError(
                        f"{old}: a {topic} message at {t / 1e9:.3f} s is not this version's ({exc})"
                    ) from None
                n += 1
        finally:
            w.finish()
    return n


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
