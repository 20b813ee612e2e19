"""Flight records: written incrementally, readable after a kill -9, exportable as CSV."""

import os
import re
import signal
import subprocess
import sys
import time

import httpx

from pliant.server.recorder import read_record
from pliant.web.embedded import free_port


def test_record_survives_kill_9_and_exports_csv(tmp_path):
    port = free_port()
    env = dict(
        os.environ,
        PLIANT_PORT=str(port),
        PLIANT_TOKEN="rec-token",
        PLIANT_RECORD_DIR=str(tmp_path),
        PLIANT_UI="false",
    )
    p = subprocess.Popen(
        [sys.executable, "-m", "pliant", "serve"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    h = {"Authorization": "Bearer rec-token"}
    try:
        t0 = time.monotonic()
        while "open http" not in p.stdout.readline():
            assert time.monotonic() - t0 < 30
        assert httpx.post(f"{base}/api/vehicle/arm", headers=h).status_code == 200
        assert (
            httpx.post(f"{base}/api/vehicle/takeoff", headers=h, json={"altitude_m": 1.0}).status_code == 200
        )
        assert (
            httpx.post(f"{base}/api/arm/target", headers=h, json={"p_DE_m": [0, 0, 0.5]}).status_code == 200
        )
        assert httpx.post(f"{base}/api/arm/stiffness", headers=h, json={"k_N_per_m": 999}).status_code == 422
        # wait until the recorder has written a good stretch of flight (no sleep as synchronisation),
        # past the commands above: ``written`` counts what is on disk (a chunk at each flush), and the
        # commands were queued before the count read here
        w0 = httpx.get(f"{base}/api/state", headers=h).json()["recorder"]["written"]
        t0 = time.monotonic()
        while (s := httpx.get(f"{base}/api/state", headers=h).json())["recorder"]["written"] < max(
            120, w0 + 50
        ):
            assert time.monotonic() - t0 < 60, s["recorder"]
            time.sleep(0.05)
        assert s["recorder"]["dropped"] == 0
        last_seq = s["seq"]
        t_kill = time.time()
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    files = list(tmp_path.glob("pliant-*.mcap"))
    assert len(files) == 1
    msgs = read_record(files[0])
    topics = [m[0] for m in msgs]
    assert topics[0] == "/params" and msgs[0][2]["vehicle"]["mass"] == 2.0
    assert "token" not in msgs[0][2]["settings"]
    states = [m for m in msgs if m[0] == "/state"]
    assert len(states) > 50
    # at most the last second is lost
    assert t_kill - states[-1][1] / 1e9 < 1.0
    assert states[-1][2]["seq"] >= last_seq - 250
    cmds = [m[2] for m in msgs if m[0] == "/command"]
    names = [c["name"] for c in cmds]
    # every command exactly once, with its outcome
    assert names.count("ArmMotors") == 1 and names.count("Takeoff") == 1
    assert names.count("ArmTarget") == 1 and names.count("Stiffness") == 1
    assert len({c["command"]["id"] for c in cmds}) == len(cmds)
    assert any(c["name"] == "ArmTarget" and c["warnings"] for c in cmds)  # the clamp warning
    stiff = next(c for c in cmds if c["name"] == "Stiffness")
    assert not stiff["ok"] and stiff["status"] == 422 and "characterised range" in stiff["message"]
    # export
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pliant",
            "export",
            str(files[0]),
            "--csv",
            "--out",
            str(tmp_path / "csv"),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "/state" in out.stdout
    head = (tmp_path / "csv" / "state.csv").read_text().splitlines()
    assert len(head) == len(states) + 1
    assert re.search(r"\bp_WB\[2\]", head[0]) and "folding.level" in head[0]
