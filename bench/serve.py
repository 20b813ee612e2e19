"""`pliant serve` as a subprocess (flight core + web front, as in production), for benchmarks and
tests: start it, read its printed URLs and process ids, talk to it, stop it with a signal."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServeProcess:
    """``with ServeProcess(token="t", env={...}) as srv: srv.url, srv.core_pid, srv.front_pid``."""

    def __init__(
        self,
        token: str = "serve-token",
        args: list[str] | None = None,
        env: dict[str, str] | None = None,
        record_dir: str | Path = "",
        timeout_s: float = 60.0,
    ) -> None:
        self.token = token
        self.port = free_port()
        self.args = args or []
        import tempfile

        self._state = tempfile.TemporaryDirectory(prefix="pliant-state-")
        base = {
            "PLIANT_TOKEN": token,
            "PLIANT_RECORD_DIR": str(record_dir),
            "PLIANT_STATE_DIR": self._state.name,
            # One server serves a whole test module or benchmark, which can fly longer than the
            # simulated pack lasts (12 min of hover at 2 kg): its battery only warns here (the
            # failsafe's own tests use the default, land; ``env`` overrides this).
            "PLIANT_BATTERY_FAILSAFE": "warn",
        }
        self.env = dict(os.environ, **base, **(env or {}))
        self.timeout_s = timeout_s
        self.lines: list[str] = []
        self.core_pid = 0
        self.front_pid = 0
        self.gateway_pid = 0
        self.teleop_port = 0  # the teleop gateway's (0: none)
        self.viewer_token = ""
        self._line_cond = threading.Condition()
        self._eof = False  # the output is read to its end (every process that printed here has exited)
        self.proc: subprocess.Popen[str] | None = None
        self.scheme = "https" if "--tls-cert" in self.args else "http"
        self.verify: Any = True  # for https: an ssl.SSLContext trusting the server's certificate

    @property
    def url(self) -> str:
        return f"{self.scheme}://127.0.0.1:{self.port}"

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    @property
    def teleop_ws(self) -> str:
        """``/ws/teleop`` at the teleop gateway (ws:// or wss://), or at the front without one."""
        port = self.teleop_port or self.port
        return f"{'wss' if self.scheme == 'https' else 'ws'}://127.0.0.1:{port}/ws/teleop"

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers, timeout=10.0, verify=self.verify, **kw)

    def start(self) -> ServeProcess:
        # The gateway on any free port (port + 1, the default, may be taken on a shared machine).
        gw = [] if "--teleop-port" in self.args else ["--teleop-port", "0"]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pliant", "serve", "--port", str(self.port), *gw, *self.args],
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self._eof = False
        threading.Thread(target=self._read, daemon=True).start()
        self.wait_line(r"open http", self.timeout_s)
        for line in self.lines:
            if m := re.search(r"flight core pid (\d+)", line):
                self.core_pid = int(m.group(1))
            if m := re.search(r"web front pid (\d+)", line):
                self.front_pid = int(m.group(1))
            if m := re.search(r"teleop gateway pid (\d+) on port (\d+)", line):
                self.gateway_pid, self.teleop_port = int(m.group(1)), int(m.group(2))
            if m := re.search(r"token=(\S+)", line):
                if "viewers" in line:
                    self.viewer_token = m.group(1)
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._line_cond:
                self.lines.append(line.rstrip("\n"))
                self._line_cond.notify_all()
        with self._line_cond:
            self._eof = True
            self._line_cond.notify_all()

    def wait_line(self, pattern: str, timeout_s: float = 30.0, after: int = 0) -> str:
        """The first printed line (from index ``after``) matching ``pattern``; AssertionError on timeout."""
        rx = re.compile(pattern)
        t_end = time.monotonic() + timeout_s
        with self._line_cond:
            while True:
                for line in self.lines[after:]:
                    if rx.search(line):
                        return line
                left = t_end - time.monotonic()
                # Given up early only once the output is read to its end: the process having exited
                # is not enough (its last lines may still be in the pipe, not yet in self.lines).
                if left <= 0 or self._eof:
                    raise AssertionError(
                        f"no line matching {pattern!r}; output:\n" + "\n".join(self.lines[-40:])
                    )
                self._line_cond.wait(min(left, 0.2))

    def state(self) -> dict[str, Any]:
        return httpx.get(
            f"{self.url}/api/state", headers=self.headers, timeout=10.0, verify=self.verify
        ).json()

    def wait_state(self, pred: Any, timeout_s: float = 30.0) -> dict[str, Any]:
        t_end = time.monotonic() + timeout_s
        s: dict[str, Any] = {}
        while time.monotonic() < t_end:
            try:
                s = self.state()
                if pred(s):
                    return s
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.05)
        raise AssertionError(f"condition not met in {timeout_s} s; last state: phase={s.get('phase')} "
                             f"safety={s.get('safety')}")  # fmt: skip

    def signal(self, sig: int = signal.SIGTERM) -> None:
        assert self.proc is not None
        self.proc.send_signal(sig)

    def wait_exit(self, timeout_s: float = 60.0) -> int:
        assert self.proc is not None
        return self.proc.wait(timeout_s)

    def stop(self) -> None:
        p = self.proc
        if p is None or p.poll() is not None:
            return
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
        if self.front_pid:
            try:
                os.kill(self.front_pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def __enter__(self) -> ServeProcess:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc: object) -> None:
        self.stop()


def rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")
