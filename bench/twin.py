"""Issue 13 figures: the compensation experiment's real-time factor, this tree against the tree
before the plant of its own (side by side, alternating, in one run), and ``--runs`` throughput
against single runs on this machine's cores."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The last commit before issue 13 ("today" in the issue): the baseline of the side-by-side figure.
BASELINE_COMMIT = "035c8e9"

_SNIPPET = """
import sys, time
from pliant.control.params import default_params
P = default_params()
dur = float(sys.argv[1])
try:
    from pliant.server.experiments.compensation import compensation_samples
    from pliant.server.experiments.common import plant_for
    s = compensation_samples(P, 0, 1.0, dur, plant=plant_for(P, 0))
    print(s["real_time_factor"])
except ImportError:  # the baseline tree
    from pliant.server.experiments.compensation import compensation
    res, fig = compensation(P, 0, 1.0, dur)
    print(res["real_time_factor"])
"""


def _tree_of(commit: str, dest: Path) -> Path:
    """The repository at ``commit`` laid out as the installed package (as `make typecheck-tree`)."""
    src = dest / "src"
    src.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    pkg = dest / "tree" / "pliant"
    pkg.mkdir(parents=True)
    for f in ("__init__.py", "py.typed"):
        (pkg / f).write_bytes((src / "pliant" / f).read_bytes())
    for d in ("control", "hardware", "server", "web"):
        (pkg / d).symlink_to(src / d)
    return dest / "tree"


def _rtf(pythonpath: str | None, duration: float, pure: bool = False) -> float:
    env = dict(os.environ)
    env.pop("PLIANT_PURE", None)
    if pure:
        env["PLIANT_PURE"] = "1"  # this tree with its interpreted core (pliant/accel.py)
    flags = []
    if pythonpath is not None:
        # Without site (-S) the editable install's finder is not installed: the baseline tree is
        # found first, the venv's packages after it.
        env["PYTHONPATH"] = f"{pythonpath}{os.pathsep}{_site()}"
        flags = ["-S"]
    snippet = _SNIPPET
    if pythonpath is not None:
        snippet += f"\nimport pliant\nassert pliant.__file__.startswith({pythonpath!r})\n"
    out = subprocess.run(
        [sys.executable, *flags, "-c", snippet, str(duration)],
        check=True,
        capture_output=True,
        text=True,
        env=env,
        cwd=tempfile.gettempdir(),  # not the repository: its pliant/ folder would shadow the tree
    ).stdout
    return float(out.strip().splitlines()[-1])


def bench_twin(quick: bool) -> list[tuple[str, str, str, str]]:
    rows = []
    dur = 8.0 if quick else 30.0
    reps = 2 if quick else 3
    with tempfile.TemporaryDirectory() as tmp:
        base = _tree_of(BASELINE_COMMIT, Path(tmp))
        new_r, pure_r, base_r = [], [], []
        for _ in range(reps):  # alternate, so all three see the same machine
            new_r.append(_rtf(None, dur))
            pure_r.append(_rtf(None, dur, pure=True))
            base_r.append(_rtf(str(base), dur))
    from pliant import accel

    core = accel.describe()
    mn, mp, mb = statistics.median(new_r), statistics.median(pure_r), statistics.median(base_r)
    rows.append(
        (
            f"compensation experiment, one run, real-time factor (this tree; sampled plant, {dur:.0f} s phases; {core})",
            f"{mn:.1f}×",
            f"{min(new_r):.1f}× (worst of {reps})",
            f"target ≥ 40×; ratio to the baseline {mn / mb:.2f}×",
        )
    )
    rows.append(
        (
            "compensation experiment, one run, real-time factor (this tree, interpreted core: PLIANT_PURE=1, same run)",
            f"{mp:.1f}×",
            f"{min(pure_r):.1f}× (worst of {reps})",
            f"compiled / interpreted {mn / mp:.2f}×",
        )
    )
    rows.append(
        (
            f"compensation experiment, one run, real-time factor (before issue 13, {BASELINE_COMMIT}, same run)",
            f"{mb:.1f}×",
            f"{min(base_r):.1f}× (worst of {reps})",
            f"interpreted new/old {mp / mb:.2f}×",
        )
    )
    rows.extend(bench_runs(quick))
    rows.extend(bench_mujoco(quick))
    return rows


_MJ_SNIPPET = """
import sys, time
from pliant.control.params import default_params
from pliant.server.experiments.compensation import compensation_samples
from pliant.server.experiments.common import plant_for
P = default_params()
dur, physics = float(sys.argv[1]), sys.argv[2]
s = compensation_samples(P, 0, 1.0, dur, plant=plant_for(P, 0, False, None, physics))
print(s["real_time_factor"])
"""


def mujoco_step_cost(dt_s: float, steps: int = 2000) -> tuple[float, float]:
    """Median microseconds of one ``mujoco.mj_step`` of the robot's model at ``dt_s`` and of one MuJoCo
    plant step (the same plus the plant's Python: rotor forces, creases, the 250 Hz and 50 Hz
    updates), over blocks of 100 steps."""
    import mujoco

    from pliant.hardware.sim.mujoco_plant import MujocoSimulator
    from pliant.hardware.sim.world import SimConfig

    # On the stand with the rotors at hover speed and the arm at home: the step's work without a
    # controller (free, the uncontrolled airframe would drift off and crash).
    sim = MujocoSimulator(SimConfig(dt_s=dt_s, hold_body=True))
    m, d = sim.model, sim.data
    sim.run(0.2)
    bare, full = [], []
    for _ in range(steps // 100):
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, 100)
        bare.append((time.perf_counter() - t0) / 100 * 1e6)
        t0 = time.perf_counter()
        for _ in range(100):
            sim.step()
        full.append((time.perf_counter() - t0) / 100 * 1e6)
    return statistics.median(bare), statistics.median(full)


def bench_mujoco(quick: bool) -> list[tuple[str, str, str, str]]:
    """Issue 28: MuJoCo's step on the robot's model at candidate timesteps, and the compensation
    experiment's real-time factor on the MuJoCo plant side by side with the built-in plant (alternating
    in one run, each in a fresh process)."""
    from pliant.hardware.sim.mujoco_plant import MUJOCO_DT_S

    rows = []
    for dt in (0.002, 0.001, 0.0005):
        bare, full = mujoco_step_cost(dt, 1000 if quick else 4000)
        rows.append(
            (
                f"MuJoCo step of the robot's model at {dt * 1000:g} ms (`mj_step`; the plant's step with its Python)",
                f"{bare:.1f} µs",
                f"{full:.1f} µs",
                f"{1e6 * dt / full:.0f}× real time for the plant alone"
                + (" (converged step)" if dt == MUJOCO_DT_S else ""),
            )
        )
    dur = 8.0 if quick else 20.0
    reps = 2 if quick else 3
    b, mj = [], []
    for _ in range(reps):
        for physics, out in (("builtin", b), ("mujoco", mj)):
            r = subprocess.run(
                [sys.executable, "-c", _MJ_SNIPPET, str(dur), physics],
                check=True,
                capture_output=True,
                text=True,
                cwd=tempfile.gettempdir(),
            ).stdout
            out.append(float(r.strip().splitlines()[-1]))
    rows.append(
        (
            f"compensation experiment, one run, real-time factor: MuJoCo plant ({MUJOCO_DT_S * 1000:g} ms step, full controller, {dur:.0f} s phases)",
            f"{statistics.median(mj):.1f}×",
            f"{min(mj):.1f}× (worst of {reps})",
            f"target ≥ 40×; the built-in plant in the same run {statistics.median(b):.1f}× (worst {min(b):.1f}×)",
        )
    )
    return rows


def bench_runs(quick: bool) -> list[tuple[str, str, str, str]]:
    """--runs throughput with one worker per core against the same runs on one worker, for the
    acceptance's own case (`compensation --runs 20`, default options: 60 s phases and the four gust
    levels); quick: 6 short hover-payload runs. A warm-up batch first (matplotlib's import and font
    cache are not the experiment's)."""
    import argparse

    from pliant.control.params import default_params
    from pliant.server.experiments import experiment_options
    from pliant.server.experiments.runs import run_batch

    P = default_params()
    if quick:
        name, n, what = "hover-payload", 6, "hover-payload, 16 s runs"
        opts = experiment_options(name)
        opts.update(attach=1.0)
    else:
        name, n, what = "compensation", 20, "compensation, 60 s phases, 4 gust levels"
        opts = experiment_options(name)
    run_batch(
        name, P, argparse.Namespace(**{**opts, "runs": 2, "jobs": 2, "duration": 2.0, "gust_levels": []})
    )
    ratios, singles, batches = [], [], []
    jobs = os.cpu_count() or 1
    for _ in range(1 if quick else 3):
        t0 = time.perf_counter()
        run_batch(name, P, argparse.Namespace(**{**opts, "runs": n, "jobs": 1}))
        t_single = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        run_batch(name, P, argparse.Namespace(**{**opts, "runs": n, "jobs": jobs}))
        t_batch = (time.perf_counter() - t0) / n
        singles.append(t_single)
        batches.append(t_batch)
        ratios.append(t_single / t_batch)
    return [
        (
            f"`--runs {n}` throughput, {jobs} worker processes vs 1 ({what})",
            f"{statistics.median(ratios):.2f}×",
            f"{min(ratios):.2f}× (worst of {len(ratios)})",
            f"target ≥ 1.8×; {statistics.median(singles):.2f} s vs {statistics.median(batches):.2f} s per run",
        ),
    ]


def _site() -> str:
    import sysconfig

    return sysconfig.get_paths()["purelib"]
