"""A real browser: Debian chromium, headless, driven by playwright, loads the UI through the FastAPI
port with the token, checks the 3D view shows the robot, and moves the stiffness slider. (The gizmo's
path to the control loop is tested through viser's own websocket protocol in
tests/integration/test_viser_ui.py.)"""

import os
import shutil
import time

import httpx
import pytest

from bench.serve import ServeProcess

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


@pytest.fixture(scope="module", params=["sim", "https", "sitl"])
def server(request, tmp_path_factory):
    """`pliant serve` (flight core and web front in their own processes) on the simulator, over
    HTTPS with a self-signed certificate (accepted by chromium for this test only, by its public
    key), and on the SITL through the real drivers (it must work the same)."""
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

    with SitlProcess() as rig:  # in its own process, as the real devices are
        with ServeProcess(token=TOKEN, args=["--fc", rig.fc_uri, "--arm", rig.arm_uri]) as srv:
            srv.rig = rig  # type: ignore[attr-defined]
            yield srv


def _state(srv):
    return httpx.get(
        f"{srv.url}/api/state", headers={"Authorization": f"Bearer {TOKEN}"}, verify=srv.verify
    ).json()


def _wait(pred, timeout=6.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.1)
    return False


def test_browser_shows_the_robot_and_the_operator_controls_it(server, tmp_path):
    from PIL import Image
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        flags = FLAGS + getattr(server, "browser_flags", [])
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=flags)  # a fresh profile each launch
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(f"{server.url}/?token={TOKEN}")
        assert "token=" not in page.url  # the token left the address bar (a cookie now)
        page.wait_for_selector("canvas", timeout=30000)
        page.get_by_text("Stiffness (N/m)").first.wait_for(timeout=30000)
        time.sleep(3.0)  # the scene streams in
        shot = tmp_path / "ui.png"
        page.screenshot(path=str(shot))
        # The canvas shows a scene, not a blank clear colour: many distinct colours in the 3D view.
        img = Image.open(shot).convert("RGB")
        w, h = img.size
        colours = len(img.crop((0, 0, int(w * 0.6), h)).resize((200, 150)).getcolors(200 * 150) or [])
        assert colours > 50, f"3D view looks blank ({colours} colours)"
        if os.environ.get("PLIANT_SCREENSHOT"):
            shutil.copy(shot, os.environ["PLIANT_SCREENSHOT"])

        # The stiffness slider: type a value into its box, as an operator would.
        before = _state(server)["p_DE_ref"][2]
        box = page.locator("input").nth(_input_index(page, "Stiffness (N/m)"))
        box.click()
        box.fill("260")
        box.press("Enter")
        assert _wait(lambda: _state(server)["p_DE_ref"][2] > before + 0.01), "stiffness did not raise the arm"
        # The arm itself moved there (on the SITL: the emulated servos, read back by the driver).
        target = _state(server)["p_DE_ref"][2]
        ok = _wait(lambda: abs(_state(server)["p_DE_meas"][2] - target) < 0.002)
        st = _state(server)
        assert ok, f"the arm did not follow; warnings: {st['warnings'][-3:]}"
        if hasattr(server, "rig"):
            page.get_by_text("flight controller MAVLink").first.wait_for(timeout=10000)
            assert abs(server.rig.truth()["p_DE_kin"][2] - target) < 0.002

        browser.close()


def _input_index(page, label: str) -> int:
    """Index (among all inputs, in document order) of the text box of a labelled slider."""
    return page.evaluate(
        """(label) => {
            const inputs = Array.from(document.querySelectorAll('input'));
            let best = -1, bestDepth = 99;
            for (let i = 0; i < inputs.length; i++) {
                if (['range', 'hidden', 'checkbox'].includes(inputs[i].type)) continue;
                let el = inputs[i];
                for (let k = 0; k < 8 && el; k++, el = el.parentElement) {
                    if (el.textContent && el.textContent.includes(label)) {
                        if (k < bestDepth) { best = i; bestDepth = k; }
                        break;
                    }
                }
            }
            return best;
        }""",
        label,
    )
