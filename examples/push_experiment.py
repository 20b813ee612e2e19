"""Reproduce the paper's push experiment through the API, on a running `pliant serve` (simulator).

    .venv/bin/pliant serve                       # prints http://127.0.0.1:8000/?token=...
    .venv/bin/python examples/push_experiment.py --url http://127.0.0.1:8000 --token TOKEN

The robot takes off, sets the arm to 200 N/m, approaches the wall the simulator places ahead, and
raises the stiffness to 290 N/m as the paper does (the mission document is the shared preset
``PRESETS["push with rising stiffness (paper)"]``). ``--experiment soft`` runs the paper's other push
instead: the softest arm (80 N/m), pushed further by the base (``PRESETS["push with the base,
softest arm (paper)"]``), where the ankle is the fold that threatens. It stops the push when the folding monitor says
*caution*: the result says the force and stiffness it stopped at, before the arm folded. With
``--stop-at critical`` it pushes on to the critical level (where the flight core's fold failsafe
retracts the arm, unless the server runs with PLIANT_FOLD_AUTO_RETRACT=false). It prints the
mission's steps and the peak force a wall sensor (the simulator's F/T) saw.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import threading
from typing import Any

from pliant import MISSION_PRESETS, Client, PliantAPIError

EXPERIMENTS = {
    "stiffness": "push with rising stiffness (paper)",
    "soft": "push with the base, softest arm (paper)",
}


def mission(stop_at: str, ramp_s: float, experiment: str = "stiffness") -> dict:
    doc = copy.deepcopy(MISSION_PRESETS[EXPERIMENTS[experiment]])
    for step in doc["steps"]:
        if step["type"] == "push":
            step["stop_at"] = stop_at
            if "stiffness_to_N_per_m" in step:
                step.update(ramp_s=ramp_s, duration_s=ramp_s + 10)
    if stop_at == "critical":
        doc["abort_on"] = "never"  # pushing to the critical level is the point
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default=os.environ.get("PLIANT_URL", "http://127.0.0.1:8000"))
    ap.add_argument("--token", default=os.environ.get("PLIANT_TOKEN"), help="API token (or PLIANT_TOKEN)")
    ap.add_argument(
        "--experiment",
        choices=list(EXPERIMENTS),
        default="stiffness",
        help="stiffness: 200 -> 290 N/m ramp (default); soft: 80 N/m, pushed by the base",
    )
    ap.add_argument("--stop-at", choices=["caution", "critical"], default="caution")
    ap.add_argument("--ramp", type=float, default=20.0, help="stiffness ramp duration, s")
    a = ap.parse_args(argv)
    if not a.token:
        print("error: give --token or set PLIANT_TOKEN (printed by `pliant serve`)", file=sys.stderr)
        return 2
    peak: dict[str, Any] = {"ft_N": 0.0, "level": "ok", "folded": ""}
    stop = threading.Event()
    with Client(a.url, a.token) as c:
        s = c.state()
        if s.sim is None or s.sim.surface is None:
            print("error: this example needs the simulator with a wall ahead (pliant serve --sim-surface-x 1.2)",
                  file=sys.stderr)  # fmt: skip
            return 2

        def watch() -> None:
            with Client(a.url, a.token) as w:
                for st in w.stream_state(rate_hz=20):
                    if stop.is_set():
                        return
                    if st.sim is None:
                        continue
                    peak["ft_N"] = max(float(peak["ft_N"]), st.sim.ft_sensor_N)
                    lvl = st.folding.level if st.folding else "ok"
                    if lvl == "critical" or (lvl == "caution" and peak["level"] == "ok"):
                        peak["level"] = lvl
                    peak["folded"] = peak["folded"] or st.sim.folded

        t = threading.Thread(target=watch, daemon=True)
        t.start()
        try:
            m = c.start_mission(mission(a.stop_at, a.ramp, a.experiment))
        except PliantAPIError as exc:
            print(f"mission refused: {exc}", file=sys.stderr)
            return 1
        print(f"mission {m.id} started")
        done = c.wait_mission(m.id, timeout_s=300)
        stop.set()
    print(f"mission {done.state}: {done.result or done.message}")
    for step in done.steps:
        print(
            f"  {step.index + 1}. {step.type}: {step.outcome}" + (f" — {step.result}" if step.result else "")
        )
    print(f"peak wall F/T force {peak['ft_N']:.2f} N; highest folding level {peak['level']}; "
          f"arm {'folded (' + peak['folded'] + ')' if peak['folded'] else 'not folded'}")  # fmt: skip
    return 0 if done.state == "done" else 1


if __name__ == "__main__":
    sys.exit(main())
