"""The fold test on the simulator: fold-map rows, a law identified from them, and that law's warnings
on a plant it was not fitted on (a coarse grid and few plants; the full figures: docs/folding.md)."""

import dataclasses
import json
import subprocess
import sys

import pytest

from pliant.control.errors import InvalidInputError
from pliant.control.folding_fit import fit_folding_law, parse_fold_csv
from pliant.control.params import default_params
from pliant.server.experiments import contact, folds
from pliant.server.experiments.common import plant_for

P = default_params()


@pytest.fixture(scope="module")
def fitted():
    """Fold-map rows at the two ends of the range, along the arm, on two plants, and their law."""
    res, _fig = folds.fold_map(P, seed=0, runs=2, heights_mm=(80.0, 195.0), directions_deg=(0.0,), jobs=1)
    data = parse_fold_csv(res["_csv"])
    return res, fit_folding_law(data)


def test_fold_map_rows_carry_force_mode_configuration_and_lead_times(fitted):
    res, _ = fitted
    assert res["pushes"] == 4 and res["folds"] == 4
    by_h = {r["height_mm"]: r for r in res["rows"] if r["seed"] == 0}
    assert by_h[80.0]["mode"] == "ankle" and by_h[195.0]["mode"] == "knee"  # the paper's two folds
    for r in res["rows"]:
        assert r["fold_force_N"] > 0.5
        assert abs(r["fold_height_mm"] - r["height_mm"]) < 5.0
        assert abs(r["load_direction_deg"]) < 5.0
        assert r["caution_lead_s"] is None or r["caution_lead_s"] > 0.0
    assert res["_csv"].startswith("# source: pliant experiment fold-map")


def test_identified_law_warns_a_plant_it_was_not_fitted_on(fitted):
    _, rep = fitted
    assert rep.below_law == 0
    p = dataclasses.replace(P, folding=dataclasses.replace(P.folding, law=rep.law))
    push = {"height_mm": 195.0, "preload_mm": -5.0, "settle_s": 1.5, "contact_settle_s": 1.0}  # fold-map's
    res, _ = contact.push_soft(p, 7, 30.0, plant=plant_for(p, 7), after_fold_s=0.2, **push)
    assert res["fold_mode"] == "knee"
    assert res["first_caution_time_s"] <= res["first_critical_time_s"] < res["fold_time_s"]
    assert res["critical_lead_s"] >= 0.3
    # and the fold retract, on the same plant, keeps the arm from folding
    res, _ = contact.push_soft(p, 7, 30.0, plant=plant_for(p, 7), retract=True, **push)
    assert res["fold_mode"] is None and res["fold_prevented"]


def test_push_options_set_the_configuration_and_reject_bad_ones():
    assert contact.configuration_height(P, 137.5) == pytest.approx(0.1375)
    assert contact.configuration_height(P, stiffness=290.0) == pytest.approx(0.195, abs=1e-4)
    with pytest.raises(InvalidInputError, match="outside the characterised range"):
        contact.configuration_height(P, 250.0)
    with pytest.raises(InvalidInputError, match="not both"):
        contact.configuration_height(P, 100.0, 120.0)
    with pytest.raises(InvalidInputError, match="within"):
        contact.push_soft(P, 0, 1.0, direction_deg=75.0)


def test_free_flight_payload_folds_the_builtin_arm_and_is_warned_critical_first(fitted):
    _, rep = fitted
    p = dataclasses.replace(P, folding=dataclasses.replace(P.folding, law=rep.law))
    res, _ = folds.payload_fold(p, 1, 0.5, 5.0, plant=plant_for(p, 1))
    assert res["fold_mode"] is not None  # the built-in plant folds under a payload in hover
    assert res["warned_before_fold"] and res["unmeasured_at_critical"]


def test_fold_map_cli_writes_csv_json_png(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pliant",
            "experiment",
            "fold-map",
            "--heights-mm",
            "80",
            "--directions-deg",
            "30",
            "--out",
            str(tmp_path),
            "--jobs",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert "warned in time" in r.stdout
    res = json.loads((tmp_path / "fold-map.json").read_text())
    assert res["rows"][0]["direction_deg"] == 30.0
    assert abs(res["rows"][0]["load_direction_deg"] - 30.0) < 5.0
    assert (tmp_path / "fold-map.png").read_bytes()[:4] == b"\x89PNG"
    assert parse_fold_csv((tmp_path / "fold-map.csv").read_text()).samples[0].direction_deg == 30.0
