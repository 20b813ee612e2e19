import math
import tomllib

import numpy as np
import pytest

from pliant.control.allocation import hover_rotor_speed, max_thrust_N
from pliant.control.errors import ParamsError
from pliant.control.params import default_params, default_params_text, load_params, params_from_dict


def _doc():
    return tomllib.loads(default_params_text())


def test_params_default_bundle_has_every_section():
    p = default_params()
    for name in ("vehicle", "delta", "mount", "stiffness", "folding", "battery"):
        assert getattr(p, name) is not None
    assert p.mount.p_BD.shape == (3,)
    assert p.mount.R_BD.shape == (3, 3)
    assert p.vehicle.inertia.shape == (3, 3)


def test_params_every_value_states_its_source():
    p = default_params()
    prefixes = ("paper:", "assumption:", "standard gravity", "LiPo nominal", "XL-330 e-manual")
    bad = [k for k, src in p.sources.items() if not src.startswith(prefixes)]
    assert not bad, bad
    assert sum(src.startswith("assumption:") for src in p.sources.values()) > 10


def test_params_paper_numbers():
    v = default_params().vehicle
    assert max_thrust_N(v) / 9.81 == pytest.approx(4.85, abs=0.01)
    assert max_thrust_N(v) / v.weight_N == pytest.approx(2.43, abs=0.01)
    assert hover_rotor_speed(v) == pytest.approx(778.0, abs=1.0)


def test_params_default_is_immutable():
    p = default_params()
    with pytest.raises(AttributeError):
        p.vehicle.mass = 3.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        p.mount.p_BD[0] = 1.0


def test_params_round_trip_through_a_file(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(default_params_text())
    p = load_params(f)
    assert p.vehicle == default_params().vehicle
    assert p.delta == default_params().delta


def test_params_bare_values_are_accepted():
    doc = _doc()
    doc["vehicle"]["mass"] = 2.2
    assert params_from_dict(doc).vehicle.mass == 2.2


@pytest.mark.parametrize(
    "mutate, key",
    [
        (lambda d: d["vehicle"].pop("mass"), "vehicle.mass"),
        (lambda d: d["delta"].__setitem__("l_p", {"value": math.nan}), "delta.l_p"),
        (lambda d: d["delta"].__setitem__("l_p", {"value": math.inf}), "delta.l_p"),
        (lambda d: d["vehicle"].__setitem__("mass", -1.0), "vehicle.mass"),
        (lambda d: d["vehicle"].__setitem__("inertia_diag", [1.0, 2.0]), "vehicle.inertia_diag"),
        (lambda d: d["vehicle"].__setitem__("mass", "heavy"), "vehicle.mass"),
        (lambda d: d["vehicle"].__setitem__("massss", 1.0), "vehicle.massss"),
        (lambda d: d.pop("battery"), "[battery]"),
        (
            lambda d: d["mount"].__setitem__("R_BD", [[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
            "mount.R_BD",
        ),
        (lambda d: d["control"]["kp"].__setitem__("value", [1.0, -2.0, 3.0]), "control.kp"),
        # the contact fade (control/step.py) is an interval: release below hold
        (lambda d: d["control"]["contact_release_N"].__setitem__("value", 0.3), "control.contact_release_N"),
    ],
)
def test_params_rejects_bad_values_naming_the_key(mutate, key):
    doc = _doc()
    mutate(doc)
    with pytest.raises(ParamsError) as exc:
        params_from_dict(doc)
    assert key in str(exc.value)


def test_params_rejects_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ParamsError, match="cannot read"):
        load_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nmass = 1")
    with pytest.raises(ParamsError, match="not valid TOML"):
        load_params(bad)


def test_params_nan_in_toml_text_is_rejected(tmp_path):
    f = tmp_path / "nan.toml"
    f.write_text(default_params_text().replace("value = 2.0, source", "value = nan, source", 1))
    with pytest.raises(ParamsError, match="vehicle.mass.*finite"):
        load_params(f)


def test_params_mount_is_a_rotation():
    R = default_params().mount.R_BD
    assert np.allclose(R.T @ R, np.eye(3))
    assert np.linalg.det(R) == pytest.approx(1.0)
    # z_D points forward along x_B (ERRATA table)
    assert np.allclose(R @ [0, 0, 1], [1, 0, 0])


def test_params_every_error_is_listed_not_only_the_first(tmp_path):
    import subprocess
    import sys

    from pliant.control.params import default_params_text

    text = default_params_text()
    text = text.replace("mass = { value = 2.0", "mass = { value = -3.0", 1)
    text = text.replace("l1 = { value = 0.165", 'l1 = { value = "x"', 1)
    text += "\n[extra]\nkey = 1\n"
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ParamsError) as e:
        load_params(f)
    assert len(e.value.errors) == 3
    joined = " | ".join(e.value.errors)
    assert "vehicle.mass" in joined and "vehicle.l1" in joined and "[extra]" in joined
    r = subprocess.run(
        [sys.executable, "-m", "pliant", "params", "check", str(f)], capture_output=True, text=True
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 3
    r = subprocess.run([sys.executable, "-m", "pliant", "params", "check"], capture_output=True, text=True)
    assert r.returncode == 2 and "give the file to check" in r.stderr
