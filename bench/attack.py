"""Crowding the operator out, as issue 32 tried it, from outside (loopback addresses 127.0.0.x only;
every loop is bounded and stops by itself):

* **slowloris**: from each of several source addresses, connections that send a request line and
  then a header byte every 0.5 s, never finishing; closed ones are opened again every 0.5 s;
* **viewers**: ``/ws/state`` streams with the viewer token from the operator's own address, as many
  as asked; refused ones are tried again every 0.5 s;
* the **operator's probe**: new connections, one per try (a new request never rides a connection
  the attack could not touch), alternating ``GET /api/state``, ``POST /api/vehicle/kill`` and, on the
  teleop gateway, a ``/ws/teleop`` session's first answer; each try counts as a success when it is
  answered (200, or 409 for a command the state refuses) within ``within_s``.

``python -m bench.attack`` runs the three scenarios against one ``pliant serve`` on the simulator
and prints the figures side by side (``--sitl``: the server on the SITL path, the simulator behind
real MAVLink and Dynamixel Protocol 2.0 in a process of its own); :func:`bench_attack` is
``make bench``'s section.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import statistics
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import httpx

from bench.serve import ServeProcess

TOKEN = "attack-operator-token-0123"
VIEWER = "attack-viewer-token-3210"


class Slowloris:
    """``per_addr`` never-finished requests from each of ``addrs`` to each of ``ports``, topped up
    every ``period_s``, for at most ``max_s``."""

    def __init__(self, ports: list[int], addrs: list[str], per_addr: int, period_s: float = 0.5,
                 max_s: float = 120.0) -> None:  # fmt: skip
        self.ports, self.addrs, self.per_addr = ports, addrs, per_addr
        self.period_s, self.max_s = period_s, max_s
        self.stop = threading.Event()
        self.opened = 0
        self.closed_by_server = 0
        self._socks: dict[tuple[int, str], list[socket.socket]] = {(p, a): [] for p in ports for a in addrs}
        self._t = threading.Thread(target=self._run, name="slowloris", daemon=True)

    def __enter__(self) -> Slowloris:
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self._t.join(10)
        for socks in self._socks.values():
            for s in socks:
                s.close()

    def holding(self) -> int:
        return sum(len(v) for v in self._socks.values())

    def _open(self, port: int, addr: str) -> socket.socket | None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        try:
            s.bind((addr, 0))
            s.connect_ex(("127.0.0.1", port))
        except OSError:
            s.close()
            return None
        self.opened += 1
        return s

    def _run(self) -> None:
        t_end = time.monotonic() + self.max_s
        line = b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        started: set[socket.socket] = set()  # the request line is sent; then a header byte a period
        while not self.stop.is_set() and time.monotonic() < t_end:
            for (port, addr), socks in self._socks.items():
                alive = []
                for s in socks:
                    try:
                        try:
                            if not s.recv(4096):  # closed by the server
                                raise ConnectionResetError
                        except BlockingIOError:
                            pass  # nothing to read: still open
                        s.send(b"X-a: b\r\n" if s in started else line)
                        started.add(s)
                        alive.append(s)
                    except (BlockingIOError, InterruptedError):
                        alive.append(s)  # still connecting
                    except OSError:
                        self.closed_by_server += 1
                        started.discard(s)
                        s.close()
                while len(alive) < self.per_addr:
                    s = self._open(port, addr)
                    if s is None:
                        break
                    alive.append(s)
                socks[:] = alive
            time.sleep(self.period_s)


class Viewers:
    """``n`` ``/ws/state`` streams with the viewer token from ``addr``; refused ones retried every
    ``period_s``; for at most ``max_s``."""

    def __init__(self, port: int, n: int, addr: str = "127.0.0.1", period_s: float = 0.5,
                 max_s: float = 120.0, rate_hz: float = 30.0, token: str = VIEWER) -> None:  # fmt: skip
        self.port, self.n, self.addr, self.token = port, n, addr, token
        self.period_s, self.max_s, self.rate_hz = period_s, max_s, rate_hz
        self.stop = threading.Event()
        self.open = 0
        self.refused = 0
        self.frames = 0
        self._t = threading.Thread(target=lambda: asyncio.run(self._main()), name="viewers", daemon=True)

    def __enter__(self) -> Viewers:
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self._t.join(20)

    async def _one(self, t_end: float) -> None:
        from websockets.asyncio.client import connect

        url = f"ws://127.0.0.1:{self.port}/ws/state?rate_hz={self.rate_hz:g}&token={self.token}"
        while not self.stop.is_set() and time.monotonic() < t_end:
            try:
                async with connect(url, open_timeout=5, max_size=None, local_addr=(self.addr, 0)) as ws:
                    self.open += 1
                    try:
                        while not self.stop.is_set() and time.monotonic() < t_end:
                            try:
                                await asyncio.wait_for(ws.recv(), 0.5)
                                self.frames += 1
                            except TimeoutError:
                                pass
                    finally:
                        self.open -= 1
            except Exception:  # noqa: BLE001 - refused (503) or closed: try again
                self.refused += 1
            await asyncio.sleep(self.period_s)

    async def _main(self) -> None:
        t_end = time.monotonic() + self.max_s
        await asyncio.gather(*(self._one(t_end) for _ in range(self.n)), return_exceptions=True)


def _attack_main(kind: str, kw: dict[str, Any], stop: Any, out: Any) -> None:
    a = Slowloris(**kw) if kind == "slowloris" else Viewers(**kw)
    with a:
        stop.wait(a.max_s)
    if isinstance(a, Slowloris):
        out.put({"holding": a.holding(), "opened": a.opened, "closed_by_server": a.closed_by_server})
    else:
        out.put({"open": a.open, "refused": a.refused, "frames": a.frames})


class Attacking:
    """An attack (:class:`Slowloris` or :class:`Viewers`) in a process of its own, as an attacker's
    is (in the prober's process it would share its interpreter lock and slow the probe itself);
    ``stats`` once it has stopped."""

    def __init__(self, kind: str, **kw: Any) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self._stop, self._out = ctx.Event(), ctx.Queue()
        self._p = ctx.Process(target=_attack_main, args=(kind, kw, self._stop, self._out), daemon=True)
        self.stats: dict[str, Any] = {}

    def __enter__(self) -> Attacking:
        self._p.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        try:
            self.stats = self._out.get(timeout=30)
        except Exception:  # noqa: BLE001 - it died: no figures
            self.stats = {}
        self._p.join(10)
        if self._p.is_alive():
            self._p.kill()


@dataclass
class Probe:
    """The operator's tries: each a new connection; answered (200/409) within ``within_s`` or not."""

    tries: int = 0
    ok: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    @property
    def success_pct(self) -> float:
        return 100.0 * self.ok / self.tries if self.tries else float("nan")

    def q(self, f: float) -> float:
        a = sorted(self.latencies_ms)
        return a[min(len(a) - 1, int(f * len(a)))] if a else float("nan")


def probe(srv: ServeProcess, n: int = 100, within_s: float = 1.0, pause_s: float = 0.05) -> Probe:
    """``n`` operator tries (``srv.token``), a new connection each, bounded: each waits at most 10 s."""
    from websockets.sync.client import connect

    pr = Probe()
    hdr = {"Authorization": f"Bearer {srv.token}"}
    # One client, no connection kept: every request opens a new one (the client's own set-up, its
    # TLS context, is not what is measured)
    http = httpx.Client(
        base_url=srv.url, headers=hdr, timeout=10.0, limits=httpx.Limits(max_keepalive_connections=0)
    )
    for i in range(n):
        kind = ("state", "kill", "teleop")[i % 3]
        t0 = time.perf_counter()
        try:
            if kind == "teleop" and srv.teleop_port:
                with connect(f"ws://127.0.0.1:{srv.teleop_port}/ws/teleop", additional_headers=hdr,
                             origin=f"http://127.0.0.1:{srv.port}", open_timeout=10) as ws:  # fmt: skip
                    ws.send(json.dumps({"heartbeat": True, "id": i}))
                    d = json.loads(ws.recv(timeout=10))
                    good = d.get("id") == i
                    code = 200 if good else 0
            else:
                r = (http.get("/api/state") if kind == "state"
                     else http.post("/api/vehicle/kill", json={"confirm": True}))  # fmt: skip
                code = r.status_code
        except Exception as exc:  # noqa: BLE001 - a failure to count, with its reason
            code = 0
            pr.failures.append(f"{kind}: {type(exc).__name__}")
        dt = time.perf_counter() - t0
        pr.tries += 1
        pr.latencies_ms.append(dt * 1e3)
        if code in (200, 409) and dt <= within_s:
            pr.ok += 1
        elif code:
            pr.failures.append(f"{kind}: {code} in {dt:.2f} s")
        time.sleep(pause_s)
    http.close()
    return pr


def wait_until(pred: Any, timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


def kept_kills(client: Any, n: int, within_s: float = 0.1) -> Probe:
    """``n`` kills through a :class:`~pliant.web.client.Client`'s kept connection."""
    pr = Probe()
    for _ in range(n):
        t0 = time.perf_counter()
        try:
            client.kill(confirm=True)
            good = True
        except Exception as exc:  # noqa: BLE001 - counted, with its reason
            good = False
            pr.failures.append(type(exc).__name__)
        dt = time.perf_counter() - t0
        pr.tries += 1
        pr.latencies_ms.append(dt * 1e3)
        pr.ok += good and dt <= within_s
        time.sleep(0.1)
    return pr


def admission(srv: ServeProcess, port: int | None = None) -> dict[str, Any]:
    p = port or srv.port
    if p != srv.port:
        return {}
    for _ in range(20):  # under attack a server without admission may refuse this too
        try:
            r = httpx.get(f"{srv.url}/api/diagnostics/admission", headers={"Authorization": f"Bearer {srv.token}"},
                          timeout=10)  # fmt: skip
            return r.json() if r.status_code == 200 else {"status": r.status_code}
        except httpx.HTTPError:
            time.sleep(0.1)
    return {"status": "unreachable"}


ATTACKERS = [f"127.0.0.{i}" for i in range(2, 8)]  # six addresses, none the operator's (127.0.0.1)


def scenarios(srv: ServeProcess, n: int = 100, per_addr: int = 60, viewers: int = 400) -> dict[str, Any]:
    """The three scenarios of issue 32, one after the other against one server, with a quiet
    baseline first."""
    ports = [srv.port] + ([srv.teleop_port] if srv.teleop_port else [])
    out: dict[str, Any] = {"baseline": {"probe": probe(srv, n)}}

    def settle() -> None:
        time.sleep(2.0)  # the previous attack's sockets are gone
        with (
            contextlib.suppress(httpx.HTTPError),
            httpx.Client(base_url=srv.url, headers={"Authorization": f"Bearer {srv.token}"}) as c,
        ):
            c.post("/api/vehicle/reset", json={"confirm": True})

    settle()
    with Attacking("slowloris", ports=ports, addrs=ATTACKERS, per_addr=per_addr) as sl:
        time.sleep(3.0)
        pr = probe(srv, n)
        adm = admission(srv)
    out["slowloris"] = {"probe": pr, **sl.stats, "admission": adm}
    settle()
    with Attacking("viewers", port=srv.port, n=viewers) as vw:
        time.sleep(4.0)
        pr = probe(srv, n)
        adm = admission(srv)
    out["viewers"] = {"probe": pr, **vw.stats, "admission": adm}
    settle()
    from pliant.web.client import Client

    with Client(srv.url, srv.token) as kept:  # signed in before the attack: its kept connection
        kept.state()  # the first request: the kept connection opens
        assert wait_until(lambda: kept.safety_lane_open, 10), "the kept connection never opened"
        with (
            Attacking("slowloris", ports=ports, addrs=ATTACKERS, per_addr=per_addr) as sl,
            Attacking("viewers", port=srv.port, n=viewers) as vw,
        ):
            time.sleep(4.0)
            pr = probe(srv, n)
            kills = kept_kills(kept, 20)
            adm = admission(srv)
    out["both"] = {
        "probe": pr,
        "kept_kill": kills,
        "slowloris": sl.stats,
        "viewers": vw.stats,
        "admission": adm,
    }
    settle()
    return out


def serve(args: list[str] | None = None) -> ServeProcess:
    return ServeProcess(token=TOKEN, env={"PLIANT_VIEWER_TOKEN": VIEWER}, args=args)


def bench_attack(quick: bool) -> list[tuple[str, str, str, str]]:
    with serve() as srv:
        time.sleep(1.0)
        res = scenarios(srv, n=30 if quick else 100)
    rows = []
    for name, label in (("baseline", "no attack"), ("slowloris", "slowloris 6 addresses × 60, both ports"),
                        ("viewers", "400 viewer /ws/state from the operator's address"), ("both", "both at once")):  # fmt: skip
        pr: Probe = res[name]["probe"]
        rows.append((f"operator's new requests answered within 1 s: {label}",
                     f"{pr.success_pct:.0f} % of {pr.tries}",
                     f"{pr.q(0.5):.1f} / {pr.q(0.95):.1f} / {max(pr.latencies_ms):.0f} ms (p50 / p95 / max)",
                     "target ≥ 99 %; " + (", ".join(sorted(set(pr.failures)))[:120] or "no failure")))  # fmt: skip
    k: Probe = res["both"]["kept_kill"]
    rows.append(("KILL on the Python client's kept connection, both attacks at once",
                 f"{k.q(0.5):.1f} ms", f"{k.q(0.95):.1f} / {max(k.latencies_ms):.0f} ms (p95 / max)",
                 f"target < 100 ms: {k.ok} of {k.tries} within it"))  # fmt: skip
    return rows


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m bench.attack")
    ap.add_argument("--sitl", action="store_true", help="the server on the SITL path (MAVLink + Dynamixel)")
    a = ap.parse_args()
    with contextlib.ExitStack() as stack:
        args: list[str] = []
        if a.sitl:
            from pliant.hardware.sitl.process import SitlProcess

            rig = stack.enter_context(SitlProcess())
            args = ["--fc", rig.fc_uri, "--arm", rig.arm_uri]
            print(f"SITL: --fc {rig.fc_uri} --arm {rig.arm_uri}")
        srv = stack.enter_context(serve(args))
        time.sleep(1.0)
        res = scenarios(srv)
    k: Probe = res["both"].pop("kept_kill")
    print(f"kept-connection KILL under both: {k.ok} of {k.tries} within 100 ms; p50 {k.q(0.5):.1f} ms "
          f"p95 {k.q(0.95):.1f} ms max {max(k.latencies_ms):.0f} ms; failures {sorted(set(k.failures))}")  # fmt: skip
    for name, r in res.items():
        pr: Probe = r.pop("probe")
        print(f"{name:10s} {pr.success_pct:5.1f} % of {pr.tries}; p50 {pr.q(0.5):.1f} ms p95 {pr.q(0.95):.1f} ms "
              f"max {max(pr.latencies_ms):.0f} ms; median {statistics.median(pr.latencies_ms):.1f} ms; "
              f"failures {sorted(set(pr.failures))[:5]}")  # fmt: skip
        print("           ", json.dumps(r)[:600])


if __name__ == "__main__":
    main()
