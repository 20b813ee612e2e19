"""End-effector compensation in gusts (paper Sec. V-A, Fig. pos_tracking_errors).

A constant end-effector reference is held in gusty air, first with the arm fixed at its reference (the
body alone tracks), then, in the same flight, with active compensation: the product's controller
runs the exact coupling law and the IK, and the simulated servos (delay, rate limit, lag,
quantisation) move the arm. The error is the true end-effector position minus its reference.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pliant.control.params import Params
from pliant.hardware.sim import SimConfig
from pliant.server.controller import Targets
from pliant.server.experiments.common import ee_reference_W, figure, make_rig, run

DEFAULT_GUST_M_S = 1.0
SAMPLE_EVERY_TICKS = 5  # 50 Hz samples of the error


def compensation(
    params: Params,
    seed: int = 0,
    gust: float = DEFAULT_GUST_M_S,
    duration: float = 60.0,
    settle_s: float = 5.0,
) -> tuple[dict[str, Any], Any]:
    targets = Targets(p_WB=(0.0, 0.0, -1.0), p_DE=(0.0, 0.0, 0.1375), compensate=False)
    rig = make_rig(params, SimConfig(seed=seed, gust_m_s=gust), targets)
    ee_ref = ee_reference_W(params, targets)
    samples: dict[str, list[float]] = {"fixed": [], "compensated": []}
    times: dict[str, list[float]] = {"fixed": [], "compensated": []}
    clamped = {"fixed": 0, "compensated": 0}
    n = [0]

    def recorder(mode: str):  # noqa: ANN202
        def rec(rig_, r) -> None:  # noqa: ANN001
            n[0] += 1
            if r.out is not None and r.out.arm_clamped:
                clamped[mode] += 1
            if n[0] % SAMPLE_EVERY_TICKS:
                return
            tr = rig_.sim.truth()
            samples[mode].append(float(np.linalg.norm(np.asarray(tr.p_WE) - ee_ref)))
            times[mode].append(tr.t_s)

        return rec

    run(rig, settle_s)
    run(rig, duration, recorder("fixed"))
    rig.controller.set_targets(compensate=True)
    run(rig, 1.0)  # the arm moves into compensation
    run(rig, duration, recorder("compensated"))
    f = np.array(samples["fixed"])
    c = np.array(samples["compensated"])

    def iqr(x: np.ndarray) -> float:
        q75, q25 = np.percentile(x, [75, 25])
        return float(q75 - q25)

    ticks = duration / 0.004
    res = {
        "gust_m_s": gust,
        "duration_s": duration,
        "seed": seed,
        "median_error_fixed_m": float(np.median(f)),
        "median_error_compensated_m": float(np.median(c)),
        "iqr_fixed_m": iqr(f),
        "iqr_compensated_m": iqr(c),
        "ratio_median": float(np.median(c) / np.median(f)),
        "ratio_iqr": iqr(c) / iqr(f),
        "p95_fixed_m": float(np.percentile(f, 95)),
        "p95_compensated_m": float(np.percentile(c, 95)),
        "arm_clamped_fraction": clamped["compensated"] / ticks,
        "real_time_factor": rig.real_time_factor,
        "paper": {"median_error_fixed_m": 0.05, "median_error_compensated_m": 0.02},
    }
    fig, (a1, a2) = figure(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1, 1.6]})
    bins = np.linspace(0, max(f.max(), c.max()) * 100, 50)
    a1.hist(f * 100, bins=bins, alpha=0.6, label=f"arm fixed (median {np.median(f) * 100:.1f} cm)")
    a1.hist(c * 100, bins=bins, alpha=0.6, label=f"compensated (median {np.median(c) * 100:.1f} cm)")
    a1.set_xlabel("end-effector position error (cm)")
    a1.set_ylabel("samples")
    a1.set_title(f"Gusts {gust:.1f} m/s RMS, seed {seed}")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.plot(times["fixed"], f * 100, lw=0.8, label="arm fixed")
    a2.plot(times["compensated"], c * 100, lw=0.8, label="active compensation")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("end-effector error (cm)")
    a2.set_title(f"median ratio {res['ratio_median']:.2f}, IQR ratio {res['ratio_iqr']:.2f}")
    a2.legend()
    a2.grid(alpha=0.3)
    return res, fig
