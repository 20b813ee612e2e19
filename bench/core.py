"""The flight core under the web side's worst: `pliant serve` (the core, the front and the teleop
gateway, as in production), measured side by side in one run.

For each scenario the core's loop statistics are reset, the scenario runs for S seconds, and the
loop's own figures are read back (rate from the mean period, period jitter p50/p99/max, overruns):

0. nothing running;
1. 20 `/ws/state` + 20 viser viewers + 200 API requests/s (a second process), with a teleop client at
   50 Hz measuring command -> servo goal latency (client send to the tick that sent the joint goal,
   both CLOCK_MONOTONIC on this machine), through the teleop gateway and through the front's
   `/ws/teleop` in alternating 2.5 s segments;
2. 50 MB chunked JSON bodies without a token, back to back;
3. teleop at 1000 messages/s from the control holder;
5. five live Foxglove clients on ``/ws/foxglove`` (every channel, the viewer token);
4. two CPU-bound processes at normal priority.

Then the tick cost p50 in flight with recording off and on: within one core, recording switched off
and on in alternating windows (bench/recorder_toggle.py), and three pairs of servers, alternating,
and the median of the three ratios.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import threading
import time
from typing import Any

from bench.foxglove_clients import foxglove_clients
from bench.serve import ServeProcess

TOKEN = "bench-core-token"


def _q(a: list[float], f: float) -> float:
    a = sorted(a)
    return a[min(len(a) - 1, int(f * len(a)))] if a else float("nan")


def api_prober(srv: ServeProcess, t_end: float, out: list[float], period_s: float = 0.2) -> threading.Thread:
    """``POST /api/arm/target`` every ``period_s`` until ``t_end`` (one kept connection, as a script
    has): the API command latency of a scenario, in ms, into ``out``."""

    def run() -> None:
        with srv.client() as c:
            while time.monotonic() < t_end:
                t0 = time.perf_counter()
                try:
                    c.post("/api/arm/target", json={"p_DE_m": [0.0, 0.0, 0.13]})
                    out.append((time.perf_counter() - t0) * 1e3)
                except Exception:  # noqa: BLE001 - not answered within the client's 10 s: counted as such
                    out.append(10_000.0)
                time.sleep(period_s)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def loop_figures(srv: ServeProcess, seconds: float, during: Any = None) -> dict[str, Any]:
    """The loop's figures over a scenario, with the front's longest event-loop stall and the API
    command p95 (a prober at 5 Hz) over the same time."""
    api: list[float] = []
    with srv.client() as c:
        assert c.post("/api/diagnostics/loop/reset").status_code == 200
        assert c.post("/api/diagnostics/front/reset").status_code == 200
        t_end = time.monotonic() + seconds
        if during is not None:
            during(t_end)
        prober = api_prober(srv, t_end, api)
        while time.monotonic() < t_end:
            time.sleep(0.1)
        time.sleep(0.15)  # the stats shown are refreshed ten times a second
        lp = c.get("/api/state").json()["loop"]
        front = c.get("/api/diagnostics/front").json()
        stall = front["loop_stall_max_ms"]
        prober.join(15)
    return {
        "front_stall_max_ms": stall,
        "front_gc_pause_max_ms": front.get("gc_pause_max_ms", float("nan")),
        "api_p95_ms": _q(api, 0.95),
        "api_n": len(api),
        "rate_hz": 1e3 / lp["period_mean_ms"] if lp["period_mean_ms"] else 0.0,
        "jitter_p50_ms": lp["jitter_p50_ms"],
        "jitter_p99_ms": lp["jitter_p99_ms"],
        "jitter_max_ms": lp["jitter_max_ms"],
        "overruns": lp["overruns"],
        "tick_cost_p50_ms": lp["tick_cost_p50_ms"],
        "ticks": lp["ticks"],
        "priority": lp["priority"],
    }


def _fly(srv: ServeProcess) -> None:
    with srv.client() as c:
        assert c.post("/api/vehicle/arm").status_code == 200
        assert c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0}).status_code == 200
    srv.wait_state(lambda s: s["phase"] == "flying" and abs(s["p_WB"][2] + 1.0) < 0.05)


def teleop_client(
    srv: ServeProcess, rate_hz: float, t_end: float, out: dict[str, Any], url: str = ""
) -> threading.Thread:
    """A control holder on /ws/teleop (``url``; by default the teleop gateway's) sending arm targets
    at ``rate_hz`` until ``t_end``; collects the latency from its send to the tick that sent the
    servo goal (``t_applied``). Samples accumulate in ``out`` across calls (see :func:`_summary`)."""
    from websockets.sync.client import connect

    def run() -> None:
        lat: list[float] = out.setdefault("_lat", [])
        front: list[float] = out.setdefault("_front", [])  # client send -> the web process read it
        core: list[float] = out.setdefault("_core", [])  # the web process read it -> the tick sent the goal
        sent = answered = superseded = 0
        sends: dict[int, float] = {}
        with connect(url or srv.teleop_ws, additional_headers=srv.headers, max_size=None) as ws:
            stop = threading.Event()

            def reader() -> None:
                nonlocal answered, superseded
                while not stop.is_set():
                    try:
                        r = json.loads(ws.recv(timeout=0.5))
                    except TimeoutError:
                        continue
                    except Exception:  # noqa: BLE001 - closed
                        return
                    answered += 1
                    if r.get("superseded"):
                        superseded += 1
                    elif r.get("ok") and r.get("t_applied") and r.get("id") in sends:
                        lat.append((r["t_applied"] - sends[r["id"]]) * 1e3)
                        front.append((r["t_received"] - sends[r["id"]]) * 1e3)
                        core.append((r["t_applied"] - r["t_received"]) * 1e3)

            ws.send(json.dumps({"takeover": True}))  # viewers' browsers may hold control: take it
            rt = threading.Thread(target=reader, daemon=True)
            rt.start()
            period = 1.0 / rate_hz
            rng = random.Random(1)  # a period that is not a multiple of the loop's: every tick phase
            nxt = time.monotonic()
            i = 0
            while time.monotonic() < t_end:
                z = 0.12 + 0.03 * ((i * 7919) % 100) / 100.0
                sends[i] = time.monotonic()
                ws.send(json.dumps({"p_DE_m": [0.0, 0.0, z], "id": i}))
                sent += 1
                i += 1
                nxt += period * rng.uniform(0.75, 1.25)
                d = nxt - time.monotonic()
                if d > 0:
                    time.sleep(d)
            time.sleep(0.5)
            stop.set()
            rt.join(2)
        out["sent"] = out.get("sent", 0) + sent
        out["answered"] = out.get("answered", 0) + answered
        out["superseded"] = out.get("superseded", 0) + superseded
        _summary(out)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _summary(out: dict[str, Any]) -> None:
    lat, front, core = out.get("_lat", []), out.get("_front", []), out.get("_core", [])
    out.update(latency_p50_ms=_q(lat, 0.5), latency_p95_ms=_q(lat, 0.95), latency_n=len(lat),
               front_p50_ms=_q(front, 0.5), front_p95_ms=_q(front, 0.95),
               core_p50_ms=_q(core, 0.5), core_p95_ms=_q(core, 0.95))  # fmt: skip


def teleop_alternating(srv: ServeProcess, rate_hz: float, t_end: float, outs: dict[str, dict[str, Any]],
                       segment_s: float = 2.5) -> threading.Thread:  # fmt: skip
    """The same holder through the teleop gateway and through the front's /ws/teleop, alternating
    every ``segment_s`` under the same load: the two paths side by side."""
    urls = {"gateway": srv.teleop_ws, "front": f"ws://127.0.0.1:{srv.port}/ws/teleop"}

    def run() -> None:
        i = 0
        while time.monotonic() < t_end - 0.5:
            name = ("gateway", "front")[i % 2]
            seg_end = min(t_end, time.monotonic() + segment_s)
            teleop_client(srv, rate_hz, seg_end, outs.setdefault(name, {}), urls[name]).join(segment_s + 10)
            i += 1

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def chunked_flood(port: int, t_end: float, mb: int = 50) -> threading.Thread:
    """Back-to-back chunked POSTs of ``mb`` MB without a token (raw socket: nothing buffers it)."""

    def run() -> None:
        chunk = b"[" + b"1," * 32767 + b"1]"
        n_chunks = mb * 1024 * 1024 // len(chunk)
        while time.monotonic() < t_end:
            try:
                s = socket.create_connection(("127.0.0.1", port), timeout=5)
                s.sendall(b"POST /api/arm/target HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                          b"Transfer-Encoding: chunked\r\n\r\n")  # fmt: skip
                for _ in range(n_chunks):
                    if time.monotonic() >= t_end:
                        break
                    s.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
                s.sendall(b"0\r\n\r\n")
                s.recv(1024)
                s.close()
            except OSError:
                time.sleep(0.01)  # refused or reset: the server hung up early, which is what it should do

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def run_core_bench(seconds: float = 20.0) -> dict[str, Any]:
    res: dict[str, Any] = {"seconds": seconds}
    # load (1)'s 20 viewers of the 3D view all come from loopback with the viewer token: above the
    # default cap per address (16), which would refuse 4 of them (503) and lighten the load measured
    with ServeProcess(
        token=TOKEN, env={"PLIANT_SIM_START_LANDED": "false", "PLIANT_VIEWER_MAX_PER_CLIENT": "32"}
    ) as srv:
        time.sleep(2.0)
        res["0 nothing"] = loop_figures(srv, seconds)

        # (1) viewers and API load from a second process, plus a teleop holder at 50 Hz, through
        # the teleop gateway and through the front in turn
        tele: dict[str, dict[str, Any]] = {}

        def load(t_end: float) -> None:
            env = dict(os.environ, PYTHONPATH=os.getcwd())
            secs = t_end - time.monotonic()
            res["_load_proc"] = subprocess.Popen(
                [sys.executable, "-m", "bench.load_clients", "--port", str(srv.port), "--token", TOKEN,
                 "--viewer-token", srv.viewer_token,
                 "--seconds", f"{secs:.1f}", "--viewers", "20", "--rps", "200"],
                stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
            time.sleep(2.0)
            res["_tele"] = teleop_alternating(srv, 50.0, t_end - 0.5, tele)

        res["1 20+20 viewers, 200 req/s"] = loop_figures(srv, seconds, load)
        out, _ = res.pop("_load_proc").communicate(timeout=120)
        res.pop("_tele").join(30)
        res["1 clients"] = json.loads(out.strip().splitlines()[-1])
        for d in tele.values():
            for k in ("_lat", "_front", "_core"):
                d.pop(k, None)  # the raw samples: summarised already
        res["1 teleop 50 Hz"] = tele.get("gateway", {})
        res["1 teleop 50 Hz via the front"] = tele.get("front", {})

        # (2) 50 MB chunked bodies without a token
        res["2 50 MB chunked, no token"] = loop_figures(
            srv, seconds, lambda t_end: chunked_flood(srv.port, t_end)
        )

        # (3) teleop at 1000 msg/s from the holder
        fast: dict[str, Any] = {}
        holder: list[threading.Thread] = []
        res["3 teleop 1000 msg/s"] = loop_figures(
            srv, seconds, lambda t_end: holder.append(teleop_client(srv, 1000.0, t_end, fast))
        )
        for t in holder:
            t.join(10)
        for k in ("_lat", "_front", "_core"):
            fast.pop(k, None)
        res["3 teleop client"] = fast

        # (5) five live Foxglove clients (/ws/foxglove), every channel subscribed, viewer token
        fox: dict[str, Any] = {}
        res["5 five live Foxglove clients"] = loop_figures(
            srv, seconds, lambda t_end: foxglove_clients(srv.port, srv.viewer_token, 5, t_end, fox)
        )
        res["5 Foxglove clients"] = fox

        # (4) two CPU-bound processes at normal priority
        hogs: list[subprocess.Popen[bytes]] = []

        def burn(t_end: float) -> None:
            for _ in range(2):
                hogs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))

        try:
            res["4 two CPU-bound processes"] = loop_figures(srv, seconds, burn)
        finally:
            for h in hogs:
                h.kill()
                h.wait()

    # Recording off and on, in flight (the record rate is the flying one): PAIRS pairs, alternating,
    # because one pair of servers started one after the other moved by +-10 % on this shared machine.
    pairs = []
    for _ in range(TICK_COST_PAIRS):
        pair = {}
        for name, rec in (("off", ""), ("on", "/tmp/pliant-bench-records")):
            with ServeProcess(token=TOKEN, record_dir=rec) as srv:
                _fly(srv)
                pair[name] = loop_figures(srv, seconds / 2)["tick_cost_p50_ms"]
        pairs.append(pair)
    res["tick cost pairs"] = pairs
    # ... and within one core: recording off and on in alternating windows (bench/recorder_toggle.py)
    out = subprocess.run([sys.executable, "-m", "bench.recorder_toggle", "3", "12"], capture_output=True, text=True,
                         timeout=300, env=dict(os.environ, PYTHONPATH=os.getcwd()), check=True)  # fmt: skip
    res["tick cost toggle"] = json.loads(out.stdout.strip().splitlines()[-1])
    return res


#: off/on server pairs for the recorder's tick cost (the median ratio is reported)
TICK_COST_PAIRS = 3


def bench_core(quick: bool) -> list[tuple[str, str, str, str]]:
    r = run_core_bench(seconds=5.0 if quick else 20.0)
    rows = []
    for key in ("0 nothing", "1 20+20 viewers, 200 req/s", "2 50 MB chunked, no token", "3 teleop 1000 msg/s",
                "5 five live Foxglove clients", "4 two CPU-bound processes"):  # fmt: skip
        f = r[key]
        rows.append((f"loop under: {key[2:]}", f"{f['rate_hz']:.2f} Hz", f"p99 {f['jitter_p99_ms']:.3f} ms",
                     f"p50 {f['jitter_p50_ms']:.3f}, max {f['jitter_max_ms']:.2f} ms, {f['overruns']} overruns, "
                     f"{f['priority']}"))  # fmt: skip
        rows.append((f"  the front under: {key[2:]}: its longest event-loop stall; API command p95",
                     f"{f['front_stall_max_ms']:.0f} ms", f"p95 {f['api_p95_ms']:.1f} ms",
                     f"POST /api/arm/target at 5 Hz, {f['api_n']} samples; its longest garbage collection "
                     f"{f['front_gc_pause_max_ms']:.0f} ms; goal: stall < 100 ms, p95 < 20 ms"))  # fmt: skip
    fx = r["5 Foxglove clients"]
    rows.append(("  the 5 live Foxglove clients received (all channels, viewer token)", f"{fx['messages']} messages",
                 f"{fx['bytes'] / 1e6:.1f} MB", f"{fx['clients']} connected, {fx['errors']} errors"))  # fmt: skip
    t = r["1 teleop 50 Hz"]
    tf = r["1 teleop 50 Hz via the front"]
    rows.append(("command → servo goal via the teleop gateway under load (1)", f"{t['latency_p50_ms']:.2f} ms",
                 f"p95 {t['latency_p95_ms']:.2f} ms", f"{t['latency_n']} samples; goal < 4 ms period + 2 ms"))  # fmt: skip
    rows.append(("  of which: client → the gateway read it", f"{t['front_p50_ms']:.2f} ms",
                 f"p95 {t['front_p95_ms']:.2f} ms", "its own process and event loop"))  # fmt: skip
    rows.append(("  of which: the gateway → the tick that sent the goal", f"{t['core_p50_ms']:.2f} ms",
                 f"p95 {t['core_p95_ms']:.2f} ms", "channel + waiting for the next 4 ms tick"))  # fmt: skip
    ratio = tf["latency_p95_ms"] / t["latency_p95_ms"] if t.get("latency_p95_ms") else float("nan")
    rows.append(("  the same, through the front's /ws/teleop (alternating)", f"{tf['latency_p50_ms']:.2f} ms",
                 f"p95 {tf['latency_p95_ms']:.2f} ms", f"{tf['latency_n']} samples; front part p95 "
                 f"{tf['front_p95_ms']:.2f} ms; p95 front / gateway {ratio:.2f}"))  # fmt: skip
    f3 = r["3 teleop client"]
    rows.append(("command → servo goal via /ws/teleop at 1000 msg/s, no other load", f"{f3['latency_p50_ms']:.2f} ms",
                 f"p95 {f3['latency_p95_ms']:.2f} ms", f"{f3['latency_n']} applied, {f3['superseded']} superseded"))  # fmt: skip
    c = r["1 clients"]
    rows.append(("API POST /api/arm/target under load (1)", f"{c['command_latency_p50_ms']:.2f} ms",
                 f"p95 {c['command_latency_p95_ms']:.2f} ms", f"{c['requests']} requests, status {c['codes']}"))  # fmt: skip
    pairs = r["tick cost pairs"]
    ratios = sorted(p["on"] / p["off"] if p["off"] else float("nan") for p in pairs)
    med = ratios[len(ratios) // 2]
    offs = sorted(p["off"] for p in pairs)
    ons = sorted(p["on"] for p in pairs)
    each = ", ".join(f"{p['off']:.3f} → {p['on']:.3f}" for p in pairs)
    rows.append(("tick cost p50 in flight, recording off → on (medians of the pairs)",
                 f"{offs[len(offs) // 2]:.3f} ms", f"{ons[len(ons) // 2]:.3f} ms",
                 f"median ratio {med:.3f} over {len(pairs)} alternating pairs ({each} ms; goal within 1.10)"))  # fmt: skip
    tg = r["tick cost toggle"]
    rows.append(("tick cost p50 in flight, recording off → on, within one core", f"{tg['off_median_ms']:.3f} ms",
                 f"{tg['on_median_ms']:.3f} ms", f"ratio {tg['ratio']:.3f} (adjacent windows: "
                 f"{tg['ratio_of_adjacent_windows']:.3f}); {tg['windows']} alternating {tg['window_s']:.0f} s windows, "
                 f"{tg['written']} records written, {tg['dropped']} dropped; goal within 1.10"))  # fmt: skip
    return rows


if __name__ == "__main__":
    print(
        json.dumps(run_core_bench(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0), indent=2, default=str)
    )
