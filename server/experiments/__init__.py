"""The paper's experiments on the simulator: `pliant experiment NAME`.

Each writes ``DIR/NAME.json`` and ``DIR/NAME.png`` and returns a one-screen summary.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pliant import accel
from pliant.control.params import Params
from pliant.server.experiments.common import plant_for, write_outputs


@dataclass(frozen=True)
class Experiment:
    """One experiment: its options, its single run, a one-screen summary, and the scalars a
    distribution over many runs reports (``metrics``: name -> (function of a run's result, which end
    is worse: "max" or "min"))."""

    name: str
    help: str
    add_options: Callable[[argparse.ArgumentParser], None]
    run: Callable[[Params, argparse.Namespace], tuple[dict[str, Any], Any]]
    summary: Callable[[dict[str, Any]], str]
    metrics: dict[str, tuple[Callable[[dict[str, Any]], Any], str]] = field(default_factory=dict)
    #: True when the experiment draws its ``--runs`` plants itself (the fold map's grid).
    own_runs: bool = False


def _plant(p: Params, a: argparse.Namespace) -> Any:
    """The plant of this run (``--nominal``: the controller's model; else drawn with ``--seed``)."""
    return plant_for(
        p, a.seed, getattr(a, "nominal", False), getattr(a, "plant", None), getattr(a, "physics", "builtin")
    )


def common_options(ap: argparse.ArgumentParser) -> None:
    """Options every experiment takes: the plant and the number of runs."""
    ap.add_argument(
        "--runs",
        type=int,
        default=1,
        metavar="N",
        help="N runs, seeds SEED..SEED+N-1, each on its own plant drawn over the plant file's "
        "uncertainties; reports median, IQR and the worst run (default 1)",
    )
    ap.add_argument(
        "--jobs", type=int, default=0, metavar="J", help="worker processes for --runs (default: one per core)"
    )
    ap.add_argument(
        "--nominal",
        action="store_true",
        help="fly the controller's own model (no plant uncertainty; only the noise changes with the seed)",
    )
    ap.add_argument(
        "--plant",
        metavar="FILE",
        default=None,
        help="plant description (default: the shipped default_plant.toml; with --physics mujoco the "
        "shipped robot.toml)",
    )
    ap.add_argument(
        "--physics",
        choices=("builtin", "mujoco"),
        default="builtin",
        help="the plant's physics: the built-in simulator (default) or the MuJoCo model of the robot "
        "(hardware/sim/robot.xml, its own description; shares nothing with the parameter file)",
    )


def _with_common(add: Callable[[argparse.ArgumentParser], None]) -> Callable[[argparse.ArgumentParser], None]:
    def both(ap: argparse.ArgumentParser) -> None:
        add(ap)
        common_options(ap)

    return both


def _f(x: Any, fmt: str = ".3f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _pct(x: float | None) -> float | None:
    return None if x is None else 100.0 * x


def _none(ap: argparse.ArgumentParser) -> None:
    return None


def _thrust(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.flight import thrust

    return thrust(p, a.seed, plant=_plant(p, a))


def _hover_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--pitches",
        type=float,
        nargs="+",
        default=[-20, -15, -10, -5, 0, 5, 10, 15, 20],
        metavar="DEG",
        help="pitch references, deg (default -20..20 by 5)",
    )
    ap.add_argument("--measure", type=float, default=6.0, metavar="S", help="measurement time per pitch, s")


def _hover(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.flight import hover_pitch

    return hover_pitch(p, a.seed, tuple(a.pitches), measure_s=a.measure, plant=_plant(p, a))


def _hover_summary(r: dict[str, Any]) -> str:
    lines = ["pitch (deg)  position RMS (cm)  pitch RMS (deg)"]
    lines += [
        f"{x['pitch_deg']:>10.0f}  {100 * x['position_error_rms_m']:>17.2f}  {x['pitch_error_rms_deg']:>15.3f}"
        for x in r["results"]
    ]
    return "\n".join(lines)


def _comp_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--gust", type=float, default=1.0, metavar="M_S", help="RMS gust velocity per axis, m/s (default 1.0)"
    )
    ap.add_argument(
        "--duration", type=float, default=60.0, metavar="S", help="seconds in each phase (default 60)"
    )
    ap.add_argument(
        "--gust-levels",
        type=float,
        nargs="*",
        default=[0.25, 0.5, 1.0, 2.0],
        metavar="M_S",
        help="also run these gust levels (20 s phases, first seed only; default 0.25 0.5 1 2)",
    )


def _comp(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.compensation import compensation

    levels = tuple(getattr(a, "gust_levels", ()) or ()) if not getattr(a, "_in_batch", False) else ()
    return compensation(p, a.seed, a.gust, a.duration, plant=_plant(p, a), gust_levels=levels)


def _comp_summary(r: dict[str, Any]) -> str:
    return (
        f"gust {r['gust_m_s']:.2f} m/s RMS, {r['duration_s']:.0f} s per phase, seed {r['seed']}\n"
        f"end-effector error   median       IQR\n"
        f"  arm fixed        {100 * r['median_error_fixed_m']:6.2f} cm  {100 * r['iqr_fixed_m']:6.2f} cm\n"
        f"  compensated      {100 * r['median_error_compensated_m']:6.2f} cm  {100 * r['iqr_compensated_m']:6.2f} cm\n"
        f"  ratio            {r['ratio_median']:9.2f}  {r['ratio_iqr']:9.2f}   (paper: 0.05 m vs 0.02 m)\n"
        f"as measured (estimate + FK): {100 * r['paper_way']['median_error_fixed_m']:.2f} cm fixed, "
        f"{100 * r['paper_way']['median_error_compensated_m']:.2f} cm compensated\n"
        + "".join(
            f"  gust {g['gust_m_s']:.2f} m/s: {100 * g['median_error_fixed_m']:.2f} cm fixed, "
            f"{100 * g['median_error_compensated_m']:.2f} cm compensated\n"
            for g in r.get("by_gust", [])
        )
        + f"arm target clamped to the workspace {100 * r['arm_clamped_fraction']:.1f} % of the time; "
        f"real-time factor {r['real_time_factor']:.1f}x"
    )


def _stiff_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--step-mm", type=float, default=5.0, help="height step between characterised heights, mm"
    )


def _stiff(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.contact import stiffness

    return stiffness(p, a.seed, a.step_mm, plant=_plant(p, a))


def _stiff_summary(r: dict[str, Any]) -> str:
    c0, c1, c2 = r["coefficients"]
    return (
        f"{len(r['heights_m'])} heights, {r['samples']} samples; k_s(z) = {c0:.2f} + {c1:.1f} z + {c2:.0f} z^2\n"
        f"  80 mm: {r['stiffness_80mm_fit_N_per_m']:.1f} N/m (plant {_f(r['stiffness_80mm_model_N_per_m'], '.1f')}, "
        f"error {_f(_pct(r['relative_error_80mm']), '.2f')} %; parameter file off by "
        f"{100 * r['model_relative_error_80mm']:.1f} %)\n"
        f" 195 mm: {r['stiffness_195mm_fit_N_per_m']:.1f} N/m (plant {_f(r['stiffness_195mm_model_N_per_m'], '.1f')}, "
        f"error {_f(_pct(r['relative_error_195mm']), '.2f')} %; parameter file off by "
        f"{100 * r['model_relative_error_195mm']:.1f} %)\n"
        f"fit RMSE {r['fit_rmse_N']:.3f} N"
    )


def _config_opts(ap: argparse.ArgumentParser, what: str) -> None:
    g = ap.add_mutually_exclusive_group()
    g.add_argument(
        "--height-mm", type=float, default=None, metavar="MM", help=f"arm height {what}, mm (80-195)"
    )
    g.add_argument(
        "--stiffness",
        type=float,
        default=None,
        metavar="N_PER_M",
        help=f"arm stiffness {what}, N/m (its height)",
    )
    ap.add_argument(
        "--direction-deg",
        type=float,
        default=0.0,
        metavar="DEG",
        help="the wall turned DEG about the vertical: the push comes DEG off the arm's axis (default 0)",
    )


def _push_stiff_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--duration", type=float, default=40.0, metavar="S", help="longest run, s (default 40)")
    _config_opts(ap, "where the ramp to 290 N/m starts (default: 200 N/m)")


def _push_soft_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--duration", type=float, default=40.0, metavar="S", help="longest run, s (default 40)")
    _config_opts(ap, "held while the base pushes (default: the softest)")
    ap.add_argument(
        "--push-speed", type=float, default=0.01, metavar="M_S", help="base push speed, m/s (default 0.01)"
    )
    ap.add_argument(
        "--retract",
        action="store_true",
        help="with the safety state machine's fold retract (server/safety.py)",
    )


def _push_stiff(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.contact import push_stiff

    return push_stiff(
        p,
        a.seed,
        a.duration,
        plant=_plant(p, a),
        height_mm=getattr(a, "height_mm", None),
        stiffness=getattr(a, "stiffness", None),
        direction_deg=getattr(a, "direction_deg", 0.0),
    )


def _push_soft(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.contact import push_soft

    return push_soft(
        p,
        a.seed,
        a.duration,
        getattr(a, "push_speed", 0.01),
        plant=_plant(p, a),
        height_mm=getattr(a, "height_mm", None),
        stiffness=getattr(a, "stiffness", None),
        direction_deg=getattr(a, "direction_deg", 0.0),
        retract=getattr(a, "retract", False),
    )


def _fold_map_opts(ap: argparse.ArgumentParser) -> None:
    from pliant.server.experiments.folds import DEFAULT_DIRECTIONS_DEG, DEFAULT_HEIGHTS_MM

    ap.add_argument(
        "--heights-mm",
        type=float,
        nargs="+",
        default=list(DEFAULT_HEIGHTS_MM),
        metavar="MM",
        help="arm heights of the grid, mm (default 80 118 157 195)",
    )
    ap.add_argument(
        "--directions-deg",
        type=float,
        nargs="+",
        default=list(DEFAULT_DIRECTIONS_DEG),
        metavar="DEG",
        help="push directions off the arm's axis, deg (default -30 0 30)",
    )
    ap.add_argument(
        "--push-speed", type=float, default=0.01, metavar="M_S", help="base push speed, m/s (default 0.01)"
    )
    ap.add_argument("--duration", type=float, default=40.0, metavar="S", help="longest push, s (default 40)")
    ap.add_argument(
        "--retract", action="store_true", help="with the fold retract: does it keep the arm from folding?"
    )


def _fold_map(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.folds import fold_map

    return fold_map(
        p,
        a.seed,
        max(1, int(a.runs)),
        tuple(a.heights_mm),
        tuple(a.directions_deg),
        a.push_speed,
        a.duration,
        getattr(a, "physics", "builtin"),
        getattr(a, "plant", None),
        getattr(a, "nominal", False),
        a.retract,
        int(getattr(a, "jobs", 0) or 0),
    )


def _payload_fold_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--payload", type=float, default=0.5, metavar="KG", help="final payload, kg (default 0.5)"
    )
    ap.add_argument(
        "--ramp", type=float, default=5.0, metavar="S", help="the load grows over S s (default 5)"
    )
    ap.add_argument(
        "--height-mm", type=float, default=None, metavar="MM", help="arm height, mm (default: home)"
    )


def _payload_fold(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.folds import payload_fold

    return payload_fold(p, a.seed, a.payload, a.ramp, a.height_mm, plant=_plant(p, a))


def _fold_map_summary(r: dict[str, Any]) -> str:
    lines = [
        f"{r['pushes']} pushes ({len(r['heights_mm'])} heights x {len(r['directions_deg'])} directions x "
        f"{len(r['seeds'])} plants, {r['physics']}), {r['folds']} folds; law: {r['law']}",
        f"warned in time (critical >= 0.3 s and caution >= 1 s before the fold): {r['warned_in_time']} of "
        f"{r['folds']} ({_f(_pct(r['warned_share']), '.1f')} %); critical missed in {r['missed_critical']}",
    ]
    if r.get("fold_retract"):
        lines.append(f"fold retract on: {r['prevented']} of {r['pushes']} pushes kept from folding")
    lines.append("height  dir   folds knee  fold force median [min-max] N   in time  crit. lead min")
    for n in r["per_node"]:
        lines.append(
            f"{n['height_mm']:>5.0f} {n['direction_deg']:>+5.0f}  {n['folds']:>4d} {n['knee']:>4d}   "
            f"{_f(n['fold_force_median_N'], '.2f')} [{_f(n['fold_force_min_N'], '.2f')}-"
            f"{_f(n['fold_force_max_N'], '.2f')}]          {_f(_pct(n['warned_share']), '.0f')} %   "
            f"{_f(n['critical_lead_min_s'], '.2f')} s"
        )
    return "\n".join(lines)


def _push_summary(r: dict[str, Any]) -> str:
    return (
        f"fold: {r['fold_mode'] or 'none'} at t = {_f(r['fold_time_s'], '.2f')} s, peak force {r['peak_force_N']:.2f} N\n"
        f"caution at {_f(r['first_caution_time_s'], '.2f')} s, critical at {_f(r['first_critical_time_s'], '.2f')} s: "
        f"warning lead {_f(r['warning_lead_s'], '.2f')} s (critical {_f(r['critical_lead_s'], '.2f')} s)\n"
        f"monitor's fold force there {_f(r['monitor_fold_force_N'], '.2f')} N vs the plant's "
        f"{_f(r['actual_fold_force_N'], '.2f')} N (error {_f(r['monitor_prediction_error_N'], '+.2f')} N)"
    )


_PUSH_METRICS: dict[str, tuple[Callable[[dict[str, Any]], Any], str]] = {
    "peak_force_N": (lambda r: r["peak_force_N"], "min"),
    "actual_fold_force_N": (lambda r: r["actual_fold_force_N"], "min"),
    "monitor_prediction_error_N": (lambda r: r["monitor_prediction_error_N"], "max"),
    "warning_lead_s": (lambda r: r["warning_lead_s"], "min"),
}


def _ft(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.flight import flight_time

    return flight_time(p, a.seed, plant=_plant(p, a))


def _payload_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--payload", type=float, default=0.2, metavar="KG", help="payload mass, kg (default 0.2)")
    ap.add_argument("--attach", type=float, default=5.0, metavar="S", help="attach after S s of hover")


def _payload(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.flight import hover_payload

    return hover_payload(p, a.seed, a.payload, a.attach, plant=_plant(p, a))


def _payload_summary(r: dict[str, Any]) -> str:
    return (
        f"{1000 * r['payload_kg']:.0f} g grasped at the end effector at {r['attach_s']:.0f} s: peak "
        f"{100 * r['peak_error_m']:.1f} cm, {100 * r['error_after_10s_m']:.2f} cm 10 s later "
        f"(acceptance < 2 cm), attitude {r['attitude_error_after_10s_deg']:.2f} deg, end effector "
        f"{100 * r['ee_error_after_10s_m']:.2f} cm; back within 2 cm after {r['back_within_2cm_s']:.1f} s"
    )


EXPERIMENTS: dict[str, Experiment] = {
    e.name: replace(e, add_options=_with_common(e.add_options))
    for e in (
        Experiment(
            "thrust",
            "maximum thrust and thrust-to-weight on a virtual thrust stand",
            _none,
            _thrust,
            lambda r: (
                f"max thrust {r['max_thrust_kgf']:.3f} kgf ({r['max_thrust_N']:.2f} N), "
                f"thrust-to-weight {r['thrust_to_weight']:.3f} at {r['mass_kg']:.2f} kg "
                f"(paper: 4.85 kgf, 2.43)"
            ),
            {
                "max_thrust_kgf": (lambda r: r["max_thrust_kgf"], "min"),
                "thrust_to_weight": (lambda r: r["thrust_to_weight"], "min"),
            },
        ),
        Experiment(
            "hover-pitch",
            "hover at pitch references -20..20 deg in still air",
            _hover_opts,
            _hover,
            _hover_summary,
            {
                "worst_position_rms_m": (
                    lambda r: max(x["position_error_rms_m"] for x in r["results"]),
                    "max",
                ),
                "worst_pitch_rms_deg": (lambda r: max(x["pitch_error_rms_deg"] for x in r["results"]), "max"),
            },
        ),
        Experiment(
            "compensation",
            "end-effector error in gusts, arm fixed vs active compensation",
            _comp_opts,
            _comp,
            _comp_summary,
            {
                "median_error_fixed_m": (lambda r: r["median_error_fixed_m"], "max"),
                "median_error_compensated_m": (lambda r: r["median_error_compensated_m"], "max"),
                "ratio_median": (lambda r: r["ratio_median"], "max"),
                "ratio_iqr": (lambda r: r["ratio_iqr"], "max"),
                "paper_way_compensated_median_m": (
                    lambda r: r["paper_way"]["median_error_compensated_m"],
                    "max",
                ),
            },
        ),
        Experiment(
            "stiffness",
            "virtual load-cell characterisation of the arm stiffness",
            _stiff_opts,
            _stiff,
            _stiff_summary,
            {
                "stiffness_80mm_fit_N_per_m": (lambda r: r["stiffness_80mm_fit_N_per_m"], "max"),
                "stiffness_195mm_fit_N_per_m": (lambda r: r["stiffness_195mm_fit_N_per_m"], "max"),
                "model_relative_error_195mm": (lambda r: r["model_relative_error_195mm"], "max"),
            },
        ),
        Experiment(
            "push-stiff",
            "in contact, raise the stiffness to 290 N/m until the arm folds",
            _push_stiff_opts,
            _push_stiff,
            _push_summary,
            _PUSH_METRICS,
        ),
        Experiment(
            "push-soft",
            "softest arm, push with the base until the arm folds",
            _push_soft_opts,
            _push_soft,
            _push_summary,
            _PUSH_METRICS,
        ),
        Experiment(
            "fold-map",
            "push to the fold over a grid of heights and directions on drawn plants (the fold test)",
            _fold_map_opts,
            _fold_map,
            _fold_map_summary,
            own_runs=True,
        ),
        Experiment(
            "payload-fold",
            "a payload growing at the end effector in hover: is the fold warned critical first?",
            _payload_fold_opts,
            _payload_fold,
            lambda r: (
                f"fold: {r['fold_mode'] or 'none'} at {_f(r['fold_time_s'], '.2f')} s "
                f"({_f(r['payload_at_fold_kg'], '.3f')} kg); critical at {_f(r['first_critical_time_s'], '.2f')} s "
                f"({_f(r['payload_at_critical_kg'], '.3f')} kg): lead {_f(r['critical_lead_s'], '.2f')} s; "
                f"peak fold ratio {r['peak_fold_ratio']:.2f}"
            ),
            {
                "critical_lead_s": (lambda r: r["critical_lead_s"], "min"),
                "payload_at_fold_kg": (lambda r: r["payload_at_fold_kg"], "min"),
                "payload_at_critical_kg": (lambda r: r["payload_at_critical_kg"], "max"),
            },
        ),
        Experiment(
            "flight-time",
            "hover time against take-off mass (battery model and simulated drain)",
            _none,
            _ft,
            lambda r: (
                f"{r['flight_time_at_mass_min']:.1f} min at {r['mass_kg']:.2f} kg "
                f"(simulated drain: {r['simulated_hover_at_mass_min']:.1f} min); model at the paper's "
                f"points: {r['model_at_paper_points_min'][0]:.1f} min @ 1.7 kg, "
                f"{r['model_at_paper_points_min'][1]:.1f} min @ 2.5 kg (paper: 18, 7)"
            ),
            {"simulated_hover_at_mass_min": (lambda r: r["simulated_hover_at_mass_min"], "min")},
        ),
        Experiment(
            "hover-payload",
            "a payload grasped at the end effector in hover (the controller is not told)",
            _payload_opts,
            _payload,
            _payload_summary,
            {
                "error_after_10s_m": (lambda r: r["error_after_10s_m"], "max"),
                "attitude_error_after_10s_deg": (lambda r: r["attitude_error_after_10s_deg"], "max"),
                "peak_error_m": (lambda r: r["peak_error_m"], "max"),
            },
        ),
    )
}


def run_experiment(
    name: str, params: Params, args: argparse.Namespace, out_dir: Path
) -> tuple[dict[str, Any], str]:
    """Run one experiment (or ``args.runs`` of them), write its files, return (result, summary)."""
    e = EXPERIMENTS[name]
    res, fig, text = _run(name, params, args)
    csv_text = res.pop("_csv", None)
    res = {"experiment": name, "seed": args.seed, **res}
    jpath, ppath = write_outputs(out_dir, name, res, fig)
    wrote = f"{jpath} and {ppath}"
    if csv_text is not None:
        cpath = out_dir / f"{name}.csv"
        cpath.write_text(csv_text)
        wrote = f"{jpath}, {cpath} and {ppath}"
    return res, f"{name}: {e.help}\n{text}\nwrote {wrote}"


def _run(name: str, params: Params, args: argparse.Namespace) -> tuple[dict[str, Any], Any, str]:
    e = EXPERIMENTS[name]
    if getattr(args, "runs", 1) > 1 and not e.own_runs:
        from pliant.server.experiments.runs import run_batch

        res, fig = run_batch(name, params, args)
        return res, fig, batch_summary(res)
    res, fig = e.run(params, args)
    text = e.summary({"experiment": name, "seed": args.seed, **res}) + f"\n{accel.describe()}"
    res.pop("samples", None)  # the raw samples serve --runs pooling; the JSON keeps the statistics
    mujoco = getattr(args, "physics", "builtin") == "mujoco"
    nominal = "nominal (robot.toml)" if mujoco else "nominal (the controller's model)"
    plant = nominal if getattr(args, "nominal", False) else "drawn with the seed"
    if mujoco:
        plant += ", MuJoCo"
    return {"plant": plant, **res, "core": accel.status()["mode"]}, fig, text


def batch_summary(r: dict[str, Any]) -> str:
    lines = [f"{r['runs']} runs ({r['plant']}), {r['jobs']} processes"]
    if "fixed_median_m" in r:
        lines.append(
            f"pooled end-effector error: median {100 * r['fixed_median_m']:.2f} cm fixed (IQR "
            f"{100 * r['fixed_iqr_m']:.2f}), {100 * r['compensated_median_m']:.2f} cm compensated (IQR "
            f"{100 * r['compensated_iqr_m']:.2f}); ratios {r['ratio_median']:.2f} / {r['ratio_iqr']:.2f} "
            f"(paper: 0.05 m vs 0.02 m)"
        )
        lines.append(
            f"as measured (estimate + FK): {100 * r['paper_way_fixed_median_m']:.2f} cm fixed, "
            f"{100 * r['paper_way_compensated_median_m']:.2f} cm compensated"
        )
        for g in r.get("by_gust", []):
            lines.append(
                f"  gust {g['gust_m_s']:.2f} m/s: {100 * g['median_error_fixed_m']:.2f} cm fixed, "
                f"{100 * g['median_error_compensated_m']:.2f} cm compensated"
            )
    lines.append("metric                               median        IQR      worst (seed)")
    for k, m in r["metrics"].items():
        if m["n"]:
            lines.append(
                f"  {k:<33} {m['median']:>9.4g}  {m['iqr']:>9.3g}  {m['worst']:>9.4g} ({m['worst_seed']})"
            )
        else:
            lines.append(f"  {k:<33}       n/a")
    lines.append(accel.describe())
    return "\n".join(lines)


def experiment_options(name: str) -> dict[str, Any]:
    """The options experiment ``name`` takes, with their defaults (the same as its command line)."""
    if name not in EXPERIMENTS:
        raise KeyError(f"no experiment {name!r}; one of {', '.join(EXPERIMENTS)}")
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--seed", type=int, default=0)
    EXPERIMENTS[name].add_options(ap)
    return vars(ap.parse_args([]))


def run(
    name: str,
    params: Params | None = None,
    out_dir: str | Path | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Run experiment ``name`` from Python and return its result (the JSON it writes).

    ``options`` are the command line's options by their Python names (``seed=3``, see
    :func:`experiment_options`); unknown names raise ``TypeError``. With ``out_dir`` the JSON and the
    PNG are written there too, as ``pliant experiment NAME --out DIR`` does."""
    from pliant.control.params import default_params

    opts = experiment_options(name)
    unknown = set(options) - set(opts)
    if unknown:
        raise TypeError(
            f"experiment {name!r} has no option {', '.join(sorted(unknown))}; it takes {', '.join(opts)}"
        )
    opts.update(options)
    ns = argparse.Namespace(**opts)
    p = params or default_params()
    if out_dir is not None:
        res, _ = run_experiment(name, p, ns, Path(out_dir))
        return res
    res, fig, _ = _run(name, p, ns)
    res.pop("_csv", None)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return {"experiment": name, "seed": ns.seed, **res}
