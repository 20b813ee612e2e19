"""The MuJoCo plant (hardware/sim/mjcf.py, robot.toml, robot.xml, mujoco_plant.py): its model against
the paper's description, its creases, its timestep, and that it shares nothing with the controller."""

import ast
import dataclasses
import math
import pathlib

import mujoco
import numpy as np
import pytest

from pliant.control.delta import inverse_kinematics
from pliant.control.params import default_params
from pliant.hardware.sim import SimArm, SimConfig, SimFlight, mjcf
from pliant.hardware.sim.mujoco_plant import MujocoSimulator
from pliant.hardware.sim.world import Surface
from pliant.server.controller import Controller, Targets

P = default_params()
ROOT = pathlib.Path(__file__).resolve().parents[2]
PLANT_FILES = ("hardware/sim/mjcf.py", "hardware/sim/mujoco_plant.py", "hardware/sim/world.py")


def _model(desc=None):
    xml, info = mjcf.build_model(desc or mjcf.load_description())
    m = mujoco.MjModel.from_xml_string(xml)
    return m, info


def _subtree_mass(m, name):
    b = m.body(name).id
    return sum(m.body_mass[i] for i in range(m.nbody) if _descends(m, i, b))


def _descends(m, i, b):
    while i != 0:
        if i == b:
            return True
        i = m.body_parentid[i]
    return b == 0


def test_mujoco_model_mass_matches_the_weight_table():
    m, info = _model()
    total = _subtree_mass(m, "airframe")
    delta = _subtree_mass(m, "delta")
    # paper, Table weight: 1700 g MAV + 300 g delta; the commented table: 49.23 g of moving parts
    assert total == pytest.approx(2.0, abs=0.001)
    assert total - delta == pytest.approx(1.7, abs=0.001)
    assert delta == pytest.approx(0.3, abs=0.001)
    moving = delta - m.body_mass[m.body("delta").id]
    assert moving == pytest.approx(0.0492, abs=0.0005)
    assert info.mass_kg == pytest.approx(total, rel=1e-9)


def test_mujoco_model_com_is_where_the_battery_puts_it_and_inertia_is_its_own():
    """The battery balances the arm: the CoM lies on the tilt axes (the airframe's frame, what the
    motion capture tracks); the inertia is the parts' sum, not the parameter file's assumption."""
    m, _ = _model()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    af = m.body("airframe").id
    com = d.subtree_com[af] - d.xpos[af]
    assert np.abs(com).max() < 1e-4
    J = np.zeros((3, 3))
    for b in range(m.nbody):
        if not _descends(m, b, af):
            continue
        R = d.ximat[b].reshape(3, 3)
        r = d.xipos[b] - d.subtree_com[af]
        J += R @ np.diag(m.body_inertia[b]) @ R.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    assert np.all(np.diag(J) > 0.01) and np.all(np.diag(J) < 0.06)
    assert not np.allclose(np.diag(J), P.vehicle.inertia_diag, rtol=0.05)


def test_mujoco_shipped_model_is_the_builders_output():
    xml, _ = mjcf.build_model(mjcf.load_description())
    assert mjcf.shipped_model_text() == xml, "regenerate hardware/sim/robot.xml from robot.toml"


def test_mujoco_description_states_every_source_and_draws_deterministically():
    d = mjcf.load_description()
    assert all(src for src in d.sources.values())
    a, b, c = (mjcf.load_description(seed=s) for s in (3, 3, 4))
    assert a.values == b.values and a.values != c.values
    # a draw perturbs the plant's own description (the battery's mass here), never another file
    masses = [mjcf.load_description(seed=s)["mass.battery_kg"] for s in range(40)]
    assert np.std(masses) == pytest.approx(0.005, rel=0.4)


def test_mujoco_plant_shares_no_code_with_the_controller():
    forbidden = ("pliant.control", "pliant.hardware.sim.simulator", "pliant.hardware.sim.plant")
    for f in PLANT_FILES:
        tree = ast.parse((ROOT / f).read_text())
        for node in ast.walk(tree):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module]
            for mod in mods:
                assert not mod.startswith(forbidden), f"{f} imports {mod}"
        assert "default_params" not in (ROOT / f).read_text()


def _bench(dt_s=0.001, desc=None):
    return MujocoSimulator(SimConfig(dt_s=dt_s, hold_body=True), desc)


def _push_until_fold(sim, height_m, rate_m_s=0.01, limit_s=4.0):
    """The arm on the stand at ``height_m`` (the controller's IK, as an experimenter commands it), a
    wall advanced towards its base at ``rate_m_s`` until the arm folds: the wall's force then (N)."""
    th = inverse_kinematics([0.0, 0.0, height_m], P.delta).theta
    sim.command_arm(tuple(th.tolist()))
    sim.run(1.0)
    e = np.asarray(sim.truth().p_WE)
    n = np.array([-1.0, 0.0, 0.0])  # the arm points along +x_W: the wall faces it
    peak = 0.0
    t = 0.0
    while t < limit_s and not sim.folded:
        sim.set_surface(Surface(tuple((e + rate_m_s * t * n).tolist()), tuple(n.tolist())))
        sim.run(0.01)
        t += 0.01
        peak = max(peak, sim.contact_N)
    return peak, sim.folded


