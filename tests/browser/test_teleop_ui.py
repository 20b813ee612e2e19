"""A real browser on the operator console (as tests/browser/test_console.py), the operator's hands:

* the gizmo is dragged with the mouse and the target moves by the drag, landed and after a take-off
  commanded through the API (the gizmo must sit on the flying target to be grabbed there at all);
* keyboard teleop moves the target and the hold engages when the keys are released; a gamepad
  (an injected ``navigator.getGamepads``) does the same;
* holding W into the wall at the stiffest arm never folds it: the fold retract outranks the held key,
  which does nothing more until released and pressed again; the critical stays until acknowledged;
* scrolled down to the plots, the status bar and KILL are still on screen.

Software WebGL is slow on a busy machine: every wait is for a condition, with generous deadlines.
"""

import os
import time

import numpy as np
import pytest

from tests.browser.common import (
    PAD,
    VIEWPORT,
    _post,
    _state,
    _until,
    center_arm,
    drag_gizmo,
    ensure_flying,
    focus,
    needs_chromium,
    open_console,
    press_through_holds,
    teleop_text,
)

pytestmark = needs_chromium


def test_browser_gizmo_drag_moves_the_target_by_the_drag(sim, browser):
    page = open_console(browser, sim)
    e0 = drag_gizmo(page, sim, 0.04)
    s = _until(sim, lambda s: abs(s["ee_ref_W"][0] - e0[0]) > 0.01, 120, "the target moved by the drag")
    d = np.array(s["ee_ref_W"]) - e0
    assert abs(d[0] - 0.04) < 0.016 and abs(d[1]) < 0.01 and abs(d[2]) < 0.01, d


def test_browser_a_second_gizmo_drag_on_the_same_page_moves_the_target_by_its_drag(sim, browser):
    """Two drags in a row on one page (an operator's 4 cm drag once moved the target 8.4 cm): after
    the first, the gizmo is drawn on the target again, and the second moves it by its own drag."""
    page = open_console(browser, sim)
    # the test before left the arm high (near the top of its workspace it cannot move sideways, and a
    # target it cannot reach would move the body, refused on the ground): centred at mid height
    center_arm(sim, page, z_m=0.137)
    for dx in (0.04, -0.04):
        e0 = drag_gizmo(page, sim, dx)
        s = _until(
            sim, lambda s, e0=e0: abs(s["ee_ref_W"][0] - e0[0]) > 0.01, 120, "the target moved by the drag"
        )
        d = np.array(s["ee_ref_W"]) - e0
        print(f"gizmo drag {dx * 100:+.0f} cm: the target moved {np.round(d * 1000, 1)} mm")
        assert abs(d[0] - dx) < 0.016 and abs(d[1]) < 0.01 and abs(d[2]) < 0.01, d


def test_browser_gizmo_sits_on_the_target_after_an_api_takeoff(sim, browser):
    page = open_console(browser, sim)
    ensure_flying(sim, page)  # commanded through the API (as the page's principal), not its buttons
    e0 = drag_gizmo(page, sim, -0.04)  # grabbed where the flying target is, or not at all
    assert e0[2] < -0.8  # the target is up there, not on the ground
    s = _until(sim, lambda s: abs(s["ee_ref_W"][0] - e0[0]) > 0.01, 120, "the target moved by the drag")
    d = np.array(s["ee_ref_W"]) - e0
    assert abs(d[0] + 0.04) < 0.016 and abs(d[1]) < 0.01 and abs(d[2]) < 0.01, d


def test_browser_keyboard_teleop_moves_then_holds_when_released(sim, browser):
    page = open_console(browser, sim)
    ensure_flying(sim, page)
    focus(page)
    e0 = np.array(_state(sim)["ee_ref_W"])
    try:
        # forward, in the heading frame (yaw 0: +x), with the deadman live (a starved page's hold
        # ends with the keys pressed again, as the console asks)
        moved = press_through_holds(
            page, "KeyW",
            lambda: (lambda s: s["ee_ref_W"][0] > e0[0] + 0.03 and not s["teleop"]["deadman_tripped"])(_state(sim)),
        )  # fmt: skip
        assert moved, "the target did not move forward"
        assert abs(_state(sim)["ee_ref_W"][1] - e0[1]) < 0.01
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


