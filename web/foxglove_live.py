"""The live feed in Foxglove: ``/ws/foxglove``, the Foxglove WebSocket protocol (v1, subprotocol
``foxglove.sdk.v1`` or the older ``foxglove.websocket.v1``) on the front's own port, read-only.

It is implemented here on the front's websocket stack rather than with the SDK's server (which runs
its own listener on another port): so it sits behind the edge exactly like the viser proxy and the
state stream: the Host, the credential (the viewer or the operator token: ``?token=``, bearer or the
cookie), the Origin and, behind TLS, ``wss://``, all checked before the route runs. The server
offers no capability: no client publishing, no services, no parameters, no assets. A client that
advertises a channel or sends any binary frame (a message or a service call) is told why and
disconnected (close 1008); a subscription is the only thing a client can ask for.

The channels are the record's (server/foxglove_channels.py) less ``/params`` and ``/command`` (the
front sees only its own commands' outcomes): ``/tf``, ``/state`` and the plot channels at
:data:`LIVE_HZ`, the moving scene at :data:`SCENE_HZ`, the static scene on subscription and when it
changes, ``/log`` for each new warning line and safety transition. One task converts each snapshot
once for every client, and only while a client subscribes; a client too slow for the feed loses its
oldest messages (a bounded queue), never the loop's time: everything here runs in the web front,
which receives the snapshots anyway.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import logging
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from pliant.control.params import Params
from pliant.server.foxglove_channels import ChannelSpec, FoxgloveConverter, channel_specs
from pliant.server.messages import Snapshot

log = logging.getLogger("pliant.foxglove")

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
#: the frame tree, the state and the plots (Hz); the moving scene (Hz): what the front can send to
#: 5 clients without stalling its event loop for long on a busy machine (docs/foxglove.md)
LIVE_HZ = 10.0
SCENE_HZ = 5.0
#: at most this many live clients at once (a further one is refused, 4429)
MAX_CLIENTS = 16
#: messages queued per client before its oldest are dropped
QUEUE_MAX = 256
LIVE_TOPICS = (
    "/tf",
    "/scene",
    "/scene/static",
    "/log",
    "/state",
    "/contact",
    "/stiffness",
    "/ee",
    "/folding",
)
_OP_MESSAGE_DATA = 1


def _advertisement(cid: int, spec: ChannelSpec) -> dict[str, Any]:
    binary = spec.schema_encoding == "protobuf"
    return {
        "id": cid,
        "topic": spec.topic,
        "encoding": spec.encoding,
        "schemaName": spec.schema_name,
        "schemaEncoding": spec.schema_encoding,
        "schema": base64.b64encode(spec.schema_data).decode() if binary else spec.schema_data.decode(),
        "metadata": spec.metadata,
    }


def message_data(subscription: int, log_time_ns: int, payload: bytes) -> bytes:
    """A server ``Message Data`` frame: opcode 1, subscription id (u32 LE), log time (u64 LE, ns)."""
    return struct.pack("<BIQ", _OP_MESSAGE_DATA, subscription, log_time_ns) + payload


@dataclass(eq=False)  # one per connection: hashed by identity
class _Client:
    ws: WebSocket
    queue: asyncio.Queue[bytes] = field(default_factory=lambda: asyncio.Queue(QUEUE_MAX))
    subs: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id
    dropped: int = 0

    def put(self, frame: bytes) -> None:
        if self.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.queue.get_nowait()
                self.dropped += 1
        self.queue.put_nowait(frame)


class FoxgloveFeed:
    """The live channels for every connected client of ``/ws/foxglove`` (one per web front)."""

    def __init__(
        self, link: Any, params: Params, live_hz: float = LIVE_HZ, scene_hz: float = SCENE_HZ
    ) -> None:
        self.link = link
        self.params = params
        self.live_hz, self.scene_hz = live_hz, scene_hz
        specs = channel_specs()
        self.channels: dict[int, ChannelSpec] = {i: specs[t] for i, t in enumerate(LIVE_TOPICS, start=1)}
        self.ids = {spec.topic: cid for cid, spec in self.channels.items()}
        self.clients: set[_Client] = set()
        self._conv: FoxgloveConverter | None = None
        self._task: asyncio.Task[None] | None = None
        self._static: tuple[Any, int, bytes] | None = None  # (key, log time, message)
        self.sent = 0

    # --- the producer -------------------------------------------------------------------------

    def _converter(self) -> FoxgloveConverter:
        if self._conv is None:
            self._conv = FoxgloveConverter(self.params)
        return self._conv

    def _wanted(self, topic: str) -> list[tuple[_Client, int]]:
        cid = self.ids[topic]
        return [(c, sid) for c in self.clients for sid, ch in c.subs.items() if ch == cid]

    def _publish(self, topic: str, t_ns: int, payload: bytes) -> None:
        for c, sid in self._wanted(topic):
            c.put(message_data(sid, t_ns, payload))
            self.sent += 1

    def _static_scene(self, s: Snapshot, t_ns: int) -> tuple[bool, bytes]:
        surf = s.sim.surface if s.sim is not None else None
        key = (surf.point_W, surf.normal_W) if surf is not None else None
        if self._static is None or self._static[0] != key:
            self._static = (key, t_ns, self._converter().static_scene(s, t_ns))
            return True, self._static[2]
        return False, self._static[2]

    async def run(self) -> None:
        """Convert and send while any client subscribes (started with the first client)."""
        period = 1.0 / self.live_hz
        scene_every = max(1, round(self.live_hz / self.scene_hz))
        k, last_seq = 0, -1
        last_warnings: tuple[str, ...] | None = None
        last_safety: str | None = None
        while self.clients:
            t0 = time.perf_counter()
            try:
                s: Snapshot | None = self.link.snapshot()
            except Exception:  # noqa: BLE001 - no state yet
                s = None
            if s is not None and s.seq != last_seq and any(c.subs for c in self.clients):
                last_seq = s.seq
                t = int(s.wall_time * 1e9)
                conv = self._converter()
                if self._wanted("/tf"):
                    self._publish("/tf", t, conv.frame_transforms(s, t))
                if self._wanted("/state"):
                    self._publish("/state", t, self.link.snapshot_json())
                if any(self._wanted(p) for p in ("/contact", "/stiffness", "/ee", "/folding")):
                    for topic, payload in conv.plots(s, t):
                        self._publish(topic, t, payload)
                if k % scene_every == 0 and self._wanted("/scene"):
                    self._publish("/scene", t, conv.scene(s, t))
                changed, static = self._static_scene(s, t)
                if changed:
                    self._publish("/scene/static", t, static)
                # the log: each new warning line, each safety transition
                if last_warnings is not None:
                    seen = set(last_warnings)
                    for line in (w for w in s.warnings if w not in seen):
                        msg = conv.log("/warning", {"text": line, "severity": "warning"}, t)
                        if msg is not None:
                            self._publish("/log", t, msg)
                if last_safety is not None and s.safety.state != last_safety:
                    msg = conv.log(
                        "/safety", {"from": last_safety, "to": s.safety.state, "reason": s.safety.reason}, t
                    )
                    if msg is not None:
                        self._publish("/log", t, msg)
                last_warnings, last_safety = s.warnings, s.safety.state
                k += 1
            await asyncio.sleep(max(0.0, period - (time.perf_counter() - t0)))

    # --- one client ---------------------------------------------------------------------------

    async def serve(self, ws: WebSocket) -> None:
        offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
        proto = next((p for p in SUBPROTOCOLS if p in offered), None)
        if proto is None:
            await ws.close(code=4400, reason=f"a Foxglove client: subprotocol {SUBPROTOCOLS[0]} expected")
            return
        if len(self.clients) >= MAX_CLIENTS:
            await ws.close(code=4429, reason=f"at most {MAX_CLIENTS} live Foxglove clients")
            return
        await ws.accept(subprotocol=proto)
        client = _Client(ws)
        await ws.send_text(json.dumps({
            "op": "serverInfo", "name": "pliant (read-only)", "capabilities": [],
            "metadata": {"read_only": "true", "frames": "docs/foxglove.md"},
            "sessionId": str(int(self.link.welcome.started_wall * 1e3)) if getattr(self.link, "welcome", None) else "",
        }))  # fmt: skip
        await ws.send_text(
            json.dumps(
                {"op": "advertise", "channels": [_advertisement(i, c) for i, c in self.channels.items()]}
            )
        )
        self.clients.add(client)
        if self._task is None or self._task.done():  # (a task that saw no client left is ending)
            self._task = asyncio.get_running_loop().create_task(self.run())
        sender = asyncio.get_running_loop().create_task(self._send(client))
        try:
            await self._receive(client)
        except WebSocketDisconnect:
            pass
        finally:
            self.clients.discard(client)
            client.put(b"")  # the sender's end (an empty frame is never a message)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender

    async def _send(self, client: _Client) -> None:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            while True:
                frame = await client.queue.get()
                if not frame:
                    return
                await client.ws.send_bytes(frame)

    async def _refuse(self, client: _Client, why: str) -> None:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            await client.ws.send_text(json.dumps({"op": "status", "level": 2, "message": why}))
            await client.ws.close(code=1008, reason=why[:120])

    async def _receive(self, client: _Client) -> None:
        ws = client.ws
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if msg.get("bytes") is not None:
                return await self._refuse(
                    client, "read-only feed: client messages and service calls are refused"
                )
            try:
                req = json.loads(msg.get("text") or "")
                op = req["op"]
            except (ValueError, TypeError, KeyError):
                return await self._refuse(client, "malformed request: JSON with an 'op' expected")
            if op == "advertise":
                return await self._refuse(client, "read-only feed: publishing is refused")
            if op == "subscribe":
                for sub in req.get("subscriptions", []):
                    try:
                        sid, cid = int(sub["id"]), int(sub["channelId"])
                    except (KeyError, TypeError, ValueError):
                        continue
                    if cid in self.channels:
                        client.subs[sid] = cid
                        if self.channels[cid].topic == "/scene/static" and self._static is not None:
                            _, t, data = self._static
                            client.put(message_data(sid, t, data))
                    else:
                        await ws.send_text(
                            json.dumps({"op": "status", "level": 1, "message": f"no channel {cid}"})
                        )
            elif op == "unsubscribe":
                for sid in req.get("subscriptionIds", []):
                    with contextlib.suppress(TypeError, ValueError):
                        client.subs.pop(int(sid), None)
            else:  # parameters, services, assets, the connection graph: none offered
                await ws.send_text(
                    json.dumps({"op": "status", "level": 1, "message": f"{op}: not offered (read-only feed)"})
                )


def make_foxglove_router() -> APIRouter:
    r = APIRouter()

    @r.websocket("/ws/foxglove")
    async def ws_foxglove(ws: WebSocket) -> None:
        """The live feed in Foxglove (read-only; the viewer or the operator token)."""
        if ws.scope.get("state", {}).get("pliant_role") is None:
            await ws.close(code=4401, reason="missing or wrong token")
            return
        feed: FoxgloveFeed | None = getattr(ws.app.state, "foxglove", None)
        if feed is None:
            await ws.close(code=1013, reason="the live feed is starting")
            return
        await feed.serve(ws)

    return r
