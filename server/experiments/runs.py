"""Distributions, not single runs: ``pliant experiment NAME --runs N``.

Run ``i`` uses seed ``seed + i`` for everything random in it, the plant included: each run flies a
different plant drawn over the plant file's uncertainties (``--nominal``: the controller's own model
every time, only the noise changes). The runs go to worker processes (``--jobs``, default one per
core), so both cores of the machine work. The result reports, per metric of the experiment, the
median, the interquartile range and the worst run (with its seed), and the PNG shows their
histograms (the compensation experiment: the pooled error CDFs, the per-run medians and the error
against gust level).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from pliant import accel
from pliant.control.params import Params
from pliant.server.experiments.common import figure


def _one(job: tuple[str, Params, dict[str, Any]]) -> dict[str, Any]:
    from pliant.server.experiments import EXPERIMENTS

    name, params, opts = job
    e = EXPERIMENTS[name]
    res, fig = e.run(params, argparse.Namespace(**opts, _in_batch=True))
    import matplotlib.pyplot as plt

    plt.close(fig)
    return {"seed": opts["seed"], **res}


def _gust_job(job: tuple[Params, int, float, float, bool, Any, str]) -> dict[str, Any]:
    from pliant.server.experiments.common import plant_for
    from pliant.server.experiments.compensation import compensation_samples, summarise

    params, seed, gust, duration, nominal, spec, physics = job
    plant = plant_for(params, seed, nominal, spec, physics)
    s = compensation_samples(params, seed, gust, duration, plant=plant)
    return summarise(s, gust, duration, seed)


def _context() -> Any:
    # fork: the workers start at once with everything imported (no re-import per worker). A process
    # that runs other threads (a server, a test session's leftovers) may hold a lock at the fork and
    # deadlock the child: then the workers are spawned afresh.
    import threading

    if "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def stats(values: list[Any], worse: str, seeds: list[int]) -> dict[str, Any]:
    """median, quartiles, IQR and the worst run of one metric (None values are runs where it did not
    apply, e.g. no fold)."""
    pairs = [(v, s) for v, s in zip(values, seeds, strict=True) if v is not None and math.isfinite(v)]
    if not pairs:
        return {
            "median": None,
            "q25": None,
            "q75": None,
            "iqr": None,
            "worst": None,
            "worst_seed": None,
            "n": 0,
        }
    x = np.array([v for v, _ in pairs], dtype=float)
    q25, med, q75 = np.percentile(x, [25, 50, 75])
    i = int(np.argmax(x) if worse == "max" else np.argmin(x))
    return {
        "median": float(med),
        "q25": float(q25),
        "q75": float(q75),
        "iqr": float(q75 - q25),
        "worst": float(x[i]),
        "worst_seed": int(pairs[i][1]),
        "n": len(pairs),
        "values": [float(v) for v in x],
    }


def run_batch(name: str, params: Params, args: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    """Run experiment ``name`` ``args.runs`` times over seeds ``args.seed ..``; returns the
    distribution (JSON-ready) and its figure."""
    from pliant.server.experiments import EXPERIMENTS

    e = EXPERIMENTS[name]
    n = int(args.runs)
    seeds = [args.seed + i for i in range(n)]
    opts = {k: v for k, v in vars(args).items() if not k.startswith("_") and k not in ("func",)}
    jobs = int(getattr(args, "jobs", 0) or 0) or min(n, os.cpu_count() or 1)
    tasks = [(name, params, {**opts, "seed": s}) for s in seeds]
    levels = tuple(getattr(args, "gust_levels", ()) or ()) if name == "compensation" else ()
    nominal = bool(getattr(args, "nominal", False))
    spec = getattr(args, "plant", None)
    physics = getattr(args, "physics", "builtin")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=_context()) as ex:
        # Longest first: the runs, then the gust levels' shorter flights (20 s phases), which fill
        # the workers' tails instead of one worker idling through the last run.
        run_results = ex.map(_one, tasks, chunksize=1)  # submits every run now
        gust_futs = [
            ex.submit(_gust_job, (params, args.seed, g, 20.0, nominal, spec, physics)) for g in levels
        ]
        per_run = list(run_results)
        by_gust = [f.result() for f in gust_futs]
    metrics = {key: stats([fn(r) for r in per_run], worse, seeds) for key, (fn, worse) in e.metrics.items()}
    res: dict[str, Any] = {
        "runs": n,
        "seeds": seeds,
        "jobs": jobs,
        "plant": ("nominal (robot.toml)" if physics == "mujoco" else "nominal (the controller's model)")
        if nominal
        else f"drawn from {spec or ('robot.toml' if physics == 'mujoco' else 'default_plant.toml')}",
        "physics": physics,
        "metrics": metrics,
    }
    if name == "compensation":
        from pliant.server.experiments.compensation import pooled

        pool = pooled(per_run)
        arrays = pool.pop("_arrays")
        res.update(pool)
        for k in ("fixed", "compensated"):
            res[f"{k}_worst_run_median_m"] = metrics[f"median_error_{k}_m"]["worst"]
        if by_gust:
            res["by_gust"] = [
                {
                    k: v
                    for k, v in g.items()
                    if k in ("gust_m_s", "median_error_fixed_m", "median_error_compensated_m", "ratio_median")
                }
                for g in by_gust
            ]
        fig = _compensation_figure(res, arrays, metrics)
    else:
        fig = _metrics_figure(name, metrics, n)
    res["per_run"] = [
        {k: v for k, v in r.items() if k not in ("samples", "series", "curve")} for r in per_run
    ]
    res["core"] = accel.status()["mode"]  # the workers import the same core (same venv, same check)
    res["real_time_factor_median"] = float(
        np.median([r["real_time_factor"] for r in per_run if "real_time_factor" in r] or [math.nan])
    )
    return res, fig


def _metrics_figure(name: str, metrics: dict[str, dict[str, Any]], n: int) -> Any:
    keys = [k for k, m in metrics.items() if m["n"]][:4] or list(metrics)[:1]
    fig, axes = figure(1, len(keys), figsize=(4.2 * len(keys), 3.8), squeeze=False)
    for ax, k in zip(axes[0], keys, strict=False):
        m = metrics[k]
        if m["n"]:
            ax.hist(m["values"], bins=min(20, max(5, m["n"])), color="C0", alpha=0.75)
            ax.axvline(m["median"], color="k", label=f"median {m['median']:.4g}")
            ax.axvspan(m["q25"], m["q75"], color="gray", alpha=0.2, label=f"IQR {m['iqr']:.3g}")
            ax.axvline(
                m["worst"], color="C3", ls="--", label=f"worst {m['worst']:.4g} (seed {m['worst_seed']})"
            )
            ax.legend(fontsize=7)
        ax.set_xlabel(k)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{name}: {n} runs over the plant's uncertainty")
    fig.tight_layout()
    return fig


def _compensation_figure(res: dict[str, Any], arrays: dict[str, np.ndarray], metrics: dict[str, Any]) -> Any:
    fig, (a1, a2, a3) = figure(1, 3, figsize=(15, 4.3))
    for key, col, ls, lab in (
        ("fixed", "C0", "-", "arm fixed (truth)"),
        ("compensated", "C1", "-", "compensated (truth)"),
        ("fixed_paper", "C0", ":", "arm fixed (as measured: estimate + FK)"),
        ("compensated_paper", "C1", ":", "compensated (as measured)"),
    ):
        x = np.sort(arrays[key]) * 100
        a1.plot(x, np.linspace(0, 1, x.size), color=col, ls=ls, label=lab)
    a1.axvline(5.0, color="C0", lw=0.6, alpha=0.6)
    a1.axvline(2.0, color="C1", lw=0.6, alpha=0.6)
    a1.set_xlabel("end-effector error (cm); thin lines: the paper's medians")
    a1.set_ylabel("fraction of samples (all runs)")
    a1.set_title(
        f"{res['runs']} plants: median {100 * res['fixed_median_m']:.1f} vs "
        f"{100 * res['compensated_median_m']:.2f} cm"
    )
    a1.set_xlim(0, max(1.0, float(np.percentile(arrays["fixed"], 99)) * 100))
    a1.legend(fontsize=7, loc="lower right")
    a1.grid(alpha=0.3)
    mf, mc = metrics["median_error_fixed_m"], metrics["median_error_compensated_m"]
    bins = np.linspace(0, max(mf["values"]) * 100 * 1.05, 25)
    a2.hist(np.array(mf["values"]) * 100, bins=bins, alpha=0.6, label="arm fixed")
    a2.hist(np.array(mc["values"]) * 100, bins=bins, alpha=0.6, label="compensated")
    a2.axvline(100 * mc["worst"], color="C3", ls="--", label=f"worst compensated (seed {mc['worst_seed']})")
    a2.set_xlabel("median error of one run (cm)")
    a2.set_ylabel("runs")
    a2.set_title("per-run medians")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    g = res.get("by_gust", [])
    if g:
        gs = [x["gust_m_s"] for x in g]
        a3.plot(gs, [100 * x["median_error_fixed_m"] for x in g], "o-", label="arm fixed")
        a3.plot(gs, [100 * x["median_error_compensated_m"] for x in g], "s-", label="compensated")
        a3.set_xlabel(f"gust RMS per axis (m/s), seed {res['seeds'][0]}'s plant, 20 s phases")
        a3.set_ylabel("median end-effector error (cm)")
        a3.set_title("error against gust level (the paper gives none)")
        a3.legend()
        a3.grid(alpha=0.3)
    else:
        a3.axis("off")
    fig.tight_layout()
    return fig
