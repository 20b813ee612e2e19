"""The compiled core: the hot modules of the control core and the simulator, compiled with mypyc.

The control step, the pose controller, the allocation, the delta kinematics, the folding monitor and
the simulator's physics are scalar float code: CPython spends most of their time in the interpreter.
`mypyc <https://mypyc.readthedocs.io>`_ (part of mypy) compiles the *same source files* to C
extensions, using their type annotations, so there is one source of truth and no second
implementation to keep in step. The compiled and the interpreted core compute the same floats (the
arithmetic is the same IEEE operations in the same order; ``tests/unit/test_accel.py`` compares a
closed-loop flight bit for bit).

Build (``make venv``, ``make serve`` and ``make test`` do it whenever one of the sources changed)::

    pliant core build      # compiles into <venv>/pliant-core/, ~1-2 min
    pliant core status     # which core this interpreter imports, and why

The build never touches the source tree: it compiles a copy, and the extensions live in the
interpreter's prefix (the venv) with a manifest of the sources' SHA-256. On import, the compiled
modules are used only if **every** source file Python would import has the hash it was compiled
from, and the interpreter's ABI matches; otherwise the whole core stays interpreted (compiled
modules call each other natively, so half a compiled core would run stale code) and one warning
says why. ``PLIANT_PURE=1`` forces the interpreted core. Without a C compiler or mypy the build
records why it could not build and everything runs interpreted, only slower.

This module is imported by ``pliant/__init__.py`` before anything else and uses the standard library
only.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
import sysconfig
import threading
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

#: The compiled modules: the control step and everything it calls per tick, and the simulator's
#: physics. Classes here become native classes (no attributes beyond the declared ones).
MODULES: tuple[str, ...] = (
    "pliant.control._fast",
    "pliant.control.allocation",
    "pliant.control.coupling",
    "pliant.control.delta",
    "pliant.control.folding",
    "pliant.control.pose",
    "pliant.control.step",
    "pliant.control.stiffness",
    "pliant.hardware.sim.creases",
    "pliant.hardware.sim.simulator",
)
#: The subpackages copied into the build tree (mypy needs what the compiled modules import).
_SUBPACKAGES = ("control", "hardware", "server", "web")
MANIFEST_VERSION = 1
ENV_PURE = "PLIANT_PURE"


def core_dir(prefix: str | None = None) -> Path:
    """Where the compiled core lives: beside the interpreter's packages, in its prefix (the venv)."""
    return Path(prefix or sys.prefix) / "pliant-core"


def _abi() -> dict[str, str]:
    return {
        "cache_tag": str(sys.implementation.cache_tag),
        "ext_suffix": str(sysconfig.get_config_var("EXT_SUFFIX")),
        "python": sys.version.split()[0],
    }


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _source_of(name: str) -> Path:
    """The source file the import system would load for ``name``, found without importing it."""
    top, _, rest = name.partition(".")
    pkg = importlib.util.find_spec(top)
    if pkg is None or not pkg.submodule_search_locations:
        raise ImportError(f"cannot find package {top}")
    parts = rest.split(".")
    # Each subpackage's folder: resolved through the finders (an editable install maps them).
    sub = importlib.util.find_spec(f"{top}.{parts[0]}")
    if sub is None or not sub.submodule_search_locations:
        raise ImportError(f"cannot find package {top}.{parts[0]}")
    base = Path(list(sub.submodule_search_locations)[0])
    return base.joinpath(*parts[1:-1], parts[-1] + ".py") if len(parts) > 1 else base / "__init__.py"


# --- status ------------------------------------------------------------------------------------------

_STATUS: dict[str, Any] = {"mode": "interpreted", "reason": "not installed", "modules": []}


def status() -> dict[str, Any]:
    """Which core this interpreter runs: ``mode`` ("compiled" or "interpreted"), ``reason``, and the
    compiled ``modules`` actually imported so far."""
    for f in sys.meta_path:
        if isinstance(f, _CompiledCoreFinder):
            f._verified()  # settles "pending verification"
    out = dict(_STATUS)
    out["modules"] = [m for m in MODULES if _is_compiled(sys.modules.get(m))]
    if out["mode"] == "compiled" and not out["modules"]:
        out["reason"] = "built and verified; no core module imported yet"
    return out


