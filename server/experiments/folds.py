"""The fold test: ``pliant experiment fold-map``.

The arm is pushed to its fold on a wall at every node of a grid of heights (the characterised range,
80-195 mm) and push directions (along the arm and off it, the wall turned about the vertical), on
``--runs`` drawn plants: the body advances at ``--push-speed`` (1 cm/s) with the arm held at the
node's height, as :func:`pliant.server.experiments.contact.push_soft` does. Each fold gives a row:
the fold force (the wall's force sensor, the truth), the mode (knee or ankle), the configuration at
the fold (the monitor's height, the load's direction off the arm's axis), the monitor's belief there
and its caution and critical lead times. The rows are the fold-test data ``pliant params
fit-folding`` identifies the monitor's law from (the CSV's format: docs/folding.md).
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import math
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from pliant.control.delta import DeltaGeometry
from pliant.control.folding import assess_tuple
from pliant.control.params import Params
from pliant.server.experiments.common import figure, plant_for

DEFAULT_HEIGHTS_MM = (80.0, 118.0, 157.0, 195.0)
DEFAULT_DIRECTIONS_DEG = (-30.0, 0.0, 30.0)
#: Columns of the fold-map CSV; ``pliant params fit-folding`` needs the first four (docs/folding.md).
CSV_COLUMNS = (
    "height_mm",
    "direction_deg",
    "fold_force_N",
    "mode",
    "plant",
    "seed",
    "fold_height_mm",
    "load_direction_deg",
    "monitor_fold_force_N",
    "monitor_load_at_fold_N",
    "caution_lead_s",
    "critical_lead_s",
    "fold_time_s",
    "unmeasured_at_fold",
)


def belief_N(params: Params, z: float, direction_rad: float) -> float:
    """The monitor's fold force (N) for a load ``direction_rad`` off the arm's axis at height ``z``:
    the force along that direction at which its margin reaches 0 (its formula law or its identified
    one, whichever the parameter file holds)."""
    f = (0.0, math.sin(direction_rad), -math.cos(direction_rad))
    g: DeltaGeometry = params.delta
    s = assess_tuple((0.0, 0.0, z), f, None, g, params.stiffness, params.folding, with_reason=False)
    return min(s.knee_force_N, s.ankle_force_N) / max(s.load_N, 1e-12)


def _fold_job(job: tuple[Any, ...]) -> dict[str, Any]:
    from pliant.server.experiments.contact import push_soft

    params, seed, h_mm, d_deg, push_m_s, duration, physics, spec, nominal, retract = job
    plant = plant_for(params, seed, nominal, spec, physics)
    res, fig = push_soft(
        params,
        seed,
        duration,
        push_m_s,
        plant=plant,
        height_mm=h_mm,
        direction_deg=d_deg,
        retract=retract,
        after_fold_s=0.2,
        settle_s=1.5,  # the rig starts in hover at its target: 1.5 s settles it
        contact_settle_s=1.0,
        preload_mm=-5.0,  # a 5 mm gap (beyond the plants' reach errors): the push makes the contact
    )
    import matplotlib.pyplot as plt

    plt.close(fig)
    return {
        "height_mm": h_mm,
        "direction_deg": d_deg,
        "seed": seed,
        "plant": physics,
        "fold_force_N": res["actual_fold_force_N"],
        "mode": res["fold_mode"],
        "fold_height_mm": res["fold_height_mm"],
        "load_direction_deg": res["load_direction_deg"],
        "monitor_fold_force_N": res["monitor_fold_force_N"],
        "monitor_load_at_fold_N": res["monitor_load_at_fold_N"],
        "caution_lead_s": res["warning_lead_s"],
        "critical_lead_s": res["critical_lead_s"],
        "fold_time_s": res["fold_time_s"],
        "peak_force_N": res["peak_force_N"],
        "unmeasured_at_fold": res["unmeasured_at_fold"],
        "retract": retract,
        "retract_time_s": res["retract_time_s"],
        "fold_prevented": res["fold_prevented"],
        "real_time_factor": res["real_time_factor"],
    }


def fold_map(
    params: Params,
    seed: int = 0,
    runs: int = 2,
    heights_mm: tuple[float, ...] = DEFAULT_HEIGHTS_MM,
    directions_deg: tuple[float, ...] = DEFAULT_DIRECTIONS_DEG,
    push_m_s: float = 0.01,
    duration: float = 40.0,
    physics: str = "builtin",
    spec: Any = None,
    nominal: bool = False,
    retract: bool = False,
    jobs: int = 0,
) -> tuple[dict[str, Any], Any]:
    """Push to the fold at every (height, direction) on plants ``seed .. seed + runs - 1``; returns
    the rows with their summary (JSON-ready, the CSV under ``_csv``) and the figure."""
    from pliant.server.experiments.contact import configuration_height
    from pliant.server.experiments.runs import _context

    if runs < 1:
        raise ValueError("fold-map needs at least one plant (--runs >= 1)")
    for h in heights_mm:
        configuration_height(params, h)  # a clear error for a height outside the range
    if not push_m_s > 0.0:
        raise ValueError(f"push speed must be positive, got {push_m_s} m/s")
    seeds = [seed + i for i in range(runs)]
    tasks = [
        (params, s, float(h), float(d), push_m_s, duration, physics, spec, nominal, retract)
        for s in seeds
        for h in heights_mm
        for d in directions_deg
    ]
    n_jobs = int(jobs or 0) or min(len(tasks), os.cpu_count() or 1)
    if n_jobs == 1:
        rows = [_fold_job(t) for t in tasks]
    else:
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=_context()) as ex:
            rows = list(ex.map(_fold_job, tasks, chunksize=1))
    date = _dt.date.today().isoformat()
    summary = summarise(rows, retract)
    res: dict[str, Any] = {
        "heights_mm": list(heights_mm),
        "directions_deg": list(directions_deg),
        "seeds": seeds,
        "push_m_s": push_m_s,
        "physics": physics,
        "fold_retract": retract,
        "law": "identified ([folding_law])" if params.folding.law is not None else "formula ([folding])",
        "law_source": params.folding.law.source if params.folding.law is not None else None,
        "date": date,
        "jobs": n_jobs,
        **summary,
        "rows": rows,
    }
    res["_csv"] = to_csv(
        rows, f"pliant experiment fold-map, {physics} plant, seeds {seeds[0]}..{seeds[-1]}", date
    )
    return res, _figure(params, res)


def summarise(rows: list[dict[str, Any]], retract: bool = False) -> dict[str, Any]:
    """The lead-time contract over the rows: the share of folds warned critical >= 0.3 s and caution
    >= 1 s ahead, per node and overall; with the retract, the share of pushes it kept from folding."""
    folds = [r for r in rows if r["mode"]]
    ok = [r for r in folds if (r["critical_lead_s"] or -1.0) >= 0.3 and (r["caution_lead_s"] or -1.0) >= 1.0]
    nodes: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for r in rows:
        nodes.setdefault((r["height_mm"], r["direction_deg"]), []).append(r)
    per_node = []
    for (h, d), rs in sorted(nodes.items()):
        fs = [r for r in rs if r["mode"]]
        good = [r for r in fs if (r["critical_lead_s"] or -1) >= 0.3 and (r["caution_lead_s"] or -1) >= 1.0]
        forces = [r["fold_force_N"] for r in fs]
        crit = [r["critical_lead_s"] for r in fs if r["critical_lead_s"] is not None]
        per_node.append(
            {
                "height_mm": h,
                "direction_deg": d,
                "pushes": len(rs),
                "folds": len(fs),
                "knee": sum(1 for r in fs if r["mode"] == "knee"),
                "fold_force_median_N": float(np.median(forces)) if forces else None,
                "fold_force_min_N": float(min(forces)) if forces else None,
                "fold_force_max_N": float(max(forces)) if forces else None,
                "warned_share": len(good) / len(fs) if fs else None,
                "critical_lead_min_s": float(min(crit)) if crit else None,
                "prevented": sum(1 for r in rs if r.get("fold_prevented")),
            }
        )
    out: dict[str, Any] = {
        "pushes": len(rows),
        "folds": len(folds),
        "warned_in_time": len(ok),
        "warned_share": len(ok) / len(folds) if folds else None,
        "missed_critical": sum(1 for r in folds if r["critical_lead_s"] is None),
        "per_node": per_node,
    }
    if retract:
        prevented = sum(1 for r in rows if r.get("fold_prevented"))
        out["prevented"] = prevented
        out["prevented_share"] = prevented / len(rows) if rows else None
    return out


def to_csv(rows: list[dict[str, Any]], source: str, date: str) -> str:
    """The rows as the fold-test CSV (docs/folding.md): ``# source:`` and ``# date:`` comments,
    then a header and one row per push (a push that did not fold has an empty force and mode)."""
    buf = io.StringIO()
    buf.write(f"# source: {source}\n# date: {date}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow(
            [
                "" if r.get(c) is None else (f"{r[c]:.6g}" if isinstance(r[c], float) else r[c])
                for c in CSV_COLUMNS
            ]
        )
    return buf.getvalue()


def _figure(params: Params, res: dict[str, Any]) -> Any:
    rows = res["rows"]
    dirs = sorted({abs(d) for d in res["directions_deg"]})
    fig, (a1, a2) = figure(1, 2, figsize=(13, 4.8))
    cmap = __import__("matplotlib").colormaps["viridis"]
    zz = np.linspace(min(res["heights_mm"]) - 5, max(res["heights_mm"]) + 5, 120)
    for i, d in enumerate(dirs):
        col = cmap(i / max(len(dirs) - 1, 1))
        for mode, mk in (("knee", "^"), ("ankle", "o")):
            rs = [r for r in rows if r["mode"] == mode and abs(r["direction_deg"]) == d]
            if rs:
                jitter = np.sign([r["direction_deg"] for r in rs]) * 1.2
                a1.plot(
                    np.array([r["height_mm"] for r in rs]) + jitter,
                    [r["fold_force_N"] for r in rs],
                    mk,
                    color=col,
                    ms=4,
                    alpha=0.6,
                    label=f"{mode} fold, {d:.0f} deg"
                    if mode == "knee"
                    or not any(r["mode"] == "knee" and abs(r["direction_deg"]) == d for r in rows)
                    else f"ankle, {d:.0f} deg",
                )
        a1.plot(
            zz,
            [belief_N(params, z / 1000.0, math.radians(d)) for z in zz],
            "--",
            color=col,
            lw=1.3,
            label=f"monitor's belief, {d:.0f} deg",
        )
    a1.set_xlabel("arm height (mm); markers offset by the direction's sign")
    a1.set_ylabel("fold force (N)")
    a1.set_title(f"Fold forces of {len(res['seeds'])} plants ({res['physics']}) and the monitor's law")
    a1.legend(fontsize=7, ncol=2)
    a1.grid(alpha=0.3)
    for key, col, lab, need in (
        ("caution_lead_s", "orange", "caution", 1.0),
        ("critical_lead_s", "red", "critical", 0.3),
    ):
        xs = [r["height_mm"] + r["direction_deg"] / 15.0 for r in rows if r["mode"]]
        ys = [r[key] if r[key] is not None else -0.5 for r in rows if r["mode"]]
        a2.plot(xs, ys, ".", color=col, alpha=0.6, label=f"{lab} lead (missed: -0.5)")
        a2.axhline(need, color=col, ls=":", lw=1)
    a2.set_xlabel("arm height (mm), offset by direction")
    a2.set_ylabel("lead time before the fold (s)")
    share = res["warned_share"]
    a2.set_title(
        f"{res['warned_in_time']} of {res['folds']} folds warned in time"
        + (f" ({100 * share:.0f} %)" if share is not None else "")
        + f"; law: {res['law']}"
    )
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def payload_fold(
    params: Params,
    seed: int = 0,
    payload_kg: float = 0.5,
    ramp_s: float = 5.0,
    height_mm: float | None = None,
    plant: Any = None,
    hover_s: float = 2.0,
    after_s: float = 2.0,
) -> tuple[dict[str, Any], Any]:
    """A payload taken up in free flight: hovering with the arm at ``height_mm`` (default: where the
    rig starts), the load at the end effector grows to ``payload_kg`` over ``ramp_s`` (a container
    filling, a grasped object lifted off its support). Does the monitor warn critical before the
    plant's arm folds under it?"""
    from pliant.hardware.sim import SimConfig
    from pliant.server.controller import Targets
    from pliant.server.experiments.common import make_rig, run
    from pliant.server.experiments.contact import configuration_height

    if not (math.isfinite(payload_kg) and payload_kg > 0.0) or not ramp_s > 0.0:
        raise ValueError("payload_kg and ramp_s must be positive")
    z = configuration_height(params, height_mm) if height_mm is not None else None
    targets = Targets(p_WB=(0.0, 0.0, -1.0), compensate=False)
    if z is not None:
        targets = Targets(p_WB=(0.0, 0.0, -1.0), p_DE=(0.0, 0.0, z), compensate=False)
    rig = make_rig(params, SimConfig(seed=seed), targets, plant)
    run(rig, hover_s)
    t0 = rig.sim.t
    log: dict[str, list[Any]] = {"t": [], "m": [], "level": [], "load": [], "unmeasured": [], "ratio": []}

    def rec(rig_, r) -> None:  # noqa: ANN001
        t = rig_.sim.t - t0
        m = payload_kg * min(max(t / ramp_s, 0.0), 1.0)
        rig_.sim.attach_payload(m)
        f = r.out.folding if r.out is not None else None
        log["t"].append(t)
        log["m"].append(m)
        log["level"].append(f.level if f else "ok")
        log["load"].append(f.load_N if f else 0.0)
        log["unmeasured"].append(bool(f and f.unmeasured))
        log["ratio"].append(float(getattr(rig_.sim, "fold_ratio", 0.0)))

    t = 0.0
    while t < ramp_s + after_s:
        run(rig, 0.25, rec)
        t += 0.25
        if rig.sim.folded and t > (rig.sim.fold_time - t0) + 0.5:
            break
    sim = rig.sim
    fold_t = (sim.fold_time - t0) if sim.fold_time is not None else None
    ts = np.array(log["t"])
    crit = [x for x, lv in zip(ts, log["level"], strict=True) if lv == "critical"]
    first_crit = float(crit[0]) if crit else None
    m_at = (lambda x: float(np.interp(x, ts, log["m"]))) if ts.size else (lambda x: math.nan)
    res = {
        "payload_kg": payload_kg,
        "ramp_s": ramp_s,
        "fold_mode": sim.folded or None,
        "fold_time_s": fold_t,
        "payload_at_fold_kg": m_at(fold_t) if fold_t is not None else None,
        "first_critical_time_s": first_crit,
        "payload_at_critical_kg": m_at(first_crit) if first_crit is not None else None,
        "critical_lead_s": (fold_t - first_crit) if (fold_t is not None and first_crit is not None) else None,
        "warned_before_fold": first_crit is not None and (fold_t is None or first_crit < fold_t),
        "unmeasured_at_critical": bool(log["unmeasured"][crit and log["t"].index(crit[0]) or 0])
        if crit
        else None,
        "peak_fold_ratio": float(max(log["ratio"])) if log["ratio"] else 0.0,
    }
    fig, ax = figure(figsize=(8, 4))
    ax.plot(ts, log["load"], label="monitor's load (N)")
    ax.plot(ts, np.array(log["m"]) * params.vehicle.gravity, "--", label="payload weight (N)")
    ax2 = ax.twinx()
    ax2.plot(ts, log["ratio"], color="C3", lw=0.8, label="plant's fold ratio")
    ax2.set_ylabel("plant's crease load / capacity", color="C3")
    if fold_t is not None:
        ax.axvline(fold_t, color="k", ls="--", label=f"{sim.folded} fold")
    if first_crit is not None:
        ax.axvline(first_crit, color="red", ls=":", label="critical")
    ax.set_xlabel("time since the payload began to load (s)")
    ax.set_title(f"payload to {payload_kg:.2f} kg over {ramp_s:.0f} s in hover")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    return res, fig
