"""The paper's pushes and a payload, closed loop, on the MuJoCo plant (its nominal description): the
product's controller against a robot whose folding comes from its creases."""

import pytest

from pliant.control.params import default_params
from pliant.hardware.sim import mjcf
from pliant.hardware.sim.world import SimConfig
from pliant.server.controller import Targets
from pliant.server.experiments import contact
from pliant.server.experiments.common import make_rig, run

P = default_params()


def test_mujoco_push_stiff_folds_at_the_knee_near_4N():
    res, _ = contact.push_stiff(P, 0, plant=mjcf.load_description())
    # measured 4.13 N (knee) at the converged 1 ms step (20 drawn plants: median 3.85 N); the paper: ~4 N
    assert res["fold_mode"] == "knee"
    assert res["actual_fold_force_N"] == pytest.approx(4.0, abs=0.5)


def test_mujoco_push_soft_folds_at_the_ankle_near_2N():
    res, _ = contact.push_soft(P, 0, plant=mjcf.load_description())
    # measured 2.21 N (ankle; 20 drawn plants: median 2.00 N); the paper: ~2 N, ankle
    assert res["fold_mode"] == "ankle"
    assert res["actual_fold_force_N"] == pytest.approx(2.0, abs=0.4)


def test_mujoco_half_kilo_payload_folds_the_softest_arm_in_hover():
    targets = Targets(p_WB=(0.0, 0.0, -1.0), p_DE=(0.0, 0.0, 0.08), compensate=True)
    rig = make_rig(P, SimConfig(seed=0), targets, mjcf.load_description())
    run(rig, 3.0)
    assert not rig.sim.folded  # the arm's own weight does not fold it
    rig.sim.attach_payload(0.5)
    run(rig, 2.0)
    assert rig.sim.folded == "ankle"


@pytest.mark.parametrize("push", ["push_stiff", "push_soft"])
def test_mujoco_closed_loop_folds_are_converged_at_the_plants_timestep(push, monkeypatch):
    """Halving the physics step (1 -> 0.5 ms) moves the closed-loop fold force by < 2 % (measured:
    <= 0.25 % over the nominal plant and seeds 0-4)."""
    import pliant.hardware.sim.mujoco_plant as mp

    d = mjcf.load_description()
    a, _ = getattr(contact, push)(P, 0, plant=d)
    monkeypatch.setattr(mp, "MUJOCO_DT_S", 0.5 * mp.MUJOCO_DT_S)
    b, _ = getattr(contact, push)(P, 0, plant=d)
    assert a["fold_mode"] == b["fold_mode"]
    assert abs(a["actual_fold_force_N"] - b["actual_fold_force_N"]) / b["actual_fold_force_N"] < 0.02
