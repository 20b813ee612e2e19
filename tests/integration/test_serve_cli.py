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


# --- a stop at any moment of start-up -------------------------------------------------------------


def _pids_with(marker: bytes) -> list[int]:
    """Every process whose environment holds ``marker`` (the server and the children it started)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/environ", "rb") as f:
                if marker in f.read():
                    out.append(int(d))
        except OSError:
            continue
    return out


def _child_of(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            kids = f.read().split()
        return int(kids[0]) if kids else 0
    except OSError:
        return 0


def _read_into(p: subprocess.Popen, lines: list[str]) -> None:
    for line in p.stdout:  # appended one by one: the test reads them while the server starts
        lines.append(line.rstrip())


def _health_answers(lines: list[str], timeout_s: float = 60.0) -> None:
    """Wait until the printed URL's /api/health first answers (the issue's moment)."""
    t_end = time.monotonic() + timeout_s
    url = ""
    while time.monotonic() < t_end:
        if not url:
            url = next(
                (m.group(1) for line in list(lines) if (m := re.search(r"open (http://[^/]+)/", line))), ""
            )
        if url:
            try:
                if httpx.get(f"{url}/api/health", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
        time.sleep(0.01)
    raise AssertionError("the server never answered /api/health:\n" + "\n".join(lines))


def test_serve_a_stop_at_any_moment_of_start_up_stops_it(tmp_path):
    """The issue's case: ``setsid bash -c 'exec timeout … pliant serve …'`` and SIGTERM (or SIGINT)
    to that process group, so pliant gets its own and the copy ``timeout`` forwards; or one signal to
    pliant alone. At random moments of start-up and as soon as /api/health first answers, on the
    ground and starting in flight. Every trial must stop, with its web processes; once the core ran
    it stops cleanly, and in flight it lands first (a forwarded copy is not a second signal)."""
    import random
    import threading

    rng = random.Random(32)
    kinds = [
        ("group", signal.SIGTERM),
        ("alone", signal.SIGTERM),
        ("group", signal.SIGINT),
        ("alone", signal.SIGINT),
    ]
    results = []
    for trial in range(12):
        how, sig = kinds[trial % 4]
        at_health = trial >= 8  # the last four: the moment /api/health first answers
        in_flight = trial % 3 == 2
        marker = f"pliant-stop-trial-{os.getpid()}-{trial}"
        env = dict(os.environ, PLIANT_TOKEN="stop-token-0123", PLIANT_RECORD_DIR=str(tmp_path / str(trial)),
                   PLIANT_TEST_MARKER=marker, PLIANT_SIM_START_LANDED="false" if in_flight else "true")  # fmt: skip
        cmd = f"exec timeout 300 {sys.executable} -m pliant serve --port 0 --teleop-port 0"
        p = subprocess.Popen(["setsid", "bash", "-c", cmd], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)  # fmt: skip
        lines: list[str] = []
        reader = threading.Thread(target=_read_into, args=(p, lines), daemon=True)
        reader.start()
        if at_health:
            _health_answers(lines)
            delay = -1.0
        else:
            delay = rng.uniform(0.0, 4.0)  # start-up takes 2-4 s here: before, during and after it
            time.sleep(delay)
        target = _child_of(p.pid) if how == "alone" else 0
        if target:
            os.kill(target, sig)
        else:
            os.killpg(p.pid, sig)
        try:
            p.wait(timeout=90)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            raise AssertionError(f"trial {trial} ({how}, {sig.name}, {delay:.2f} s): never stopped\n"
                                 + "\n".join(lines)) from None  # fmt: skip
        reader.join(10)
        out = "\n".join(lines)
        left = [pid for pid in _pids_with(marker.encode()) if wait_gone(pid)]
        assert not left, (trial, "web processes outlived the core", left)
        if "flight core pid" in out:  # the core ran: a clean stop, landing first in flight
            assert "stopped cleanly" in out, (trial, how, sig.name, delay, out)
            if in_flight:
                assert "landed and disarmed" in out, (trial, how, sig.name, delay, out)
        results.append((trial, how, sig.name, round(delay, 2), "flight core pid" in out))
    assert sum(ran for *_, ran in results) >= 4, results  # the core ran in at least the /api/health ones


def wait_gone(pid: int, timeout_s: float = 15.0) -> bool:
    """True if ``pid`` is still alive ``timeout_s`` later."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        time.sleep(0.05)
    return True