def test_browser_the_resume_button_shows_only_while_teleop_holds_and_ends_the_hold(sim, browser):
    """The Resume button in the teleop card: hidden while the stream is live, shown while this page's
    stream holds (the keys released: the deadman's hold), and a click resumes (a fresh operator
    action on the page's operator socket) without moving the target."""
    page = open_console(browser, sim)
    ensure_flying(sim, page)
    resume = page.locator("#tp-resume")
    focus(page)
    y0 = _state(sim)["ee_ref_W"][1]
    hidden_while_live = []
    try:

        def moved_live() -> bool:
            # the stream's state and the button's, read together (the page renders both at once)
            live, shown = page.evaluate(
                "() => [window.pliantConsole.teleop.live, !document.getElementById('tp-resume-row').hidden]"
            )
            if live:
                hidden_while_live.append(not shown)
            return _state(sim)["ee_ref_W"][1] < y0 - 0.01 and bool(hidden_while_live)

        assert press_through_holds(page, "KeyA", moved_live), "A did not move the target left"
    finally:
        page.keyboard.up("KeyA")
    assert all(hidden_while_live), "the Resume button was shown while teleop was live"
    _until(sim, lambda s: s["safety"]["state"] == "teleop_hold" and s["teleop"]["deadman_tripped"], 120,
           "the hold after the keys were released")  # fmt: skip
    resume.wait_for(state="visible", timeout=120000)
    held = _state(sim)["ee_ref_W"]
    resume.click()
    s = _until(sim, lambda s: not s["teleop"]["deadman_tripped"], 120, "the hold ended by Resume")
    resume.wait_for(state="hidden", timeout=120000)
    assert s["ee_ref_W"] == pytest.approx(held, abs=1e-6)  # a resume moves nothing by itself
    # the test leaves what the tests after it start from: nothing pressed, the page's control
    # released cleanly (a page closed while its stream is live trips a hold for the next page)
    _post(sim, "/api/control/release", None, page)
    _until(sim, lambda s: s["control"]["holder"] == 0 and not s["teleop"]["deadman_tripped"], 120,
           "control released, no hold")  # fmt: skip


def test_browser_gamepad_teleop_moves_then_holds_when_idle(sim, browser):
    page = open_console(browser, sim, init_script=PAD)
    ensure_flying(sim, page)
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
        t_end = time.monotonic() + 180
        while _state(sim)["ee_ref_W"][1] <= e0[1] + 0.03:  # (a starved page's hold: the stick let go
            assert time.monotonic() < t_end, "the target did not move right"  # and pushed again)
            if "release the keys" in teleop_text(page) or "press to resume" in teleop_text(page):
                page.evaluate("() => { window.__pad.axes[0] = 0.0; }")
                page.wait_for_function(
                    "() => document.getElementById('sb-teleop').textContent.includes('press to resume')",
                    timeout=120000,
                )
                page.evaluate("() => { window.__pad.axes[0] = 1.0; }")
                page.wait_for_function(
                    "() => !document.getElementById('sb-teleop').textContent.includes('press to resume')",
                    timeout=120000,
                )
            time.sleep(0.1)  # pacing: a poll
    finally:
        page.evaluate("() => { window.__pad.axes[0] = 0.0; }")  # idle stick
    _until(sim, lambda s: s["safety"]["state"] == "teleop_hold" and s["teleop"]["deadman_tripped"], 120,
           "the hold when the gamepad went idle")  # fmt: skip


