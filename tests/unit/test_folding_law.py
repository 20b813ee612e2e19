"""The identified fold law ([folding_law]) and its fit to fold-test data (pliant params fit-folding)."""

import dataclasses
import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from pliant.control.errors import InvalidInputError, ParamsError
from pliant.control.folding import CRITICAL, OK, assess, law_forces
from pliant.control.folding_fit import (
    FoldData,
    FoldSample,
    fit_folding_law,
    law_toml,
    parse_fold_csv,
    with_law,
)
from pliant.control.params import FoldingLaw, default_params, default_params_text, params_from_dict

P = default_params()
G, M = P.delta, P.stiffness

LAW = FoldingLaw(
    heights_m=(0.08, 0.195),
    directions_rad=(0.0, math.radians(30.0)),
    knee_force_N=((9.0, 8.0), (4.0, 2.0)),
    ankle_force_N=((2.0, 1.5), (9.0, 8.0)),
    unmeasured_factor=0.8,
    source="test",
    data_date="2026-01-02",
)
F = dataclasses.replace(P.folding, law=LAW)


def _status(z, force, direction_deg=0.0):
    a = math.radians(direction_deg)
    return assess([0, 0, z], [0, force * math.sin(a), -force * math.cos(a)], G, M, F)


def test_folding_law_reproduces_its_nodes():
    assert law_forces(LAW, 0.195, 0.0)[:2] == pytest.approx((4.0, 9.0))
    assert law_forces(LAW, 0.08, math.radians(30))[:2] == pytest.approx((8.0, 1.5))
    s = _status(0.195, 1.99, 30.0)
    assert s.mode == "knee" and not s.folded and not s.unmeasured
    assert _status(0.195, 2.01, 30.0).folded


def test_folding_law_interpolates_the_margin_between_nodes():
    # 1/F linear: at mid height the knee's 1/F is the mean of 1/9 and 1/4
    fk = law_forces(LAW, 0.1375, 0.0)[0]
    assert 1.0 / fk == pytest.approx(0.5 * (1 / 9 + 1 / 4))
    assert 4.0 < fk < 0.5 * (9.0 + 4.0)  # below the linear interpolation of the forces: conservative


def test_folding_law_outside_its_range_is_conservative_and_unmeasured():
    inside = law_forces(LAW, 0.195, 0.0)
    fk, _fa, h_out, _ = law_forces(LAW, 0.198, 0.0)
    assert h_out and fk < 0.8 * inside[0] + 1e-9
    s = _status(0.198, 0.5)
    assert s.unmeasured and "unmeasured configuration" in s.reason
    # a lateral load (a payload's weight across the arm) beyond the measured 30 deg
    s = _status(0.195, 1.0, 90.0)
    assert s.unmeasured and s.knee_force_N < 2.0 * 0.8
    # a small load's direction does not make a measured height unmeasured (free-flight noise)
    s = _status(0.195, 0.02, 90.0)
    assert not s.unmeasured and s.level == OK


def test_folding_law_edges_count_as_measured_within_their_tolerance():
    # the arm's measured height scatters by a fraction of a millimetre about a commanded edge node
    fk, _fa, h_out, d_out = law_forces(LAW, 0.19508, math.radians(30.4))
    assert not h_out and not d_out
    assert fk <= law_forces(LAW, 0.195, math.radians(30))[0] + 1e-12  # the edge's slope, not above it
    assert not _status(0.0799, 1.0, 30.5).unmeasured


def test_folding_law_levels_follow_the_law_not_the_formula():
    # the formula believes 4 N along the axis at 195 mm; this law says 2 N at 30 deg off it
    s = _status(0.195, 1.5, 30.0)
    assert s.level == CRITICAL
    assert assess([0, 0, 0.195], [0, 0.75, -1.3], G, M, P.folding).level == OK


def _data(rng, n_plants, scale=1.0):
    """Folds of a law the fit does not know: F = 3 / (cos d + 2 sin d) * (h + 0.5) with 6 % scatter."""
    out = []
    for _ in range(n_plants):
        plant = rng.normal(1.0, 0.06)
        for h in (80.0, 137.5, 195.0):
            for d in (-30.0, 0.0, 30.0):
                a = math.radians(abs(d))
                f = 3.0 / (math.cos(a) + 2.0 * math.sin(a)) * (h / 195.0 + 0.5) * plant * scale
                out.append(FoldSample(h, d, f, "knee" if h > 120 else "ankle"))
    return FoldData(tuple(out), "synthetic", "2026-01-02", 0)


def test_fit_folding_recovers_a_law_it_did_not_generate_on_other_plants():
    rng = np.random.default_rng(1)
    rep = fit_folding_law(_data(rng, 20))
    check = _data(rng, 200)
    below = sum(
        1
        for s in check.samples
        if s.force_N < min(law_forces(rep.law, s.height_mm / 1e3, math.radians(abs(s.direction_deg)))[:2])
    )
    assert below / len(check.samples) < 0.03  # conservative on plants it never saw
    # and not uselessly so: within 25 % of the median fold at every node
    for s in check.samples[:9]:
        f = min(law_forces(rep.law, s.height_mm / 1e3, math.radians(abs(s.direction_deg)))[:2])
        assert f > 0.75 * s.force_N / 1.06**3
    assert 0.03 < rep.pooled_rel_sd < 0.1


