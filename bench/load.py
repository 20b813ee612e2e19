"""Bounded load test on loopback: 20 viewers on /ws/state and the viser view, plus 200 API requests
per second, for 60 s, from a second process, against `pliant serve` (flight core and web front in
their own processes); the core's loop figures and both processes' memory, unloaded first, in the
same run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import httpx

from bench.core import loop_figures
from bench.serve import ServeProcess, rss_mb

TOKEN = "load-token"


def _light_latency(srv: ServeProcess, seconds: float) -> float:
    lat = []
    with httpx.Client(base_url=srv.url, headers=srv.headers) as c:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            c.post("/api/arm/target", json={"p_DE_m": [0.0, 0.0, 0.13]})
            lat.append((time.perf_counter() - t0) * 1e3)
            time.sleep(0.2)
    lat.sort()
    return lat[int(0.95 * (len(lat) - 1))]


def _mem(srv: ServeProcess) -> dict[str, float]:
    return {"core_mb": rss_mb(srv.core_pid), "front_mb": rss_mb(srv.front_pid)}


def run_load(seconds: float = 60.0, viewers: int = 20, rps: float = 200.0, unloaded_s: float = 10.0) -> dict:
    with ServeProcess(token=TOKEN, env={"PLIANT_SIM_START_LANDED": "false"}) as srv:
        time.sleep(2.0)
        mem0 = _mem(srv)
        f0 = loop_figures(srv, unloaded_s)
        lat0 = _light_latency(srv, 3.0)
        env = dict(os.environ, PYTHONPATH=os.getcwd())
        p = subprocess.Popen([sys.executable, "-m", "bench.load_clients", "--port", str(srv.port), "--token", TOKEN,
                              "--viewer-token", srv.viewer_token,
                              "--seconds", str(seconds), "--viewers", str(viewers), "--rps", str(rps)],
                             stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
        time.sleep(3.0)  # the clients connect
        f1 = loop_figures(srv, max(1.0, seconds - 6.0))
        out, _ = p.communicate(timeout=seconds + 60)
        clients = json.loads(out.strip().splitlines()[-1])
        time.sleep(2.0)
        mem1 = _mem(srv)
        time.sleep(5.0)
        mem2 = _mem(srv)
        warnings = srv.state()["warnings"]
        return {
            "unloaded": {**f0, "command_latency_p95_ms": lat0, **mem0},
            "loaded": {**f1, **clients},
            "mem_after": mem1,
            "mem_after_settle": mem2,
            "warnings": warnings,
            "seconds": seconds,
            "viewers": viewers,
            "rps": rps,
        }


def bench_load(quick: bool) -> list[tuple[str, str, str, str]]:
    r = run_load(seconds=10.0 if quick else 60.0, unloaded_s=3.0 if quick else 10.0)
    u, ld = r["unloaded"], r["loaded"]
    m1, m2 = r["mem_after"], r["mem_after_settle"]
    return [
        ("loop jitter p99 (columns: unloaded, under load)", f"{u['jitter_p99_ms']:.3f} ms",
         f"{ld['jitter_p99_ms']:.3f} ms", f"loop rate {u['rate_hz']:.2f} → {ld['rate_hz']:.2f} Hz"),
        ("command latency p95, POST /api/arm/target (columns: unloaded, under load)", f"{u['command_latency_p95_ms']:.2f} ms",
         f"{ld['command_latency_p95_ms']:.2f} ms", f"{ld['requests']} requests, status {ld['codes']}"),
        ("memory RSS core / front (columns: before, after → 5 s later)", f"{u['core_mb']:.0f} / {u['front_mb']:.0f} MB",
         f"{m1['core_mb']:.0f} / {m1['front_mb']:.0f} → {m2['core_mb']:.0f} / {m2['front_mb']:.0f} MB",
         f"{r['seconds']:.0f} s of load"),
    ]  # fmt: skip


if __name__ == "__main__":
    print(json.dumps(run_load(), indent=2))
