"""A real browser on the operator console: Debian chromium, headless, driven by playwright, against
`pliant serve` (flight core and web front in their own processes, bench/serve.py).

* the console loads through the FastAPI port with the token, shows the robot and commands it (on the
  simulator, over HTTPS, and on the SITL through the real drivers);
* the gizmo is dragged with the mouse and the target moves by the drag, landed and after a take-off
  commanded through the API (the gizmo must sit on the flying target to be grabbed there at all);
* keyboard teleop moves the target and the hold engages when the keys are released; a gamepad
  (an injected ``navigator.getGamepads``) does the same;
* scrolled down to the plots, the status bar and KILL are still on screen; KILL asks first, and the
  reset after a kill asks too;
* the viewer's console has no command controls.

Software WebGL is slow on a busy machine: every wait is for a condition, with generous deadlines.
``PLIANT_SCREENSHOT=path`` also writes the README's screenshot (``docs/img/ui.png``).
"""

import math
import os
import shutil
import time

import httpx
import numpy as np
import pytest

from bench.serve import ServeProcess
from tests.polling import wait_for

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
pytestmark = pytest.mark.skipif(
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
TOKEN = "browser-test-token"
VIEWER = "browser-test-viewer"
VIEWPORT = {"width": 1400, "height": 900}
BROWSER_DEADMAN_S = 2.0
PAD = """
window.__pad = { axes: [0, 0, 0, 0], buttons: Array.from({ length: 17 }, () => ({ pressed: false, value: 0 })) };
navigator.getGamepads = () => [{ id: "test pad (injected)", index: 0, connected: true, mapping: "standard",
  timestamp: performance.now(), axes: window.__pad.axes, buttons: window.__pad.buttons }];
"""


@pytest.fixture(params=["sim", "https", "sitl"])
def server(request, tmp_path_factory):
    """`pliant serve` on the simulator, over HTTPS with a self-signed certificate (accepted by
    chromium for this test only, by its public key), and on the SITL through the real drivers.
    One test uses it: per test, so that no server (a flight core at real-time priority, a SITL rig)
    outlives it while the later tests' software WebGL needs the CPU."""
    if request.param == "sim":
        with ServeProcess(token=TOKEN, args=["--sim-surface-x", "1.2"]) as srv:
            yield srv
        return
    if request.param == "https":
        import ssl

        from pliant.web.tls import self_signed

        cert = self_signed(tmp_path_factory.mktemp("tls"), "127.0.0.1")
        with ServeProcess(
            token=TOKEN, args=["--tls-cert", str(cert.cert), "--tls-key", str(cert.key)]
        ) as srv:
            ctx = ssl.create_default_context(cafile=str(cert.cert))
            ctx.check_hostname = False
            srv.verify = ctx
            srv.browser_flags = [f"--ignore-certificate-errors-spki-list={cert.spki_sha256_b64}"]  # type: ignore[attr-defined]
            yield srv
        return
    from pliant.hardware.sitl.process import SitlProcess
    from tests.integration.test_sitl import HEARTBEAT_TIMEOUT_S, patient

    # The emulated devices share two cores with chromium's software WebGL: the SITL tests' margins
    # (a servo fault after 5 s of failing reads, not 0.5 s) keep a starved emulator from looking like
    # a servo fault that retracts the arm mid-test. Fault detection is tested in tests/interop.
    with SitlProcess() as rig:  # in its own process, as the real devices are
        args = [
            "--fc",
            rig.fc_uri,
            "--arm",
            patient(rig.arm_uri),
            "--fc-heartbeat-timeout",
            str(HEARTBEAT_TIMEOUT_S),
        ]
        with ServeProcess(token=TOKEN, args=args) as srv:
            srv.rig = rig  # type: ignore[attr-defined]
            yield srv


@pytest.fixture(scope="module")
def sim():
    """One simulator server for the console's behaviour tests (they run in file order and each
    brings the robot into the state it needs)."""
    # The teleop deadman at 2 s, not 0.5 s: chromium renders WebGL in software on the same two cores,
    # and a starved page or worker can go silent for more than 0.5 s (a correct hold, but not the one
    # these tests are about). The deadman's own timing is tested in tests/integration.
    env = {"PLIANT_VIEWER_TOKEN": VIEWER, "PLIANT_DEADMAN_S": str(BROWSER_DEADMAN_S)}
    with ServeProcess(token=TOKEN, env=env, args=["--sim-surface-x", "1.2"]) as srv:
        yield srv


@pytest.fixture(scope="module")
def pw():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        yield p


@pytest.fixture
def browser(pw, request):
    srv = request.node.funcargs.get("server") or request.node.funcargs.get("sim")
    b = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS + getattr(srv, "browser_flags", []))
    yield b
    b.close()


