"""The console in the field (Debian chromium, headless, against `pliant serve` on the simulator):

* stale data looks stale: the web server stops mid-flight (frozen, then gone) and the whole page
  says "NO LINK · data N s old" (values greyed, what KILL can and cannot do), then recovers;
* phones and tablets: at 390 x 844 and 768 x 1024 the status bar keeps ARMED, SAFETY and KILL whole
  and the 3D view, the controls and the alerts each have a tab of the full width;
* every key of the on-screen key map moves what it says in flight (R/F the arm's height too), and a
  move that changes the arm's stiffness says so under the status bar;
* the alert list is the core's: arm and take-off logged with who, the same after a reload.

Screenshots go to ``PLIANT_SHOTS`` (a directory) when it is set. Software WebGL is slow on a busy
machine: every wait is for a condition, with generous deadlines.
"""

import os
import signal
import time

import pytest

from bench.serve import ServeProcess
from tests.browser.common import (
    BROWSER_DEADMAN_S,
    TOKEN,
    _post,
    _state,
    _until,
    ensure_flying,
    focus,
    needs_chromium,
    open_console,
    press_through_holds,
)
from tests.polling import wait_for

pytestmark = needs_chromium


def shot(page, name):
    d = os.environ.get("PLIANT_SHOTS")
    if d:
        os.makedirs(d, exist_ok=True)
        page.screenshot(path=os.path.join(d, f"{name}.png"))


def banner(page):
    return page.evaluate(
        "() => { const b = document.getElementById('nolink'); return b.hidden ? '' : b.innerText; }"
    )


@pytest.fixture
def own_server():
    """A server this test may stop (the module's ``sim`` is shared)."""
    env = {"PLIANT_DEADMAN_S": str(BROWSER_DEADMAN_S)}
    with ServeProcess(token=TOKEN, env=env, args=["--sim-surface-x", "1.2"]) as srv:
        yield srv


@pytest.fixture
def browser_own(pw):
    from tests.browser.common import launch

    b = launch(pw)
    yield b
    b.close()


