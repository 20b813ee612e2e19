"""What the images use and can be checked without a Docker engine: the entry point and settings."""

import pathlib
import re

import pytest

from pliant.container import load_secret_files
from pliant.server.settings import Settings

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_docker_secret_files_become_tokens(tmp_path):
    f = tmp_path / "tok"
    f.write_text("s3cret\n")
    env = load_secret_files({"PLIANT_TOKEN_FILE": str(f), "OTHER": "x"})
    assert env["PLIANT_TOKEN"] == "s3cret" and env["OTHER"] == "x"
    with pytest.raises(SystemExit, match="cannot read"):
        load_secret_files({"PLIANT_TOKEN_FILE": str(tmp_path / "missing")})
    (tmp_path / "empty").write_text("")
    with pytest.raises(SystemExit, match="empty"):
        load_secret_files({"PLIANT_VIEWER_TOKEN_FILE": str(tmp_path / "empty")})


def test_docker_environment_is_valid_settings(monkeypatch):
    text = (ROOT / "docker" / "Dockerfile").read_text()
    env = dict(re.findall(r"(PLIANT_\w+)=(\S+)", text))
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    s = Settings()
    assert s.host == "0.0.0.0" and s.port == 8000 and s.record_dir == "/data/records"
    assert "pliant.container" in text
    for compose in ("compose.sim.yaml", "compose.hardware.yaml"):
        c = (ROOT / "docker" / compose).read_text()
        assert "PLIANT_TOKEN_FILE" in c and "secrets:" in c
        for k in re.findall(r"^\s+(PLIANT_\w+):", c, re.M):
            assert k.removeprefix("PLIANT_").removesuffix("_FILE").lower() in Settings.model_fields, k


def test_docker_entry_point_runs_the_cli(capsys):
    from pliant.container import main

    assert main(["params", "show"]) == 0
    assert "thrust/weight 2.43" in capsys.readouterr().out


def test_docker_copies_every_package():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    # every folder pyproject.toml maps into the package
    import tomllib

    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    for pkg in dirs.values():
        assert f"COPY {pkg} {pkg}" in text


def test_hardware_compose_points_at_real_devices_with_valid_uris():
    from pliant.hardware.dynamixel import parse_arm_uri
    from pliant.hardware.mavlink import parse_fc_uri

    c = (ROOT / "docker" / "compose.hardware.yaml").read_text()
    env = dict(re.findall(r"^\s+(PLIANT_\w+):\s*(\S+)", c, re.M))
    assert parse_fc_uri(env["PLIANT_FC"]).device == "/dev/ttyACM0"
    assert parse_arm_uri(env["PLIANT_ARM"]).device == "/dev/ttyUSB0"
    s = Settings(fc=env["PLIANT_FC"], arm=env["PLIANT_ARM"], fc_mode=env["PLIANT_FC_MODE"])
    assert s.backend == "hardware"