# --- helpers ------------------------------------------------------------------------------------------


def _state(srv):
    return httpx.get(f"{srv.url}/api/state", headers=srv.headers, verify=srv.verify, timeout=10).json()


def _post(srv, path, body=None):
    r = httpx.post(f"{srv.url}{path}", headers=srv.headers, json=body, verify=srv.verify, timeout=10)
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


GIZMO_SCALE = 0.3  # web/ui.py: the gizmo's arrows are this long, m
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
        time.sleep(0.04)
    page.mouse.up()
    return e


def ensure_flying(srv):
    s = _state(srv)
    if s["killed"]:
        _until(srv, lambda s: s["landed"], 120, "landed after the kill")
        _post(srv, "/api/vehicle/reset", {"confirm": True})
    s = _state(srv)
    if s["phase"] != "flying":
        if not s["armed"]:
            _post(srv, "/api/vehicle/arm")
        _post(srv, "/api/vehicle/takeoff", {"altitude_m": 1.0})
    return _until(
        srv, lambda s: s["phase"] == "flying" and abs(s["body_ref"][2] + 1.0) < 0.02, 120, "hovering at 1 m"
    )


def focus(page):
    page.locator("#card-vehicle h2").click()  # the page has the keyboard (not a text box)
    page.wait_for_function("() => document.hasFocus()", timeout=120000)


def teleop_text(page):
    return page.locator("#sb-teleop").inner_text()


# --- the tests --------------------------------------------------------------------------------------


def test_browser_console_shows_the_robot_and_the_operator_controls_it(server, browser, tmp_path):
    from PIL import Image

    page = open_console(browser, server)
    assert page.locator("#sb-armed").inner_text() == "DISARMED"
    assert "YOU" in page.locator("#sb-control").inner_text()
    page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=120000)
    shot = tmp_path / "console.png"

    def scene_drawn():
        page.screenshot(path=str(shot))
        box = page.locator("#viser").bounding_box()
        img = (
            Image.open(shot)
            .convert("RGB")
            .crop((0, int(box["y"]), int(box["width"]), int(box["y"] + box["height"])))
        )
        return (
            len(img.resize((200, 150)).getcolors(200 * 150) or []) > 50
        )  # a scene, not a blank clear colour

    assert wait_for(scene_drawn, 180, 1.0), "the 3D view looks blank"
    if hasattr(server, "rig"):
        page.wait_for_function(
            "() => document.getElementById('sb-mode').textContent.includes('MAVLink')", timeout=120000
        )
    # the stiffness box: type a value, as an operator would
    before = _state(server)["p_DE_ref"][2]
    box = page.locator("#stiff-n")
    box.fill("260")
    box.press("Enter")
    s = _until(server, lambda s: s["p_DE_ref"][2] > before + 0.01, 120, "the arm raised by the stiffness")
    target = s["p_DE_ref"][2]
    s = _until(server, lambda s: abs(s["p_DE_meas"][2] - target) < 0.002, 120, "the arm at its target")
    if hasattr(server, "rig"):  # the emulated servos, read back by the driver
        assert abs(server.rig.truth()["p_DE_kin"][2] - target) < 0.002
    # the slider follows the state (a value set elsewhere shows here too)
    _post(server, "/api/arm/height", {"height_mm": 150.0})
    page.wait_for_function(
        "() => Math.abs(Number(document.getElementById('height-n').value) - 150) < 0.6", timeout=120000
    )


def test_browser_gizmo_drag_moves_the_target_by_the_drag(sim, browser):
    page = open_console(browser, sim)
    e0 = drag_gizmo(page, sim, 0.04)
    s = _until(sim, lambda s: abs(s["ee_ref_W"][0] - e0[0]) > 0.01, 120, "the target moved by the drag")
    d = np.array(s["ee_ref_W"]) - e0
    assert abs(d[0] - 0.04) < 0.016 and abs(d[1]) < 0.01 and abs(d[2]) < 0.01, d


