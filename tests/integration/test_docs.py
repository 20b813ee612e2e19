"""The documentation site builds offline in strict mode (a broken link, a missing page, an unknown
reference or a bad snippet fails), with the HTTP reference generated from the server's OpenAPI
document and the tutorial's script included unchanged (the suite runs that script against `pliant
serve`: tests/integration/test_examples.py). And nothing the README said was lost: it links pages
that exist."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_docs_build_in_strict_mode_with_the_generated_http_reference(tmp_path):
    site = tmp_path / "site"
    r = subprocess.run(
        [str(Path(sys.executable).parent / "mkdocs"), "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"}, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-4000:]
    assert "WARNING" not in log, log[-4000:]
    doc = json.loads((site / "openapi.json").read_text())
    assert "Snapshot" in doc["components"]["schemas"] and "/api/state" in doc["paths"]

    def text(page: str) -> str:  # the page's words (highlighted code is split into spans)
        return re.sub(r"<[^>]+>", "", (site / page / "index.html").read_text())

    http = text("http")
    assert "boot_id" in http and "CommandOutcome" in http and "/api/missions/{mid}" in http
    tutorial = text("scripting")
    assert "INSPECTION" in tutorial and "def by_client" in tutorial  # the example itself
    api = text("api")
    assert "stream_state" in api and "Restarted" in api and "estimate_N" in api


def test_docs_the_readme_links_pages_that_exist():
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#]+)\)", text)
    local = [x for x in links if not x.startswith("http")]
    assert local, "the README links the documentation"
    for x in local:
        assert (ROOT / x).exists(), x
    assert "make serve" in text and "make test" in text and "make docs" in text