def _is_compiled(mod: ModuleType | None) -> bool:
    f = getattr(mod, "__file__", None) or ""
    return f.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))


def describe() -> str:
    """One line for logs: ``core: compiled (mypyc, 10 modules)`` or ``core: interpreted (why)``."""
    s = status()
    if s["mode"] == "compiled":
        return f"core: compiled (mypyc, {len(MODULES)} modules)"
    return f"core: interpreted ({s['reason']})"


# --- verification ------------------------------------------------------------------------------------


def verify(manifest: dict[str, Any], sources: dict[str, Path]) -> str:
    """Why the compiled core described by ``manifest`` may not be used with ``sources`` (module name ->
    the source file Python would import); "" when it may. Pure: no import, no side effect."""
    if manifest.get("version") != MANIFEST_VERSION:
        return f"manifest version {manifest.get('version')!r}, expected {MANIFEST_VERSION}"
    if not manifest.get("built"):
        return f"not built: {manifest.get('reason', 'unknown')}"
    if manifest.get("abi") != _abi():
        return f"built for {manifest.get('abi')}, this interpreter is {_abi()}: rebuild"
    mods = manifest.get("modules", {})
    if set(mods) != set(MODULES):
        return "built for another module list: rebuild"
    for name in MODULES:
        src = sources.get(name)
        if src is None or not src.is_file():
            return f"source of {name} not found"
        if _sha256(src) != mods[name]["sha256"]:
            return f"{src} changed since the build: rebuild (make venv) or set {ENV_PURE}=1"
        so = Path(mods[name]["so"])
        if not so.is_file():
            return f"{so} missing: rebuild"
    group = manifest.get("group")
    if not group or not Path(group["so"]).is_file():
        return "the shared library of the compiled core is missing: rebuild"
    return ""


class _CompiledCoreFinder(importlib.abc.MetaPathFinder):
    """Serves the compiled core's extensions in place of their sources, once verified (all or none)."""

    def __init__(self, manifest: dict[str, Any]) -> None:
        self.manifest = manifest
        self._paths = {n: e["so"] for n, e in manifest["modules"].items()}
        self._paths[manifest["group"]["name"]] = manifest["group"]["so"]
        self._ok: bool | None = None
        self._deciding = False

    def _verified(self) -> bool:
        if self._ok is None:
            with _VERIFY_LOCK:  # one thread decides; an import racing it waits for the answer
                self._decide()
        return bool(self._ok)

    def _decide(self) -> None:
        if self._ok is None and not self._deciding:
            self._deciding = True  # while verifying (this thread), the sources are found the normal way
            try:
                reason = verify(self.manifest, {n: _source_of(n) for n in MODULES})
            except (ImportError, OSError, KeyError, TypeError) as exc:
                reason = f"cannot verify the compiled core: {exc}"
            if not reason:
                # The shared library first: if it cannot load here (a missing symbol, another
                # libc), nothing compiled has been imported yet and the sources take over.
                group = self.manifest["group"]
                try:
                    if group["name"] not in sys.modules:
                        loader = importlib.machinery.ExtensionFileLoader(group["name"], group["so"])
                        spec = importlib.util.spec_from_file_location(
                            group["name"], group["so"], loader=loader
                        )
                        assert spec is not None
                        mod = importlib.util.module_from_spec(spec)
                        sys.modules[group["name"]] = mod
                        loader.exec_module(mod)
                except Exception as exc:  # noqa: BLE001 - any failure to load means: interpreted
                    sys.modules.pop(group["name"], None)
                    reason = f"the compiled core does not load here: {exc}"
            _STATUS.update(mode="interpreted" if reason else "compiled", reason=reason)
            self._ok = not reason
            self._deciding = False
            if reason:  # last: under -W error this raises, and the decision stands
                warnings.warn(f"pliant: compiled core not used: {reason}", RuntimeWarning, stacklevel=2)

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        so = self._paths.get(fullname)
        if so is None or not self._verified():
            return None
        loader = _DocumentedExtensionLoader(fullname, so, self.manifest["modules"])
        return importlib.util.spec_from_file_location(fullname, so, loader=loader)


