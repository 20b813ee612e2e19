"""The operator's link is encrypted: HTTPS and wss:// with the certificate whose fingerprint
`pliant serve` prints; plain HTTP beyond loopback only when asked for. All traffic on 127.0.0.1."""

from __future__ import annotations

import hashlib
import json
import re
import socket
import ssl
import subprocess
import sys

import httpx
import pytest
import viser
from websockets.sync.client import connect

from bench.serve import ServeProcess
from pliant.web.tls import self_signed

TOKEN = "tls-token-0123456789"


def _fingerprint_of_peer(port: int) -> str:
    """The SHA-256 fingerprint of the certificate the server presents (no verification)."""
    ctx = ssl.create_default_context()
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s, ctx.wrap_socket(s) as t:
        der = t.getpeercert(binary_form=True)
    h = hashlib.sha256(der).hexdigest().upper()
    return ":".join(h[i : i + 2] for i in range(0, len(h), 2))


def _printed_fingerprint(srv: ServeProcess) -> str:
    line = srv.wait_line(r"SHA-256 fingerprint", 5)
    return re.search(r"fingerprint ([0-9A-F:]{95})", line).group(1)


def _ctx(cafile) -> ssl.SSLContext:
    ctx = ssl.create_default_context(cafile=str(cafile))
    ctx.check_hostname = False  # the certificate names 127.0.0.1 too, but not every test host name
    return ctx


@pytest.fixture(scope="module")
def cert(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    return self_signed(d, "127.0.0.1")


def test_tls_https_and_wss_with_the_printed_certificate(cert):
    args = ["--tls-cert", str(cert.cert), "--tls-key", str(cert.key)]
    with ServeProcess(token=TOKEN, args=args) as srv:
        assert srv.wait_line(r"open https://127\.0\.0\.1").startswith("pliant: open https://")
        printed = _printed_fingerprint(srv)
        assert printed == cert.fingerprint == _fingerprint_of_peer(srv.port)
        base = f"https://127.0.0.1:{srv.port}"
        ctx = _ctx(cert.cert)
        with httpx.Client(base_url=base, verify=ctx, headers=srv.headers) as c:
            r = c.get("/api/state")
            assert r.status_code == 200 and r.json()["seq"] > 0
            assert r.headers["strict-transport-security"].startswith("max-age=")
            # the browser sign-in: the cookie is Secure behind TLS
            r = c.get(f"/?token={TOKEN}", headers={"Authorization": ""}, follow_redirects=False)
            assert r.status_code == 303 and "Secure" in r.headers["set-cookie"]
            assert c.post("/api/vehicle/arm").status_code == 200
        origin = f"https://127.0.0.1:{srv.port}"
        with connect(f"wss://127.0.0.1:{srv.port}/ws/state?token={TOKEN}", ssl=ctx, origin=origin) as ws:
            assert json.loads(ws.recv(timeout=10))["armed"]
        with connect(f"wss://127.0.0.1:{srv.port}/ws/teleop", ssl=ctx, additional_headers=srv.headers) as ws:
            ws.send(json.dumps({"heartbeat": True, "id": 1}))
            assert json.loads(ws.recv(timeout=10))["ok"]
        # the teleop gateway, on its own port, behind the same certificate, from the page's origin
        assert srv.teleop_ws.startswith("wss://") and srv.teleop_port != srv.port
        with connect(srv.teleop_ws, ssl=ctx, additional_headers=srv.headers, origin=origin) as ws:
            ws.send(json.dumps({"heartbeat": True, "id": 2}))
            assert json.loads(ws.recv(timeout=10))["ok"]
        with pytest.raises(httpx.HTTPError):
            httpx.get(f"http://127.0.0.1:{srv.teleop_port}/api/health", timeout=5)
        with connect(f"wss://127.0.0.1:{srv.port}/viser?token={TOKEN}", ssl=ctx, origin=origin,
                     subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:  # fmt: skip
            assert len(ws.recv(timeout=10)) > 16  # the UI proxy, over wss
        # plain HTTP to the TLS port fails (nothing is served in clear)
        with pytest.raises(httpx.HTTPError):
            httpx.get(f"http://127.0.0.1:{srv.port}/api/health", timeout=5)


def test_tls_beyond_loopback_without_a_certificate_makes_one(tmp_path):
    d = tmp_path / "state"
    with ServeProcess(token=TOKEN, args=["--host", "0.0.0.0", "--tls-dir", str(d)]) as srv:
        assert "created now" in srv.wait_line("fingerprint")
        printed = _printed_fingerprint(srv)
        assert (d / "pliant.crt").is_file() and (d / "pliant.key").stat().st_mode & 0o077 == 0
        assert printed == _fingerprint_of_peer(srv.port)
        ok = httpx.get(f"https://127.0.0.1:{srv.port}/api/health", verify=_ctx(d / "pliant.crt"))
        assert ok.status_code == 200
    # a restart keeps the same certificate (the operator's fingerprint check stays valid)
    with ServeProcess(token=TOKEN, args=["--host", "0.0.0.0", "--tls-dir", str(d)]) as srv:
        assert "kept in" in srv.wait_line("fingerprint")
        assert _printed_fingerprint(srv) == printed == _fingerprint_of_peer(srv.port)


def test_tls_insecure_http_beyond_loopback_is_explicit_and_keeps_the_token_out_of_urls(tmp_path):
    with ServeProcess(token=TOKEN, args=["--host", "0.0.0.0", "--insecure-http"]) as srv:
        warning = srv.wait_line("WARNING")
        assert "plain HTTP" in warning and "--insecure-http" in warning
        url_line = srv.wait_line(r"open http://")
        assert "?token=" not in url_line and "sign in" in url_line
        assert httpx.get(f"http://127.0.0.1:{srv.port}/api/health").status_code == 200
        # sign in with the token in a form body: a cookie, and the token in no URL
        with httpx.Client(base_url=srv.url) as c:
            r = c.post("/signin", data={"token": TOKEN}, follow_redirects=False)
            assert r.status_code == 303 and r.headers["location"] == "/"
            assert c.get("/api/state").status_code == 200  # the cookie
        assert httpx.post(f"{srv.url}/signin", data={"token": "wrong"}).status_code == 401


@pytest.mark.parametrize("which", ["cert", "key"])
def test_tls_a_bad_certificate_or_key_path_is_a_one_line_error(cert, tmp_path, which):
    args = {"cert": str(cert.cert), "key": str(cert.key)}
    args[which] = str(tmp_path / f"missing.{which}")
    r = subprocess.run([sys.executable, "-m", "pliant", "serve", "--port", "0", "--record-dir", "",
                        "--tls-cert", args["cert"], "--tls-key", args["key"]],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and args[which] in lines[0], r.stderr


def test_tls_a_key_that_does_not_match_is_refused(cert, tmp_path):
    other = self_signed(tmp_path / "other", "127.0.0.1")
    r = subprocess.run([sys.executable, "-m", "pliant", "serve", "--port", "0", "--record-dir", "",
                        "--tls-cert", str(cert.cert), "--tls-key", str(other.key)],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "cannot be used together" in r.stderr and str(cert.cert) in r.stderr
