"""End-effector compensation in gusts (paper Sec. V-A, Fig. pos_tracking_errors).

A constant end-effector reference is held in gusty air, first with the arm fixed at its reference (the
body alone tracks), then, in the same flight, with active compensation: the product's controller
runs the exact coupling law and the IK, and the plant's servos (its delay, rate limit, lag, zero
offsets, quantisation) move the plant's arm. Two errors are recorded: the truth (the plant's end
effector minus its reference) and the paper's way of measuring it, the motion-capture pose plus the
forward kinematics of the measured joint angles through the nominal model (what the robot believes).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pliant.control import _fast
from pliant.control.coupling import end_effector_tuple
from pliant.control.params import Params
from pliant.hardware.sim import SimConfig
from pliant.server.controller import Targets
from pliant.server.experiments.common import PlantLike, ee_reference_W, figure, make_rig, run

DEFAULT_GUST_M_S = 1.0
SAMPLE_EVERY_TICKS = 5  # 50 Hz samples of the error


def _iqr(x: np.ndarray) -> float:
    q75, q25 = np.percentile(x, [75, 25])
    return float(q75 - q25)


def compensation_samples(
    params: Params,
    seed: int = 0,
    gust: float = DEFAULT_GUST_M_S,
    duration: float = 60.0,
    settle_s: float = 5.0,
    plant: PlantLike | None = None,
) -> dict[str, Any]:
    """Run the flight; returns the error samples (truth and paper-way, fixed and compensated)."""
    targets = Targets(p_WB=(0.0, 0.0, -1.0), p_DE=(0.0, 0.0, 0.1375), compensate=False)
    rig = make_rig(params, SimConfig(seed=seed, gust_m_s=gust), targets, plant)
    ee_ref = ee_reference_W(params, targets)
    mount = params.mount
    out: dict[str, Any] = {
        k: []
        for k in ("fixed", "compensated", "fixed_paper", "compensated_paper", "t_fixed", "t_compensated")
    }
    clamped = {"fixed": 0, "compensated": 0}
    n = [0]

    def recorder(mode: str):  # noqa: ANN202
        # Every tick counts the clamps; every 5th samples the errors (plain floats: this runs 12 500
        # times a flight and was a sixth of the experiment's time in numpy).
        ref = (float(ee_ref[0]), float(ee_ref[1]), float(ee_ref[2]))
        p_BD, R_BD = mount.p_BD_t, mount.R_BD_t
        errs, errs_paper, ts = out[mode], out[mode + "_paper"], out["t_" + mode]

        def rec(rig_, r) -> None:  # noqa: ANN001
            n[0] += 1
            o = r.out
            if o is not None and o.arm_clamped:
                clamped[mode] += 1
            if n[0] % SAMPLE_EVERY_TICKS:
                return
            tr = rig_.sim.truth()
            errs.append(math.dist(tr.p_WE, ref))
            ts.append(tr.t_s)
            # The paper's measurement: the estimate plus the FK of the measured angles (nominal model).
            if o is not None and o.p_DE_meas is not None:
                vs = r.vehicle
                e_est = end_effector_tuple(vs.p_WB, _fast.quat_to_mat(vs.q_WB), p_BD, R_BD, o.p_DE_meas)  # type: ignore[arg-type]
                errs_paper.append(math.dist(e_est, ref))

        return rec

    run(rig, settle_s)
    run(rig, duration, recorder("fixed"))
    rig.controller.set_targets(compensate=True)
    run(rig, 1.0)  # the arm moves into compensation
    run(rig, duration, recorder("compensated"))
    out["clamped_fraction"] = clamped["compensated"] / (duration / 0.004)
    out["real_time_factor"] = rig.real_time_factor
    out["sim_s"] = rig.sim_s
    out["wall_s"] = rig.wall_s
    return out


def summarise(s: dict[str, Any], gust: float, duration: float, seed: int) -> dict[str, Any]:
    f = np.array(s["fixed"])
    c = np.array(s["compensated"])
    fp = np.array(s["fixed_paper"])
    cp = np.array(s["compensated_paper"])
    return {
        "gust_m_s": gust,
        "duration_s": duration,
        "seed": seed,
        "median_error_fixed_m": float(np.median(f)),
        "median_error_compensated_m": float(np.median(c)),
        "iqr_fixed_m": _iqr(f),
        "iqr_compensated_m": _iqr(c),
        "ratio_median": float(np.median(c) / np.median(f)),
        "ratio_iqr": _iqr(c) / _iqr(f),
        "p95_fixed_m": float(np.percentile(f, 95)),
        "p95_compensated_m": float(np.percentile(c, 95)),
        "paper_way": {
            "median_error_fixed_m": float(np.median(fp)),
            "median_error_compensated_m": float(np.median(cp)),
            "iqr_fixed_m": _iqr(fp),
            "iqr_compensated_m": _iqr(cp),
        },
        "arm_clamped_fraction": s["clamped_fraction"],
        "real_time_factor": s["real_time_factor"],
        "paper": {"median_error_fixed_m": 0.05, "median_error_compensated_m": 0.02},
    }


def compensation(
    params: Params,
    seed: int = 0,
    gust: float = DEFAULT_GUST_M_S,
    duration: float = 60.0,
    settle_s: float = 5.0,
    plant: PlantLike | None = None,
    gust_levels: tuple[float, ...] = (),
    gust_level_duration: float = 20.0,
) -> tuple[dict[str, Any], Any]:
    s = compensation_samples(params, seed, gust, duration, settle_s, plant)
    res = summarise(s, gust, duration, seed)
    res["samples"] = {k: s[k] for k in ("fixed", "compensated", "fixed_paper", "compensated_paper")}
    if gust_levels:
        res["by_gust"] = [
            {
                k: v
                for k, v in summarise(
                    compensation_samples(params, seed, g, gust_level_duration, settle_s, plant),
                    g,
                    gust_level_duration,
                    seed,
                ).items()
                if k in ("gust_m_s", "median_error_fixed_m", "median_error_compensated_m", "ratio_median")
            }
            for g in gust_levels
        ]
    fig = single_figure(res, s)
    return res, fig


def single_figure(res: dict[str, Any], s: dict[str, Any]) -> Any:
    f = np.array(s["fixed"])
    c = np.array(s["compensated"])
    fig, (a1, a2) = figure(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1, 1.6]})
    bins = np.linspace(0, max(f.max(), c.max()) * 100, 50)
    a1.hist(f * 100, bins=bins, alpha=0.6, label=f"arm fixed (median {np.median(f) * 100:.1f} cm)")
    a1.hist(c * 100, bins=bins, alpha=0.6, label=f"compensated (median {np.median(c) * 100:.1f} cm)")
    pw = res["paper_way"]
    a1.axvline(100 * pw["median_error_compensated_m"], color="C1", ls=":", label="compensated, as measured")
    a1.set_xlabel("end-effector position error (cm)")
    a1.set_ylabel("samples")
    a1.set_title(f"Gusts {res['gust_m_s']:.1f} m/s RMS, seed {res['seed']}")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(s["t_fixed"], f * 100, lw=0.8, label="arm fixed")
    a2.plot(s["t_compensated"], c * 100, lw=0.8, label="active compensation")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("end-effector error (cm)")
    a2.set_title(f"median ratio {res['ratio_median']:.2f}, IQR ratio {res['ratio_iqr']:.2f}")
    a2.legend()
    a2.grid(alpha=0.3)
    return fig


def pooled(per_run: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled samples of many runs: the distribution over the plant's uncertainty."""
    out: dict[str, Any] = {}
    for key in ("fixed", "compensated", "fixed_paper", "compensated_paper"):
        x = np.concatenate([np.asarray(r["samples"][key]) for r in per_run])
        out[key] = x
    f, c = out["fixed"], out["compensated"]
    return {
        "fixed_median_m": float(np.median(f)),
        "compensated_median_m": float(np.median(c)),
        "fixed_iqr_m": _iqr(f),
        "compensated_iqr_m": _iqr(c),
        "ratio_median": float(np.median(c) / np.median(f)),
        "ratio_iqr": _iqr(c) / _iqr(f),
        "paper_way_fixed_median_m": float(np.median(out["fixed_paper"])),
        "paper_way_compensated_median_m": float(np.median(out["compensated_paper"])),
        "_arrays": out,
    }
