"""What the browser tests share: Debian chromium's flags, the console's tokens, and the helpers that
read the robot's state, open the console and find things in its 3D view (tests/browser/conftest.py
has the servers and the browser)."""

import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.polling import wait_for

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
#: Every browser test module: ``pytestmark = needs_chromium``.
needs_chromium = pytest.mark.skipif(
    not os.path.exists(CHROMIUM),
    reason="needs Debian chromium: `apt-get update && apt-get install -y chromium` (CI's .ci/run does this)",
)
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _ordinary_priority_chromium() -> str:
    """Chromium as the browser tests start it. As root (CI), Chromium raises its own browser and GPU
    processes to nice -8: above the web front (-3) and the teleop gateway (-5) under test, so a
    browser rendering WebGL in software on the same two cores starved the server it was testing. An
    operator's browser runs on another machine; here it starts without CAP_SYS_NICE (util-linux
    ``setpriv``), so it stays at ordinary priority."""
    if os.geteuid() != 0 or not shutil.which("setpriv") or not os.path.exists(CHROMIUM):
        return CHROMIUM
    path = Path(tempfile.gettempdir()) / "pliant-tests-chromium.sh"
    script = f'#!/bin/sh\nexec setpriv --bounding-set -sys_nice {CHROMIUM} "$@"\n'
    if not path.exists() or path.read_text() != script:
        tmp = path.with_suffix(f".{os.getpid()}")
        tmp.write_text(script)
        tmp.chmod(0o755)
        tmp.replace(path)  # atomic: the two workers may write it at once
    return str(path)


def launch(pw, extra_flags=()):
    """Chromium for a test (headless, Debian's, at ordinary priority)."""
    return pw.chromium.launch(executable_path=_ordinary_priority_chromium(), args=FLAGS + list(extra_flags))


TOKEN = "browser-test-token"
VIEWER = "browser-test-viewer"
VIEWPORT = {"width": 1400, "height": 900}
BROWSER_DEADMAN_S = 2.0
PAD = """
window.__pad = { axes: [0, 0, 0, 0], buttons: Array.from({ length: 17 }, () => ({ pressed: false, value: 0 })) };
navigator.getGamepads = () => [{ id: "test pad (injected)", index: 0, connected: true, mapping: "standard",
  timestamp: performance.now(), axes: window.__pad.axes, buttons: window.__pad.buttons }];
"""


def _state(srv):
    return httpx.get(f"{srv.url}/api/state", headers=srv.headers, verify=srv.verify, timeout=10).json()


def _post(srv, path, body=None, page=None):
    """An HTTP command; with ``page``, as that console page's principal (its session key): the page
    holds control, so a script's own principal would be refused."""
    headers = dict(srv.headers)
    if page is not None:
        headers["X-Pliant-Session-Key"] = page.evaluate("() => window.pliantConsole.state.key")
    r = httpx.post(f"{srv.url}{path}", headers=headers, json=body, verify=srv.verify, timeout=10)
    assert r.status_code == 200, (path, r.status_code, r.text)
    return r.json()


def _until(srv, pred, timeout=60.0, what="the robot's state"):
    s = {}

    def ok():
        nonlocal s
        s = _state(srv)
        return pred(s)

    assert wait_for(ok, timeout, 0.1), (
        f"{what} not reached; last: phase {s.get('phase')}, safety {s.get('safety')}, "
        f"p_DE_ref {s.get('p_DE_ref')}, p_DE_meas {s.get('p_DE_meas')}, warnings {s.get('warnings', [])[-3:]}"
    )
    return s


def open_console(browser, srv, token=TOKEN, init_script=None):
    """The console page, signed in; for an operator, once its session is open and held."""
    page = browser.new_page(viewport=VIEWPORT)
    # software WebGL on a busy machine: a screenshot or a click can wait for a frame for a long time
    page.set_default_timeout(120_000)
    if init_script:
        page.add_init_script(init_script)
    page.goto(f"{srv.url}/?token={token}")
    assert "token=" not in page.url  # the token left the address bar (a cookie now)
    page.wait_for_function("() => window.pliantConsole && window.pliantConsole.state.snap", timeout=120000)
    if token == TOKEN:
        page.wait_for_function(
            "() => { const s = window.pliantConsole.state; return s.session > 0 && s.snap.control.holder === s.session; }",
            timeout=120000,
        )
    return page


def _camera():
    from pliant.web.ui import INITIAL_CAMERA

    return np.array(INITIAL_CAMERA[0]), np.array(INITIAL_CAMERA[1])


def project(page, p_W):
    """Page pixel of a world point (NED) in the 3D view, with viser's initial camera (75 deg
    vertical field of view, z up) and the iframe's size."""
    from pliant.web.ui import ned_to_viser

    box = page.locator("#viser").bounding_box()
    C, L = _camera()
    f = (L - C) / np.linalg.norm(L - C)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = ned_to_viser(p_W) - C
    x, y, z = d @ r, d @ u, d @ f
    t = math.tan(math.radians(75.0) / 2)
    xn, yn = x / (z * t * box["width"] / box["height"]), y / (z * t)
    return box["x"] + (xn + 1) / 2 * box["width"], box["y"] + (1 - yn) / 2 * box["height"]


GIZMO_SCALE = 0.3  # web/view_clients.py: the gizmo's arrows are this long, m
X_RED = np.array([255, 32, 96])  # the gizmo's x arrow


def _reddish_near(page, xy, radius=14) -> int:
    from io import BytesIO

    from PIL import Image

    png = page.screenshot(
        clip={"x": xy[0] - radius, "y": xy[1] - radius, "width": 2 * radius, "height": 2 * radius}
    )
    a = np.asarray(Image.open(BytesIO(png)).convert("RGB"), dtype=float)
    return int((np.linalg.norm(a - X_RED, axis=2) < 70).sum())


