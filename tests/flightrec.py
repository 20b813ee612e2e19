"""A simulated flight recorded as the flight core records it, faster than real time (tests, bench).

The rig (server/experiments/common.py) steps the simulator and the product's controller; every tick
at the record rate builds the snapshot the loop would build (server/snapshot.py) and hands it to a
:class:`~pliant.server.recorder.FlightRecorder`, stamped with the simulated time (from a fixed
epoch), with the commands and safety transitions a flight has. Halfway through, a wall is put in
front of the end effector and the body is pushed into it (a contact), then the wall is pushed past
the arm (a push on the body)."""

from __future__ import annotations

import time
from pathlib import Path

from pliant.control.params import Params, default_params
from pliant.hardware.sim import SimConfig, Surface
from pliant.server import messages as m
from pliant.server.controller import Targets
from pliant.server.experiments.common import make_rig, run
from pliant.server.recorder import FlightRecorder
from pliant.server.snapshot import Parts, build_snapshot

EPOCH_NS = 1_766_000_000 * 10**9
BODY = (0.0, 0.0, -1.0)


def fly_and_record(
    directory: Path, seconds: float = 60.0, record_hz: float = 50.0, params: Params | None = None
) -> tuple[FlightRecorder, list[m.Snapshot]]:
    """Fly ``seconds`` of simulated time with a push; returns the (closed) recorder and every
    snapshot it was given."""
    P = params or default_params()
    z0 = P.stiffness.height_for(200.0)
    rig = make_rig(P, SimConfig(seed=0), Targets(p_WB=BODY, p_DE=(0.0, 0.0, z0), compensate=True))
    rec = FlightRecorder(directory, stem="pliant-test", flush_s=0.5)
    rec.keep_at_head("/params", {"note": "test flight"})
    snaps: list[m.Snapshot] = []
    stats = m.LoopStats(rate_hz=250.0, ticks=0, period_mean_ms=4.0, jitter_p50_ms=0.0, jitter_p99_ms=0.0,
                        jitter_max_ms=0.0, overruns=0, tick_cost_p50_ms=0.5)  # fmt: skip
    state = {"next": 0.0, "seq": 0, "safety": "nominal", "t_push": seconds / 2}
    t_start = rig.sim.t

    def on_tick(rg, r):  # noqa: ANN001
        t = rg.sim.t - t_start
        if t >= state["t_push"] and rg.sim.config.surface is None:
            ee = rg.sim.truth().p_WE
            rg.sim.set_surface(Surface((ee[0] - 0.002, ee[1], ee[2]), (-1.0, 0.0, 0.0)))
            rec.record("/safety", {"from": "nominal", "to": "operator_hold", "reason": "test: push",
                                   "t_mono": t}, EPOCH_NS + int(t * 1e9))  # fmt: skip
            rec.record("/warning", {"text": "test: a push on the wall", "severity": "warning"},
                       EPOCH_NS + int(t * 1e9))  # fmt: skip
            rec.record("/alert", {"seq": 1, "t_wall": EPOCH_NS / 1e9 + t, "t_last": EPOCH_NS / 1e9 + t,
                                  "severity": "warning", "source": "safety", "text": "test: a push on the wall"},
                       EPOCH_NS + int(t * 1e9))  # fmt: skip
        if rg.sim.config.surface is not None:  # the push: the body target moves into the wall
            dt = t - state["t_push"]
            rg.controller.set_targets(p_WB=(BODY[0] + 0.01 * min(dt, 5.0), BODY[1], BODY[2]))
        if t + 1e-9 < state["next"]:
            return
        state["next"] += 1.0 / record_hz
        state["seq"] += 1
        truth = rg.sim.truth()
        parts = Parts(
            seq=state["seq"], mono_time=t, wall_time=EPOCH_NS / 1e9 + t, loop=stats,
            safety=m.SafetyView(state="nominal", reason=""),
            teleop=m.TeleopView(active=False, deadman_tripped=False),
            control=m.ControlView(holder=0, label="", since=None, sessions=0),
            operator_link=m.LinkView(up=True, age_s=0.0, restarts=0),
            sim_truth=truth, sim_surface=rg.sim.config.surface, energy_used_Wh=rg.sim.energy_Wh,
        )  # fmt: skip
        snap = build_snapshot(r, rg.controller.targets, P, parts)
        snaps.append(snap)
        rec.record("/state", snap, EPOCH_NS + int(t * 1e9))

    rec.record("/command", {"name": "ArmTarget", "command": {"id": 1, "p_DE_m": [0.0, 0.0, z0]}, "ok": True,
                            "status": 200, "message": "", "warnings": [], "applied": {}, "superseded": False},
               EPOCH_NS)  # fmt: skip
    run(rig, seconds, on_tick)
    rec.close()
    return rec, snaps


if __name__ == "__main__":
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        rec, snaps = fly_and_record(Path(d), float(sys.argv[1]) if len(sys.argv) > 1 else 60.0)
        size = sum(p.stat().st_size for p in rec.paths)
        mins = (snaps[-1].t_s - snaps[0].t_s) / 60
        print(f"{len(snaps)} states, {size / 1e6:.2f} MB, {size / 1e6 / mins:.2f} MB/min, "
              f"wall {time.perf_counter() - t0:.1f} s")  # fmt: skip
