"""Each experiment of `pliant experiment`, on the simulator, with its acceptance numbers."""

import json
import math
import subprocess
import sys

import pytest

from pliant.control.params import default_params
from pliant.server.experiments import compensation as comp_mod
from pliant.server.experiments import contact, flight

P = default_params()


def test_experiment_thrust_matches_paper():
    res, _ = flight.thrust(P)
    assert res["max_thrust_kgf"] == pytest.approx(4.85, abs=0.01)
    assert res["thrust_to_weight"] == pytest.approx(2.43, abs=0.01)


def test_experiment_flight_time_matches_paper_points():
    res, _ = flight.flight_time(P, sim_check_s=5.0)
    assert res["model_at_paper_points_min"] == pytest.approx([18.0, 7.0], abs=0.05)
    # the simulator's battery drain at hover agrees with the model it was built from
    assert res["simulated_hover_at_mass_min"] == pytest.approx(res["flight_time_at_mass_min"], rel=0.03)


def test_experiment_hover_pitch_holds_position_at_the_extremes():
    res, _ = flight.hover_pitch(P, pitches_deg=(-20.0, 0.0, 20.0), settle_s=3.0, measure_s=3.0)
    for r in res["results"]:
        # with mocap noise and gust-free air: measured 0.5 mm and 0.02-0.03 deg RMS; 4x margins
        # for the plant drawn by the seed
        assert r["position_error_rms_m"] <= 0.002
        assert r["pitch_error_rms_deg"] < 0.1
    # the rotors tilt against the body pitch, mirrored between the groups (ERRATA 1)
    r20 = res["results"][-1]
    assert r20["tilt_alpha1_deg"] == pytest.approx(20.0, abs=1.0)
    assert r20["tilt_alpha0_deg"] == pytest.approx(-20.0, abs=1.0)


def test_experiment_stiffness_recovers_the_model():
    res, _ = contact.stiffness(P, step_mm=23.0)  # 6 heights: 80, 103, ..., 195 mm
    assert res["relative_error_80mm"] < 0.05
    assert res["relative_error_195mm"] < 0.05


def test_experiment_push_stiff_folds_at_the_knee_near_4N_with_warning():
    res, _ = contact.push_stiff(P)
    assert res["fold_mode"] == "knee"
    assert res["peak_force_N"] == pytest.approx(4.0, abs=0.5)
    assert res["warning_lead_s"] >= 0.5
    assert res["first_caution_time_s"] < res["first_critical_time_s"] < res["fold_time_s"]


def test_experiment_push_soft_folds_at_the_ankle_near_2N_with_warning():
    res, _ = contact.push_soft(P)
    assert res["fold_mode"] == "ankle"
    assert res["peak_force_N"] == pytest.approx(2.0, abs=0.3)
    assert res["warning_lead_s"] >= 0.5


def test_experiment_compensation_short_run_halves_the_error():
    res, _ = comp_mod.compensation(P, seed=0, duration=15.0)
    # measured: ratio 0.07 (median), 0.22 (IQR); the fixed arm 5.9 cm. Bounds ~3x and 2x for the
    # plant the seed draws (over 20 plants the pooled median ratio is 0.14)
    assert res["ratio_median"] <= 0.2 and res["ratio_iqr"] <= 0.45
    assert 0.03 < res["median_error_fixed_m"] < 0.09


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_experiment_compensation_acceptance(seed):
    """The issue's acceptance: seeds 0-4 at the default gust and duration."""
    res, _ = comp_mod.compensation(P, seed=seed)
    assert res["ratio_median"] <= 0.5 and res["ratio_iqr"] <= 0.5
    assert 0.03 <= res["median_error_fixed_m"] <= 0.08


def test_experiment_cli_writes_json_and_png(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pliant",
            "experiment",
            "thrust",
            "--out",
            str(tmp_path),
            "--seed",
            "3",
            "--nominal",  # the controller's own model: the paper's numbers exactly
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "thrust-to-weight" in out.stdout
    res = json.loads((tmp_path / "thrust.json").read_text())
    assert res["experiment"] == "thrust" and res["seed"] == 3
    assert math.isclose(res["max_thrust_kgf"], 4.856, abs_tol=0.01)
    png = (tmp_path / "thrust.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_experiment_cli_rejects_a_bad_parameter_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[vehicle]\nmass = 1\n")
    out = subprocess.run(
        [sys.executable, "-m", "pliant", "experiment", "thrust", "--params", str(f)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2 and "missing" in out.stderr


def test_experiment_compensation_runs_report_the_distribution():
    from pliant.server.experiments import run

    res = run("compensation", runs=2, duration=4.0, gust_levels=[], seed=0)
    assert res["runs"] == 2 and res["seeds"] == [0, 1]
    for k in ("fixed_median_m", "compensated_median_m", "fixed_iqr_m", "compensated_iqr_m"):
        assert 0.0 < res[k] < 0.2, k
    assert res["compensated_median_m"] < res["fixed_median_m"]
    m = res["metrics"]["median_error_compensated_m"]
    assert m["n"] == 2 and m["worst"] == max(m["values"])
    assert res["paper_way_compensated_median_m"] > 0.0  # the estimate + FK view beside the truth


def test_experiment_hover_payload_cli_writes_the_acceptance_number(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pliant",
            "experiment",
            "hover-payload",
            "--seed",
            "2",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    res = json.loads((tmp_path / "hover-payload.json").read_text())
    assert res["experiment"] == "hover-payload" and res["seed"] == 2
    assert res["error_after_10s_m"] < 0.02  # issue 13's acceptance (a plant drawn with seed 2)
    assert (tmp_path / "hover-payload.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
