"""A 60 s simulated flight with a push, recorded as the flight core records it, opened with the
``mcap`` reader: every message of every channel decodes with its own schema (protobuf against the
file descriptor set in the record, JSON against its JSON schema), the frame tree is complete at every
message, and the end effector's transform chain equals the state's ``ee_W``. Nothing is rendered."""

from __future__ import annotations

import json
import math
from collections import defaultdict

import jsonschema
import msgspec
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from pliant import cli
from pliant.server.foxglove_channels import FRAMES
from pliant.server.messages import Snapshot
from pliant.server.recorder import RecordError, convert_record, read_record, record_format
from tests.flightrec import fly_and_record

#: today's record (the first format) in flight at 50 Hz, per the issue
TODAY_MB_PER_MIN = 9.3


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    rec, snaps = fly_and_record(d, seconds=60.0)
    assert rec.dropped == 0 and len(rec.paths) == 1
    return rec.paths[0], snaps


def _protobuf_class(schema):
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _compose(tree, frame):
    """The pose of ``frame`` in ``world``: (t, q wxyz), composed along the tree."""
    t, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    while frame != "world":
        parent, tp, qp = tree[frame]
        # pose_parent(child) composed with pose_child(...): t = tp + R(qp) t, q = qp q
        t = tuple(a + b for a, b in zip(tp, _rot(qp, t), strict=True))
        q = _qmul(qp, q)
        frame = parent
    return t, q


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)  # fmt: skip


def _rot(q, v):
    w, x, y, z = q
    R = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]  # fmt: skip
    return tuple(sum(R[i][j] * v[j] for j in range(3)) for i in range(3))


def test_foxglove_record_decodes_every_message_and_its_frame_tree_matches_the_state(flight):
    path, snaps = flight
    assert record_format(path) == "foxglove-1"
    counts: dict[str, int] = defaultdict(int)
    states: dict[int, Snapshot] = {}
    tfs: list[tuple[int, object]] = []
    logs, contact, static = [], [], []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None  # a clean stop writes the summary and index
        for ch in summary.channels.values():
            assert "frame_id" in ch.metadata and "units" in ch.metadata, ch.topic
        classes, validators = {}, {}
        for schema, channel, msg in reader.iter_messages():
            counts[channel.topic] += 1
            if channel.message_encoding == "protobuf":
                assert schema.encoding == "protobuf" and schema.name.startswith("foxglove.")
                cls = classes.setdefault(schema.id, _protobuf_class(schema))
                decoded = cls.FromString(msg.data)
                # the bytes are exactly that message (nothing the schema does not describe)
                assert decoded.SerializeToString() == msg.data, channel.topic
                if channel.topic == "/tf":
                    tfs.append((msg.log_time, decoded))
                elif channel.topic == "/log":
                    logs.append(decoded)
                elif channel.topic == "/scene/static":
                    static.append(decoded)
            else:
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                v = validators.get(schema.id)
                if v is None:
                    v = validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
                doc = json.loads(msg.data)
                if channel.topic == "/state":
                    # every state decodes strictly as the type its schema is generated from; the
                    # schema itself checks one in 30 (12 ms each: all of them would take 40 s)
                    states[msg.log_time] = msgspec.json.decode(msg.data, type=Snapshot)
                    if counts["/state"] % 30 == 1:
                        v.validate(doc)
                else:
                    v.validate(doc)
                if channel.topic == "/contact":
                    contact.append(doc)
    # every channel has messages, except the mission's (none flew)
    topics = {ch.topic for ch in summary.channels.values()}
    assert {t for t in topics if counts[t] == 0} == {"/mission"}
    assert counts["/state"] == len(snaps) == 3000
    # decimated as documented: the frame tree and the plots at 25 Hz, the scene at 10 Hz
    assert 1400 <= counts["/tf"] <= 1600 and 550 <= counts["/scene"] <= 650
    assert counts["/contact"] == counts["/stiffness"] == counts["/ee"] == counts["/folding"] == counts["/tf"]
    # the frame tree: every frame at every message, each reaching the root
    worst = 0.0
    for t, msg in tfs:
        tree = {tr.child_frame_id: (tr.parent_frame_id, (tr.translation.x, tr.translation.y, tr.translation.z),
                                    (tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z))
                for tr in msg.transforms}  # fmt: skip
        assert set(tree) | {"map"} == set(FRAMES)
        for frame in tree:
            seen = set()
            while frame != "map":
                assert frame not in seen
                seen.add(frame)
                frame = tree[frame][0]
        assert all(tr.timestamp.seconds * 10**9 + tr.timestamp.nanos == t for tr in msg.transforms)
        s = states[t]
        assert s.ee_W is not None
        ee, _ = _compose(tree, "ee")
        worst = max(worst, math.dist(ee, s.ee_W))
    assert worst < 1e-3, f"the end effector's chain is {worst * 1e3:.3f} mm from ee_W"
    # the push: a contact force, the wall in the static scene, the safety transition in the log
    assert max(c["estimate_N"] for c in contact) > 0.5
    assert any(e.id == "wall" for u in static for e in u.entities)
    assert any("safety nominal -> operator_hold" in m.message for m in logs)
    # no larger than today's record per minute of flight
    mb_per_min = path.stat().st_size / 1e6 / ((snaps[-1].t_s - snaps[0].t_s) / 60)
    assert mb_per_min <= TODAY_MB_PER_MIN, mb_per_min


def test_foxglove_record_reads_back_and_an_old_record_converts(flight, tmp_path):
    path, snaps = flight
    msgs = read_record(path)
    st = [m for m in msgs if m[0] == "/state"]
    assert len(st) == len(snaps) and st[-1][2]["seq"] == snaps[-1].seq
    # an old record: the first format, written as the first recorder wrote it (JSON, unchunked)
    from mcap.writer import Writer

    old = tmp_path / "old.mcap"
    t_end = st[0][1] + 10 * 10**9  # its first 10 s
    msgs = [m for m in msgs if m[1] <= t_end]
    st = [m for m in msgs if m[0] == "/state"]
    with open(old, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start(profile="", library="pliant")
        ch = {}
        for topic in ("/params", "/state", "/command", "/warning", "/safety"):
            sid = w.register_schema(topic.strip("/"), "jsonschema", b'{"type": "object"}')
            ch[topic] = w.register_channel(topic, "json", sid)
        for topic, t, data in msgs:
            if topic in ch:
                w.add_message(ch[topic], log_time=t, publish_time=t, data=json.dumps(data).encode())
        w.finish()
    assert record_format(old) == "json-1"
    new = tmp_path / "new.mcap"
    assert cli.main(["record", "convert", str(old), str(new)]) == 0
    assert cli.main(["record", "convert", str(old), str(new)]) == 2  # never overwrites
    with pytest.raises(RecordError, match="already in the Foxglove format"):
        convert_record(new, tmp_path / "again.mcap")
    assert record_format(new) == "foxglove-1"
    back = read_record(new)
    assert [m[:2] for m in back if m[0] == "/state"] == [m[:2] for m in st]
    with open(new, "rb") as f:
        topics = {c.topic for _, c, _ in make_reader(f).iter_messages()}
    assert {"/tf", "/scene", "/scene/static", "/contact", "/stiffness", "/ee", "/folding"} <= topics
    # `pliant replay` reads both formats (its reader: the states and the events)
    from pliant.web.replay import ReplayUI

    for p in (old, new):
        ui = ReplayUI(p)
        try:
            assert len(ui.states) == len(st) and len(ui.events) == sum(
                1 for m in msgs if m[0] in ("/warning", "/safety", "/command")
            )
        finally:
            ui.stop()
