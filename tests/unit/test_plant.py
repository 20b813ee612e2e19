"""The plant description and its forward map (hardware/sim/plant.py, simulator.body_wrench)."""

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pliant.control.allocation import wrench_of_actuators
from pliant.control.errors import ParamsError
from pliant.control.params import default_params
from pliant.hardware.sim import SimConfig, Simulator, nominal_plant, sample_plant
from pliant.hardware.sim.plant import PLANT_SCHEMA, default_plant_text, plant_spec_from_dict

P = default_params()


def _doc():
    return tomllib.loads(default_plant_text())


def test_plant_file_every_entry_states_value_uncertainty_and_source():
    doc = _doc()
    for sec, keys in PLANT_SCHEMA.items():
        for key in keys:
            e = doc[sec][key]
            assert isinstance(e, dict) and "value" in e, f"{sec}.{key}"
            assert e.get("source", "").startswith(("paper", "assumption:", "build fact:", "XL-330 e-manual:"))
    spec = plant_spec_from_dict(doc)
    assert len(spec.uncertainty_table()) > 30  # most entries carry an uncertainty


def test_plant_file_rejects_unknown_missing_and_out_of_range_keys():
    doc = _doc()
    doc["body"]["mass_errr_rel"] = 0.1
    with pytest.raises(ParamsError, match="unknown key body.mass_errr_rel"):
        plant_spec_from_dict(doc)
    doc = _doc()
    del doc["rotors"]["k_f_error_rel"]
    with pytest.raises(ParamsError, match="missing key rotors.k_f_error_rel"):
        plant_spec_from_dict(doc)
    doc = _doc()
    doc["rotors"]["spin"]["value"] = [1, 0, 1, -1, -1]
    with pytest.raises(ParamsError, match="rotors.spin"):
        plant_spec_from_dict(doc)
    doc = _doc()
    doc["tilt"]["backlash_rad"]["uncertainty"] = -0.1
    with pytest.raises(ParamsError, match="uncertainty"):
        plant_spec_from_dict(doc)


def test_plant_nominal_is_the_controllers_model():
    pl = nominal_plant(P)
    v = P.vehicle
    assert pl.mass == v.mass and pl.inertia_diag == v.inertia_diag and pl.com_B == (0.0, 0.0, 0.0)
    assert pl.k_f == (v.k_f,) * 4 + (v.k_f_rear,)
    assert pl.delta == P.delta
    assert np.allclose(pl.p_BD, P.mount.p_BD) and np.allclose(pl.R_BD, P.mount.R_BD.ravel())
    assert pl.tilt_offset == (0.0, 0.0) and pl.tilt_backlash == (0.0, 0.0) and pl.servo_zero == (0.0,) * 3
    assert pl.arm_delay_s == P.arm_servo.delay_s and pl.mocap_dropout_rate_hz == 0.0


def test_plant_samples_are_deterministic_and_spread_over_the_uncertainty():
    a, b, c = sample_plant(P, 7), sample_plant(P, 7), sample_plant(P, 8)
    assert a == b and a != c
    masses = np.array([sample_plant(P, s).mass for s in range(200)])
    # mass_error_rel: 2 % (one sigma) around the parameter file's 2.0 kg; 200 draws: +-0.3 % on the
    # mean, +-15 % on the spread
    assert masses.mean() == pytest.approx(2.0, rel=0.004)
    assert masses.std() / 2.0 == pytest.approx(0.02, rel=0.2)
    assert np.all(np.abs(masses / 2.0 - 1.0) <= 3 * 0.02 + 1e-12)  # truncated at 3 sigma


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.0, 12.0),
    st.floats(0.0, 12.0),
    st.floats(-5.0, 5.0),
    st.floats(-1.5, 1.5),
    st.floats(-1.5, 1.5),
)
def test_plant_forward_map_from_geometry_agrees_with_the_allocation_on_the_nominal_plant(
    T12, T34, T5, a0, a1
):
    """Derived independently (Rodrigues rotation about each group's tilt axis, moments r x F, drag
    -spin k_m T n), the nominal plant's wrench is the allocation's A u (ERRATA 1): the two agree, so
    a sign error in either would show up here and in the closed-loop tests."""
    sim = Simulator(P, SimConfig(hold_body=True))
    f, tau = sim.body_wrench((T12 / 2, T12 / 2, T34 / 2, T34 / 2, T5), (a0, a1))
    fx, fz, tx, ty, tz = wrench_of_actuators(T12, T34, T5, a0, a1, P.vehicle)
    assert f == pytest.approx((fx, 0.0, fz), abs=1e-9)
    assert tau == pytest.approx((tx, ty, tz), abs=1e-9)


def test_plant_forward_map_sees_a_flipped_spin_and_a_com_offset():
    pl = nominal_plant(P)
    T = (4.9, 4.9, 4.9, 4.9, 0.0)
    sim = Simulator(P, SimConfig(hold_body=True), pl.with_changes(spin=(-1, -1, 1, -1, -1)))
    _, tau = sim.body_wrench(T, (0.0, 0.0))
    # rotors 1 and 2 both spin against their thrust direction n = -z_B: each adds -spin k_m T n,
    # +k_m T along -z_B, so the pair no longer cancels: tau_z = -2 k_m T
    assert tau[2] == pytest.approx(-2 * 0.016 * 4.9, rel=1e-9)
    sim = Simulator(P, SimConfig(hold_body=True), pl.with_changes(com_B=(0.01, 0.0, 0.0)))
    _, tau = sim.body_wrench(T, (0.0, 0.0))
    # thrust 19.6 N up acting 1 cm behind the CoM: nose-down pitch torque -0.196 N m
    assert tau[1] == pytest.approx(-0.01 * 4 * 4.9, rel=1e-9)
    assert math.isfinite(tau[0])
