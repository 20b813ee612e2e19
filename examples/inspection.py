"""The inspection, as a researcher scripts it, on a running `pliant serve` (simulator, wall ahead):
take off to 1.2 m, pitch 10 deg, move the end effector 5 cm sideways, set 200 N/m, approach the wall,
push to 1.5 N and hold 3 s while logging force and end-effector error at 20 Hz, retract, land.

Two forms, the same task:

* ``--form mission``: one mission document (:data:`INSPECTION` below), run by the server; its
  20 Hz log comes back from ``GET /api/missions/{id}/log``;
* ``--form client``: client calls for the flight (``with c.flight(1.2):``, attitude, end-effector
  offset, stiffness), the contact steps as a two-step mission (approach, push: the server regulates
  the force at 50 Hz), and the log taken by the script itself from ``stream_state(20)``.

Both write ``DIR/inspection-FORM.csv`` (time, force estimate, simulator truth, end-effector error,
stiffness) and ``DIR/inspection-FORM.png``, and print the push's result.

    .venv/bin/pliant serve
    .venv/bin/python examples/inspection.py --token TOKEN --form mission --out out
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pliant import Client, MissionStatus, Snapshot

#: the whole inspection as one mission document (the schema ``MissionSpec``; the docs' "Missions")
INSPECTION: dict[str, Any] = {
    "name": "inspection",
    "log_rate_hz": 20,
    "steps": [
        {"type": "takeoff", "altitude_m": 1.2},
        {"type": "set_pitch", "pitch_deg": 10, "settle_s": 3},
        {"type": "ee_move", "p_m": [0.0, 0.05, 0.0], "frame": "world_offset", "mode": "arm", "tolerance_m": 0.005},
        {"type": "set_arm", "k_N_per_m": 200, "settle_s": 1},
        {"type": "approach", "speed_m_s": 0.05, "contact_N": 0.3, "margin_N": 0.15, "max_distance_m": 1.5,
         "timeout_s": 60},
        {"type": "push", "force_N": 1.5, "hold_s": 3, "tolerance_N": 0.2, "timeout_s": 60},
        {"type": "retract"},
        {"type": "land"},
    ],
}  # fmt: skip

COLUMNS = ["t_s", "phase", "contact_estimate_N", "contact_true_N", "ee_error_mm", "stiffness_N_per_m",
           "stiffness_target_N_per_m", "folding_level"]  # fmt: skip


def row_of_state(t0: float, s: Snapshot) -> dict[str, Any]:
    return {
        "t_s": round(time.monotonic() - t0, 3),
        "phase": s.mission.step_type if s.mission else s.phase,
        "contact_estimate_N": s.contact.estimate_N,
        "contact_true_N": s.sim.contact_true_N if s.sim else None,
        "ee_error_mm": s.ee_error_m * 1e3 if s.ee_error_m is not None else None,
        "stiffness_N_per_m": s.stiffness_N_per_m,
        "stiffness_target_N_per_m": s.stiffness_target_N_per_m,
        "folding_level": s.folding.level if s.folding else None,
    }


def by_mission(c: Client) -> tuple[list[dict[str, Any]], MissionStatus]:
    m = c.start_mission(INSPECTION)
    done = c.wait_mission(m.id, timeout_s=300)
    rows = [
        {
            "t_s": r.t_s,
            "phase": r.step_type,
            "contact_estimate_N": r.contact_estimate_N,
            "contact_true_N": r.contact_true_N,
            "ee_error_mm": r.ee_error_m * 1e3 if r.ee_error_m is not None else None,
            "stiffness_N_per_m": r.stiffness_N_per_m,
            "stiffness_target_N_per_m": r.stiffness_target_N_per_m,
            "folding_level": r.folding_level,
        }
        for r in c.mission_log(m.id)
    ]
    return rows, done


def by_client(c: Client) -> tuple[list[dict[str, Any]], MissionStatus]:
    rows: list[dict[str, Any]] = []
    stop = threading.Event()
    t0 = time.monotonic()

    def log() -> None:
        with Client(c.base_url, c.token, verify=c.verify) as w:
            for s in w.stream_state(rate_hz=20):
                if stop.is_set():
                    return
                rows.append(row_of_state(t0, s))

    logger = threading.Thread(target=log, daemon=True)
    logger.start()
    try:
        with c.flight(altitude_m=1.2):
            c.set_attitude(pitch_deg=10)
            c.wait_for(lambda s: abs(s.euler_deg[1] - 10) < 0.5, timeout_s=10)
            ref = c.state().ee_ref_W
            c.set_ee_target([ref[0], ref[1] + 0.05, ref[2]], mode="arm", allow_clamp=False, wait=True)
            c.set_stiffness(200)
            contact = {"name": "approach and push", "steps": [
                {"type": "approach", "speed_m_s": 0.05, "contact_N": 0.3, "margin_N": 0.15, "max_distance_m": 1.5,
                 "timeout_s": 60},
                {"type": "push", "force_N": 1.5, "hold_s": 3, "tolerance_N": 0.2, "timeout_s": 60},
                {"type": "retract"},
            ]}  # fmt: skip
            m = c.start_mission(contact)
            done = c.wait_mission(m.id, timeout_s=180)
    finally:
        stop.set()
        logger.join(5)
    return rows, done


def write(rows: list[dict[str, Any]], out: Path, form: str, result: str) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    csv_p, png_p = out / f"inspection-{form}.csv", out / f"inspection-{form}.png"
    with open(csv_p, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r["t_s"] for r in rows]
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax[0].plot(t, [r["contact_estimate_N"] for r in rows], label="estimate (servo currents)")
    if rows and rows[0]["contact_true_N"] is not None:
        ax[0].plot(t, [r["contact_true_N"] for r in rows], label="simulator truth", alpha=0.7)
    ax[0].axhspan(1.3, 1.7, color="green", alpha=0.12, label="1.5 ± 0.2 N")
    ax[0].set_ylabel("contact force (N)")
    ax[0].legend(loc="upper left")
    ax[0].set_title(f"inspection ({form}): {result}", fontsize=9)
    ax[1].plot(t, [r["ee_error_mm"] if r["ee_error_mm"] is not None else float("nan") for r in rows])
    ax[1].set_ylabel("end-effector error (mm)")
    ax[2].plot(t, [r["stiffness_N_per_m"] for r in rows], label="physical (measured height)")
    ax[2].plot(t, [r["stiffness_target_N_per_m"] for r in rows], label="target (commanded height)")
    ax[2].set_ylabel("stiffness (N/m)")
    ax[2].set_xlabel("time (s)")
    ax[2].legend(loc="upper left")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_p, dpi=110)
    plt.close(fig)
    return csv_p, png_p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default=os.environ.get("PLIANT_URL", "http://127.0.0.1:8000"))
    ap.add_argument("--token", default=os.environ.get("PLIANT_TOKEN"), help="API token (or PLIANT_TOKEN)")
    ap.add_argument("--form", choices=["mission", "client"], default="mission")
    ap.add_argument("--out", default="out", help="output directory (default ./out)")
    a = ap.parse_args(argv)
    if not a.token:
        print("error: give --token or set PLIANT_TOKEN (printed by `pliant serve`)", file=sys.stderr)
        return 2
    with Client(a.url, a.token) as c:
        rows, done = (by_mission if a.form == "mission" else by_client)(c)
    push = next((s for s in done.steps if s.type == "push"), None)
    result = push.result if push else done.message
    csv_p, png_p = write(rows, Path(a.out), a.form, result)
    print(f"{a.form}: mission {done.state}; push: {result}")
    print(f"wrote {csv_p} ({len(rows)} rows) and {png_p}")
    return 0 if done.state == "done" else 1


if __name__ == "__main__":
    sys.exit(main())
