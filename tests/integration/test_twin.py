"""Closed loop on plants that are not the controller's model (issue 13): the plant is independent of
the allocation, the integrals remove steady offsets, a payload is found, folding is the plant's."""

import argparse
import dataclasses
import math

import numpy as np
import pytest

from pliant.control import _fast
from pliant.control.params import default_params
from pliant.hardware.sim import SimArm, SimConfig, SimFlight, Simulator, nominal_plant
from pliant.server.controller import Controller, Targets
from pliant.server.experiments import contact, experiment_options
from pliant.server.experiments.flight import hover_payload
from pliant.server.experiments.runs import run_batch

P = default_params()
NOMINAL = nominal_plant(P)
TARGET = np.array([0.0, 0.0, -1.0])


def _fly(plant, seconds, seed=1):
    """Hover at TARGET on ``plant``; returns times, body position errors (m) and attitude errors
    (deg) of the truth at 50 Hz."""
    sim = Simulator(P, SimConfig(seed=seed), plant)
    ctl = Controller(P, SimFlight(sim), SimArm(sim), Targets(compensate=False))
    ts, pe, ae = [], [], []
    for k in range(int(round(seconds / 0.001))):
        if k % 4 == 0:
            ctl.tick(0.004)
        sim.step()
        if k % 20 == 19:
            tr = sim.truth()
            R = np.array(_fast.quat_to_mat(tr.q_WB)).reshape(3, 3)
            ts.append(tr.t_s)
            pe.append(np.linalg.norm(np.array(tr.p_WB) - TARGET))
            ae.append(math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(R) - 1.0) / 2.0)))))
            if pe[-1] > 1.0:  # gone: no need to fly the rest
                break
    return np.array(ts), np.array(pe), np.array(ae)


def _hover_holds(plant, seconds):
    """The closed-loop hover check: position within 2 cm and attitude within 0.5 deg all the way."""
    _, pe, ae = _fly(plant, seconds)
    return pe.max() < 0.02 and ae.max() < 0.5


def test_twin_nominal_plant_passes_the_hover_check():
    assert _hover_holds(NOMINAL, 6.0)


@pytest.mark.parametrize("sign", [(-1.0, 1.0), (1.0, -1.0)], ids=["alpha0 flipped", "alpha1 flipped"])
def test_twin_a_flipped_tilt_sign_in_the_plant_fails_the_hover_check(sign):
    """The plant's tilt geometry is its own: a mis-mounted tilt servo is not mirrored by the
    allocation, so the same closed-loop check that passes on the nominal plant fails."""
    assert not _hover_holds(NOMINAL.with_changes(tilt_sign=sign), 3.0)


def test_twin_a_flipped_rotor_spin_in_the_plant_fails_the_hover_check():
    """Rotor 1 spinning the wrong way: its coaxial pair's drags add (0.16 N m of yaw) instead of
    cancelling. The attitude integral recovers, but not before the yaw error leaves 0.5 deg."""
    _, pe, ae = _fly(NOMINAL.with_changes(spin=(-1.0, -1.0, 1.0, -1.0, -1.0)), 6.0)
    assert ae.max() > 0.5
    assert not _hover_holds(NOMINAL.with_changes(spin=(-1.0, -1.0, 1.0, -1.0, -1.0)), 6.0)


@pytest.mark.parametrize(
    "change",
    [
        {"mass": NOMINAL.mass * 1.15},
        {"k_f": tuple(k * 0.95 for k in NOMINAL.k_f)},
        {"com_B": (0.01, 0.0, 0.0)},
        {"com_B": (0.0, 0.01, 0.0)},
    ],
    ids=["mass +15 %", "k_f -5 %", "CoM 1 cm forward", "CoM 1 cm right"],
)
def test_twin_integrals_remove_steady_offsets_within_10_s(change):
    """Issue 13's cases: each leaves < 2 cm and < 0.5 deg from 10 s on. Measured ~0.7 mm and ~0.1 deg
    (motion-capture noise 0.5 mm, 0.1 deg); the bounds are the issue's."""
    t, pe, ae = _fly(NOMINAL.with_changes(**change), 13.0)
    after = t >= 10.0
    assert pe[after].max() < 0.02
    assert ae[after].max() < 0.5
    # and it was a real disturbance: without the integrals it would have stayed (mass: 14 cm low,
    # CoM: 2.6 deg); here the transient shows it
    assert pe.max() > 0.0015 or ae.max() > 1.0


def test_twin_hover_payload_is_found_within_10_s():
    res, _ = hover_payload(P, seed=0, attach_s=2.0, after_s=11.0)
    assert res["error_after_10s_m"] < 0.02  # the acceptance; measured ~2 mm
    assert res["attitude_error_after_10s_deg"] < 0.5
    assert res["peak_error_m"] > 0.03  # 200 g unannounced: it did push the body away first


def test_twin_folding_is_the_plants_not_the_monitors():
    """The monitor's law is changed (it believes the knee holds 8 N): the plant still folds near its
    own 4-4.7 N, and the monitor's prediction error is reported."""
    f = dataclasses.replace(P.folding, knee_force_extended_N=8.0)
    res, _ = contact.push_stiff(dataclasses.replace(P, folding=f))
    assert res["fold_mode"] == "knee"
    assert 3.5 < res["actual_fold_force_N"] < 5.0
    assert res["monitor_fold_force_N"] > 6.0
    assert res["monitor_prediction_error_N"] == pytest.approx(
        res["monitor_fold_force_N"] - res["actual_fold_force_N"]
    )


def test_twin_runs_report_median_iqr_and_worst_over_plants():
    opts = experiment_options("hover-payload")
    opts.update(attach=1.0, runs=2, jobs=2, seed=5)
    res, fig = run_batch("hover-payload", P, argparse.Namespace(**opts))
    m = res["metrics"]["error_after_10s_m"]
    assert res["runs"] == 2 and res["seeds"] == [5, 6] and m["n"] == 2
    assert m["q25"] <= m["median"] <= m["q75"] and m["worst"] == max(m["values"])
    assert [r["seed"] for r in res["per_run"]] == [5, 6]
    assert res["per_run"][0]["error_after_10s_m"] != res["per_run"][1]["error_after_10s_m"]  # two plants
    assert fig is not None