def drag_gizmo(page, srv, dx):
    """Grab the gizmo's x arrow where the target is and drag it ``dx`` m along x (NED), slowly (fast
    moves miss the handle and orbit the camera). Returns the target before."""
    s = _state(srv)
    e = np.array(s["ee_ref_W"])
    grab = e + [0.55 * GIZMO_SCALE, 0.0, 0.0]
    xy0 = project(page, grab)
    # The gizmo is drawn on the target: its x arrow shows where the target's projection says.
    assert wait_for(lambda: _reddish_near(page, xy0) > 6, 120, 0.5), "the gizmo is not drawn on the target"
    xy1 = project(page, grab + [dx, 0.0, 0.0])
    page.mouse.move(*xy0)
    time.sleep(0.3)  # pacing for the pointer, as a hand would
    page.mouse.down()
    for i in range(1, 16):
        page.mouse.move(xy0[0] + (xy1[0] - xy0[0]) * i / 15, xy0[1] + (xy1[1] - xy0[1]) * i / 15)
        time.sleep(0.04)  # pacing: the pointer moves as a hand would (fast moves miss the handle)
    page.mouse.up()
    # the pointer away from the gizmo: a hovered handle is drawn highlighted, not red (the next
    # drag's check that the gizmo is drawn on the target looks for its red arrow)
    box = page.locator("#viser").bounding_box()
    page.mouse.move(box["x"] + 8, box["y"] + box["height"] - 8)
    return e


def ensure_flying(srv, page=None, altitude_m=1.0):
    """Flying at ``altitude_m``, commanded through the API (as ``page``'s principal when a console
    page holds control), whatever the test before left: killed (reset), landed (arm, take off), or
    flying at another height or with a teleop hold (the hold ended, the body sent to the height)."""
    s = _state(srv)
    if s["killed"]:
        _until(srv, lambda s: s["landed"], 120, "landed after the kill")
        _post(srv, "/api/vehicle/reset", {"confirm": True}, page)
    s = _until(srv, lambda s: s["phase"] in ("idle", "flying"), 120, "landed or flying (no phase under way)")
    if s["phase"] != "flying":
        if not s["armed"]:
            _post(srv, "/api/vehicle/arm", None, page)
        _post(srv, "/api/vehicle/takeoff", {"altitude_m": altitude_m}, page)
    else:
        # a test before may have held the stream (its keys released) or moved the body off the
        # height (a target beyond the arm's reach flies the body): end the hold, then fly there
        _until(
            srv, lambda s: s["safety"]["state"] in ("nominal", "teleop_hold"), 120, "no protection in force"
        )
        if s["teleop"]["deadman_tripped"] or s["safety"]["state"] == "teleop_hold":
            _post(srv, "/api/control/resume", None, page)
        x, y, _ = s["p_WB_target"]
        _post(srv, "/api/body/target", {"p_WB_m": [x, y, -altitude_m]}, page)
    return _until(
        srv,
        lambda s: s["phase"] == "flying" and abs(s["body_ref"][2] + altitude_m) < 0.02,
        120,
        f"hovering at {altitude_m} m",
    )


def center_arm(srv, page=None, z_m=None):
    """The arm centred under its base, at its present height or at ``z_m``: a test before may have
    left a lateral offset (a gizmo drag, the gamepad), which a stiffness change keeps and which
    narrows the heights the arm can reach (290 N/m is the top of the workspace only on its axis), or
    a height near the top, where the arm cannot move sideways (an end-effector target then moves
    the body, which on the ground is refused)."""
    z = _state(srv)["p_DE_ref"][2] if z_m is None else z_m
    _post(srv, "/api/arm/target", {"p_DE_m": [0.0, 0.0, z]}, page)
    return _until(
        srv,
        lambda s: (
            abs(s["p_DE_ref"][0]) < 1e-3 and abs(s["p_DE_ref"][1]) < 1e-3 and abs(s["p_DE_ref"][2] - z) < 1e-3
        ),
        60,
        "the arm centred",
    )


def focus(page):
    page.locator("#card-vehicle h2").click()  # the page has the keyboard (not a text box)
    page.wait_for_function("() => document.hasFocus()", timeout=120000)


def teleop_text(page):
    return page.locator("#sb-teleop").inner_text()


def press_through_holds(page, key, until, timeout=180.0, repress=lambda: True):
    """Hold ``key`` until ``until()``. A starved page (software WebGL on a busy machine) can go
    silent long enough for the core's deadman to hold the robot; after any hold the console asks for
    the keys to be released and pressed again (the safety contract), so whenever the page says so
    (and ``repress()``), the key is released and pressed again, as an operator would. The caller
    releases the key."""
    page.keyboard.down(key)
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if until():
            return True
        # (a page whose stream waits with the key already down says "press to resume" at once)
        text = teleop_text(page)
        if repress() and ("release the keys" in text or "press to resume" in text):
            page.keyboard.up(key)
            page.wait_for_function(
                "() => document.getElementById('sb-teleop').textContent.includes('press to resume')",
                timeout=120000,
            )
            page.keyboard.down(key)
            page.wait_for_function(
                "() => !document.getElementById('sb-teleop').textContent.includes('press to resume')",
                timeout=120000,
            )
        time.sleep(0.1)  # pacing: a poll of the page and the state
    return False


def hold_to_confirm(page):
    """Confirm the console's open dialog as an operator does: hold its action button down until the
    dialog closes (a click alone never confirms)."""
    dlg = page.locator("#confirm")
    dlg.wait_for(state="visible", timeout=120000)
    box = page.locator("#confirm-yes").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    try:
        dlg.wait_for(state="hidden", timeout=120000)
    finally:
        page.mouse.up()
