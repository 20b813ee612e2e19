"""The compiled core (pliant/accel.py): used only when it is current, and it flies the same floats as
the sources it was compiled from."""

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

from pliant import accel

ROOT = pathlib.Path(__file__).resolve().parents[2]

# A short closed loop through everything the core compiles: the gust flight of the compensation
# experiment (control step, pose, allocation, IK/FK, coupling, folding monitor, the plant's physics)
# and a push into a wall until the creases give way (contact, stiffness, crease mechanics). Prints one
# digest of every float the runs produced (timings left out), and which core ran.
_DIGEST = r"""
import hashlib, json, sys
from pliant import accel
from pliant.control.params import default_params
from pliant.server.experiments.common import plant_for
from pliant.server.experiments.compensation import compensation_samples
from pliant.server.experiments.contact import push_stiff

P = default_params()
h = hashlib.sha256()
s = compensation_samples(P, 1, 1.0, 2.0, settle_s=2.0, plant=plant_for(P, 1))
for k in ("fixed", "compensated", "fixed_paper", "compensated_paper"):
    h.update(repr([float(x) for x in s[k]]).encode())
res, _fig = push_stiff(P, seed=2, duration=6.0, ramp_s=3.0, plant=plant_for(P, 2))
res = {k: v for k, v in res.items() if "real_time" not in k and "wall" not in k}
h.update(json.dumps(res, sort_keys=True, default=repr).encode())
print(json.dumps({"digest": h.hexdigest(), "core": accel.status(), "n": len(s["compensated"])}))
"""


