"""Bounded load test on loopback: 20 viewers on /ws/state and the viser view, plus 200 API requests
per second, for 60 s, from a second process; the server (embedded here) measures its loop jitter and
memory; the same figures unloaded come first, in the same run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import httpx

from pliant.server.settings import Settings
from pliant.web.embedded import EmbeddedServer

TOKEN = "load-token"


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _jitter(srv: EmbeddedServer, seconds: float) -> tuple[float, float]:
    loop = srv.loop
    loop._jitter.clear()
    k0 = loop._ticks
    t0 = time.monotonic()
    time.sleep(seconds)
    j = sorted(loop.jitter_samples())
    rate = (loop._ticks - k0) / (time.monotonic() - t0)
    return j[int(0.99 * (len(j) - 1))], rate


def _light_latency(srv: EmbeddedServer, seconds: float) -> float:
    lat = []
    with httpx.Client(base_url=srv.url, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            c.post("/api/arm/target", json={"p_DE_m": [0.0, 0.0, 0.13]})
            lat.append((time.perf_counter() - t0) * 1e3)
            time.sleep(0.2)
    lat.sort()
    return lat[int(0.95 * (len(lat) - 1))]


def run_load(seconds: float = 60.0, viewers: int = 20, rps: float = 200.0, unloaded_s: float = 10.0) -> dict:
    with EmbeddedServer(Settings(port=0, record_dir="", sim_start_landed=False), TOKEN) as srv:
        time.sleep(2.0)
        mem0 = rss_mb()
        jit0, rate0 = _jitter(srv, unloaded_s)
        lat0 = _light_latency(srv, 3.0)
        env = dict(os.environ, PYTHONPATH=os.getcwd())
        p = subprocess.Popen([sys.executable, "-m", "bench.load_clients", "--port", str(srv.port), "--token", TOKEN,
                              "--seconds", str(seconds), "--viewers", str(viewers), "--rps", str(rps)],
                             stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
        time.sleep(3.0)  # the clients connect
        jit1, rate1 = _jitter(srv, max(1.0, seconds - 6.0))
        out, _ = p.communicate(timeout=seconds + 60)
        clients = json.loads(out.strip().splitlines()[-1])
        time.sleep(2.0)
        mem1 = rss_mb()
        time.sleep(5.0)
        mem2 = rss_mb()
        return {
            "unloaded": {
                "jitter_p99_ms": jit0,
                "loop_rate_hz": rate0,
                "command_latency_p95_ms": lat0,
                "rss_mb": mem0,
            },
            "loaded": {"jitter_p99_ms": jit1, "loop_rate_hz": rate1, **clients},
            "rss_after_mb": mem1,
            "rss_after_settle_mb": mem2,
            "seconds": seconds,
            "viewers": viewers,
            "rps": rps,
        }


def bench_load(quick: bool) -> list[tuple[str, str, str, str]]:
    r = run_load(seconds=10.0 if quick else 60.0, unloaded_s=3.0 if quick else 10.0)
    u, ld = r["unloaded"], r["loaded"]
    return [
        ("loop jitter p99 (columns: unloaded, under load)", f"{u['jitter_p99_ms']:.3f} ms",
         f"{ld['jitter_p99_ms']:.3f} ms", f"loop rate {u['loop_rate_hz']:.1f} → {ld['loop_rate_hz']:.1f} Hz"),
        ("command latency p95, POST /api/arm/target (columns: unloaded, under load)", f"{u['command_latency_p95_ms']:.2f} ms",
         f"{ld['command_latency_p95_ms']:.2f} ms", f"{ld['requests']} requests, status {ld['codes']}"),
        ("server memory RSS (columns: before, after → 5 s later)", f"{u['rss_mb']:.0f} MB",
         f"{r['rss_after_mb']:.0f} → {r['rss_after_settle_mb']:.0f} MB", f"{r['seconds']:.0f} s of load"),
    ]  # fmt: skip


if __name__ == "__main__":
    print(json.dumps(run_load(), indent=2))
