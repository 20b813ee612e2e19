"""`pliant serve` as a user runs it: options from the environment, one URL printed, clean SIGTERM."""

import os
import re
import signal
import subprocess
import sys
import time

import httpx

from pliant.web.embedded import free_port


def _free_pair() -> int:
    """A port p with p + 1 free too (the teleop gateway's default)."""
    import socket

    for _ in range(50):
        p = free_port()
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", p + 1))
            except OSError:
                continue
        return p
    raise AssertionError("no two adjacent free ports")


def test_serve_prints_one_url_reads_env_and_stops_on_sigterm(tmp_path):
    port = _free_pair()
    env = dict(os.environ, PLIANT_PORT=str(port), PLIANT_SIM_GUST_M_S="0.5", PLIANT_RECORD_DIR=str(tmp_path))
    p = subprocess.Popen(
        [sys.executable, "-m", "pliant", "serve"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        lines = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            line = p.stdout.readline()
            lines.append(line)
            if "open http" in line:
                break
        out = "".join(lines)
        urls = re.findall(r"http://\S+", out)
        assert len(urls) == 1, out  # one URL, no viser banner
        assert "teleop gateway pid" in out and f"on port {port + 1} (/ws/teleop)" in out, out
        m = re.match(rf"http://127\.0\.0\.1:{port}/\?token=(\S+)", urls[0])
        assert m, urls
        token = m.group(1)
        h = {"Authorization": f"Bearer {token}"}
        assert httpx.get(f"http://127.0.0.1:{port}/api/state", headers=h).status_code == 200
        assert httpx.get(f"http://127.0.0.1:{port}/api/state").status_code == 401
        r = httpx.get(f"http://127.0.0.1:{port}/?token={token}", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
        page = httpx.get(f"http://127.0.0.1:{port}/", headers=h).text
        assert f'"teleop_port": {port + 1}' in page
        assert httpx.get(f"http://127.0.0.1:{port + 1}/api/health").json()["ok"] is True
    finally:
        p.send_signal(signal.SIGTERM)
        rc = p.wait(15)
    rest = p.stdout.read()
    # uvicorn shuts down gracefully, then re-raises the signal so the exit status reports it
    assert rc in (0, -signal.SIGTERM), rc
    assert "stopped cleanly" in rest, rest
    assert token not in rest  # the token is printed once, never logged


def test_serve_rejects_bad_options_clearly():
    out = subprocess.run(
        [sys.executable, "-m", "pliant", "serve", "--control-rate-hz", "5"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2 and "control_rate_hz" in out.stderr


def test_serve_teleop_port_taken_is_a_clear_error_and_minus_one_means_no_gateway():
    import socket

    port = free_port()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        taken = busy.getsockname()[1]
        out = subprocess.run(
            [sys.executable, "-m", "pliant", "serve", "--port", str(port), "--teleop-port", str(taken)],
            capture_output=True, text=True, timeout=60, env=dict(os.environ, PLIANT_RECORD_DIR=""),
        )  # fmt: skip
    assert out.returncode == 2 and "teleop gateway" in out.stderr and "--teleop-port" in out.stderr, (
        out.stderr
    )
    p = subprocess.Popen(
        [sys.executable, "-m", "pliant", "serve", "--port", str(port), "--teleop-port", "-1"],
        env=dict(os.environ, PLIANT_RECORD_DIR="", PLIANT_TOKEN="no-gateway-token"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        lines = []
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:
            line = p.stdout.readline()
            lines.append(line)
            if "open http" in line or not line:
                break
        out2 = "".join(lines)
        assert "open http" in out2 and "teleop gateway" not in out2, out2
        h = {"Authorization": "Bearer no-gateway-token"}
        page = httpx.get(f"http://127.0.0.1:{port}/", headers=h).text
        assert '"teleop_port": 0' in page  # the page opens its session on the main port
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(30)