def _digest(pure: bool) -> dict:
    env = dict(os.environ)
    env.pop(accel.ENV_PURE, None)
    if pure:
        env[accel.ENV_PURE] = "1"
    out = subprocess.run(
        [sys.executable, "-c", _DIGEST], capture_output=True, text=True, env=env, timeout=600, check=True
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def _current_build() -> dict:
    """The venv's build if it is current for these sources, else skip (and say why)."""
    try:
        manifest = json.loads((accel.core_dir() / "manifest.json").read_text())
    except FileNotFoundError:
        pytest.skip("the compiled core is not built (make venv builds it)")
    if not manifest.get("built"):
        pytest.skip(f"the compiled core could not be built here: {manifest.get('reason')}")
    reason = accel.verify(manifest, {n: accel._source_of(n) for n in accel.MODULES})
    if reason:
        pytest.skip(f"the compiled core is stale ({reason}); make test rebuilds it")
    return manifest


def test_accel_the_compiled_core_and_the_sources_fly_the_same_floats():
    _current_build()
    compiled, pure = _digest(pure=False), _digest(pure=True)
    assert compiled["core"]["mode"] == "compiled"
    assert set(compiled["core"]["modules"]) == set(accel.MODULES)  # every one of them ran compiled
    assert pure["core"] == {"mode": "interpreted", "reason": "PLIANT_PURE=1", "modules": []}
    assert compiled["n"] == pure["n"] >= 100
    assert compiled["digest"] == pure["digest"]


def test_accel_a_current_build_is_what_this_process_imports():
    _current_build()
    import importlib

    for name in accel.MODULES:
        importlib.import_module(name)
    s = accel.status()
    assert s["mode"] == "compiled", s
    assert s["modules"] == list(accel.MODULES)
    assert accel.describe() == f"core: compiled (mypyc, {len(accel.MODULES)} modules)"


def _manifest(
    tmp_path: pathlib.Path, sources: dict, group: bytes = b"\0", group_name: str = "g__mypyc"
) -> dict:
    """A manifest of a build of ``sources`` (module name -> file), with placeholder extensions."""
    mods = {}
    for name, src in sources.items():
        so = tmp_path / f"{name}.so"
        so.write_bytes(b"\0")
        mods[name] = {"source": str(src), "sha256": accel._sha256(src), "so": str(so)}
    lib = tmp_path / f"{group_name}.so"
    lib.write_bytes(group)
    return {
        "version": accel.MANIFEST_VERSION,
        "abi": accel._abi(),
        "built": True,
        "group": {"name": group_name, "so": str(lib)},
        "modules": mods,
    }


def _fake(tmp_path: pathlib.Path) -> tuple[dict, dict]:
    sources = {}
    for i, name in enumerate(accel.MODULES):
        src = tmp_path / f"m{i}.py"
        src.write_text(f"x = {i}\n")
        sources[name] = src
    return _manifest(tmp_path, sources), sources


def test_accel_verify_accepts_only_a_build_of_exactly_these_sources(tmp_path):
    manifest, sources = _fake(tmp_path)
    assert accel.verify(manifest, sources) == ""
    # One edited source: the whole core is refused, and the reason names the file and the fix.
    last = sources["pliant.hardware.sim.simulator"]
    last.write_text(last.read_text() + "# edited\n")
    why = accel.verify(manifest, sources)
    assert str(last) in why and "changed since the build" in why and "PLIANT_PURE=1" in why
    last.write_text(last.read_text().replace("# edited\n", ""))
    assert accel.verify(manifest, sources) == ""
    # Another interpreter, a missing extension, another module list, a failed build, an old manifest.
    assert "this interpreter" in accel.verify(
        {**manifest, "abi": {**accel._abi(), "python": "3.99.0"}}, sources
    )
    pathlib.Path(manifest["modules"]["pliant.control.step"]["so"]).unlink()
    assert "missing" in accel.verify(manifest, sources)
    manifest, sources = _fake(tmp_path)
    mods = dict(manifest["modules"])
    mods.pop("pliant.control.delta")
    assert "module list" in accel.verify({**manifest, "modules": mods}, sources)
    assert (
        accel.verify({**manifest, "built": False, "reason": "no C compiler"}, sources)
        == "not built: no C compiler"
    )
    assert "manifest version" in accel.verify({**manifest, "version": 0}, sources)
    assert "not found" in accel.verify(manifest, {**sources, "pliant.control.pose": tmp_path / "gone.py"})


def test_accel_without_a_compiler_the_build_says_why_and_nothing_breaks(tmp_path, monkeypatch):
    import shutil

    monkeypatch.setattr(shutil, "which", lambda name: None)
    m = accel.build(tmp_path)
    assert m["built"] is False and "no C compiler" in m["reason"]
    assert json.loads((tmp_path / "manifest.json").read_text()) == m
    assert accel.verify(m, {}) == "not built: no C compiler (cc or gcc) on PATH"


def test_accel_pure_mode_imports_the_sources():
    env = {**os.environ, accel.ENV_PURE: "1"}
    code = (
        "import json, pliant.control.step as s, pliant.hardware.sim.simulator as m; from pliant import accel;"
        "print(json.dumps([s.__file__, m.__file__, accel.describe()]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    step_file, sim_file, line = json.loads(out.stdout)
    assert step_file.endswith("step.py") and sim_file.endswith("simulator.py")
    assert line == "core: interpreted (PLIANT_PURE=1)"


def test_accel_the_makefile_rebuilds_on_a_change_to_any_compiled_source():
    text = (ROOT / "Makefile").read_text()
    block = re.search(r"^CORE_SRCS := (.*?)\n\n", text, re.S | re.M)
    assert block is not None
    listed = set(block.group(1).replace("\\\n", " ").split())
    expected = {"pliant/accel.py"} | {
        str(pathlib.Path(*n.removeprefix("pliant.").split("."))) + ".py" for n in accel.MODULES
    }
    assert listed == expected
    for target in ("venv", "serve", "test", "bench"):
        assert re.search(rf"^{target}: .*\$\(CORE\)", text, re.M), target


def test_accel_a_core_that_does_not_load_leaves_the_sources_in_charge(tmp_path, monkeypatch):
    # A build of exactly these sources whose shared library is not a loadable extension (another
    # libc, a truncated copy): verified, then refused before any compiled module is imported.
    sources = {name: accel._source_of(name) for name in accel.MODULES}
    manifest = _manifest(tmp_path, sources, group=b"not an ELF file", group_name="broken__mypyc")
    monkeypatch.setattr(accel, "_STATUS", {"mode": "compiled", "reason": "pending", "modules": []})
    finder = accel._CompiledCoreFinder(manifest)
    with pytest.warns(RuntimeWarning, match="does not load here"):
        assert finder.find_spec("pliant.control.step") is None
    assert accel._STATUS["mode"] == "interpreted" and "does not load here" in accel._STATUS["reason"]
    assert "broken__mypyc" not in sys.modules
    assert finder.find_spec("pliant.control.delta") is None  # decided once, for all of them


_INTROSPECT = r"""
import inspect, json, importlib
from pliant import accel
out = {}
for name in accel.MODULES:
    m = importlib.import_module(name)
    out[name + ":__doc__"] = m.__doc__
    for k, v in vars(m).items():
        if getattr(v, "__module__", None) != name or k.startswith("__"):
            continue
        if inspect.isclass(v):
            if v.__doc__ and not v.__doc__.startswith(k + "("):  # not a dataclass's generated one
                out[f"{name}.{k}:doc"] = v.__doc__
        elif callable(v) and inspect.getdoc(v):
            out[f"{name}.{k}:doc"] = v.__doc__
            out[f"{name}.{k}:sig"] = str(inspect.signature(v))
print(json.dumps({"core": accel.status()["mode"], "api": out}))
"""


def test_accel_compiled_modules_read_like_their_sources_to_help_and_inspect():
    _current_build()

    def introspect(pure: bool) -> dict:
        env = {k: v for k, v in os.environ.items() if k != accel.ENV_PURE}
        if pure:
            env[accel.ENV_PURE] = "1"
        out = subprocess.run(
            [sys.executable, "-c", _INTROSPECT], capture_output=True, text=True, env=env, check=True
        )
        return json.loads(out.stdout.strip().splitlines()[-1])

    compiled, pure = introspect(False), introspect(True)
    assert (compiled["core"], pure["core"]) == ("compiled", "interpreted")
    documented = [k for k, v in pure["api"].items() if k.endswith(":doc") and v]
    assert len(documented) > 40  # the public functions and classes of ten modules
    assert compiled["api"] == pure["api"]
