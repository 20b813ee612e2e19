"""Hand-written mutants that once survived the whole suite, each applied to a copy of the tree and
run against the tests that must now kill it (``python -m tests.mutation.named``; ``make mutation``
runs it first). Exits non-zero if one survives."""

from __future__ import annotations

import shutil
import subprocess
import sys

from tests.mutation.run import ROOT, _copy

#: (file, original text, mutant text, tests that must kill it, what the mutant is)
MUTANTS = [
    (
        "server/killswitch.py",
        "            if self._latched:\n                return False\n",
        "",
        ["tests/unit/test_killswitch.py", "tests/unit/test_controller.py"],
        "the kill switch sends while latched",
    ),
    (
        "control/default_params.toml",
        "critical_margin = { value = 0.3,",
        "critical_margin = { value = 0.2,",
        ["tests/unit/test_folding.py"],
        "the critical margin 0.3 -> 0.2",
    ),
    (
        "server/frontlink.py",
        "self.sessions.feed(msg.session, msg.received or now)",
        "self.sessions.feed(msg.session, now)",
        ["tests/unit/test_frontlink.py"],
        "the deadman fed with the core's arrival time instead of the receive time",
    ),
    (
        "server/authority.py",
        "    if protection_name and cat and refuses(protection_name, cat):",
        "    if False:",
        ["tests/unit/test_authority.py"],
        "no protection outranks an input",
    ),
    (
        "server/sessions.py",
        "            if self._dm == DeadmanState.TRIPPED:\n                return True\n",
        "",
        ["tests/unit/test_sessions.py", "tests/unit/test_authority.py"],
        "a frame of the stream ends the teleop hold",
    ),
]


def main() -> int:
    tree = ROOT / ".venv" / "mutation-named"
    survived = 0
    for path, a, b, tests, what in MUTANTS:
        _copy(tree)
        f = tree / path
        s = f.read_text(encoding="utf-8")
        if a not in s:
            print(f"{path}: the original text is gone; update tests/mutation/named.py ({what})")
            return 2
        f.write_text(s.replace(a, b, 1), encoding="utf-8")
        r = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-n", "0", *tests],
            cwd=tree,
            env={**__import__("os").environ, "PLIANT_PURE": "1", "PYTHONPATH": str(tree)},
            capture_output=True,
            text=True,
        )
        killed = r.returncode != 0
        first = next((ln for ln in r.stdout.splitlines() if ln.startswith("FAILED")), "")
        print(f"{'killed  ' if killed else 'SURVIVED'} {what} ({path}){': ' + first if first else ''}")
        survived += not killed
    shutil.rmtree(tree, ignore_errors=True)
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
