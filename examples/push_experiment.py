"""Reproduce the paper's push experiment through the API, on a running `pliant serve` (simulator).

    .venv/bin/pliant serve                       # prints http://127.0.0.1:8000/?token=...
    .venv/bin/python examples/push_experiment.py --url http://127.0.0.1:8000 --token TOKEN

The robot takes off, sets the arm to 200 N/m, approaches the wall the simulator places ahead, and
raises the stiffness to 290 N/m as the paper does. With the default ``--abort-on critical`` the
folding monitor aborts the mission into a retract *before* the arm folds; ``--abort-on never``
lets it fold, as the paper's arm did (knee folding near 4 N), if the server runs with
PLIANT_FOLD_AUTO_RETRACT=false (otherwise its failsafe retracts first). It prints the force summary.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

from pliant import Client, PliantAPIError


def mission(abort_on: str, ramp_s: float) -> dict:
    return {
        "name": "push-stiff (paper)",
        "abort_on": abort_on,
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_arm", "k_N_per_m": 200, "settle_s": 1.0},
            {"type": "approach", "speed_m_s": 0.1, "contact_N": 0.3, "max_distance_m": 1.5, "timeout_s": 40},
            {"type": "push", "stiffness_to_N_per_m": 290, "ramp_s": ramp_s, "duration_s": ramp_s + 3},
            {"type": "retract"},
            {"type": "land", "timeout_s": 30},
        ],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default=os.environ.get("PLIANT_URL", "http://127.0.0.1:8000"))
    ap.add_argument("--token", default=os.environ.get("PLIANT_TOKEN"), help="API token (or PLIANT_TOKEN)")
    ap.add_argument("--abort-on", choices=["critical", "caution", "never"], default="critical")
    ap.add_argument("--ramp", type=float, default=20.0, help="stiffness ramp duration, s")
    a = ap.parse_args(argv)
    if not a.token:
        print("error: give --token or set PLIANT_TOKEN (printed by `pliant serve`)", file=sys.stderr)
        return 2
    peak = {"force_N": 0.0, "level": "ok", "folded": ""}
    stop = threading.Event()
    with Client(a.url, a.token) as c:
        s = c.state()
        if s["sim"] is None or s["sim"]["surface"] is None:
            print(
                "error: this example needs the simulator with a wall ahead (pliant serve --sim-surface-x 1.2)",
                file=sys.stderr,
            )
            return 2

        def watch() -> None:
            with Client(a.url, a.token) as w:
                while not stop.is_set():
                    st = w.state()
                    f = st["folding"] or {}
                    peak["force_N"] = max(peak["force_N"], st["sim"]["ft_force_N"])
                    if f.get("level") in ("caution", "critical") and peak["level"] != "critical":
                        peak["level"] = f["level"]
                    if st["sim"]["folded"]:
                        peak["folded"] = st["sim"]["folded"]
                    time.sleep(0.05)

        t = threading.Thread(target=watch, daemon=True)
        t.start()
        try:
            m = c.start_mission(mission(a.abort_on, a.ramp))
        except PliantAPIError as exc:
            print(f"mission refused: {exc}", file=sys.stderr)
            return 1
        print(f"mission {m['id']} started")
        done = c.wait_mission(m["id"], timeout_s=180)
        stop.set()
        t.join()
    print(f"mission {done['state']}: {done['message']}")
    for line in done["log"]:
        print(f"  {line}")
    print(
        f"peak F/T force {peak['force_N']:.2f} N; highest folding level {peak['level']}; "
        f"arm {'folded (' + peak['folded'] + ')' if peak['folded'] else 'not folded'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
