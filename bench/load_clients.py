"""Load generator (a separate process): N viewers on /ws/state and on the viser view (or M there), plus R API
requests per second (GET /api/state and POST /api/arm/target alternately), for S seconds, on
loopback only. Prints one JSON line: the command latencies measured."""

from __future__ import annotations

import argparse
import json
import statistics
import threading
import time

import httpx


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--token", required=True)
    ap.add_argument("--viewer-token", default="", help="the 3D viewers' token (default: --token)")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--viewers", type=int, default=20)
    ap.add_argument(
        "--viser-viewers", type=int, default=-1, help="viewers of the 3D view (default: --viewers)"
    )
    ap.add_argument("--rps", type=float, default=200.0)
    a = ap.parse_args()
    base = f"http://127.0.0.1:{a.port}"
    stop = threading.Event()
    from websockets.sync.client import connect

    from bench.server import viser_viewers

    class _Srv:  # what viser_viewers needs
        port = a.port

    import bench.server as bs

    bs.TOKEN = a.token
    threads = viser_viewers(
        _Srv(), a.viewers if a.viser_viewers < 0 else a.viser_viewers, stop, a.viewer_token
    )  # type: ignore[arg-type]
    received = [0]
    per_viewer = [0] * a.viewers

    def state_viewer(i: int) -> None:
        with connect(f"ws://127.0.0.1:{a.port}/ws/state?token={a.token}&rate_hz=30", max_size=None) as ws:
            while not stop.is_set():
                try:
                    ws.recv(timeout=0.5)
                    received[0] += 1
                    per_viewer[i] += 1
                except TimeoutError:
                    pass

    for i in range(a.viewers):
        t = threading.Thread(target=state_viewer, args=(i,), daemon=True)
        t.start()
        threads.append(t)
    lat: list[float] = []
    codes: dict[int, int] = {}
    lock = threading.Lock()
    h = {"Authorization": f"Bearer {a.token}"}
    workers = 8
    count = [0]

    def worker(w: int) -> None:
        # Each worker offers rps/workers requests per second on its own connection.
        period = workers / a.rps
        with httpx.Client(base_url=base, headers=h, timeout=5.0) as c:
            t_end = time.monotonic() + a.seconds
            nxt = time.monotonic() + w * period / workers
            k = w
            while time.monotonic() < t_end:
                time.sleep(max(0.0, nxt - time.monotonic()))
                nxt += period
                t0 = time.perf_counter()
                if k % 2:
                    r = c.post("/api/arm/target", json={"p_DE_m": [0.0, 0.0, 0.12 + 0.03 * (k % 7) / 7]})
                else:
                    r = c.get("/api/state")
                dt = (time.perf_counter() - t0) * 1e3
                with lock:
                    if k % 2:
                        lat.append(dt)
                    codes[r.status_code] = codes.get(r.status_code, 0) + 1
                    count[0] += 1
                k += workers

    ws_ = [threading.Thread(target=worker, args=(w,)) for w in range(workers)]
    for t in ws_:
        t.start()
    for t in ws_:
        t.join()
    k = count[0]
    stop.set()
    lat.sort()
    print(
        json.dumps(
            {
                "requests": k,
                "codes": codes,
                "command_latency_p50_ms": statistics.median(lat),
                "command_latency_p95_ms": lat[int(0.95 * len(lat))],
                "state_messages": received[0],
                "state_messages_min_per_viewer": min(per_viewer) if per_viewer else 0,
            }
        )
    )


if __name__ == "__main__":
    main()
