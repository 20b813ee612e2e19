"""The examples run end to end against `pliant serve` on the simulator, as a researcher runs them."""

from __future__ import annotations

import csv
import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from bench.serve import ServeProcess
from pliant.web.client import Client, Conflict
from pliant.web.missions import PRESETS
from tests.polling import wait_for

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "examples-token-123"


def _example(name: str):  # noqa: ANN202
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


#: the example's own mission document (the docs' tutorial shows it)
INSPECTION = _example("inspection").INSPECTION


@pytest.mark.parametrize("form", ["mission", "client"])
def test_example_inspection_runs_in_both_forms(form, tmp_path):
    """The inspection example, as a researcher runs it. In mission form it is the paper's whole
    inspection as one document (the example's ``INSPECTION``) against `pliant serve`
    (the flight core in its own process at its own priority, as in flight): while it runs a second
    client cannot start another mission, and afterwards its steps, its log and the simulator's truth
    are checked through the API (tests/integration/test_missions.py has the runner's other rules)."""
    with ServeProcess(token=TOKEN) as srv, Client(srv.url, TOKEN) as api:
        proc = subprocess.Popen([sys.executable, str(ROOT / "examples" / "inspection.py"), "--url", srv.url,
                                 "--token", TOKEN, "--form", form, "--out", str(tmp_path)],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
        try:
            if form == "mission":
                assert wait_for(lambda: any(m.state == "running" for m in api.missions()), 120, 0.1), (
                    "the example's mission did not start"
                )
                with pytest.raises(Conflict):  # one mission at a time
                    api.start_mission(PRESETS["hover at 15 deg pitch"])
            out, _ = proc.communicate(timeout=400)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 0, out
        assert "held 1.5" in out or "held 1.4" in out, out
        rows = list(csv.DictReader(open(tmp_path / f"inspection-{form}.csv")))
        push = [row for row in rows if row["phase"] == "push"]
        assert len(push) > 40
        assert (tmp_path / f"inspection-{form}.png").stat().st_size > 10_000
        if form == "mission":
            (mid,) = [m.id for m in api.missions()]
            check_inspection(api, mid)


def check_inspection(api, mid):
    """The finished inspection mission ``mid``: every step ok, the contact found, the 1.5 N held for
    3 s by the estimate and by the simulator's truth, landed with the references reset."""
    done = api.mission(mid)
    assert done.state == "done", (done.message, done.log)
    steps = {s.type: s for s in done.steps}
    assert [s.outcome for s in done.steps] == ["ok"] * 8
    assert "contact at" in steps["approach"].result
    push = [r for r in api.mission_log(mid) if r.step_type == "push"]
    held = [r for r in push if r.t_s >= push[-1].t_s - 2.9]  # the hold: its last 3 s, at 20 Hz
    # The log is the front's 20 Hz grid (normal priority): on a busy machine some instants are skipped,
    # so the hold must be covered end to end at no less than half the rate.
    assert len(held) >= 29 and held[-1].t_s - held[0].t_s >= 2.5, [r.t_s for r in held]
    # The runner regulates the push along the arm: the servo currents' axial force less its free-air
    # level, within 1.5 +- 0.2 N for 3 s, checked at 50 Hz; the step's result says the mean it held.
    # The simulator's truth is the wall's normal force, and the arm is pitched to the wall's normal
    # by the mission's pitch: cos(pitch) of it is along the arm.
    doc = INSPECTION
    pitch = math.radians(next(st["pitch_deg"] for st in doc["steps"] if st["type"] == "set_pitch"))
    held_mean = float(re.search(r"held (\d+\.\d+) N", steps["push"].result).group(1))
    # measured 1.48-1.52 N: a proportional regulation inside its +- 0.2 N acceptance
    assert abs(held_mean - 1.5) < 0.06, steps["push"].result
    est = [r.contact_estimate_N for r in held]
    axial_true = [(r.contact_true_N or 0.0) * math.cos(pitch) for r in held]
    # Every instant within the tolerance, with 0.05 N for the arm's lag between two checks; the 20 Hz
    # log of the estimate, sampled at other instants, adds its noise (0.1 N).
    assert all(abs(f - 1.5) <= 0.25 for f in axial_true), axial_true
    assert all(abs(f - 1.5) <= 0.3 for f in est), est
    mean_est, mean_true = sum(est) / len(est), sum(axial_true) / len(axial_true)
    # The estimate is the contact force: at the same instants its mean is the truth's (measured within
    # 0.005 N; it read 0.085 N over it while the arm's own weight was counted as contact), and the truth
    # is what the runner held, to its tare (a hundredth or two) and the result's rounding (measured
    # 0.005-0.016 N).
    assert abs(mean_est - mean_true) < 0.03, (mean_est, mean_true)
    assert abs(mean_true - held_mean) < 0.05, (mean_true, held_mean)
    s = api.state()
    assert s.landed and s.phase == "idle"
    assert s.pitch_ref_deg == 0.0 and s.p_DE_ref[:2] == (0.0, 0.0)  # references reset on landing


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