def test_browser_gizmo_sits_on_the_target_after_an_api_takeoff(sim, browser):
    page = open_console(browser, sim)
    ensure_flying(sim)  # commanded through the API, not the page
    e0 = drag_gizmo(page, sim, -0.04)  # grabbed where the flying target is, or not at all
    assert e0[2] < -0.8  # the target is up there, not on the ground
    s = _until(sim, lambda s: abs(s["ee_ref_W"][0] - e0[0]) > 0.01, 120, "the target moved by the drag")
    d = np.array(s["ee_ref_W"]) - e0
    assert abs(d[0] + 0.04) < 0.016 and abs(d[1]) < 0.01 and abs(d[2]) < 0.01, d


def test_browser_keyboard_teleop_moves_then_holds_when_released(sim, browser):
    page = open_console(browser, sim)
    ensure_flying(sim)
    focus(page)
    e0 = np.array(_state(sim)["ee_ref_W"])
    page.keyboard.down("KeyW")  # forward, in the heading frame (yaw 0: +x)
    try:
        page.wait_for_function(
            "() => document.getElementById('sb-teleop').textContent.startsWith('LIVE')", timeout=120000
        )
        # moving forward with the deadman live (a starved page may have held briefly before: that hold
        # ends with its next message, and the test waits for the state, not a moment)
        s = _until(sim, lambda s: s["ee_ref_W"][0] > e0[0] + 0.03 and not s["teleop"]["deadman_tripped"],
                   120, "the target moving forward, deadman live")  # fmt: skip
        assert abs(s["ee_ref_W"][1] - e0[1]) < 0.01
    finally:
        page.keyboard.up("KeyW")
    s = _until(sim, lambda s: s["safety"]["state"] == "teleop_hold" and s["teleop"]["deadman_tripped"], 120,
               "the hold after the keys were released")  # fmt: skip
    page.wait_for_function(
        "() => document.getElementById('sb-teleop').textContent.startsWith('HOLD')", timeout=120000
    )
    held, t_held = s["ee_ref_W"], s["t_s"]
    # a second of the robot's time later, with nothing pressed, the target has not moved on
    s = _until(sim, lambda s: s["t_s"] > t_held + 1.0, 120, "a second of flight")
    assert s["ee_ref_W"] == pytest.approx(held, abs=1e-6)


def test_browser_gamepad_teleop_moves_then_holds_when_idle(sim, browser):
    page = open_console(browser, sim, init_script=PAD)
    ensure_flying(sim)
    focus(page)
    page.wait_for_function(
        "() => document.getElementById('gamepad').textContent.includes('test pad')", timeout=120000
    )
    e0 = np.array(_state(sim)["ee_ref_W"])
    page.evaluate("() => { window.__pad.axes[0] = 1.0; }")  # left stick right: +y in the heading frame
    try:
        page.wait_for_function(
            "() => document.getElementById('sb-teleop').textContent.includes('gamepad')", timeout=120000
        )
        _until(sim, lambda s: s["ee_ref_W"][1] > e0[1] + 0.03, 120, "the target moving right")
    finally:
        page.evaluate("() => { window.__pad.axes[0] = 0.0; }")  # idle stick
    _until(sim, lambda s: s["safety"]["state"] == "teleop_hold" and s["teleop"]["deadman_tripped"], 120,
           "the hold when the gamepad went idle")  # fmt: skip


