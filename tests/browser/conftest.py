"""The browser tests' servers (`pliant serve`, bench/serve.py) and chromium (playwright)."""

import pytest

from bench.serve import ServeProcess
from tests.browser.common import BROWSER_DEADMAN_S, TOKEN, VIEWER, launch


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
    from tests.integration.test_sitl import patient_serve_args

    # The emulated devices share two cores with chromium's software WebGL: the SITL tests' margins
    # (a servo fault after 5 s of failing reads, not 0.5 s) keep a starved emulator from looking like
    # a servo fault that retracts the arm mid-test. Fault detection is tested in tests/interop.
    with SitlProcess() as rig:  # in its own process, as the real devices are
        args = patient_serve_args(rig)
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
    b = launch(pw, getattr(srv, "browser_flags", []))
    yield b
    b.close()


# --- helpers ------------------------------------------------------------------------------------------
