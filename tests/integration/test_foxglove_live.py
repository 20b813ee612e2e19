"""The live feed in Foxglove (/ws/foxglove): a client written from the Foxglove WebSocket protocol's
spec subscribes with the viewer token through the front's port and receives the scene and the frame
tree; without a token, from a foreign Origin, or advertising a channel to publish, it is refused."""

from __future__ import annotations

import base64
import json
import struct

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from pliant.server.settings import Settings
from pliant.web.embedded import EmbeddedServer
from tests.polling import wait_for

OP, VIEW = "fox-operator", "fox-viewer"
PROTO = "foxglove.sdk.v1"


@pytest.fixture(scope="module")
def srv():
    with EmbeddedServer(Settings(port=0, ui=False, viewer_token=VIEW), OP) as s:
        yield s


def _class(ch):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))


def _hello(ws):
    info = json.loads(ws.recv(timeout=10))
    assert info["op"] == "serverInfo" and info["capabilities"] == []  # no publishing, no services
    adv = json.loads(ws.recv(timeout=10))
    assert adv["op"] == "advertise"
    return {c["topic"]: c for c in adv["channels"]}


def test_foxglove_live_viewer_subscribes_and_receives_the_scene_and_the_frames(srv):
    url = f"ws://127.0.0.1:{srv.port}/ws/foxglove?token={VIEW}"
    with connect(url, subprotocols=[PROTO], origin=f"http://127.0.0.1:{srv.port}", open_timeout=10) as ws:
        assert ws.subprotocol == PROTO
        chans = _hello(ws)
        assert {"/tf", "/scene", "/scene/static", "/state", "/contact", "/stiffness", "/log"} <= set(chans)
        for c in chans.values():
            assert "frame_id" in c["metadata"] and "units" in c["metadata"]
        subs = {10: chans["/scene"], 11: chans["/tf"], 12: chans["/scene/static"], 13: chans["/state"]}
        ws.send(json.dumps({"op": "subscribe",
                            "subscriptions": [{"id": i, "channelId": c["id"]} for i, c in subs.items()]}))  # fmt: skip
        got: dict[int, list] = {i: [] for i in subs}

        def received() -> bool:
            frame = ws.recv(timeout=10)
            assert isinstance(frame, bytes) and frame[0] == 1  # Message Data
            sid, t_ns = struct.unpack_from("<IQ", frame, 1)
            got[sid].append((t_ns, frame[13:]))
            return all(len(v) >= 2 for k, v in got.items() if k != 12) and bool(got[12])

        assert wait_for(received, 30, 0.0), {k: len(v) for k, v in got.items()}
    scene = _class(chans["/scene"]).FromString(got[10][-1][1])
    assert {"arm", "ee", "ee_target"} <= {e.id for e in scene.entities}
    static = _class(chans["/scene/static"]).FromString(got[12][0][1])
    assert {"body", "rotor_12", "rotor_34", "delta_base"} <= {e.id for e in static.entities}
    tf = _class(chans["/tf"]).FromString(got[11][-1][1])
    assert {"body", "delta", "ee", "leg1_distal"} <= {t.child_frame_id for t in tf.transforms}
    assert json.loads(got[13][-1][1])["seq"] > 0


def _refusal(url: str, **kw) -> int | None:
    try:
        with connect(url, open_timeout=10, **kw) as ws:
            ws.recv(timeout=10)
            ws.recv(timeout=10)
            ws.recv(timeout=10)
    except InvalidStatus as e:
        return e.response.status_code
    except ConnectionClosed as e:
        return e.rcvd.code if e.rcvd is not None else -1
    return None


def test_foxglove_live_is_refused_without_a_token_from_a_foreign_origin_and_when_publishing(srv):
    base = f"ws://127.0.0.1:{srv.port}/ws/foxglove"
    assert _refusal(base, subprotocols=[PROTO]) is not None
    assert _refusal(f"{base}?token=wrong", subprotocols=[PROTO]) is not None
    assert _refusal(f"{base}?token={VIEW}", subprotocols=[PROTO], origin="https://evil.example") is not None
    assert _refusal(f"{base}?token={VIEW}") is not None  # not a Foxglove client (no subprotocol)
    # a client that advertises a channel to publish on (even with the operator token) is cut off
    for token in (VIEW, OP):
        with connect(f"{base}?token={token}", subprotocols=[PROTO], open_timeout=10) as ws:
            _hello(ws)
            ws.send(json.dumps({"op": "advertise", "channels": [
                {"id": 1, "topic": "/cmd", "encoding": "json", "schemaName": "x"}]}))  # fmt: skip
            status = None
            with pytest.raises(ConnectionClosed) as e:
                while True:
                    m = ws.recv(timeout=10)
                    if isinstance(m, str) and json.loads(m)["op"] == "status":
                        status = json.loads(m)
            assert e.value.rcvd is not None and e.value.rcvd.code == 1008
            assert status is not None and status["level"] == 2 and "read-only" in status["message"]
        # and so is one sending a binary frame (a client message or a service call)
        with connect(f"{base}?token={token}", subprotocols=[PROTO], open_timeout=10) as ws:
            _hello(ws)
            ws.send(struct.pack("<BI", 1, 1) + b"{}")
            with pytest.raises(ConnectionClosed) as e:
                while True:
                    ws.recv(timeout=10)
            assert e.value.rcvd is not None and e.value.rcvd.code == 1008
