"""What the MuJoCo plant costs against the built-in one, side by side in one run.

1. Stepped: the product's controller (250 Hz) on each plant (1 kHz physics), hovering at 1 m, as fast
   as it goes: the real-time factor of plant + controller in one process.
2. Served: ``pliant serve --physics X`` hovering at 1 m, paced in real time: the flight core's CPU
   use (user + system time of its process over a window of wall time), the simulated time over the
   same window (the real-time factor the pacing keeps: 1.0 when the plant keeps up) and the loop's
   statistics (rate, overruns, tick cost).

``python -m bench.physics [--seconds 20] [--port 18810]``. The fold retract is off on both servers: on
the MuJoCo plant the end of the take-off trips it (tests/integration/test_mujoco_serve.py).
"""

from __future__ import annotations

import argparse
import os
import time

from bench.serve import ServeProcess


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stepped(seconds: float) -> dict[str, float]:
    from pliant.control.params import default_params
    from pliant.hardware.sim import SimConfig
    from pliant.hardware.sim.mjcf import load_description
    from pliant.server.controller import Targets
    from pliant.server.experiments.common import make_rig, run

    P = default_params()
    out = {}
    for physics in ("builtin", "mujoco"):
        targets = Targets(p_WB=(0.0, 0.0, -1.0), p_DE=(0.0, 0.0, 0.14), compensate=True)
        plant = load_description() if physics == "mujoco" else None
        rig = make_rig(P, SimConfig(seed=0), targets, plant)
        run(rig, 0.5)  # warm up (imports, the first compile)
        rig.wall_s = rig.sim_s = 0.0
        run(rig, seconds)
        out[physics] = rig.real_time_factor
    return out


def served(physics: str, seconds: float, port: int) -> dict[str, float]:
    env = {"PLIANT_PHYSICS": physics, "PLIANT_UI": "false", "PLIANT_FOLD_AUTO_RETRACT": "false"}
    srv = ServeProcess(token="bench-physics-token", env=env, args=["--teleop-port", "-1"])
    srv.port = port
    with srv:
        with srv.client() as c:
            assert c.post("/api/vehicle/arm").status_code == 200
            assert c.post("/api/vehicle/takeoff", json={"altitude_m": 1.0}).status_code == 200
            srv.wait_state(lambda s: s["phase"] == "flying" and abs(s["p_WB"][2] + 1.0) < 0.05, 120.0)
            s0 = c.get("/api/state").json()
            c0, w0 = _cpu_s(srv.core_pid), time.monotonic()
            time.sleep(seconds)
            s1 = c.get("/api/state").json()
            c1, w1 = _cpu_s(srv.core_pid), time.monotonic()
            c.post("/api/vehicle/land")
    wall = w1 - w0
    return {
        "core_cpu_pct": 100.0 * (c1 - c0) / wall,
        "sim_per_wall": (s1["t_s"] - s0["t_s"]) / wall,
        "loop_rate_hz": s1["loop"]["rate_hz"],
        "overruns": s1["loop"]["overruns"] - s0["loop"]["overruns"],
        "tick_cost_p50_ms": s1["loop"]["tick_cost_p50_ms"],
        "hover_err_cm": 100.0 * abs(s1["p_WB"][2] + 1.0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--port", type=int, default=18810)
    a = ap.parse_args()
    rtf = stepped(a.seconds)
    print(f"stepped, controller + plant, hover {a.seconds:g} s: real-time factor "
          f"builtin {rtf['builtin']:.1f}x, mujoco {rtf['mujoco']:.1f}x")  # fmt: skip
    rows = {p: served(p, a.seconds, a.port) for p in ("builtin", "mujoco")}
    print(f"served, hover {a.seconds:g} s       builtin    mujoco")
    for k in rows["builtin"]:
        print(f"  {k:<22} {rows['builtin'][k]:>8.2f}  {rows['mujoco'][k]:>8.2f}")


if __name__ == "__main__":
    main()
