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


def test_typecheck_a_users_script_resolves_pliant_and_its_typed_state(tmp_path):
    """mypy from the venv `make` builds, on a script outside the repository: ``import pliant``
    resolves (the venv's .pth shows mypy the link tree, Makefile ``typecheck-tree``), the state is
    typed (a wrong field name is an error, a right one is not), and the import is the package's."""
    script = tmp_path / "inspect_wall.py"
    script.write_text(
        "from pliant import BatteryTopic, Client, Snapshot\n\n"
        "def force(c: Client) -> float:\n"
        "    s: Snapshot = c.state()\n"
        "    return s.contact.estimate_N + s.contact.estimate_newtons\n\n"
        "def phase(c: Client) -> str:\n"
        "    return c.state().safety.state\n\n"
        "def battery(c: Client) -> float:\n"
        "    for b in c.stream(BatteryTopic, rate_hz=1):\n"
        "        return b.battery.remaining + b.battery.percent\n"
        "    return 0.0\n"
    )
    r = subprocess.run(
        [str(Path(sys.executable).parent / "mypy"), "--no-incremental", "--no-error-summary", script.name],
        cwd=tmp_path, env={k: v for k, v in os.environ.items() if k != "MYPYPATH"}, capture_output=True, text=True,
    )  # fmt: skip
    out = r.stdout + r.stderr
    assert "import-not-found" not in out and "Cannot find" not in out, out
    assert 'inspect_wall.py:5: error: "ContactView" has no attribute "estimate_newtons"' in out, out
    # a topic stream is typed by the topic asked for
    assert 'inspect_wall.py:12: error: "BatteryView" has no attribute "percent"' in out, out
    assert out.count("error:") == 2, out
