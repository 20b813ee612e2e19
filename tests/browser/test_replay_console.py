"""`pliant replay FILE`: the record of a push into the wall, played in the operator console (Debian
chromium, headless): the fold retract is in the timeline's first screen (safety events first), the
page has no command control at all, and the status bar shows the recorded robot.

Screenshots go to ``PLIANT_SHOTS`` (a directory) when it is set.
"""

import json
import os
import time

import httpx
import pytest

from pliant.server.settings import Settings
from pliant.web.embedded import EmbeddedServer
from tests.browser.common import needs_chromium
from tests.polling import wait_for

pytestmark = needs_chromium
TOKEN = "replay-console-token"


@pytest.fixture(scope="module")
def push_record(tmp_path_factory):
    """A record of a teleop stream pushing the end effector into the wall at the stiffest arm, until
    the fold retract (the flight core's protection) has come and gone."""
    d = tmp_path_factory.mktemp("rec")
    # the deadman at 2 s: a starved test process must not hold the robot before the push is done
    s = Settings(port=0, ui=False, record_dir=str(d), sim_surface_x_m=0.5, state_dir="", deadman_s=2.0)
    with EmbeddedServer(s, TOKEN) as srv:
        h = {"Authorization": f"Bearer {TOKEN}"}
        c = httpx.Client(base_url=srv.url, headers=h, timeout=10)

        def state():
            return c.get("/api/state").json()

        assert c.post("/api/vehicle/arm").status_code == 200
        assert c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0}).status_code == 200
        assert wait_for(lambda: state()["phase"] == "flying", 60, 0.05), "no take-off"
        assert c.post("/api/arm/stiffness", json={"k_N_per_m": 290.0}).status_code == 200
        start = state()["ee_ref_W"]
        from websockets.sync.client import connect

        seen = set()
        ws_url = srv.url.replace("http", "ws") + "/ws/teleop"
        with connect(ws_url, additional_headers=h) as ws:
            t0 = state()["t_s"]  # the robot's time: the push's speed is the robot's, however busy the machine
            t_end = time.monotonic() + 120
            i, resume, refused, now = 0, False, [], {"t_s": t0}
            while time.monotonic() < t_end:
                x = min(start[0] + 0.05 * (now["t_s"] - t0), 1.0)
                frame = {"p_WE_m": [x, start[1], start[2]], "mode": "auto", "id": i}
                if "fold_retract" not in seen and resume:
                    frame["resume"] = True  # a deadman hold of a starved test process: go on
                ws.send(json.dumps(frame))
                a = json.loads(ws.recv(timeout=10))
                r = a.get("refusal") or {}
                if not a.get("ok"):
                    refused.append(f"{r.get('kind')}: {a.get('message', '')[:80]}")
                resume = not a.get("ok") and r.get("kind") == "resume"
                i += 1
                now = state()
                if now["safety"]["state"] == "fold_retract" and "fold_retract" not in seen:
                    t_end = min(t_end, time.monotonic() + 3.0)  # the retract, and its end, recorded
                seen.add(now["safety"]["state"])
                time.sleep(0.05)  # pacing: a 20 Hz teleop stream, as the console sends
        assert "fold_retract" in seen, (seen, x, now["p_WB"], now["ee_W"], refused[-3:], len(refused), i)
    (path,) = d.glob("pliant-*.mcap")
    return path


def test_browser_replay_in_the_console_shows_the_fold_retract_first(push_record, pw):
    from pliant.web.replay_console import ReplayConsole
    from tests.browser.common import CHROMIUM, FLAGS

    rc = ReplayConsole(push_record)
    b = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
    try:
        page = b.new_page(viewport={"width": 1400, "height": 900})
        page.set_default_timeout(120_000)
        page.goto(rc.url)
        page.wait_for_function(
            "() => window.pliantConsole && window.pliantConsole.state.snap", timeout=120000
        )
        # no command control at all
        for sel in (
            "#kill",
            "#arm",
            "#takeoff",
            "#land",
            "#takeover",
            "#tp-enable",
            "#mission-run",
            "#stiff",
        ):
            assert page.locator(sel).count() == 0, sel
        assert page.locator("#viewonly").inner_text() == "REPLAY"
        # the timeline: the fold retract among the safety events, on the first screen
        item = page.locator("#rp-safety li", has_text="fold_retract").first
        item.wait_for(timeout=120000)
        box = item.bounding_box()
        assert box is not None and 0 <= box["y"] and box["y"] + box["height"] <= 900, box
        assert ":" in item.inner_text()  # its wall-clock time (hh:mm:ss)
        # the filters: safety off hides it
        page.locator("#rp-f-safety").uncheck()
        assert page.locator("#rp-safety li", has_text="fold_retract").count() == 0
        page.locator("#rp-f-safety").check()
        # paused, a click on it seeks there: the status bar shows the recorded safety state then
        page.wait_for_function(
            "() => document.getElementById('rp-play').textContent === 'Pause'", timeout=120000
        )
        page.locator("#rp-play").click()
        page.wait_for_function(
            "() => document.getElementById('rp-play').textContent === 'Play'", timeout=120000
        )
        page.locator("#rp-safety li", has_text="fold_retract").first.click()
        page.wait_for_function(
            "() => document.getElementById('sb-safety').textContent === 'fold_retract'", timeout=120000
        )
        d = os.environ.get("PLIANT_SHOTS")
        if d:
            os.makedirs(d, exist_ok=True)
            page.screenshot(path=os.path.join(d, "replay_console.png"))
    finally:
        b.close()
        rc.stop()