def test_fit_folding_holds_an_unseen_mode_at_the_node_s_fold():
    rep = fit_folding_law(_data(np.random.default_rng(2), 5))
    # at 80 mm only the ankle folded: the knee is held at the same lower bound, not believed stronger
    assert rep.law.knee_force_N[0] == pytest.approx(rep.law.ankle_force_N[0])
    s = assess([0, 0, 0.08], [0, 0, -0.1], G, M, dataclasses.replace(P.folding, law=rep.law))
    assert s.mode == "ankle"


CSV = """# source: bench load cell, arm #2
# date: 2026-03-04
height_mm,direction_deg,fold_force_N,mode,notes
80,0,2.1,ankle,first
80,0,2.0,ankle,
80,0,2.2,ankle,
195,0,4.1,knee,
195,0,3.9,knee,
195,0,,,did not fold
"""


def test_fit_folding_parses_the_documented_csv():
    d = parse_fold_csv(CSV)
    assert d.source == "bench load cell, arm #2" and d.date == "2026-03-04"
    assert len(d.samples) == 5 and d.skipped == 1
    assert d.samples[0] == FoldSample(80.0, 0.0, 2.1, "ankle")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("# date: 2026-01-01\nheight_mm,direction_deg,mode\n80,0,knee\n", "missing column"),
        ("# date: 2026-01-01\nheight_mm,direction_deg,fold_force_N,mode\n80,0,2,hinge\n", "knee or ankle"),
        ("# date: 2026-01-01\nheight_mm,direction_deg,fold_force_N,mode\n80,0,-2,knee\n", "positive"),
        ("# date: 2026-01-01\nheight_mm,direction_deg,fold_force_N,mode\n80,x,2,knee\n", "numbers"),
        ("height_mm,direction_deg,fold_force_N,mode\n80,0,2,knee\n", "date"),
        ("# date: 2026-01-01\nheight_mm,direction_deg,fold_force_N,mode\n", "no folds"),
    ],
)
def test_fit_folding_rejects_bad_data_clearly(text, match):
    with pytest.raises(InvalidInputError, match=match):
        parse_fold_csv(text)


def test_fit_folding_needs_a_complete_grid():
    d = parse_fold_csv(
        "# date: 2026-01-01\nheight_mm,direction_deg,fold_force_N,mode\n80,0,2,ankle\n195,0,4,knee\n195,30,3,knee\n"
    )
    with pytest.raises(InvalidInputError, match="80 mm, 30 deg"):
        fit_folding_law(d)


def test_fit_folding_law_round_trips_through_a_parameter_file():
    rep = fit_folding_law(parse_fold_csv(CSV))
    text = with_law(default_params_text(), law_toml(rep.law, rep))
    p = params_from_dict(tomllib.loads(text))
    law = p.folding.law
    assert law is not None and law.data_date == "2026-03-04" and law.source == "bench load cell, arm #2"
    assert law.heights_m == pytest.approx((0.08, 0.195))
    assert law.knee_force_N[1][0] == pytest.approx(rep.law.knee_force_N[1][0], rel=1e-3)
    # fitting again replaces the section, it does not add a second one
    again = with_law(text, law_toml(rep.law, rep))
    assert again.count("[folding_law]") == 1
    params_from_dict(tomllib.loads(again))


def test_folding_law_section_is_validated():
    doc = tomllib.loads(with_law(default_params_text(), law_toml(LAW)))
    doc["folding_law"]["knee_force_N"] = [[1.0], [2.0]]
    with pytest.raises(ParamsError, match="knee_force_N must be 2 rows"):
        params_from_dict(doc)
    doc = tomllib.loads(with_law(default_params_text(), law_toml(LAW)))
    doc["folding_law"]["heights_mm"] = [195.0, 80.0]
    with pytest.raises(ParamsError, match="ascending"):
        params_from_dict(doc)
    doc = tomllib.loads(with_law(default_params_text(), law_toml(LAW)))
    del doc["folding_law"]["data_date"]
    with pytest.raises(ParamsError, match="missing key folding_law.data_date"):
        params_from_dict(doc)


def test_params_fit_folding_cli_writes_a_loadable_file(tmp_path):
    data = tmp_path / "folds.csv"
    data.write_text(CSV)
    out = tmp_path / "p.toml"
    r = subprocess.run(
        [sys.executable, "-m", "pliant", "params", "fit-folding", str(data), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "5 folds" in r.stdout and "2026-03-04" in r.stdout
    r2 = subprocess.run(
        [sys.executable, "-m", "pliant", "params", "check", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r2.returncode == 0, r2.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("height_mm,fold_force_N\n80,2\n")
    r3 = subprocess.run(
        [sys.executable, "-m", "pliant", "params", "fit-folding", str(bad), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r3.returncode == 2 and "missing column" in r3.stderr
