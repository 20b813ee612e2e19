"""The architecture of STYLE.md, checked: one import name, import direction and a pure control core."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
LAYERS = ("control", "hardware", "server", "web")
ALLOWED = {
    "control": {"control"},
    "hardware": {"control", "hardware"},
    "server": {"control", "hardware", "server"},
    "web": {"control", "server", "web"},
}
FORBIDDEN_IN_CONTROL = {"asyncio", "time", "socket", "threading", "os", "subprocess", "serial"}
SOURCE_DIRS = (*LAYERS, "pliant", "tests", "bench", "examples")


def _modules(path):
    """Every absolute module a file imports (``from x import y`` also yields ``x.y``)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module
            for a in node.names:
                yield f"{node.module}.{a.name}"


def _layer(module):
    """The pliant layer a module belongs to (``pliant.web.app`` -> ``server``), else None."""
    parts = module.split(".")
    return parts[1] if parts[0] == "pliant" and len(parts) > 1 and parts[1] in LAYERS else None


def _py_files(*dirs):
    for d in dirs:
        yield from (ROOT / d).rglob("*.py")


def test_layout_one_import_name():
    """Nothing imports the folders by their bare names: everything installed is under ``pliant``."""
    for f in _py_files(*SOURCE_DIRS):
        bare = {m for m in _modules(f) if m.split(".")[0] in LAYERS}
        assert not bare, f"{f.relative_to(ROOT)} imports {sorted(bare)}: use pliant.{sorted(bare)[0]}"


@pytest.mark.parametrize("package", LAYERS)
def test_layout_import_direction(package):
    for f in _py_files(package):
        bad = {m for m in _modules(f) if (lay := _layer(m)) is not None and lay not in ALLOWED[package]}
        assert not bad, f"{f.relative_to(ROOT)} imports {bad}"


def test_layout_control_is_pure():
    for f in _py_files("control"):
        bad = {m.split(".")[0] for m in _modules(f)} & FORBIDDEN_IN_CONTROL
        assert not bad, f"{f.relative_to(ROOT)} imports {bad}"
