"""A real browser on the operator console: Debian chromium, headless, driven by playwright, against
`pliant serve` (flight core and web front in their own processes, bench/serve.py).

* the console loads through the FastAPI port with the token, shows the robot and commands it (on the
  simulator, over HTTPS, and on the SITL through the real drivers);
* KILL asks first, and the reset after a kill asks too;
* the viewer's console has no command controls.

(tests/browser/test_teleop_ui.py has the gizmo, the keyboard, the gamepad and the status bar.)
Software WebGL is slow on a busy machine: every wait is for a condition, with generous deadlines.
``PLIANT_SCREENSHOT=path`` also writes the README's screenshot (``docs/img/ui.png``).
"""

import os
import time

import pytest

from tests.browser.common import (
    VIEWER,
    _post,
    _state,
    _until,
    ensure_flying,
    hold_to_confirm,
    needs_chromium,
    open_console,
)
from tests.polling import wait_for

pytestmark = needs_chromium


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
    _post(server, "/api/arm/height", {"height_mm": 150.0}, page)  # the page's principal: it holds control
    page.wait_for_function(
        "() => Math.abs(Number(document.getElementById('height-n').value) - 150) < 0.6", timeout=120000
    )


def test_browser_kill_asks_first_and_the_reset_asks_too(sim, browser):
    """...and Land and KILL arrive on the connection the page kept since sign-in (its operator
    socket): with every new HTTP request for them refused, the robot still lands and is killed."""
    page = open_console(browser, sim)
    ensure_flying(sim, page)
    page.wait_for_function("() => window.pliantConsole.state.teleopUp", timeout=120000)
    blocked: list[str] = []

    def refuse(route):
        blocked.append(route.request.url)
        route.abort()

    for path in ("**/api/vehicle/kill", "**/api/vehicle/land", "**/console/command"):
        page.route(path, refuse)
    page.locator("#land").click()
    hold_to_confirm(page)
    _until(sim, lambda s: s["phase"] in ("landing", "idle"), 120, "landing")
    assert not any("/console/command" in u for u in blocked)  # the socket answered: no fallback
    page.locator("#kill").click()
    dlg = page.locator("#confirm")
    dlg.wait_for(state="visible", timeout=120000)
    assert "Kill the motors" in dlg.inner_text()
    page.locator("#confirm-no").click()  # changed one's mind: nothing happens
    dlg.wait_for(state="hidden", timeout=120000)
    assert not _state(sim)["killed"]
    page.locator("#kill").click()
    dlg.wait_for(state="visible", timeout=120000)
    page.locator("#confirm-yes").click()  # a tap is not a confirmation: the button must be held
    assert dlg.is_visible() and not _state(sim)["killed"]
    assert page.evaluate("() => document.activeElement.id") != "confirm-yes"
    hold_to_confirm(page)
    _until(sim, lambda s: s["killed"] and not s["armed"], 120, "killed")
    page.wait_for_function("() => window.pliantConsole.state.lastKillVia === 'session'", timeout=120000)
    assert any("/api/vehicle/kill" in u for u in blocked)  # its POST copy was refused: the socket did it
    for path in ("**/api/vehicle/kill", "**/api/vehicle/land", "**/console/command"):
        page.unroute(path)
    page.wait_for_function(
        "() => document.getElementById('sb-armed').textContent === 'KILLED'", timeout=120000
    )
    # a critical alert, until acknowledged
    crit = page.locator("#critical .crit").first
    crit.wait_for(timeout=120000)
    assert "kill" in crit.inner_text().lower()
    _until(sim, lambda s: s["landed"], 120, "landed")
    page.locator("#reset").click()
    hold_to_confirm(page)
    _until(sim, lambda s: not s["killed"], 120, "the kill reset")
    # one kill, one critical (with who killed), latched in the core until acknowledged
    assert page.locator("#critical .crit").count() == 1
    assert "console" in page.locator("#critical .crit").first.inner_text()
    page.reload()  # the acknowledgement is the core's: a reload shows the alert still latched
    page.locator("#critical .crit").first.wait_for(timeout=120000)
    page.locator("#critical .crit button").first.click()
    page.wait_for_function("() => !document.querySelector('#critical .crit')", timeout=120000)
    assert _state(sim)["alerts"]["latched"] == 0


def test_browser_viewer_console_has_no_command_controls(sim, browser):
    page = open_console(browser, sim, token=VIEWER)
    assert page.locator("#viewonly").is_visible()
    assert page.locator("[data-command]").count() == 0
    for sel in ("#kill", "#takeover", "#arm", "#takeoff", "#stiff", "#mission-run", "#tp-enable"):
        assert page.locator(sel).count() == 0, sel
    controls = page.evaluate(
        "() => Array.from(document.querySelectorAll('button, input, select, textarea')).map((e) => e.id || e.textContent)"
    )
    watching = {"ack-all", "confirm-no", "confirm-yes", "Acknowledge", "tab-view", "tab-panel", "tab-alerts"}
    watching |= {"plot-pause", "plot-span", "plot-time", "plot-scroll", "signin-token", "signin-go"}
    watching |= {"rp-play", "rp-speed", "rp-seek", "rp-f-safety", "rp-f-alert", "rp-f-command"}  # replay only
    assert set(controls) <= watching, controls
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
    ensure_flying(sim, page)
    _post(sim, "/api/body/target", {"p_WB_m": [0.55, 0.0, -1.0]}, page)
    _post(sim, "/api/arm/stiffness", {"k_N_per_m": 230}, page)
    _until(sim, lambda s: abs(s["p_WB"][0] - 0.55) < 0.03, 120, "at the wall")
    page.locator("#plots").scroll_into_view_if_needed()
    page.locator("#card-fold").scroll_into_view_if_needed()
    close = page.frame_locator("#viser").locator(".mantine-Notification-closeButton")
    if close.count():  # viser's "software WebGL" notice: true here, noise in the picture
        close.first.click()
    time.sleep(3.0)  # pacing: let the plots fill
    page.screenshot(path=os.environ["PLIANT_SCREENSHOT"])