def test_browser_status_bar_and_kill_stay_on_screen_at_the_plots(sim, browser):
    page = open_console(browser, sim)
    page.locator("#plots").scroll_into_view_if_needed()
    assert page.evaluate("() => document.getElementById('panel').scrollTop") > 100  # scrolled down
    page.wait_for_function("() => window.pliantConsole.state.hist.length > 20", timeout=120000)
    for sel in ("#statusbar", "#kill", "#sb-armed", "#sb-batt", "#sb-control", "#plot-force"):
        assert page.locator(sel).is_visible(), sel
    bar, kill = page.locator("#statusbar").bounding_box(), page.locator("#kill").bounding_box()
    assert bar["y"] == 0 and 0 <= kill["y"] and kill["y"] + kill["height"] <= VIEWPORT["height"]
    on_top = page.evaluate(
        "([x, y]) => document.elementFromPoint(x, y).id",
        [kill["x"] + kill["width"] / 2, kill["y"] + kill["height"] / 2],
    )
    assert on_top == "kill"  # nothing covers it
    # the plots' time axis is seconds since the start (not dates), with live values
    t = page.evaluate("() => window.pliantConsole.state.hist.map((r) => r[0])")
    assert 0 <= t[0] < 1e6 and t[-1] > t[0]


def test_browser_kill_asks_first_and_the_reset_asks_too(sim, browser):
    page = open_console(browser, sim)
    ensure_flying(sim)
    page.locator("#kill").click()
    dlg = page.locator("#confirm")
    dlg.wait_for(state="visible", timeout=120000)
    assert "Kill the motors" in dlg.inner_text()
    page.locator("#confirm-no").click()  # changed one's mind: nothing happens
    dlg.wait_for(state="hidden", timeout=120000)
    assert not _state(sim)["killed"]
    page.locator("#kill").click()
    dlg.wait_for(state="visible", timeout=120000)
    page.locator("#confirm-yes").click()
    _until(sim, lambda s: s["killed"] and not s["armed"], 120, "killed")
    page.wait_for_function(
        "() => document.getElementById('sb-armed').textContent === 'KILLED'", timeout=120000
    )
    # a critical alert, until acknowledged
    crit = page.locator("#critical .crit").first
    crit.wait_for(timeout=120000)
    assert "kill" in crit.inner_text().lower()
    _until(sim, lambda s: s["landed"], 120, "landed")
    page.locator("#reset").click()
    dlg.wait_for(state="visible", timeout=120000)
    page.locator("#confirm-yes").click()
    _until(sim, lambda s: not s["killed"], 120, "the kill reset")
    for _ in range(10):  # each critical alert stays until it is acknowledged, one by one
        buttons = page.locator("#critical .crit button")
        if buttons.count() == 0:
            break
        buttons.first.click()
    page.wait_for_function("() => !document.querySelector('#critical .crit')", timeout=120000)


def test_browser_viewer_console_has_no_command_controls(sim, browser):
    page = open_console(browser, sim, token=VIEWER)
    assert page.locator("#viewonly").is_visible()
    assert page.locator("[data-command]").count() == 0
    for sel in ("#kill", "#takeover", "#arm", "#takeoff", "#stiff", "#mission-run", "#tp-enable"):
        assert page.locator(sel).count() == 0, sel
    controls = page.evaluate(
        "() => Array.from(document.querySelectorAll('button, input, select, textarea')).map((e) => e.id || e.textContent)"
    )
    assert set(controls) <= {"ack-all", "confirm-no", "confirm-yes", "Acknowledge"}, controls
    page.wait_for_function(
        "() => document.getElementById('sb-control').textContent.length > 0", timeout=120000
    )
    assert "YOU" not in page.locator("#sb-control").inner_text()


@pytest.mark.skipif(
    not os.environ.get("PLIANT_SCREENSHOT"), reason="set PLIANT_SCREENSHOT=path to write the README's"
)
def test_browser_readme_screenshot(sim, browser):
    """The README's picture: flying at the wall, the arm extended, a caution in the list."""
    page = open_console(browser, sim)
    ensure_flying(sim)
    _post(sim, "/api/body/target", {"p_WB_m": [0.55, 0.0, -1.0]})
    _post(sim, "/api/arm/stiffness", {"k_N_per_m": 230})
    _until(sim, lambda s: abs(s["p_WB"][0] - 0.55) < 0.03, 120, "at the wall")
    page.locator("#plots").scroll_into_view_if_needed()
    page.locator("#card-fold").scroll_into_view_if_needed()
    close = page.frame_locator("#viser").locator(".mantine-Notification-closeButton")
    if close.count():  # viser's "software WebGL" notice: true here, noise in the picture
        close.first.click()
    time.sleep(3.0)  # pacing: let the plots fill
    page.screenshot(path=os.environ["PLIANT_SCREENSHOT"])
