"""Live Foxglove clients for the benchmarks: N clients of ``/ws/foxglove`` (the Foxglove WebSocket
protocol, written from its spec), each subscribed to every channel with the viewer token, counting
what they receive until ``t_end``. ``python -m bench.foxglove_clients [seconds]`` runs the loop's
figures with nothing and with 5 clients, side by side, on one `pliant serve`."""

from __future__ import annotations

import json
import sys
import threading
import time
from typing import Any

from bench.serve import ServeProcess

PROTO = "foxglove.sdk.v1"


def foxglove_clients(
    port: int, token: str, n: int, t_end: float, out: dict[str, Any]
) -> list[threading.Thread]:
    """Start ``n`` client threads; ``out`` gets ``messages``, ``bytes`` and ``clients`` (connected)."""
    from websockets.sync.client import connect

    lock = threading.Lock()
    out.update(messages=0, bytes=0, clients=0, errors=0)

    def run() -> None:
        try:
            with connect(f"ws://127.0.0.1:{port}/ws/foxglove?token={token}", subprotocols=[PROTO],
                         max_size=None, open_timeout=10) as ws:  # fmt: skip
                json.loads(ws.recv(timeout=10))  # serverInfo
                adv = json.loads(ws.recv(timeout=10))
                subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(adv["channels"], start=1)]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                with lock:
                    out["clients"] += 1
                while time.monotonic() < t_end:
                    try:
                        m = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    with lock:
                        out["messages"] += 1
                        out["bytes"] += len(m)
        except Exception:  # noqa: BLE001 - counted: a client that could not stay connected
            with lock:
                out["errors"] += 1

    threads = [threading.Thread(target=run, daemon=True) for _ in range(n)]
    for t in threads:
        t.start()
    return threads


def run(seconds: float = 20.0) -> dict[str, Any]:
    from bench.core import TOKEN, loop_figures

    res: dict[str, Any] = {}
    with ServeProcess(token=TOKEN, env={"PLIANT_SIM_START_LANDED": "false"}) as srv:
        time.sleep(2.0)
        res["0 nothing"] = loop_figures(srv, seconds)
        fox: dict[str, Any] = {}
        res["5 five live Foxglove clients"] = loop_figures(
            srv, seconds, lambda t_end: foxglove_clients(srv.port, srv.viewer_token, 5, t_end, fox)
        )
        res["5 clients"] = fox
    return res


if __name__ == "__main__":
    print(json.dumps(run(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0), indent=2))
