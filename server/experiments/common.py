"""Shared pieces of the experiments: a simulated rig, the stepped closed loop, output files."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pliant.control import _fast
from pliant.control.coupling import end_effector_W
from pliant.control.params import Params
from pliant.control.pose import reference_rotation
from pliant.hardware.sim import Plant, SimArm, SimConfig, SimFlight, Simulator, build_plant
from pliant.hardware.sim.mjcf import Description, load_description
from pliant.hardware.sim.plant import PlantSpec, load_plant_spec
from pliant.server.controller import Controller, Targets, TickResult
from pliant.server.jsonsafe import json_safe

#: A plant an experiment flies: the built-in one, or the MuJoCo plant's description.
PlantLike = Plant | Description
PHYSICS_DT_S = 0.001
CONTROL_EVERY = 4  # 250 Hz control on 1 kHz physics (the server's default rates)


@dataclass
class Rig:
    """A simulator and the product's controller, wired through the backend interfaces."""

    params: Params
    sim: Any  # Simulator, or MujocoSimulator (the same interface)
    controller: Controller
    wall_s: float = 0.0
    sim_s: float = 0.0
    ticks: list[TickResult] = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf


def make_rig(
    params: Params, config: SimConfig, targets: Targets, plant: Plant | Description | None = None
) -> Rig:
    """The simulator flying ``plant`` (default: the controller's own model) and the controller. A
    :class:`~pliant.hardware.sim.mjcf.Description` flies the MuJoCo plant (its own physics step; the
    arm driver converts servo current with the parameter file's constant, as the Dynamixel driver
    does: the plant itself never sees the parameters)."""
    sim: Any
    if isinstance(plant, Description):
        from dataclasses import replace

        from pliant.hardware.sim.mujoco_plant import MUJOCO_DT_S, MujocoSimulator

        dt = config.dt_s if config.dt_s != SimConfig().dt_s else MUJOCO_DT_S
        sim = MujocoSimulator(replace(config, dt_s=dt), plant, params.arm_servo.torque_per_amp)
    else:
        sim = Simulator(params, config, plant)
    ctl = Controller(params, SimFlight(sim), SimArm(sim), targets)
    return Rig(params, sim, ctl)


def plant_for(
    params: Params,
    seed: int,
    nominal: bool = False,
    spec: PlantSpec | str | Path | None = None,
    physics: str = "builtin",
) -> Plant | Description:
    """The plant of one run: drawn over the plant file's uncertainties with ``seed`` (the default), or
    the controller's own model with ``nominal``. ``physics="mujoco"``: the MuJoCo plant's description
    (``spec`` a robot description file, default the shipped ``robot.toml``), drawn with ``seed``
    unless ``nominal`` (its own nominal values, not the controller's)."""
    if physics == "mujoco":
        return load_description(spec if isinstance(spec, str | Path) else None, None if nominal else seed)
    if physics != "builtin":
        raise ValueError(f"physics must be 'builtin' or 'mujoco', got {physics!r}")
    if isinstance(spec, str | Path):
        spec = load_plant_spec(spec)
    return build_plant(params, None, spec, seed=seed, nominal=nominal)


def run(rig: Rig, seconds: float, on_tick: Callable[[Rig, TickResult], None] | None = None) -> None:
    """Step the rig for ``seconds`` of simulated time, as fast as possible (stepped mode)."""
    sim, ctl = rig.sim, rig.controller
    dt = sim.config.dt_s
    every = max(1, int(round(PHYSICS_DT_S * CONTROL_EVERY / dt)))  # 250 Hz control whatever the step
    n = int(round(seconds / dt))
    dt_ctl = dt * every
    t0 = time.perf_counter()
    for k in range(n):
        if k % every == 0:
            r = ctl.tick(dt_ctl)
            if on_tick is not None:
                on_tick(rig, r)
        sim.step()
    rig.wall_s += time.perf_counter() - t0
    rig.sim_s += seconds


def ee_reference_W(params: Params, targets: Targets) -> np.ndarray:
    """Where the end effector should be: the body reference pose plus the arm reference."""
    R = np.array(reference_rotation(targets.pitch, targets.yaw)).reshape(3, 3)
    return end_effector_W(targets.p_WB, R, params.mount.p_BD, params.mount.R_BD, targets.p_DE)


def body_axis_W(params: Params, targets: Targets, axis_D: tuple[float, float, float]) -> np.ndarray:
    """A delta-frame direction in W at the body reference attitude."""
    R = np.array(reference_rotation(targets.pitch, targets.yaw)).reshape(3, 3)
    return R @ params.mount.R_BD @ np.asarray(axis_D)


def rot_of(q: tuple[float, float, float, float]) -> np.ndarray:
    return np.array(_fast.quat_to_mat(q)).reshape(3, 3)


def write_outputs(out_dir: Path, name: str, result: dict[str, Any], fig: Any) -> tuple[Path, Path]:
    """Write ``NAME.json`` and ``NAME.png``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    jpath = out_dir / f"{name}.json"
    ppath = out_dir / f"{name}.png"
    jpath.write_text(json.dumps(json_safe(result), indent=2) + "\n")
    fig.savefig(ppath, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return jpath, ppath


def figure(nrows: int = 1, ncols: int = 1, **kw: Any) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, **kw)
