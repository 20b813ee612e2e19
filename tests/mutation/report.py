"""The mutation run's figures, and every surviving mutant with its line: ``python -m
tests.mutation.report SESSION``. Exits non-zero when a mutant survives that docs/mutation.md does not
list as equivalent (by module, line and operator)."""

from __future__ import annotations

import re
import sqlite3
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "mutation.md"


def listed() -> set[tuple[str, int, str]]:
    """(module, line, operator) of every mutant docs/mutation.md explains."""
    out = set()
    for mod, line, op in re.findall(
        r"^\| `([^`]+)` \| (\d+) \| `([^`]+)` \|", DOC.read_text(encoding="utf-8"), re.M
    ):
        out.add((mod, int(line), op))
    return out


def main(dbs: list[str]) -> int:
    total: Counter[str] = Counter()
    survived = []
    for db in dbs:
        if not Path(db).exists():
            print(f"{db}: not run")
            continue
        c = sqlite3.connect(db)
        rows = c.execute(
            "select s.module_path, s.start_pos_row, s.operator_name, r.worker_outcome, r.test_outcome "
            "from mutation_specs s join work_results r on s.job_id = r.job_id"
        ).fetchall()
        for mod, line, op, worker, test in rows:
            if str(worker).lower() == "skipped":
                total["skipped (filtered operator)"] += 1
                continue
            total[f"{worker}/{test}"] += 1
            if str(test).lower() == "survived":
                survived.append((mod, int(line), op))
        pending = c.execute(
            "select count(*) from work_items where job_id not in (select job_id from work_results)"
        )
        total["pending"] += pending.fetchone()[0]
    print("outcomes:", dict(total))
    known = listed() if DOC.exists() else set()
    unexplained = [s for s in sorted(survived) if s not in known]
    print("survivors by module:", dict(Counter(m for m, _, _ in survived)))
    for mod, line, op in sorted(survived):
        src = (ROOT / mod).read_text(encoding="utf-8").splitlines()[line - 1].strip()
        flag = "" if (mod, line, op) in known else "  <-- not explained in docs/mutation.md"
        print(f"{mod}:{line}: {op}: {src}{flag}")
    return 1 if unexplained else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
