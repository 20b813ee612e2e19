"""The examples run end to end against `pliant serve` on the simulator, as a researcher runs them."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

from bench.serve import ServeProcess

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "examples-token-123"


@pytest.mark.parametrize("form", ["mission", "client"])
def test_example_inspection_runs_in_both_forms(form, tmp_path):
    with ServeProcess(token=TOKEN) as srv:
        r = subprocess.run([sys.executable, str(ROOT / "examples" / "inspection.py"), "--url", srv.url, "--token",
                            TOKEN, "--form", form, "--out", str(tmp_path)],
                           capture_output=True, text=True, timeout=400)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "held 1.5" in r.stdout or "held 1.4" in r.stdout, r.stdout
    rows = list(csv.DictReader(open(tmp_path / f"inspection-{form}.csv")))
    push = [row for row in rows if row["phase"] == "push"]
    assert len(push) > 40
    assert (tmp_path / f"inspection-{form}.png").stat().st_size > 10_000


@pytest.mark.parametrize("experiment,fold", [("stiffness", "knee"), ("soft", "ankle")])
def test_example_push_experiment_stops_before_the_fold(experiment, fold, tmp_path):
    """Both paper pushes stop at the fold margin's caution (the soft one is not stopped by its
    hip sitting near a joint limit), then retract and land without the arm folding (the retract
    does not extend a low arm into the wall)."""
    with ServeProcess(token=TOKEN) as srv:
        r = subprocess.run([sys.executable, str(ROOT / "examples" / "push_experiment.py"), "--url", srv.url,
                            "--token", TOKEN, "--experiment", experiment],
                           capture_output=True, text=True, timeout=400)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "mission done: stopped before fold at" in r.stdout and "not folded" in r.stdout, r.stdout
    assert f"caution: {fold} folding risk" in r.stdout, r.stdout
    assert "retract: ok" in r.stdout and "land: ok" in r.stdout, r.stdout
