"""Server benchmarks: a real uvicorn server on loopback, measured from real websocket clients."""

from __future__ import annotations

import json
import statistics
import threading
import time
from typing import Any

from pliant.server.settings import Settings
from pliant.web.embedded import EmbeddedServer

TOKEN = "bench-token"


class RunningServer(EmbeddedServer):
    def __init__(self, ui: bool = True) -> None:
        super().__init__(Settings(port=0, ui=ui, sim_start_landed=False, record_dir=""), TOKEN)


def _q(a: list[float], f: float) -> float:
    a = sorted(a)
    return a[min(len(a) - 1, int(f * len(a)))] if a else float("nan")


def teleop_latency(srv: RunningServer, n: int) -> tuple[float, float]:
    """Send arm targets on /ws/teleop; time until the arm backend receives the matching joint goal."""
    from websockets.sync.client import connect

    sim = srv.app.state.sim
    seen: dict[float, float] = {}
    orig = sim.command_arm

    def spy(theta: Any) -> None:
        seen.setdefault(round(theta[0], 9), time.perf_counter())
        orig(theta)

    sim.command_arm = spy
    lat = []
    try:
        with connect(f"ws://127.0.0.1:{srv.port}/ws/teleop?token={TOKEN}") as ws:
            from pliant.control.delta import inverse_kinematics

            g = srv.app.state.params.delta
            for i in range(n):
                z = 0.12 + 0.03 * ((i * 7919) % 100) / 100.0  # distinct targets
                target = [0.0, 0.0, z]
                th0 = round(float(inverse_kinematics(target, g).theta[0]), 9)
                seen.pop(th0, None)
                t0 = time.perf_counter()
                ws.send(json.dumps({"p_DE_m": target, "id": i}))
                ws.recv()
                # compensation is off for exact matching (below); wait for the tick that sends it
                t_end = t0 + 0.1
                while th0 not in seen and time.perf_counter() < t_end:
                    time.sleep(0.0002)
                if th0 in seen:
                    lat.append((seen[th0] - t0) * 1e3)
                time.sleep(0.01)
    finally:
        sim.command_arm = orig
    return statistics.median(lat), _q(lat, 0.95)


def state_latency(srv: RunningServer, clients: int, seconds: float) -> tuple[float, float]:
    from websockets.sync.client import connect

    lat: list[float] = []
    lock = threading.Lock()

    def one() -> None:
        with connect(f"ws://127.0.0.1:{srv.port}/ws/state?token={TOKEN}&rate_hz=60", max_size=None) as ws:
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


def viser_viewers(srv: RunningServer, n: int, stop: threading.Event) -> list[threading.Thread]:
    """n headless viewers on the viser view through the proxy (camera message sent, frames drained)."""
    import msgspec
    import viser
    from websockets.sync.client import connect

    cam = msgspec.msgpack.encode(dict(type="ViewerCameraMessage", wxyz=(1.0, 0.0, 0.0, 0.0), position=(2.0, 2.0, 2.0),
                                      fov=1.0, near=0.01, far=100.0, image_height=600, image_width=800,
                                      look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0)))  # fmt: skip

    def one() -> None:
        with connect(f"ws://127.0.0.1:{srv.port}/viser?token={TOKEN}", subprotocols=[f"viser-v{viser.__version__}"],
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


def jitter_window(srv: RunningServer, seconds: float) -> tuple[float, float]:
    loop = srv.loop
    loop._jitter.clear()
    time.sleep(seconds)
    j = loop.jitter_samples()
    return _q(j, 0.5), _q(j, 0.99)


def bench_server(quick: bool) -> list[tuple[str, str, str, str]]:
    rows = []
    secs = 3.0 if quick else 10.0
    with RunningServer(ui=True) as srv:
        time.sleep(1.0)
        srv.app.state.commands.set_compensation(False)  # the servo goal is then exactly the IK of the target
        period_ms = 1e3 / srv.loop.rate_hz
        med, p95 = teleop_latency(srv, 50 if quick else 300)
        rows.append(("command → servo goal latency through `/ws/teleop`", f"{med:.2f} ms", f"{p95:.2f} ms (p95)",
                     f"target < one period + 5 ms = {period_ms + 5:.1f} ms"))  # fmt: skip
        for n in (1, 10):
            med, p95 = state_latency(srv, n, secs)
            rows.append((f"state → client latency, `/ws/state` at 60 Hz, {n} client(s)", f"{med:.2f} ms",
                         f"{p95:.2f} ms (p95)", "snapshot publish to client receipt"))  # fmt: skip
        p50, p99 = jitter_window(srv, secs)
        rows.append(
            (
                "control-loop period jitter, 0 viewers",
                f"{p50:.3f} ms",
                f"{p99:.3f} ms (p99)",
                "target p99 < 1 ms",
            )
        )
        stop = threading.Event()
        ts = viser_viewers(srv, 10, stop)
        time.sleep(2.0)
        p50, p99 = jitter_window(srv, secs)
        rows.append(("control-loop period jitter, 10 viser viewers", f"{p50:.3f} ms", f"{p99:.3f} ms (p99)",
                     "target p99 < 1 ms"))  # fmt: skip
        stop.set()
        for t in ts:
            t.join(2)
    return rows