class _DocumentedExtensionLoader(importlib.machinery.ExtensionFileLoader):
    """An extension module that reads like its source to ``help()`` and ``inspect``: mypyc drops the
    docstrings (and writes a filler into classes), so they are put back from the source file."""

    def __init__(self, fullname: str, path: str, manifest_modules: dict[str, Any]) -> None:
        super().__init__(fullname, path)
        self.manifest_modules = manifest_modules

    def create_module(self, spec: Any) -> ModuleType:
        # An extension initialises here, importing what it needs: other compiled modules are then
        # created (and half-initialised ones sit in sys.modules) inside this call.
        _NESTING[0] += 1
        try:
            return super().create_module(spec)
        finally:
            _NESTING[0] -= 1

    def exec_module(self, module: ModuleType) -> None:
        super().exec_module(module)
        if _NESTING[0]:
            return  # inside another module's initialisation: the outermost one sweeps
        # Every compiled module imported by now is complete: this one, and those its compiled code
        # imported natively on the way (mypyc initialises a module of its own group in place,
        # without the import system's finders).
        for name, entry in self.manifest_modules.items():
            m = sys.modules.get(name)
            if m is not None and name not in _RESTORED:
                _RESTORED.add(name)
                m.__file__ = entry["so"]
                _restore_docs(m, Path(entry["source"]))


_RESTORED: set[str] = set()
_VERIFY_LOCK = threading.RLock()
_NESTING = [0]


def _restore_docs(module: ModuleType, source: Path) -> None:
    import ast

    tree = ast.parse(source.read_text(), str(source))
    module.__doc__ = ast.get_docstring(tree, clean=False)
    for node in tree.body:
        obj = module.__dict__.get(getattr(node, "name", ""))
        if obj is None or getattr(obj, "__module__", None) != module.__name__:
            continue
        doc = ast.get_docstring(node, clean=False)  # type: ignore[arg-type]
        if isinstance(node, ast.ClassDef) and isinstance(obj, type):
            try:
                obj.__doc__ = doc
            except (AttributeError, TypeError):
                pass
        elif isinstance(node, ast.FunctionDef) and doc and not getattr(obj, "__doc__", None):
            module.__dict__[node.name] = _documented(obj, node, doc, module.__dict__)


def _documented(native: Any, node: Any, doc: str, namespace: dict[str, Any]) -> Any:
    """A Python function that calls ``native`` (a compiled function, whose ``__doc__`` is read-only)
    with the source's docstring and signature. Compiled callers still call the native one directly;
    only calls from interpreted code pass here (one extra call, for functions that are not per-step
    hot from Python)."""
    import functools
    import inspect

    @functools.wraps(native)
    def f(*args: Any, **kwargs: Any) -> Any:
        return native(*args, **kwargs)

    f.__doc__ = doc
    del f.__wrapped__  # inspect would follow it to the native, positional-only signature
    try:
        f.__signature__ = _signature(node, namespace)  # type: ignore[attr-defined]
    except (ValueError, TypeError):
        f.__signature__ = inspect.signature(native)  # type: ignore[attr-defined]
    f.__pliant_native__ = native  # type: ignore[attr-defined]
    return f