def test_mujoco_arm_folds_under_load_and_stays_folded_until_reset():
    sim = _bench()
    th = inverse_kinematics([0.0, 0.0, 0.08], P.delta).theta
    sim.command_arm(tuple(th.tolist()))
    sim.run(1.0)
    before = sim.plate_in_D()
    force, mode = _push_until_fold(sim, 0.08)
    assert mode in ("knee", "ankle") and 0.5 < force < 6.0
    sim.set_surface(None)  # unloaded, the broken crease keeps its bend: the arm does not come back
    sim.run(1.5)
    assert sim.folded == mode
    assert np.linalg.norm(sim.plate_in_D() - before) > 0.004
    sim.reset_fold()  # unfolded by hand, then the same target again
    sim.command_arm(tuple(th.tolist()))
    sim.run(1.5)
    assert sim.folded == ""
    assert np.linalg.norm(sim.plate_in_D() - before) < 0.001


@pytest.mark.parametrize("height_m", [0.08, 0.195])
def test_mujoco_halving_the_timestep_moves_the_fold_force_less_than_2pct(height_m):
    f1, m1 = _push_until_fold(_bench(0.001), height_m)
    f2, m2 = _push_until_fold(_bench(0.0005), height_m)
    assert m1 and m1 == m2
    assert abs(f1 - f2) / f2 < 0.02


def _fly(sim, ctl, seconds):
    every = int(round(0.004 / sim.config.dt_s))
    for k in range(int(round(seconds / sim.config.dt_s))):
        if k % every == 0:
            ctl.tick(0.004)
        sim.step()


def test_mujoco_plant_hovers_with_the_products_controller():
    sim = MujocoSimulator(SimConfig(dt_s=0.001))
    ctl = Controller(P, SimFlight(sim), SimArm(sim), Targets(p_WB=(0.0, 0.0, -1.0), compensate=False))
    _fly(sim, ctl, 8.0)
    tr = sim.truth()
    # The coaxial loss the controller does not model costs ~10 % of the thrust at first: the integral
    # takes it up (measured: 9 cm of sag at 1 s, 3 mm at 8 s); the attitude stays within a degree.
    assert math.dist(tr.p_WB, (0.0, 0.0, -1.0)) < 0.02
    w, x, y, z = tr.q_WB
    assert 2 * math.degrees(math.acos(min(1.0, abs(w)))) < 1.0
    assert not sim.folded


def test_mujoco_stiffness_experiment_ignores_the_parameter_files_stiffness():
    """Independence: +20 % on the controller's stiffness model leaves the identified stiffness where
    the plant has it, about 20 % from the (wrong) belief at the stiff end."""
    from pliant.server.experiments.contact import stiffness

    st = P.stiffness
    p20 = dataclasses.replace(
        P, stiffness=dataclasses.replace(st, c0=st.c0 * 1.2, c1=st.c1 * 1.2, c2=st.c2 * 1.2)
    )
    d = mjcf.load_description()
    a, _ = stiffness(P, 0, 23.0, plant=d)
    b, _ = stiffness(p20, 0, 23.0, plant=d)
    assert b["stiffness_195mm_fit_N_per_m"] == a["stiffness_195mm_fit_N_per_m"]
    assert b["stiffness_80mm_fit_N_per_m"] == a["stiffness_80mm_fit_N_per_m"]
    # the report measures the plant against the belief: the belief moved by 20 %, the plant did not
    f, k20 = b["stiffness_195mm_fit_N_per_m"], p20.stiffness.stiffness(p20.stiffness.z_max)
    assert b["model_relative_error_195mm"] == pytest.approx(abs(f - k20) / k20)
    assert abs(f - k20) / k20 > 0.05


def test_mujoco_thrust_experiment_reports_the_plants_thrust_to_weight():
    from pliant.server.experiments.flight import thrust

    p15 = dataclasses.replace(P, vehicle=dataclasses.replace(P.vehicle, mass=P.vehicle.mass * 1.15))
    d = mjcf.load_description()
    a, _ = thrust(P, 0, plant=d)
    b, _ = thrust(p15, 0, plant=d)
    assert b["thrust_to_weight"] == a["thrust_to_weight"]
    assert b["mass_kg"] == pytest.approx(2.0, abs=0.001)
    # the plant's own rotors: the paper's k_f and omega_max, less the coaxial loss of the lower rotors
    assert 2.0 < a["thrust_to_weight"] < 2.43


def test_mujoco_arm_stiffness_rises_with_height_from_its_creases():
    """The load-cell experiment on the nominal plant: the arm is soft retracted and stiff extended, the
    paper's 80 -> 290 N/m, because the creases in series carry the push along inclined legs (with the
    servos at their datasheet stiffness; at half of it the servos' Jacobian made the curve U-shaped,
    stiffest at 80 mm after 195 mm)."""
    from pliant.server.experiments.contact import stiffness

    res, _ = stiffness(P, 0, 23.0, plant=mjcf.load_description())
    k = res["stiffness_N_per_m"]
    # measured (23 mm steps): 72, 76, 90, 113, 157, 296 N/m at 80 .. 195 mm
    assert all(b > a for a, b in zip(k, k[1:], strict=False))
    assert k[0] == pytest.approx(80.0, rel=0.15)
    assert k[-1] == pytest.approx(290.0, rel=0.15)


def test_mujoco_fold_crease_gives_way_at_its_yield_moment():
    """A fold crease yields at a moment (its capacity): 10 % more capacity folds the extended arm at
    about 10 % more force (as a yield bend on the hardening crease it was ~30 %)."""
    d = mjcf.load_description().with_values(creases__ankle_fold_yield_Nm=1.0)  # the knee's alone
    c = d["creases.knee_fold_yield_Nm"]
    f1, m1 = _push_until_fold(_bench(desc=d), 0.195)
    f2, m2 = _push_until_fold(_bench(desc=d.with_values(creases__knee_fold_yield_Nm=1.1 * c)), 0.195)
    assert m1 == m2 == "knee"
    assert 1.05 < f2 / f1 < 1.16
