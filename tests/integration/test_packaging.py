"""The wheel holds one top-level package, ``pliant``, and installs beside a package named ``control``.

The collision that motivated it: python-control's import name is ``control``; a wheel with a top-level
``control/`` would overwrite its ``__init__.py``. The test builds pliant's wheel from a copy of the
sources, then installs a stand-in ``control`` distribution (a real wheel with ``control.tf``) and
pliant's wheel with pip into a fresh virtualenv, and imports both there. The stand-in keeps the test
offline; the same check with the real python-control is in the issue's closing note.
"""

from __future__ import annotations

import base64
import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ("pyproject.toml", "README.md", "pliant", "control", "hardware", "server", "web")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy(p, src / name)
    dist = src / "dist"
    code = "import sys; from setuptools import build_meta as b; print(b.build_wheel(sys.argv[1]))"
    r = subprocess.run(
        [sys.executable, "-c", code, str(dist)], cwd=src, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return dist / r.stdout.strip().splitlines()[-1]


def test_packaging_wheel_has_one_top_level_package(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    dist_info = next(n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info"))
    outside = [n for n in names if n.split("/")[0] not in ("pliant", dist_info)]
    assert not outside, f"files outside pliant/: {outside[:10]}"
    # The folders are mapped into the package, data files included.
    for f in ("pliant/__init__.py", "pliant/control/delta.py", "pliant/control/default_params.toml",
              "pliant/hardware/sim/simulator.py", "pliant/cli.py", "pliant/server/core.py", "pliant/web/ui.py"):  # fmt: skip
        assert f in names, f
    top = zipfile.ZipFile(wheel).read(f"{dist_info}/top_level.txt").decode().split()
    assert top in ([], ["pliant"])


def _stand_in_control_wheel(out: Path) -> Path:
    """A minimal wheel of a distribution named ``control`` whose package ``control`` has ``tf``."""
    files = {
        "control/__init__.py": b"def tf(num, den):\n    return ('tf', num, den)\n",
        "control-0.10.1.dist-info/METADATA": b"Metadata-Version: 2.1\nName: control\nVersion: 0.10.1\n",
        "control-0.10.1.dist-info/WHEEL": b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
        "control-0.10.1.dist-info/top_level.txt": b"control\n",
    }
    record = []
    for name, data in files.items():
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        record.append(f"{name},sha256={digest},{len(data)}")
    record.append("control-0.10.1.dist-info/RECORD,,")
    files["control-0.10.1.dist-info/RECORD"] = ("\n".join(record) + "\n").encode()
    path = out / "control-0.10.1-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return path


def test_packaging_installs_beside_a_package_named_control(wheel: Path, tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q"]
    control_whl = _stand_in_control_wheel(tmp_path)
    subprocess.run([*pip, str(control_whl)], check=True, timeout=300)
    subprocess.run([*pip, str(wheel)], check=True, timeout=300)
    # pliant's dependencies come from the test environment, appended after the fresh site-packages
    # (a plain path: the test environment's own editable pliant is not activated there).
    fresh_site = Path(
        subprocess.check_output(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True
        ).strip()  # fmt: skip
    )
    (fresh_site / "zz_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    code = (
        "import control, pliant\n"
        "assert control.tf(1, [1, 1]) == ('tf', 1, [1, 1]), 'control.tf broken'\n"
        "assert pliant.__file__.startswith(sys.argv[1]), pliant.__file__\n"
        "from pliant import Client, load_params, default_params, inverse_kinematics, run_experiment\n"
        "p = default_params()\n"
        "assert inverse_kinematics([0.0, 0.0, 0.14], p.delta).ok\n"
        "import pliant.control.params as pp, pliant.web.app, pliant.web.ui\n"
        "assert pp.__file__.startswith(sys.argv[1]), pp.__file__\n"
        "print(pliant.__version__)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    r = subprocess.run(
        [str(py), "-c", "import sys\n" + code, str(fresh_site)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    import pliant

    assert r.stdout.strip() == pliant.__version__
    # The console script is installed and runs.
    r = subprocess.run([str(venv / "bin" / "pliant"), "--help"], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=120)  # fmt: skip
    assert r.returncode == 0 and "serve" in r.stdout, r.stderr[-2000:]


def test_packaging_public_api() -> None:
    import inspect

    import pliant

    assert pliant.__all__ == ["__version__", *pliant._EXPORTS]
    for name in pliant._EXPORTS:
        obj = getattr(pliant, name)
        assert obj is not None
        if callable(obj):
            assert inspect.getdoc(obj), f"pliant.{name} has no docstring"
    with pytest.raises(AttributeError):
        pliant.no_such_name  # noqa: B018
