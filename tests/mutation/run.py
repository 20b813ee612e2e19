"""``make mutation``: cosmic-ray on the safety modules, in a copy of the working tree.

cosmic-ray mutates a module in place and runs the tests; done in the working tree, an interrupted
run would leave a mutant behind (and tests run meanwhile would test mutants). So the tree is copied
to ``.venv/mutation-tree-N`` first (without .git and .venv), with ``pliant/control`` and its siblings
linked the way the installed package maps them, and the tests run there with this venv's Python on
the copy's sources (``PYTHONPATH``; the interpreted core, ``PLIANT_PURE=1``), each module with the
tests that exercise it (the config's ``[tests]``), two modules at once in two copies. Then the report
(tests/mutation/report.py) lists every survivor, checked against docs/mutation.md.

    python -m tests.mutation.run [--only MODULE ...] [--workers N] [--report-only]
"""

from __future__ import annotations

import argparse
import json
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


def _toml(d: dict, prefix: str = "") -> str:
    """A config back as TOML (strings, lists, numbers; JSON's literals are TOML's)."""
    out, subs = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            subs.append((k, v))
        else:
            out.append(f"{k} = {json.dumps(v)}")
    text = (f"[{prefix}]\n" if prefix else "") + "\n".join(out) + "\n"
    for k, v in subs:
        text += "\n" + _toml(v, f"{prefix}.{k}" if prefix else k)
    return text


def _run_module(module: str, tests: list[str], worker: int, cfg: dict) -> Path:
    """One module mutated in tree ``worker`` (a copy of its own: a mutant is never seen by another
    module's tests), with the tests that exercise it. Returns its session database."""
    tree = ROOT / ".venv" / f"mutation-tree-{worker}"
    _copy(tree)
    c = json.loads(json.dumps(cfg))
    cr = c["cosmic-ray"]
    cr["module-path"] = [module]
    cr["test-command"] = (
        cr["test-command"]
        .replace(".venv/bin/python", f"env PYTHONPATH={tree} {sys.executable}")
        .replace("{tests}", " ".join(tests))
    )
    c.pop("tests", None)
    conf = tree / "mutation.toml"
    conf.write_text(_toml(c), encoding="utf-8")
    db = ROOT / ".venv" / f"mutation-{module.replace('/', '_')}.sqlite"
    db.unlink(missing_ok=True)
    bin_ = Path(sys.executable).parent
    env = dict(os.environ, PLIANT_PURE="1")
    log = (ROOT / ".venv" / f"mutation-{worker}.log").open("a")
    for cmd in (
        [str(bin_ / "cosmic-ray"), "init", str(conf), str(db)],
        [str(bin_ / "cr-filter-operators"), str(db), str(conf)],
        [str(bin_ / "cosmic-ray"), "exec", str(conf), str(db)],
    ):
        subprocess.run(cmd, cwd=tree, env=env, check=True, stdout=log, stderr=log)
    return db


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", help="mutate only these modules (paths as in the config)")
    ap.add_argument("--workers", type=int, default=2, help="modules mutated at once (default 2)")
    ap.add_argument("--report-only", action="store_true", help="report the last run's databases")
    a = ap.parse_args(argv)
    cfg = tomllib.loads(CONFIG.read_text(encoding="utf-8"))
    modules = [m for m in cfg["cosmic-ray"]["module-path"] if not a.only or m in a.only]
    if not a.report_only:
        from concurrent.futures import ThreadPoolExecutor

        free = list(range(a.workers))
        lock = __import__("threading").Lock()

        def one(module: str) -> Path:
            with lock:
                w = free.pop()
            try:
                return _run_module(module, cfg["tests"][module], w, cfg)
            finally:
                with lock:
                    free.append(w)

        with ThreadPoolExecutor(a.workers) as pool:
            list(pool.map(one, modules))
    dbs = [str(ROOT / ".venv" / f"mutation-{m.replace('/', '_')}.sqlite") for m in modules]
    return subprocess.run([sys.executable, "-m", "tests.mutation.report", *dbs], cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main())
