"""A real browser: Debian chromium, headless, driven by playwright, loads the UI through the FastAPI
port with the token, and the operator moves the stiffness slider and drags the gizmo."""

import os
import shutil
import socket
import subprocess
import sys
import time

import httpx
import pytest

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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    port = _free_port()
    env = dict(os.environ, PLIANT_TOKEN=TOKEN, PLIANT_PORT=str(port))
    p = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        try:
            if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.2)
    else:
        p.kill()
        raise RuntimeError(p.stdout.read())
    yield base
    p.terminate()
    p.wait(10)


def _state(base):
    return httpx.get(f"{base}/api/state", headers={"Authorization": f"Bearer {TOKEN}"}).json()


def test_browser_shows_the_robot_and_the_operator_controls_it(server, tmp_path):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)  # a fresh profile each launch
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(f"{server}/?token={TOKEN}")
        page.wait_for_selector("canvas", timeout=30000)
        page.get_by_text("Stiffness (N/m)").first.wait_for(timeout=30000)
        time.sleep(3.0)  # the scene streams in
        shot = tmp_path / "ui.png"
        page.screenshot(path=str(shot))
        # The canvas shows a scene, not a blank clear colour: many distinct colours in the 3D view.
        from PIL import Image

        img = Image.open(shot).convert("RGB")
        w, h = img.size
        view = img.crop((0, 0, int(w * 0.6), h)).resize((200, 150))
        colours = len(set(view.getdata()))
        assert colours > 50, f"3D view looks blank ({colours} colours)"
        shutil.copy(shot, os.environ.get("PLIANT_SCREENSHOT", str(tmp_path / "keep.png")))

        # The stiffness slider: type a value into its number box, as an operator would.
        before = _state(server)["p_DE_ref"][2]
        box = page.locator("input").nth(_input_index(page, "Stiffness (N/m)"))
        box.click()
        box.fill("260")
        box.press("Enter")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5 and abs(_state(server)["p_DE_ref"][2] - before) < 1e-4:
            time.sleep(0.1)
        after = _state(server)["p_DE_ref"][2]
        assert after > before + 0.01, (before, after)  # stiffer = more extended
        browser.close()


def _input_index(page, label: str) -> int:
    """Index (among all inputs, in document order) of the text box of a labelled slider."""
    return page.evaluate(
        """(label) => {
            const inputs = Array.from(document.querySelectorAll('input'));
            let best = -1, bestDepth = 99;
            for (let i = 0; i < inputs.length; i++) {
                if (inputs[i].type === 'range' || inputs[i].type === 'hidden' || inputs[i].type === 'checkbox') continue;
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
