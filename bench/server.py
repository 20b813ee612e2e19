"""Web-side benchmarks: `pliant serve` on loopback (flight core + web front), real websocket clients.

The state stream's latency (snapshot built in the core -> received by a client, wall clocks of one
machine) and the channel's own costs (encode, decode, one snapshot through the socket pair)."""

from __future__ import annotations

import json
import statistics
import threading
import time

from bench.serve import ServeProcess

TOKEN = "bench-token"


def _q(a: list[float], f: float) -> float:
    a = sorted(a)
    return a[min(len(a) - 1, int(f * len(a)))] if a else float("nan")


def state_latency(srv: ServeProcess, clients: int, seconds: float) -> tuple[float, float]:
    from websockets.sync.client import connect

    lat: list[float] = []
    lock = threading.Lock()

    def one() -> None:
        with connect(f"ws://127.0.0.1:{srv.port}/ws/state?token={srv.token}&rate_hz=60", max_size=None) as ws:
            t_end = time.time() + seconds
            while time.time() < t_end:
                d = json.loads(ws.recv())
                with lock:
                    lat.append((time.time() - d["wall_time"]) * 1e3)

    ts = [threading.Thread(target=one) for _ in range(clients)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return statistics.median(lat), _q(lat, 0.95)


def viser_viewers(srv: object, n: int, stop: threading.Event, token: str = "") -> list[threading.Thread]:
    """n headless viewers on the viser view through the proxy (camera message sent, frames drained),
    with ``token`` (default: the operator's; a viewer token makes them viewers, who hold no session
    and so never take the operator lock from the scripts that load the API meanwhile)."""
    import msgspec
    import viser
    from websockets.sync.client import connect

    cam = msgspec.msgpack.encode(dict(type="ViewerCameraMessage", wxyz=(1.0, 0.0, 0.0, 0.0), position=(2.0, 2.0, 2.0),
                                      fov=1.0, near=0.01, far=100.0, image_height=600, image_width=800,
                                      look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0)))  # fmt: skip
    port = srv.port  # type: ignore[attr-defined]

    def one() -> None:
        with connect(f"ws://127.0.0.1:{port}/viser?token={token or TOKEN}", subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None) as ws:  # fmt: skip
            ws.send(cam)
            while not stop.is_set():
                try:
                    ws.recv(timeout=0.5)
                except TimeoutError:
                    pass

    ts = [threading.Thread(target=one, daemon=True) for _ in range(n)]
    for t in ts:
        t.start()
    return ts


def channel_costs(n: int = 3000) -> list[tuple[str, str, str, str]]:
    """One snapshot: encode, decode, and a round through the socket pair (sender -> reader thread)."""
    from pliant.control.params import default_params
    from pliant.server import messages as m
    from pliant.server.channel import Channel
    from pliant.server.core import FlightCore
    from pliant.server.settings import Settings

    core = FlightCore(
        Settings(record_dir="", sim_start_landed=False), default_params(), "tok-aaaaaaaa", "view-bbbbbbb"
    )
    core.loop._publish(core.controller.tick(0.0))
    snap = core.loop.snapshot()
    core.backends.close()
    msg = m.SnapshotMsg(snapshot=snap)
    data = m.encode(msg)

    def per(fn: object) -> list[float]:
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()  # type: ignore[operator]
            out.append((time.perf_counter() - t0) * 1e6)
        return out

    enc = per(lambda: m.encode(msg))
    dec = per(lambda: m.decode_core(data))
    a, b = Channel.pair()
    rtt = []
    for _ in range(n):
        t0 = time.perf_counter()
        a.send(data, timeout_s=1.0)
        b.recv(timeout_s=1.0)
        rtt.append((time.perf_counter() - t0) * 1e6)
    a.close()
    b.close()
    return [
        (f"channel: encode one snapshot ({len(data)} B MessagePack)", f"{statistics.median(enc):.1f} µs",
         f"{_q(enc, 0.99):.1f} µs", "on the core's sender thread, never the loop's"),
        ("channel: decode one snapshot", f"{statistics.median(dec):.1f} µs", f"{_q(dec, 0.99):.1f} µs",
         "on the front's reader thread"),
        ("channel: one snapshot through the SEQPACKET socket pair", f"{statistics.median(rtt):.1f} µs",
         f"{_q(rtt, 0.99):.1f} µs", "send + receive, same thread (no scheduling)"),
    ]  # fmt: skip


def bench_server(quick: bool) -> list[tuple[str, str, str, str]]:
    rows = channel_costs(500 if quick else 3000)
    secs = 3.0 if quick else 10.0
    with ServeProcess(token=TOKEN, env={"PLIANT_SIM_START_LANDED": "false"}) as srv:
        time.sleep(1.0)
        for n in (1, 10):
            med, p95 = state_latency(srv, n, secs)
            rows.append((f"state → client latency, `/ws/state` at 60 Hz, {n} client(s)", f"{med:.2f} ms",
                         f"{p95:.2f} ms (p95)", "snapshot built in the core to client receipt"))  # fmt: skip
    return rows
