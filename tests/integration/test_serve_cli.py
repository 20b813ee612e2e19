"""`pliant serve` as a user runs it: options from the environment, one URL printed, clean SIGTERM."""

import os
import re
import signal
import subprocess
import sys
import time

import httpx

from pliant.web.embedded import free_port


def test_serve_prints_one_url_reads_env_and_stops_on_sigterm(tmp_path):
    port = free_port()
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
        m = re.match(rf"http://127\.0\.0\.1:{port}/\?token=(\S+)", urls[0])
        assert m, urls
        token = m.group(1)
        h = {"Authorization": f"Bearer {token}"}
        assert httpx.get(f"http://127.0.0.1:{port}/api/state", headers=h).status_code == 200
        assert httpx.get(f"http://127.0.0.1:{port}/api/state").status_code == 401
        r = httpx.get(f"http://127.0.0.1:{port}/?token={token}", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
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
