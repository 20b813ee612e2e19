"""The package type-checks: mypy over control/, hardware/, server/ and web/ (the configuration in
pyproject.toml, on the link tree `make lint` builds: mypy cannot follow the editable install), clean.
The channel between the flight core and the front is typed end to end, so a wrong field name in a
message or an outcome fails here."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_typecheck_the_package_is_mypy_clean(tmp_path):
    tree = tmp_path / "typecheck" / "pliant"
    tree.mkdir(parents=True)
    for f in ("__init__.py", "py.typed"):
        (tree / f).write_bytes((ROOT / "pliant" / f).read_bytes())
    for d in ("control", "hardware", "server", "web"):
        (tree / d).symlink_to(ROOT / d)
    files = [str(tree / d) for d in ("control", "hardware", "server", "web")]
    r = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"), "--cache-dir",
         str(ROOT / ".venv" / "mypy-cache"), "--no-error-summary", *files],
        cwd=ROOT, env={**os.environ, "MYPYPATH": str(tree.parent)}, capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
