"""``make mutation``: cosmic-ray on the safety modules, in a copy of the working tree.

cosmic-ray mutates a module in place and runs the tests; done in the working tree, an interrupted
run would leave a mutant behind (and tests run meanwhile would test mutants). So the tree is copied
to ``.venv/mutation-tree`` first (without .git and .venv), with ``pliant/control`` and its siblings
linked the way the installed package maps them, and the tests run there with this venv's Python on
the copy's sources (``PYTHONPATH``; the interpreted core, ``PLIANT_PURE=1``). Then the report
(tests/mutation/report.py) lists every survivor, checked against docs/mutation.md.

    python -m tests.mutation.run [--only MODULE ...]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "tests" / "mutation" / "cosmic-ray.toml"


def _copy(dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache",
                                    ".typecheck", "build", "*.egg-info", "records", "out")  # fmt: skip
    shutil.copytree(ROOT, dst, ignore=ignore, symlinks=True)
    for d in ("control", "hardware", "server", "web"):
        (dst / "pliant" / d).symlink_to(Path("..") / d)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", help="mutate only these modules (paths as in the config)")
    a = ap.parse_args(argv)
    tree = ROOT / ".venv" / "mutation-tree"
    _copy(tree)
    cfg = tomllib.loads(CONFIG.read_text(encoding="utf-8"))
    cr = cfg["cosmic-ray"]
    if a.only:
        cr["module-path"] = [m for m in cr["module-path"] if m in a.only]
    # the test command runs this venv's Python on the copy
    cr["test-command"] = cr["test-command"].replace(
        ".venv/bin/python", f"env PYTHONPATH={tree} {sys.executable}"
    )
    import json

    def toml(d: dict, prefix: str = "") -> str:  # the config back as TOML (strings, lists, numbers)
        out, subs = [], []
        for k, v in d.items():
            if isinstance(v, dict):
                subs.append((k, v))
            else:
                out.append(f"{k} = {json.dumps(v)}")
        text = (f"[{prefix}]\n" if prefix else "") + "\n".join(out) + "\n"
        for k, v in subs:
            text += "\n" + toml(v, f"{prefix}.{k}" if prefix else k)
        return text

    conf = tree / "mutation.toml"
    conf.write_text(toml(cfg), encoding="utf-8")
    db = tree / "mutation.sqlite"
    bin_ = Path(sys.executable).parent
    env = dict(os.environ, PLIANT_PURE="1")
    for cmd in (
        [str(bin_ / "cosmic-ray"), "init", str(conf), str(db)],
        [str(bin_ / "cr-filter-operators"), str(db), str(conf)],
        [str(bin_ / "cosmic-ray"), "exec", str(conf), str(db)],
    ):
        subprocess.run(cmd, cwd=tree, env=env, check=True)
    return subprocess.run([sys.executable, "-m", "tests.mutation.report", str(db), str(tree)], cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main())
