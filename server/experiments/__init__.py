"""The paper's experiments on the simulator: `pliant experiment NAME`.

Each writes ``DIR/NAME.json`` and ``DIR/NAME.png`` and returns a one-screen summary.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pliant.control.params import Params
from pliant.server.experiments.common import write_outputs


@dataclass(frozen=True)
class Experiment:
    name: str
    help: str
    add_options: Callable[[argparse.ArgumentParser], None]
    run: Callable[[Params, argparse.Namespace], tuple[dict[str, Any], Any]]
    summary: Callable[[dict[str, Any]], str]


def _f(x: Any, fmt: str = ".3f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _none(ap: argparse.ArgumentParser) -> None:
    return None


def _thrust(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.flight import thrust

    return thrust(p, a.seed)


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

    return hover_pitch(p, a.seed, tuple(a.pitches), measure_s=a.measure)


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


def _comp(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.compensation import compensation

    return compensation(p, a.seed, a.gust, a.duration)


def _comp_summary(r: dict[str, Any]) -> str:
    return (
        f"gust {r['gust_m_s']:.2f} m/s RMS, {r['duration_s']:.0f} s per phase, seed {r['seed']}\n"
        f"end-effector error   median       IQR\n"
        f"  arm fixed        {100 * r['median_error_fixed_m']:6.2f} cm  {100 * r['iqr_fixed_m']:6.2f} cm\n"
        f"  compensated      {100 * r['median_error_compensated_m']:6.2f} cm  {100 * r['iqr_compensated_m']:6.2f} cm\n"
        f"  ratio            {r['ratio_median']:9.2f}  {r['ratio_iqr']:9.2f}   (paper: 0.05 m vs 0.02 m)\n"
        f"arm target clamped to the workspace {100 * r['arm_clamped_fraction']:.1f} % of the time; "
        f"real-time factor {r['real_time_factor']:.1f}x"
    )


def _stiff_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--step-mm", type=float, default=5.0, help="height step between characterised heights, mm"
    )


def _stiff(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.contact import stiffness

    return stiffness(p, a.seed, a.step_mm)


def _stiff_summary(r: dict[str, Any]) -> str:
    c0, c1, c2 = r["coefficients"]
    return (
        f"{len(r['heights_m'])} heights, {r['samples']} samples; k_s(z) = {c0:.2f} + {c1:.1f} z + {c2:.0f} z^2\n"
        f"  80 mm: {r['stiffness_80mm_fit_N_per_m']:.1f} N/m (model {r['stiffness_80mm_model_N_per_m']:.1f}, "
        f"error {100 * r['relative_error_80mm']:.2f} %)\n"
        f" 195 mm: {r['stiffness_195mm_fit_N_per_m']:.1f} N/m (model {r['stiffness_195mm_model_N_per_m']:.1f}, "
        f"error {100 * r['relative_error_195mm']:.2f} %)\n"
        f"fit RMSE {r['fit_rmse_N']:.3f} N"
    )


def _push_opts(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--duration", type=float, default=40.0, metavar="S", help="longest run, s (default 40)")


def _push_stiff(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.contact import push_stiff

    return push_stiff(p, a.seed, a.duration)


def _push_soft(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.contact import push_soft

    return push_soft(p, a.seed, a.duration)


def _push_summary(r: dict[str, Any]) -> str:
    return (
        f"fold: {r['fold_mode'] or 'none'} at t = {_f(r['fold_time_s'], '.2f')} s, peak force {r['peak_force_N']:.2f} N\n"
        f"caution at {_f(r['first_caution_time_s'], '.2f')} s, critical at {_f(r['first_critical_time_s'], '.2f')} s: "
        f"warning lead {_f(r['warning_lead_s'], '.2f')} s (critical {_f(r['critical_lead_s'], '.2f')} s)"
    )


def _ft(p: Params, a: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    from pliant.server.experiments.flight import flight_time

    return flight_time(p, a.seed)


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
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
        ),
        Experiment(
            "hover-pitch",
            "hover at pitch references -20..20 deg in still air",
            _hover_opts,
            _hover,
            _hover_summary,
        ),
        Experiment(
            "compensation",
            "end-effector error in gusts, arm fixed vs active compensation",
            _comp_opts,
            _comp,
            _comp_summary,
        ),
        Experiment(
            "stiffness",
            "virtual load-cell characterisation of the arm stiffness",
            _stiff_opts,
            _stiff,
            _stiff_summary,
        ),
        Experiment(
            "push-stiff",
            "in contact, raise the stiffness to 290 N/m until the arm folds",
            _push_opts,
            _push_stiff,
            _push_summary,
        ),
        Experiment(
            "push-soft",
            "softest arm, push with the base until the arm folds",
            _push_opts,
            _push_soft,
            _push_summary,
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
        ),
    )
}


def run_experiment(
    name: str, params: Params, args: argparse.Namespace, out_dir: Path
) -> tuple[dict[str, Any], str]:
    """Run one experiment, write its files, return (result, summary text)."""
    e = EXPERIMENTS[name]
    res, fig = e.run(params, args)
    res = {"experiment": name, "seed": args.seed, **res}
    jpath, ppath = write_outputs(out_dir, name, res, fig)
    text = f"{name}: {e.help}\n{e.summary(res)}\nwrote {jpath} and {ppath}"
    return res, text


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
    e = EXPERIMENTS[name]
    res, fig = e.run(p, ns)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return {"experiment": name, "seed": ns.seed, **res}
