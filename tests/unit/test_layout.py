"""The architecture of STYLE.md, checked: import direction and a pure control core."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
ALLOWED = {
    "control": {"control"},
    "hardware": {"control", "hardware"},
    "server": {"control", "hardware", "server", "web"},
    "web": {"control", "server", "web"},
}
FORBIDDEN_IN_CONTROL = {"asyncio", "time", "socket", "threading", "os", "subprocess", "serial"}


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_layout_import_direction(package):
    ours = set(ALLOWED)
    for f in (ROOT / package).rglob("*.py"):
        bad = {m for m in _imports(f) if m in ours and m not in ALLOWED[package]}
        assert not bad, f"{f.relative_to(ROOT)} imports {bad}"


def test_layout_control_is_pure():
    for f in (ROOT / "control").rglob("*.py"):
        bad = set(_imports(f)) & FORBIDDEN_IN_CONTROL
        assert not bad, f"{f.relative_to(ROOT)} imports {bad}"