class _Source:
    """A default value shown as its source text (``inspect`` prints its repr)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _signature(node: Any, namespace: dict[str, Any]) -> Any:
    """The source's signature of the function ``node`` (annotations as the strings the source's
    ``from __future__ import annotations`` makes them; defaults evaluated in the module, as Python
    did when it ran the ``def``)."""
    import ast
    import inspect

    P = inspect.Parameter
    a = node.args

    def default(expr: Any) -> Any:
        try:
            return ast.literal_eval(expr)
        except ValueError:
            pass
        try:
            return eval(compile(ast.Expression(expr), "<default>", "eval"), dict(namespace))  # noqa: S307
        except Exception:  # noqa: BLE001 - shown as written when it cannot be evaluated here
            return _Source(ast.unparse(expr))

    def ann(x: Any) -> Any:
        return ast.unparse(x.annotation) if x.annotation is not None else P.empty

    params = []
    pos = [*a.posonlyargs, *a.args]
    defaults = [P.empty] * (len(pos) - len(a.defaults)) + [default(d) for d in a.defaults]
    for i, (arg, d) in enumerate(zip(pos, defaults, strict=True)):
        kind = P.POSITIONAL_ONLY if i < len(a.posonlyargs) else P.POSITIONAL_OR_KEYWORD
        params.append(P(arg.arg, kind, default=d, annotation=ann(arg)))
    if a.vararg:
        params.append(P(a.vararg.arg, P.VAR_POSITIONAL, annotation=ann(a.vararg)))
    for arg, d in zip(a.kwonlyargs, a.kw_defaults, strict=True):
        params.append(
            P(arg.arg, P.KEYWORD_ONLY, default=P.empty if d is None else default(d), annotation=ann(arg))
        )
    if a.kwarg:
        params.append(P(a.kwarg.arg, P.VAR_KEYWORD, annotation=ann(a.kwarg)))
    ret = ast.unparse(node.returns) if node.returns is not None else inspect.Signature.empty
    return inspect.Signature(params, return_annotation=ret)


def install() -> None:
    """Put the compiled core in front of the sources, if there is one (called by ``import pliant``)."""
    if os.environ.get(ENV_PURE, "") not in ("", "0"):
        _STATUS.update(mode="interpreted", reason=f"{ENV_PURE}={os.environ[ENV_PURE]}")
        return
    mpath = core_dir() / "manifest.json"
    try:
        manifest = json.loads(mpath.read_text())
    except FileNotFoundError:
        _STATUS.update(mode="interpreted", reason=f"not built ({mpath} missing; make venv builds it)")
        return
    except (OSError, ValueError) as exc:
        _STATUS.update(mode="interpreted", reason=f"unreadable manifest {mpath}: {exc}")
        return
    if not manifest.get("built"):
        _STATUS.update(mode="interpreted", reason=f"not built: {manifest.get('reason', 'unknown')}")
        return
    if any(isinstance(f, _CompiledCoreFinder) for f in sys.meta_path):
        return
    already = [m for m in MODULES if m in sys.modules]
    if already:  # too late to swap: say so instead of mixing
        _STATUS.update(mode="interpreted", reason=f"imported before the finder: {already[0]}")
        return
    _STATUS.update(mode="compiled", reason="pending verification on first import")
    sys.meta_path.insert(0, _CompiledCoreFinder(manifest))


# --- build -------------------------------------------------------------------------------------------


def _write_manifest(dest: Path, manifest: dict[str, Any]) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    tmp = dest / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    os.replace(tmp, dest / "manifest.json")


def build(dest: Path | None = None, quiet: bool = False, force: bool = False) -> dict[str, Any]:
    """Compile :data:`MODULES` into ``dest`` (default :func:`core_dir`) and write its manifest.

    On failure (no mypy, no C compiler, a type error mypyc refuses) the manifest records the reason
    and ``built: false``, and the interpreted core is used. Two builds at once (``make serve`` and
    ``make test`` in two terminals) take turns: the second finds the first's result up to date.
    Returns the manifest."""
    import fcntl

    dest = dest or core_dir()
    dest.mkdir(parents=True, exist_ok=True)
    with open(dest / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _build(dest, quiet, force)


def _build(dest: Path, quiet: bool, force: bool) -> dict[str, Any]:
    import shutil
    import subprocess
    import tempfile
    import time

    t0 = time.monotonic()
    base: dict[str, Any] = {"version": MANIFEST_VERSION, "abi": _abi(), "built": False}
    sources = {n: _source_of(n) for n in MODULES}
    hashes = {n: _sha256(p) for n, p in sources.items()}
    try:  # already built from exactly these sources (a touched file, a fresh checkout's mtimes)
        old = json.loads((dest / "manifest.json").read_text())
        if not force and old.get("built") and not verify(old, sources):
            (dest / "manifest.json").touch()
            return {**old, "build_s": 0.0, "reused": True}
    except (OSError, ValueError):
        pass
    try:
        import mypyc  # noqa: F401
    except ImportError:
        m = {**base, "reason": "mypy (with mypyc) is not installed: pip install mypy"}
        _write_manifest(dest, m)
        return m
    if shutil.which(os.environ.get("CC", "cc")) is None and shutil.which("gcc") is None:
        m = {**base, "reason": "no C compiler (cc or gcc) on PATH"}
        _write_manifest(dest, m)
        return m
    with tempfile.TemporaryDirectory(prefix="pliant-core-") as tmp:
        root = Path(tmp)
        pkg = root / "pliant"
        pkg.mkdir()
        top = Path(importlib.util.find_spec("pliant").origin or "").parent  # type: ignore[union-attr]
        for f in ("__init__.py", "accel.py", "py.typed"):
            shutil.copy2(top / f, pkg / f)
        for sub in _SUBPACKAGES:
            spec = importlib.util.find_spec(f"pliant.{sub}")
            assert spec is not None and spec.submodule_search_locations
            src = Path(list(spec.submodule_search_locations)[0])
            shutil.copytree(
                src, pkg / sub, ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.pyc", "static")
            )
        files = [str(Path(*n.split("."))) + ".py" for n in MODULES]
        for n, f in zip(MODULES, files, strict=True):  # compile exactly what was hashed
            if _sha256(root / f) != hashes[n]:
                raise RuntimeError(f"{n} changed during the build")
        env = dict(os.environ, PYTHONPATH=str(root), MYPYC_OPT_LEVEL=os.environ.get("MYPYC_OPT_LEVEL", "3"))
        proc = subprocess.run(
            [sys.executable, "-m", "mypyc", "--ignore-missing-imports", *files],
            cwd=root,
            env=env,
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0:
            tail = (proc.stdout + proc.stderr).strip().splitlines()[-15:]
            m = {**base, "reason": "mypyc failed: " + " | ".join(tail)}
            _write_manifest(dest, m)
            if not quiet:
                print("\n".join(tail), file=sys.stderr)
            return m
        suffix = str(sysconfig.get_config_var("EXT_SUFFIX"))
        groups = [p for p in root.glob(f"*__mypyc{suffix}")]
        if len(groups) != 1:
            m = {**base, "reason": f"expected one shared library, found {[p.name for p in groups]}"}
            _write_manifest(dest, m)
            return m
        out = dest / "lib"
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        (dest / "manifest.json").unlink(missing_ok=True)
        group_so = out / groups[0].name
        shutil.copy2(groups[0], group_so)
        mods: dict[str, Any] = {}
        for n, f in zip(MODULES, files, strict=True):
            so_src = root / (f[: -len(".py")] + suffix)
            so_dst = out / (n + suffix)
            shutil.copy2(so_src, so_dst)
            mods[n] = {"source": str(sources[n]), "sha256": hashes[n], "so": str(so_dst)}
    m = {
        **base,
        "built": True,
        "group": {"name": groups[0].name[: -len(suffix)], "so": str(group_so)},
        "modules": mods,
        "build_s": round(time.monotonic() - t0, 1),
    }
    _write_manifest(dest, m)
    return m


def cli(command: str) -> int:
    """``pliant core build`` and ``pliant core status``."""
    if command == "build":
        m = build()
        if m.get("reused"):
            print(f"pliant: compiled core up to date in {core_dir()}")
        elif m["built"]:
            print(f"pliant: compiled core built in {m['build_s']} s ({len(MODULES)} modules) in {core_dir()}")
        else:
            print(
                f"pliant: compiled core not built, the core runs interpreted: {m['reason']}", file=sys.stderr
            )
        return 0  # never fails the setup: the interpreted core is complete
    for name in MODULES:
        importlib.import_module(name)
    s = status()
    print(describe())
    if s["mode"] == "compiled":
        for name in s["modules"]:
            print(f"  {name}: {sys.modules[name].__file__}")
    return 0