def test_browser_holding_w_into_the_wall_at_the_stiffest_arm_never_folds_it(sim, browser):
    """The operator holds W (forward) into the wall with the arm at 290 N/m. The fold retract outranks
    the held key: the arm never folds, the key does nothing more until released and pressed again,
    and the critical level stays in the alert strip until acknowledged."""
    page = open_console(browser, sim)
    ensure_flying(sim, page)
    center_arm(sim, page)  # the gamepad test before leaves a lateral offset: 290 N/m needs the arm's axis
    _post(sim, "/api/arm/stiffness", {"k_N_per_m": 290.0}, page)
    # the operator keeps 290 N/m (the notice of a change made elsewhere, acknowledged): the fold
    # retract's reset of the arm is then a change the notice must name
    notice = page.locator("#stiff-notice")
    page.wait_for_function(
        "() => document.getElementById('sb-stiff').textContent.startsWith('290')", timeout=120000
    )
    if notice.is_visible():
        notice.locator("button").click()
    # the console's default teleop speed (50 %: 0.075 m/s); at full speed the monitor's lead time,
    # not the authority, is the limit (tests/integration/test_authority.py)
    focus(page)
    seen, folded = set(), ""
    try:

        def retracted_and_waiting() -> bool:
            nonlocal folded
            s = _state(sim)
            seen.add(s["safety"]["state"])
            folded = folded or (s["sim"] or {}).get("folded", "")
            return "fold_retract" in seen and s["safety"]["state"] == "nominal"

        # W held into the wall (re-pressed only after a starved page's hold, before the retract)
        assert press_through_holds(
            page, "KeyW", retracted_and_waiting, repress=lambda: "fold_retract" not in seen
        ), f"no fold retract; saw {seen}"
        # the retract is over and W is still held: the key does nothing (the stream waits)
        page.wait_for_function(
            "() => document.getElementById('sb-teleop').textContent.includes('release the keys')",
            timeout=120000,
        )
        held = _state(sim)["ee_ref_W"]
        time.sleep(1.5)  # pacing: W stays held a while longer (its frames, if any, would move the target)
        s = _state(sim)
        assert s["ee_ref_W"] == pytest.approx(held, abs=1e-6) and not s["sim"]["folded"]
    finally:
        page.keyboard.up("KeyW")
    assert not folded, f"the arm folded ({folded})"
    # the stiffness notice names the core's cause: the fold retract reset the arm, not teleop
    notice.wait_for(state="visible", timeout=120000)
    text = notice.inner_text()
    assert "fold_retract" in text and "teleop in auto mode" not in text, text
    page.wait_for_function(
        "() => document.getElementById('sb-teleop').textContent.includes('press to resume')", timeout=120000
    )
    # the stream waits after the fold retract: the Resume button says so and resumes it
    page.locator("#tp-resume").wait_for(state="visible", timeout=120000)
    page.locator("#tp-resume").click()
    page.locator("#tp-resume").wait_for(state="hidden", timeout=120000)
    assert "press to resume" not in teleop_text(page)
    # the critical level was latched as a CRITICAL alert, shown until acknowledged
    crit = page.locator("#critical .crit", has_text="folding critical")
    crit.first.wait_for(timeout=120000)
    page.reload()
    crit.first.wait_for(timeout=120000)  # the core keeps it across a reload
    crit.first.locator("button").click()
    page.wait_for_function(
        "() => !Array.from(document.querySelectorAll('#critical .crit')).some((e) => e.textContent.includes('folding'))",
        timeout=120000,
    )
    if os.environ.get("PLIANT_SHOT_WALL"):  # for a person to look at: the console after the push
        page.screenshot(path=os.environ["PLIANT_SHOT_WALL"])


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
    # each plot row carries the robot's wall clock (the axis the operator reads by default) and the
    # core's own time (seconds since the start: the flight-time axis), both live
    rows = page.evaluate("() => window.pliantConsole.state.hist.map((r) => [r[0], r[1]])")
    wall, core = [r[0] for r in rows], [r[1] for r in rows]
    assert abs(wall[-1] - time.time()) < 600 and wall[-1] > wall[0]
    assert 0 <= core[0] < 1e6 and core[-1] > core[0]