def test_browser_the_whole_console_says_no_link_when_the_server_stops_mid_flight(own_server, browser_own):
    srv = own_server
    page = open_console(browser_own, srv)
    ensure_flying(srv, page)
    page.wait_for_function(
        "() => document.getElementById('sb-link').textContent.startsWith('ok')", timeout=120000
    )
    assert banner(page) == ""
    # The web front frozen (SIGSTOP): its sockets stay open, nothing closes, no new data arrives.
    os.kill(srv.front_pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    try:
        page.wait_for_function("() => !document.getElementById('nolink').hidden", timeout=120000)
        print(
            f"NO LINK banner {time.monotonic() - t_stop:.2f} s after the front froze"
        )  # reported, not asserted
        text = banner(page)
        assert "NO LINK · data" in text and "old" in text
        assert "KILL" in text  # what KILL will and will not do
        assert page.evaluate("() => document.body.classList.contains('stale')")  # the values greyed
        assert page.locator("#sb-link").inner_text().startswith("NO LINK")  # never "0 ms" for old data
        # the age counts up
        page.wait_for_function(
            "() => /data ([2-9]|\\d\\d+)(\\.\\d)? s old/.test(document.getElementById('nolink-title').textContent)",
            timeout=120000,
        )
        shot(page, "field_nolink_frozen")
    finally:
        os.kill(srv.front_pid, signal.SIGCONT)
    page.wait_for_function("() => document.getElementById('nolink').hidden", timeout=120000)
    assert not page.evaluate("() => document.body.classList.contains('stale')")
    # The server gone altogether: the banner again, and the page says the server does not answer.
    srv.stop()
    page.wait_for_function("() => !document.getElementById('nolink').hidden", timeout=120000)
    page.wait_for_function(
        "() => document.getElementById('nolink-title').textContent.includes('does not answer')",
        timeout=120000,
    )
    # While it is down the polls back off: the page's alert polls, timed in the page.
    page.evaluate(
        """() => { window.__polls = []; const f = window.fetch;
        window.fetch = (u, o) => { if (String(u).includes('/console/alerts')) window.__polls.push(performance.now());
        return f(u, o); }; }"""
    )
    assert wait_for(lambda: page.evaluate("() => window.__polls.length") >= 4, 180, 0.2), (
        "the alert poll stopped"
    )
    seen = page.evaluate("() => window.__polls")
    gaps = [(b - a) / 1000 for a, b in zip(seen, seen[1:], strict=False)]
    print(f"alert polls while down, gaps (s): {[round(g, 2) for g in gaps]}")
    assert gaps[-1] > gaps[0], gaps  # backing off, not a steady 500 ms
    shot(page, "field_nolink_down")


def _box_inside(page, sel, vw):
    b = page.locator(sel).bounding_box()
    assert b is not None, sel
    assert b["x"] >= 0 and b["x"] + b["width"] <= vw + 0.5 and b["width"] > 20, (sel, b)
    return b


@pytest.mark.parametrize("vw,vh,name", [(390, 844, "phone"), (768, 1024, "tablet")])
def test_browser_small_screens_keep_kill_and_give_the_3d_view_its_own_tab(sim, browser, vw, vh, name):
    page = open_console(browser, sim)
    page.set_viewport_size({"width": vw, "height": vh})
    ensure_flying(sim, page)
    page.wait_for_function(
        "() => document.getElementById('sb-armed').textContent === 'ARMED'", timeout=120000
    )
    for sel in ("#sb-armed", "#sb-safety-cell", "#kill"):
        _box_inside(page, sel, vw)
    assert page.locator("#kill").inner_text() == "KILL" and page.locator("#kill").is_visible()
    # whole: the values are not cut off (no ellipsis: the text fits its box)
    for sel in ("#sb-armed", "#sb-safety"):
        assert page.evaluate(
            f"() => {{ const e = document.querySelector('{sel}'); return e.scrollWidth <= e.clientWidth + 1; }}"
        ), sel
    # the 3D view in its own tab, the full width
    assert page.locator("#tabs").is_visible()
    v = page.locator("#viser").bounding_box()
    assert v is not None and v["width"] >= vw - 1 and v["height"] > vh / 3, v
    shot(page, f"field_{name}_3d")
    page.locator("#tab-panel").click()
    page.wait_for_function("() => document.body.dataset.tab === 'panel'", timeout=120000)
    assert not page.locator("#viser").is_visible()
    p = _box_inside(page, "#panel", vw)
    assert p["width"] >= vw - 1
    assert page.locator("#card-vehicle").is_visible()
    _box_inside(page, "#kill", vw)  # KILL stays on every tab
    shot(page, f"field_{name}_controls")
    page.locator("#tab-alerts").click()
    page.wait_for_function("() => document.body.dataset.tab === 'alerts'", timeout=120000)
    assert page.locator("#alerts-strip").is_visible()
    shot(page, f"field_{name}_alerts")


#: the key map on the screen: key, what moves, and which way (NED: up is -z; R/F the arm's height)
KEYS = [
    ("KeyW", "ee", 0, +1),
    ("KeyS", "ee", 0, -1),
    ("KeyD", "ee", 1, +1),
    ("KeyA", "ee", 1, -1),
    ("KeyE", "ee", 2, -1),
    ("KeyQ", "ee", 2, +1),
    ("KeyR", "arm", 2, +1),
    ("KeyF", "arm", 2, -1),
]


def test_browser_each_key_of_the_key_map_moves_what_it_says_in_flight(sim, browser):
    page = open_console(browser, sim)
    ensure_flying(sim, page)
    keymap = page.locator("#card-teleop .keys").inner_text()
    for k in "WSADEQRF":
        assert k in keymap
    focus(page)
    for key, what, axis, sign in KEYS[:6]:
        _press_and_check(page, sim, key, what, axis, sign)
    # R and F, the arm's height: F first when the tests before left the arm within reach of its top
    rf = KEYS[6:]
    if _state(sim)["p_DE_ref"][2] > 0.195 - 0.012:
        rf = rf[::-1]
    for key, what, axis, sign in rf:
        _press_and_check(page, sim, key, what, axis, sign)


def _press_and_check(page, sim, key, what, axis, sign):
    s0 = _state(sim)
    v0 = s0["ee_ref_W"][axis] if what == "ee" else s0["p_DE_ref"][axis]
    step = 0.02 if what == "ee" else 0.008  # m: 2 cm of the target, 8 mm of the arm

    def moved(v0=v0, what=what, axis=axis, sign=sign, step=step):
        s = _state(sim)
        v = s["ee_ref_W"][axis] if what == "ee" else s["p_DE_ref"][axis]
        return sign * (v - v0) > step

    try:
        assert press_through_holds(page, key, moved), f"{key} did not move {what}[{axis}] by {sign * step} m"
    finally:
        page.keyboard.up(key)
    if key == "KeyR":
        # the arm's height sets its stiffness: the console says so under the status bar
        page.wait_for_function("() => !document.getElementById('stiff-notice').hidden", timeout=120000)
        assert "stiffness now" in page.locator("#stiff-notice").inner_text()
        shot(page, "field_stiffness_notice")
    _until(sim, lambda s: s["teleop"]["deadman_tripped"] or s["safety"]["state"] == "nominal", 120,
           "the keys released")  # fmt: skip


def test_browser_the_alert_list_is_the_cores_and_survives_a_reload(sim, browser):
    page = open_console(browser, sim)
    # armed and taken off through the API as the page's principal (or still flying from the module's
    # earlier test, whose take-off is in the core's history; its keys may have moved the body off 1 m)
    if _state(sim)["phase"] != "flying":
        ensure_flying(sim, page)
    page.wait_for_function(
        "() => document.getElementById('alerts').textContent.includes('take-off (console')", timeout=120000
    )

    def rows():
        return page.evaluate(
            "() => Array.from(document.querySelectorAll('#alerts li')).map((li) => li.textContent)"
        )

    before = [r for r in rows() if "take-off (" in r or "arm (" in r]
    assert before, rows()
    page.reload()
    page.wait_for_function(
        "() => document.getElementById('alerts').textContent.includes('take-off (console')", timeout=120000
    )
    after = [r for r in rows() if "take-off (" in r or "arm (" in r]
    assert after[: len(before)] == before or set(before) <= set(after), (
        before,
        after,
    )  # same times, same text
    # routine steps are INFO (no warning for an arm or a take-off)
    sev = page.evaluate(
        "() => Array.from(document.querySelectorAll('#alerts li')).filter((li) => /take-off \\(|arm \\(/.test(li.textContent)).map((li) => li.className)"
    )
    assert all("sev-info" in c for c in sev), sev


_EVERY_TEXT = """() => {
  const out = [location.href, document.documentElement.outerHTML, document.body.innerText];
  for (const e of document.querySelectorAll('input, textarea')) out.push(e.value);
  for (const e of document.querySelectorAll('iframe')) out.push(e.src);
  return out.join('\\n');
}"""


def test_browser_no_credential_on_screen_at_a_phones_width_not_even_in_the_3d_views_panel(sim, browser):
    """viser's own panel (inside the 3D view's iframe) shows its websocket URL: the page's session
    key never is in it, nor anywhere in the page or the iframe (text, attributes, input values)."""
    # no console page open (an earlier test's has closed): the web front's own principals only
    n0 = _until(sim, lambda s: s["control"]["sessions"] <= 2, 120, "no console session")["control"][
        "sessions"
    ]
    page = open_console(browser, sim)
    page.set_viewport_size({"width": 390, "height": 844})
    key = page.evaluate("() => window.pliantConsole.state.key")
    assert len(key) > 16
    view = page.frame_locator("#viser")
    frame = next(f for f in page.frames if f.parent_frame is not None)
    # the 3D view is connected (its panel and its server URL field are drawn)
    frame.wait_for_function(
        "() => Array.from(document.querySelectorAll('input')).some((e) => e.value.includes('/viser'))",
        timeout=120000,
    )
    view.locator("canvas").first.wait_for(state="attached", timeout=120000)
    url = frame.evaluate(
        "() => Array.from(document.querySelectorAll('input')).map((e) => e.value).find((v) => v.includes('/viser'))"
    )
    assert "session=" in url, url  # the session's number (shown on the page anyway), not its key
    for where, text in (
        ("the console page", page.evaluate(_EVERY_TEXT)),
        ("the 3D view", frame.evaluate(_EVERY_TEXT)),
    ):
        assert key not in text, f"the session key is in {where}"
        assert TOKEN not in text, f"the token is in {where}"
    # the 3D view joined the page's operator session all the same (through the session's cookie):
    # no session of its own ("browser")
    _until(sim, lambda s: s["control"]["sessions"] == n0 + 1, 120,
           "one more session: the page's (the 3D view joined it, no session of its own)")  # fmt: skip
    assert _state(sim)["control"]["holder"] == page.evaluate("() => window.pliantConsole.state.session")
    shot(page, "field_phone_no_credential")


PAGE_HANG = "() => { const t = performance.now() + 1600; while (performance.now() < t) {} }"
NOTICE = "teleop stopped: the page stopped responding"
NOTICE_ROWS = f"""() => Array.from(document.querySelectorAll('#alerts li'))
  .filter((li) => li.textContent.includes('{NOTICE}')).map((li) => li.textContent)"""


def _notice_count(rows):
    return sum(int(r.split("(×")[1].split(")")[0]) if "(×" in r else 1 for r in rows)


def test_browser_the_same_page_notice_again_folds_into_one_row_with_a_count(sim, browser):
    """A page that hangs (software WebGL on a phone) while a key is held: its teleop stops each time,
    and the page's own notice "teleop stopped: the page stopped responding" is one row with a count,
    not a row per hang."""
    page = open_console(browser, sim)
    ensure_flying(sim, page)
    focus(page)
    for n, key in enumerate(["KeyA", "KeyD", "KeyA"], start=1):
        try:
            live = lambda: page.evaluate("() => window.pliantConsole.teleop.live")  # noqa: E731
            assert press_through_holds(page, key, live), f"{key}: teleop never went live"
            page.evaluate(PAGE_HANG)  # the main thread hangs longer than the worker waits for input
            assert wait_for(lambda n=n: _notice_count(page.evaluate(NOTICE_ROWS)) >= n, 120, 0.2), (
                page.evaluate(NOTICE_ROWS)
            )
        finally:
            page.keyboard.up(key)
    rows = page.evaluate(NOTICE_ROWS)
    assert len(rows) == 1 and _notice_count(rows) >= 3, rows  # one row, the count of every hang


_CLIPPED = """() => Array.from(document.querySelectorAll('#statusbar .sb-v'))
  .filter((e) => e.offsetParent !== null
    && (e.scrollWidth > e.clientWidth + 1 || e.scrollHeight > e.clientHeight + 1))
  .map((e) => `${e.id}: ${e.textContent} (${e.scrollWidth}/${e.clientWidth} x ${e.scrollHeight}/${e.clientHeight})`)"""


def test_browser_no_status_cell_is_cut_off_at_desktop_widths(sim, browser):
    """At 1280, 1400 and 1920 px, with the bar's longest values (flying, the teleop hold "press to
    resume", a stiffness changed from elsewhere: "· was"), every status cell's text is whole: none
    overflows its box (an ellipsis), and KILL is on the bar."""
    page = open_console(browser, sim)
    ensure_flying(sim, page)
    # a stiffness change made elsewhere first (arm inputs are refused during the teleop hold)
    k = _state(sim)["stiffness_target_N_per_m"]
    _post(sim, "/api/arm/stiffness", {"k_N_per_m": 120.0 if k > 200 else 290.0}, page)
    page.wait_for_function(
        "() => document.getElementById('sb-stiff').textContent.includes('was')", timeout=120000
    )
    focus(page)
    try:
        live = lambda: page.evaluate("() => window.pliantConsole.teleop.live")  # noqa: E731
        assert press_through_holds(page, "KeyA", live), "teleop never went live"
    finally:
        page.keyboard.up("KeyA")
    page.wait_for_function(
        "() => document.getElementById('sb-teleop').textContent.includes('press to resume')", timeout=120000
    )
    for vw in (1280, 1400, 1920):
        page.set_viewport_size({"width": vw, "height": 900})
        page.wait_for_function(f"() => window.innerWidth === {vw}", timeout=120000)
        shot(page, f"field_bar_{vw}")
        clipped = page.evaluate(_CLIPPED)
        assert not clipped, (vw, clipped)
        for sel in ("#sb-phase", "#sb-teleop", "#sb-stiff", "#kill"):
            _box_inside(page, sel, vw)
        assert page.locator("#sb-phase").inner_text() == "flying"
        assert "press to resume" in page.locator("#sb-teleop").inner_text()
