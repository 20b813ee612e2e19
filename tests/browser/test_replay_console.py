"""A recorded push replayed in the console (Debian chromium, headless, against ``pliant replay FILE``):

* the record: `pliant serve` on the simulator with its recorder on, the arm at its stiffest
  (290 N/m), a teleop stream driving the end-effector target straight at the wall (normal to it,
  along +x) until the flight core's fold retract takes over; the server stopped, the record kept;
* ``pliant replay FILE`` (its own process, as an operator runs it) serves the console in replay mode:
  the timeline's first screen lists the critical folding and the fold retract first, each with its
  wall-clock time; the REPLAY badge; no command control at all.

Screenshots go to ``PLIANT_SHOTS`` (a directory) when it is set. Every wait is for a condition.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time

import pytest

from bench.serve import ServeProcess, free_port
from tests.browser.common import (
    BROWSER_DEADMAN_S,
    TOKEN,
    _post,
    _state,
    _until,
    ensure_flying,
    launch,
    needs_chromium,
)
from tests.browser.test_field import shot

pytestmark = needs_chromium

WALL_X_M = 0.5  # the simulated wall, m (normal to x)
PUSH_M_S = 0.05  # the target's speed into the wall: a third of the console's full teleop speed


class Push:
    """A teleop stream (the gateway's ``/ws/teleop``) that holds control and moves the end-effector
    target along +x from ``start`` at :data:`PUSH_M_S` until stopped; answers are read and dropped."""

    def __init__(self, srv: ServeProcess, start: list[float]) -> None:
        from websockets.sync.client import connect

        self.ws = connect(srv.teleop_ws, additional_headers=srv.headers, max_size=None)
        self.ws.send(json.dumps({"takeover": True, "resume": True}))
        self.start = start
        self.stop = threading.Event()
        self.refused: list[str] = []
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._send, self._drain)]
        for t in self._threads:
            t.start()

    def _send(self) -> None:
        t0 = time.monotonic()
        i = 0
        while not self.stop.is_set():
            x = self.start[0] + PUSH_M_S * (time.monotonic() - t0)
            try:
                self.ws.send(
                    json.dumps({"p_WE_m": [x, self.start[1], self.start[2]], "mode": "auto", "id": i})
                )
            except Exception:  # noqa: BLE001 - closed
                return
            i += 1
            self.stop.wait(0.05)  # pacing: a 20 Hz stream, as the console's

    def _drain(self) -> None:
        while not self.stop.is_set():
            try:
                a = json.loads(self.ws.recv(timeout=1.0))
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed
                return
            r = a.get("refusal") if isinstance(a, dict) else None
            if r:
                self.refused.append(str(r.get("name")))

    def close(self) -> None:
        self.stop.set()
        for t in self._threads:
            t.join(5.0)
        self.ws.close()


@pytest.fixture(scope="module")
def push_record(tmp_path_factory):
    """A flight record of a push straight into the wall at the stiffest arm that the fold retract
    ended (the safety state seen at fold_retract, then back to nominal)."""
    d = tmp_path_factory.mktemp("push-record")
    env = {"PLIANT_DEADMAN_S": str(BROWSER_DEADMAN_S)}
    with ServeProcess(token=TOKEN, env=env, record_dir=d, args=["--sim-surface-x", str(WALL_X_M)]) as srv:
        ensure_flying(srv)
        _post(srv, "/api/arm/stiffness", {"k_N_per_m": 290.0})
        _until(
            srv, lambda s: s["stiffness_N_per_m"] and s["stiffness_N_per_m"] > 280, 120, "the stiffest arm"
        )
        start = list(_state(srv)["ee_ref_W"])
        assert start[0] < WALL_X_M - 0.05, start  # the target starts clear of the wall
        push = Push(srv, start)
        seen: set[str] = set()
        try:

            def retracted() -> bool:
                s = _state(srv)
                seen.add(s["safety"]["state"])
                # the stream is refused from the retract on: it never moves the target again
                return "fold_retract" in seen and s["safety"]["state"] == "nominal"

            _until(srv, lambda s: retracted(), 300, f"a fold retract and its end (seen {seen})")
        finally:
            push.close()
        s = _state(srv)
        assert not (s["sim"] or {}).get("folded"), "the arm folded"
        assert "fold_retract" in push.refused, push.refused[:5]
        # landed before the server stops (a stop in flight lands first: a critical of its own)
        _post(srv, "/api/vehicle/land")
        _until(srv, lambda s: s["landed"] and s["phase"] != "landing", 180, "landed")
        _post(srv, "/api/vehicle/disarm")
    files = sorted(d.glob("pliant-*.mcap"))
    assert len(files) == 1, files
    return files[0]


@pytest.fixture(scope="module")
def replay(push_record):
    """``pliant replay FILE`` as its own process on a free loopback port."""
    port = free_port()
    p = subprocess.Popen(
        [sys.executable, "-m", "pliant", "replay", str(push_record), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        line = ""
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end:
            line = p.stdout.readline() if p.stdout else ""
            if "open http" in line or not line:
                break
        m = re.search(r"open (http://127\.0\.0\.1:\d+/)", line)
        assert m, f"pliant replay printed {line!r}"
        yield m.group(1)
    finally:
        p.terminate()
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(30)


@pytest.fixture
def chromium(pw):
    b = launch(pw)
    yield b
    b.close()


# every text the link banner showed since the page began (polled faster than it could come and go)
SEEN_BANNER = """window.__banners = [];
setInterval(() => { const b = document.getElementById('nolink');
  if (b && !b.hidden && !window.__banners.includes(b.innerText)) window.__banners.push(b.innerText); }, 20);"""


def _first_screen(page, sel):
    """The text of the rows of ``sel`` drawn inside the viewport (what the first screen shows)."""
    return page.evaluate(
        """(sel) => Array.from(document.querySelectorAll(sel)).filter((li) => {
             const r = li.getBoundingClientRect();
             return r.height > 0 && r.top >= 0 && r.bottom <= window.innerHeight; }).map((li) => li.textContent)""",
        sel,
    )


def test_browser_a_replayed_push_shows_its_fold_retract_first_on_the_timeline(replay, chromium):
    page = chromium.new_page(viewport={"width": 1400, "height": 900})
    page.set_default_timeout(120_000)
    page.add_init_script(SEEN_BANNER)
    page.goto(replay)
    page.wait_for_function("() => window.pliantConsole && window.pliantConsole.state.snap", timeout=120000)
    page.wait_for_function("() => document.querySelectorAll('#rp-safety li').length > 0", timeout=120000)
    # the REPLAY badge; no command control at all (no KILL, arm, take-off, land, mission run)
    badge = page.locator("#viewonly")
    assert badge.is_visible() and badge.inner_text() == "REPLAY"
    assert page.locator("#kill").count() == 0
    assert (
        page.evaluate(
            "() => Array.from(document.querySelectorAll('[data-command]')).filter((e) => e.offsetParent !== null).length"
        )
        == 0
    )
    # the timeline's first screen: the safety events, the critical folding first, the fold retract with it
    rows = _first_screen(page, "#rp-safety li")
    assert rows, "no safety event on the first screen"
    assert "CRITICAL" in rows[0] and "folding" in rows[0], rows
    assert any("fold_retract" in r for r in rows), rows
    # what acted on the robot comes right after the criticals, before the levels that only warned
    # (a folding caution, a battery warning): the fold retract is the first row that is not critical
    assert "fold_retract" in next(r for r in rows if "CRITICAL" not in r), rows
    # each row starts with the robot's wall-clock time (hh:mm:ss, the page's local time), that of
    # the event in the record: a time of day from this flight, not seconds since a server started
    events = page.evaluate("() => fetch('/replay/timeline').then((r) => r.json()).then((d) => d.events)")
    crit = next(e for e in events if e["severity"] == "critical" and e["source"] == "folding")
    assert abs(time.time() - crit["t_wall"]) < 3600, crit
    want = page.evaluate(
        "(t) => new Date(t * 1000).toLocaleTimeString([], { hour12: false })", crit["t_wall"]
    )
    assert rows[0].startswith(want), (rows[0], want)
    for r in rows:
        assert re.match(r"^\d\d:\d\d:\d\d · \+\d+\.\d s", r), r
    shot(page, "replay_timeline")
    # a replay has no link to lose: no NO LINK or LINK BACK banner, not even at its start
    assert page.evaluate("() => window.__banners") == []
    # a click on the fold retract seeks there: the status bar shows the recorded safety state
    page.locator("#rp-safety li", has_text="fold_retract").first.click()
    page.wait_for_function(
        "() => document.getElementById('sb-safety').textContent.toLowerCase().includes('retract')",
        timeout=120000,
    )
    shot(page, "replay_at_fold_retract")
