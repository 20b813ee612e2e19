"""The flight recorder when the disk refuses writes (server/recorder.py): told once, drops counted,
writing resumed by itself, every file readable. The full disk is a fake one (a file object whose
filesystem has a capacity), so the test needs no mount; a removed directory is a real one."""

from __future__ import annotations

import errno
import io
import logging
import shutil
import threading
from pathlib import Path

from pliant.server.recorder import FlightRecorder, read_record
from tests.polling import wait_for


class FakeDisk:
    """Files on a filesystem of ``capacity`` bytes: a write beyond it writes what fits, then raises
    ENOSPC (as write(2) does); ``capacity`` may be raised again (space freed)."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.used = 0
        self.lock = threading.Lock()

    def open(self, path: Path) -> io.BufferedWriter:
        disk = self

        class Raw(io.FileIO):
            def write(self, b) -> int:  # type: ignore[override]
                with disk.lock:
                    room = disk.capacity - disk.used
                    if room <= 0:
                        raise OSError(errno.ENOSPC, "No space left on device")
                    n = super().write(bytes(b)[:room])
                    disk.used += n
                    return n

        return io.BufferedWriter(Raw(path, "wb"))


def _recorder(tmp_path: Path, disk: FakeDisk, warnings: list[str]) -> FlightRecorder:
    rec = FlightRecorder(tmp_path, stem="pliant-test", flush_s=0.05, retry_s=0.05, open_file=disk.open,
                         warn=warnings.append)  # fmt: skip
    rec.keep_at_head("/params", {"robot": "test"})
    return rec


def _feed(rec: FlightRecorder, n: int) -> None:
    for i in range(n):
        rec.record("/state", {"seq": i, "pad": "x" * 200})


def test_recorder_a_full_disk_is_told_once_and_drops_are_counted(tmp_path, caplog):
    disk = FakeDisk(capacity=20_000)
    warnings: list[str] = []
    caplog.set_level(logging.DEBUG, logger="pliant.recorder")
    rec = _recorder(tmp_path, disk, warnings)
    try:
        for _ in range(40):  # ~10 kB a round: the disk fills in the third
            _feed(rec, 40)
            assert wait_for(lambda: rec._q.empty(), 10)
        assert wait_for(lambda: rec.failure, 10)
        written = rec.written
        _feed(rec, 100)
        assert wait_for(lambda: rec.dropped >= 100, 10)
        assert rec.written == written  # nothing more written ...
        assert len(warnings) == 1  # ... and told once, naming the directory, the error and the space
        assert str(tmp_path) in warnings[0] and "No space left" in warnings[0] and "MB free" in warnings[0]
        assert not [r for r in caplog.records if r.name == "pliant.recorder"]  # no line per record
        # space returns: writing resumes by itself, in a new part file, said once more
        disk.capacity += 1_000_000
        assert wait_for(lambda: not rec.failure, 10)
        _feed(rec, 50)
        assert wait_for(lambda: rec.written >= written + 50, 10)
        assert len(warnings) == 2 and "writing again" in warnings[1], warnings
    finally:
        rec.close()
    assert len(rec.paths) == 2, rec.paths  # the cut file, then the one it resumed in
    first, second = (read_record(p) for p in rec.paths)
    assert first and first[0][0] == "/params"  # readable up to its cut
    assert second[0][0] == "/params"  # every file starts with the parameters
    assert sum(1 for t, _, _ in second if t == "/state") >= 50
    on_disk = sum(1 for p in rec.paths for t, _, _ in read_record(p) if t == "/state")
    assert on_disk + rec.dropped >= rec.written  # every state is either on disk or counted dropped


def test_recorder_retries_quietly_while_the_disk_stays_full(tmp_path):
    disk = FakeDisk(capacity=3_000)
    warnings: list[str] = []
    rec = _recorder(tmp_path, disk, warnings)
    try:
        _feed(rec, 200)
        assert wait_for(lambda: rec.failure and rec.dropped >= 100, 10)
        for _ in range(10):  # many retry periods, each failing on the new file's head
            _feed(rec, 10)
            assert wait_for(lambda: rec._q.empty(), 10)
        assert len(warnings) == 1, warnings
        assert len(list(tmp_path.glob("*.mcap"))) == 1  # a failed retry leaves no cut file behind
    finally:
        rec.close()


def test_recorder_a_removed_directory_is_noticed_and_made_again(tmp_path):
    d = tmp_path / "records"
    warnings: list[str] = []
    rec = FlightRecorder(d, stem="pliant-test", flush_s=0.05, retry_s=0.05, warn=warnings.append)
    rec.keep_at_head("/params", {"robot": "test"})
    try:
        _feed(rec, 10)
        assert wait_for(lambda: rec.written >= 10, 10)
        shutil.rmtree(d)  # writes to the open file would go on "succeeding", into nothing
        _feed(rec, 10)
        assert wait_for(lambda: len(warnings) >= 1, 10)
        assert str(d) in warnings[0] and "removed" in warnings[0], warnings
        assert wait_for(lambda: len(warnings) >= 2, 10)  # made again, writing resumed
        _feed(rec, 10)
        assert wait_for(lambda: rec._q.empty(), 10)
    finally:
        rec.close()
    assert d.is_dir() and [t for t, _, _ in read_record(rec.path)][0] == "/params"


def test_recorder_room_is_the_free_space_or_what_the_cap_leaves(tmp_path):
    rec = FlightRecorder(tmp_path, stem="pliant-test", dir_max_bytes=10_000_000)
    try:
        free = shutil.disk_usage(tmp_path).free
        room = rec.room_s(50.0, 2969)  # + 31 B of MCAP framing: 3 kB a state
        assert room is not None and 0 < room <= 10_000_000 / (3000 * 50.0)
        assert room <= free / (3000 * 50.0)
    finally:
        rec.close()
