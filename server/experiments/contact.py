"""Contact experiments: the arm's stiffness characterisation and the two pushes that fold it
(paper Sec. V-B and V-C)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pliant.control.errors import InvalidInputError
from pliant.control.folding import level_rank
from pliant.control.params import Params
from pliant.control.stiffness import fit_stiffness
from pliant.hardware.sim import SimConfig, Surface
from pliant.server.controller import Targets
from pliant.server.experiments.common import PlantLike, figure, make_rig, rot_of, run

# ---------------------------------------------------------------------------------------------------
# Virtual load cell


def stiffness(
    params: Params,
    seed: int = 0,
    step_mm: float = 5.0,
    max_push_mm: int = 10,
    samples_per_push: int = 20,
    plant: PlantLike | None = None,
) -> tuple[dict[str, Any], Any]:
    """The paper's load-cell characterisation on the simulated arm: the body clamped on a stand, the
    centred end effector pushed along z_D in 1 mm increments at heights 80-195 mm, the F/T force
    recorded (noisy, filtered), then :func:`pliant.control.stiffness.fit_stiffness` identifies the model.
    The push stops at ``max_push_mm`` (10 mm: 2.9 N at 290 N/m, below the 4 N knee fold); an arm that
    folds anyway is unfolded by hand and that push is dropped, as an experimenter would."""
    from pliant.control.delta import inverse_kinematics

    model = params.stiffness
    heights = np.arange(model.z_min, model.z_max + 1e-9, step_mm / 1000.0)
    rig = make_rig(params, SimConfig(seed=seed, hold_body=True), Targets(), plant)
    sim = rig.sim
    H, Dd, F = [], [], []
    R = rot_of(sim.state[2])
    n_W = -(R @ params.mount.R_BD @ np.array([0.0, 0.0, 1.0]))  # surface normal: towards the base
    for z in heights:
        sim.set_surface(None)
        th = inverse_kinematics([0.0, 0.0, float(z)], params.delta).theta
        sim.command_arm(tuple(th.tolist()))
        sim.run(0.6)
        e_kin = np.asarray(sim.truth().p_WE)
        for d_mm in range(1, max_push_mm + 1):
            d = d_mm / 1000.0
            point = e_kin + d * n_W
            sim.set_surface(Surface(tuple(point.tolist()), tuple(n_W.tolist())))
            sim.run(0.12)  # the F/T filter settles (6 time constants)
            if sim.folded:
                sim.reset_fold()
                break
            for _ in range(samples_per_push):
                sim.step()
                H.append(float(z))
                Dd.append(d)
                F.append(sim.ft_normal_N())
    fit: Any
    try:
        fit = fit_stiffness(H, Dd, F)
        monotonic = True
    except InvalidInputError:
        # The plant's stiffness is not monotonic in height (a plant with a model of its own may not
        # be): the per-height spring fits stand, and a plain quadratic through them is reported.
        fit = _plain_fit(np.asarray(H), np.asarray(Dd), np.asarray(F))
        monotonic = False
    # The plant's arm is the truth the fit is compared with (the parameter file's model is the
    # controller's belief); the heights are the commanded (nominal-model) ones, as on the bench.
    # The MuJoCo plant has no closed-form stiffness (it emerges from its creases): there the fit is the
    # only truth and the plant's curve is not drawn.
    scale = sim.plant.stiffness_scale
    f80 = fit.model.stiffness_clamped(model.z_min)
    f195 = fit.model.stiffness_clamped(model.z_max)
    k80 = model.stiffness(model.z_min) * scale if scale is not None else None
    k195 = model.stiffness(model.z_max) * scale if scale is not None else None
    res = {
        "heights_m": fit.heights_m.tolist(),
        "stiffness_N_per_m": fit.stiffness_N_per_m.tolist(),
        "coefficients": list(fit.coefficients),
        "fit_rmse_N": fit.fit_rmse_N,
        "spring_rmse_N": fit.spring_rmse_N.tolist(),
        "model_coefficients": [model.c0, model.c1, model.c2],
        "stiffness_80mm_fit_N_per_m": f80,
        "stiffness_195mm_fit_N_per_m": f195,
        "stiffness_80mm_model_N_per_m": k80,
        "stiffness_195mm_model_N_per_m": k195,
        "relative_error_80mm": abs(f80 - k80) / k80 if k80 is not None else None,
        "relative_error_195mm": abs(f195 - k195) / k195 if k195 is not None else None,
        "model_relative_error_80mm": abs(f80 - model.stiffness(model.z_min)) / model.stiffness(model.z_min),
        "model_relative_error_195mm": abs(f195 - model.stiffness(model.z_max)) / model.stiffness(model.z_max),
        "samples": len(F),
        "monotonic": monotonic,
    }
    fig, (a1, a2) = figure(1, 2, figsize=(11, 4.2))
    Ha, Da, Fa = np.array(H), np.array(Dd), np.array(F)
    cmap = __import__("matplotlib").colormaps["viridis"]
    for i, (z, k) in enumerate(zip(fit.heights_m, fit.stiffness_N_per_m, strict=True)):
        m = np.isclose(Ha, z)
        col = cmap(i / max(len(fit.heights_m) - 1, 1))
        a1.plot(Da[m] * 1000, Fa[m], ".", ms=2, color=col, alpha=0.4)
        dd = np.linspace(0, max_push_mm / 1000.0, 2)
        a1.plot(dd * 1000, k * dd, "-", color=col, lw=1, label=f"{z * 1000:.0f} mm" if i % 4 == 0 else None)
    a1.set_xlabel("push displacement δz (mm)")
    a1.set_ylabel("force F_z (N)")
    a1.set_title("Linear spring fits F_z = k_s δz at each height")
    a1.legend(title="height", fontsize=8)
    a1.grid(alpha=0.3)
    zz = np.linspace(model.z_min, model.z_max, 100)
    a2.plot(fit.heights_m * 1000, fit.stiffness_N_per_m, "o", label="spring fits")
    a2.plot(zz * 1000, [fit.model.stiffness_clamped(z) for z in zz], "-", label="quadratic fit")
    if scale is not None:
        a2.plot(zz * 1000, [model.stiffness(z) * scale for z in zz], "k--", lw=1, label="the plant's arm")
    a2.plot(zz * 1000, [model.stiffness(z) for z in zz], ":", color="gray", lw=1, label="parameter file")
    a2.set_xlabel("end-effector height along z_D (mm)")
    a2.set_ylabel("stiffness k_s (N/m)")
    a2.set_title(f"k_s: {f80:.0f} N/m at 80 mm, {f195:.0f} N/m at 195 mm")
    a2.legend()
    a2.grid(alpha=0.3)
    return res, fig


@dataclass(frozen=True)
class _PlainModel:
    c: tuple[float, float, float]
    z_min: float
    z_max: float

    def stiffness_clamped(self, z: float) -> float:
        z = min(max(z, self.z_min), self.z_max)
        return self.c[0] + self.c[1] * z + self.c[2] * z * z


@dataclass(frozen=True)
class _PlainFit:
    heights_m: np.ndarray
    stiffness_N_per_m: np.ndarray
    coefficients: tuple[float, float, float]
    fit_rmse_N: float
    spring_rmse_N: np.ndarray
    model: _PlainModel


def _plain_fit(H: np.ndarray, D: np.ndarray, F: np.ndarray) -> _PlainFit:
    """The paper's two steps without the monotonic model: F = k delta at each height (least squares
    through the origin), then a quadratic in height through the k's."""
    hs = np.unique(H)
    ks, rm = [], []
    for h in hs:
        m = H == h
        k = float((F[m] * D[m]).sum() / (D[m] ** 2).sum())
        ks.append(k)
        rm.append(float(np.sqrt(np.mean((F[m] - k * D[m]) ** 2))))
    c2, c1, c0 = np.polyfit(hs, ks, 2)
    k_of = np.array([c0 + c1 * h + c2 * h * h for h in H])
    rmse = float(np.sqrt(np.mean((F - k_of * D) ** 2)))
    c = (float(c0), float(c1), float(c2))
    return _PlainFit(hs, np.array(ks), c, rmse, np.array(rm), _PlainModel(c, float(hs[0]), float(hs[-1])))


# ---------------------------------------------------------------------------------------------------
# Pushing until the arm folds

BODY_P = (0.0, 0.0, -1.0)
#: How far the fold retract backs the body off (the server's default, server/supervisor.py).
RETRACT_BACK_OFF_M = 0.2


def wall_normal_W(direction_deg: float) -> tuple[float, float, float]:
    """The wall's normal (towards the robot) for a push ``direction_deg`` off the arm axis, in the
    horizontal plane: 0 is a wall square to the arm; positive turns the normal towards +y_W. The wall
    is frictionless on the built-in plant, so the contact force on the end effector is along this
    normal: the load comes ``direction_deg`` off the arm's axis."""
    a = np.radians(direction_deg)
    return (-float(np.cos(a)), -float(np.sin(a)), 0.0)


def _retract_targets(
    params: Params, p_WB: tuple[float, ...], yaw: float, p_DE: tuple[float, ...]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The fold retract's targets (server/supervisor.py ``apply``): the body backed off along its
    heading, the arm centred and never extended while backing off a surface."""
    from pliant.control.delta import home_position

    h = home_position(params.delta)
    d = RETRACT_BACK_OFF_M
    body = (p_WB[0] - d * np.cos(yaw), p_WB[1] - d * np.sin(yaw), p_WB[2])
    return (float(body[0]), float(body[1]), float(body[2])), (
        float(h[0]),
        float(h[1]),
        float(min(h[2], p_DE[2])),
    )


def _push(
    params: Params,
    seed: int,
    mode: str,
    duration: float,
    z_start: float,
    z_end: float,
    preload_mm: float,
    base_push_m_s: float,
    ramp_s: float,
    plant: PlantLike | None = None,
    direction_deg: float = 0.0,
    retract: bool = False,
    after_fold_s: float = 2.0,
    settle_s: float = 3.0,
    contact_settle_s: float = 2.0,
) -> tuple[dict[str, Any], Any]:
    """Push on a wall ahead: the arm's height ramps from ``z_start`` to ``z_end`` (m) over ``ramp_s``
    while the base target advances at ``base_push_m_s``, until the plant's arm folds. ``retract``: the
    safety state machine's fold retract acts on the monitor's level (server/safety.py ``evaluate``;
    the retract outranks the push: the operator's inputs stop while it holds)."""
    from pliant.server.safety import SafetyConfig, SafetyInputs, SafetyState, evaluate

    model = params.stiffness
    z0 = z_start
    n_W = wall_normal_W(direction_deg)
    targets = Targets(p_WB=BODY_P, p_DE=(0.0, 0.0, z0), compensate=False)
    rig = make_rig(params, SimConfig(seed=seed, surface=None), targets, plant)
    ctl = rig.controller
    run(rig, settle_s)  # settle in free flight
    # A wall ahead, placed so that the end effector, where it hovers now, presses it by preload_mm
    # along its normal (a gap when negative), as an experimenter places it: a drawn plant's mount and
    # link errors put its end effector millimetres from the nominal one, and a tilted wall placed by
    # the nominal one could start a push several millimetres deep.
    ee = rig.sim.truth().p_WE
    point = (
        float(ee[0] + preload_mm / 1000.0 * n_W[0]),
        float(ee[1] + preload_mm / 1000.0 * n_W[1]),
        float(ee[2] + preload_mm / 1000.0 * n_W[2]),
    )
    rig.sim.set_surface(Surface(point, n_W))
    log: dict[str, list[float]] = {
        k: [] for k in ("t", "ft", "k", "level", "fold_level", "knee", "ankle", "est", "x", "true", "pred")
    }
    # Time counts from the push's start; the settle in contact is logged too (t < 0): an arm that
    # folds under the preload folds in the log, with its force.
    t0 = rig.sim.t + contact_settle_s
    safety: dict[str, Any] = {"state": SafetyState.NOMINAL, "since": None, "clear_from": None}
    cfg_log: list[tuple[Any, Any, float, bool]] = []
    fp = params.folding

    def rec(rig_, r) -> None:  # noqa: ANN001
        sim = rig_.sim
        t = sim.t - t0
        f = r.out.folding if r.out is not None else None
        m = min(f.knee_margin, f.ankle_margin) if f else 1.0
        level = f.level if f else "ok"
        if retract:
            if level == "critical":
                safety["clear_from"] = None
            elif safety["clear_from"] is None:
                safety["clear_from"] = t
            clear = 0.0 if safety["clear_from"] is None else t - safety["clear_from"]
            new, _act, why = evaluate(
                safety["state"], SafetyInputs(t, fold_level=level, fold_clear_for_s=clear), SafetyConfig()
            )
            if why is not None and new != safety["state"]:
                if new == SafetyState.FOLD_RETRACT:
                    safety["since"] = safety["since"] if safety["since"] is not None else t
                    vs = rig_.sim.state
                    body, arm = _retract_targets(params, vs[0], 0.0, ctl.targets.p_DE)
                    ctl.set_targets(p_WB=body, p_DE=arm)
                safety["state"] = new
        if safety["state"] != SafetyState.FOLD_RETRACT and safety["since"] is None and t >= 0.0:
            # The operator's inputs: the arm height (stiffness) ramp, the base pushing.
            frac = min(max(t / ramp_s, 0.0), 1.0)
            z = z_start + (z_end - z_start) * frac
            bx = BODY_P[0] + base_push_m_s * t
            ctl.set_targets(p_DE=(0.0, 0.0, z), p_WB=(bx, BODY_P[1], BODY_P[2]))
        log["t"].append(t)
        log["ft"].append(sim.ft_normal_N())
        log["k"].append(model.stiffness_clamped(ctl.targets.p_DE[2]))
        log["level"].append(level_rank(level))
        # The folding warning proper: the fold margin below the caution / critical thresholds.
        log["fold_level"].append(2 if m < fp.critical_margin else (1 if m < fp.caution_margin else 0))
        log["knee"].append(f.knee_margin if f else 1.0)
        log["ankle"].append(f.ankle_margin if f else 1.0)
        log["est"].append(f.load_N if f else 0.0)
        log["x"].append(sim.state[0][0])
        log["true"].append(sim.contact_N)
        # The monitor's prediction of the fold force at this configuration (its law).
        log["pred"].append(min(f.knee_force_N, f.ankle_force_N) if f else float("nan"))
        cfg_log.append(
            (sim.contact_W, sim.state[2], f.height_m if f else float("nan"), bool(f and f.unmeasured))
        )

    # Run until the fold (plus after_fold_s to see the force drop) or the duration; with the retract,
    # until it has held the arm clear for 3 s.
    run(rig, contact_settle_s, rec)  # settle in contact
    t_end = duration
    if rig.sim.folded:  # folded under the preload, before the push
        t_end = (rig.sim.fold_time or 0.0) - t0 + after_fold_s
    step = 0.5
    t = 0.0
    while t < t_end:
        run(rig, step, rec)
        t += step
        if rig.sim.folded and t_end == duration:
            t_end = min(duration, (rig.sim.fold_time or 0.0) - t0 + after_fold_s)
        if retract and safety["since"] is not None and not rig.sim.folded and t > safety["since"] + 3.0:
            break
    sim = rig.sim
    ts = np.array(log["t"])
    ft = np.array(log["ft"])
    lv = np.array(log["fold_level"])
    fold_t = (sim.fold_time - t0) if sim.fold_time is not None else None
    before = ts <= (fold_t if fold_t is not None else ts[-1])
    caution = ts[(lv >= 1) & before]
    critical = ts[(lv >= 2) & before]
    first_caution = float(caution[0]) if caution.size else None
    first_critical = float(critical[0]) if critical.size else None
    # How far the monitor's prediction is from the plant's actual fold: both at the last tick before
    # the fold (the true contact force then is the fold force).
    tru = np.array(log["true"])
    pred = np.array(log["pred"])
    est = np.array(log["est"])
    i_f = int(np.nonzero(before)[0][-1]) if before.any() else len(ts) - 1
    actual = float(tru[i_f]) if fold_t is not None else None
    predicted = float(pred[i_f]) if fold_t is not None else None
    # The configuration and the load direction at the fold (or at the peak force without one).
    cfg = _configuration(params, cfg_log[i_f] if cfg_log else None)
    res = {
        "mode": mode,
        "fold_mode": sim.folded or None,
        "peak_force_N": float(ft[before].max()) if before.any() else 0.0,
        "fold_time_s": fold_t,
        "first_caution_time_s": first_caution,
        "first_critical_time_s": first_critical,
        "warning_lead_s": (fold_t - first_caution)
        if (fold_t is not None and first_caution is not None)
        else None,
        "critical_lead_s": (fold_t - first_critical)
        if (fold_t is not None and first_critical is not None)
        else None,
        "stiffness_start_N_per_m": model.stiffness_clamped(z_start),
        "stiffness_end_N_per_m": model.stiffness_clamped(z_end),
        "height_start_mm": 1000.0 * z_start,
        "height_end_mm": 1000.0 * z_end,
        "direction_deg": direction_deg,
        "base_push_m_s": base_push_m_s,
        "actual_fold_force_N": actual,
        "monitor_fold_force_N": predicted,
        "monitor_prediction_error_N": (predicted - actual)
        if (actual is not None and predicted is not None)
        else None,
        "monitor_load_at_fold_N": float(est[i_f]) if fold_t is not None else None,
        "fold_retract": retract,
        "retract_time_s": safety["since"],
        "fold_prevented": (retract and fold_t is None and safety["since"] is not None),
        **cfg,
        "real_time_factor": rig.real_time_factor,
        "series": {
            "t_s": ts.tolist()[::5],
            "force_N": ft.tolist()[::5],
            "stiffness_N_per_m": log["k"][::5],
            "level": lv.tolist()[::5],
            "estimated_load_N": log["est"][::5],
        },
    }
    fig, ax = figure(figsize=(8, 4.2))
    ax.plot(ts, ft, color="C0", alpha=0.35, lw=0.6, label="F/T force (raw)")
    kern = np.ones(25) / 25
    ax.plot(
        ts[12:-12],
        np.convolve(ft, kern, mode="same")[12:-12],
        color="C0",
        lw=1.6,
        label="F/T force (filtered)",
    )
    ax.plot(ts, log["est"], color="C2", lw=0.6, alpha=0.5, label="monitor's load (from servo torques)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("interaction force (N)", color="C0")
    ax2 = ax.twinx()
    ax2.plot(ts, log["k"], color="C3", lw=1.5, label="arm stiffness")
    ax2.set_ylabel("stiffness k_s (N/m)", color="C3")
    ax2.set_ylim(0, 320)
    if fold_t is not None:
        ax.axvline(fold_t, color="k", ls="--", label=f"{sim.folded} folding")
    if first_caution is not None:
        ax.axvline(first_caution, color="orange", ls=":", label="caution")
    if first_critical is not None:
        ax.axvline(first_critical, color="red", ls=":", label="critical")
    title = (
        "Interaction with increasing stiffness"
        if mode == "stiff"
        else "Interaction with constant low stiffness"
    )
    ax.set_title(f"{title}: peak {res['peak_force_N']:.2f} N, {sim.folded or 'no'} fold")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    return res, fig


def _configuration(params: Params, entry: tuple[Any, Any, float, bool] | None) -> dict[str, Any]:
    """The configuration at the fold: the monitor's height, the true contact force's direction off
    the arm's axis in D (signed in the wall's tilt plane, at the body's attitude), its magnitude, and
    whether the monitor called the configuration unmeasured."""
    if entry is None:
        return {"fold_height_mm": None, "load_direction_deg": None, "unmeasured_at_fold": None}
    f_W, q, h, unmeasured = entry
    R = rot_of(q)
    f_D = params.mount.R_BD.T @ (R.T @ np.asarray(f_W, dtype=float))
    # The load on the plate pushes towards the base (-z_D); its angle off that axis, signed by the
    # lateral component in the plane the wall turns in (y_W at level flight: D's axis R_DB y_B).
    y_D = params.mount.R_BD.T @ np.array([0.0, 1.0, 0.0])
    axial = -float(f_D[2])
    lat = float(f_D @ y_D)
    ang = float(np.degrees(np.arctan2(-lat, axial))) if np.hypot(axial, lat) > 1e-9 else 0.0
    return {
        "fold_height_mm": 1000.0 * h if np.isfinite(h) else None,
        "load_direction_deg": ang,
        "load_D_N": [float(x) for x in f_D],
        "unmeasured_at_fold": unmeasured,
    }


def configuration_height(
    params: Params, height_mm: float | None = None, stiffness: float | None = None, default_k: float = 0.0
) -> float:
    """The arm height (m) of a push: ``height_mm``, or the height of stiffness ``stiffness`` (N/m) on
    the parameter file's model, or that of ``default_k``. Both given, or one outside the
    characterised range, is an error."""
    model = params.stiffness
    if height_mm is not None and stiffness is not None:
        raise InvalidInputError("give the configuration as a height or as a stiffness, not both")
    if height_mm is not None:
        z = float(height_mm) / 1000.0
        if not (np.isfinite(z) and model.z_min - 1e-9 <= z <= model.z_max + 1e-9):
            raise InvalidInputError(
                f"height {height_mm} mm is outside the characterised range "
                f"{model.z_min * 1e3:.0f}-{model.z_max * 1e3:.0f} mm"
            )
        return z
    k = default_k if stiffness is None else float(stiffness)
    lo, hi = model.k_range
    if not (np.isfinite(k) and lo - 0.5 <= k <= hi + 0.5):  # the model's ends are 79.996 and 289.98 N/m
        raise InvalidInputError(f"stiffness {k} N/m is outside the arm's range {lo:.0f}-{hi:.0f} N/m")
    return float(model.height_for(min(max(k, lo), hi)))


def _direction(direction_deg: float) -> float:
    d = float(direction_deg)
    if not (np.isfinite(d) and abs(d) <= 60.0):
        raise InvalidInputError(
            f"push direction {direction_deg} deg: must be within +-60 deg of the arm's axis"
        )
    return d


def push_stiff(
    params: Params,
    seed: int = 0,
    duration: float = 40.0,
    ramp_s: float = 24.0,
    plant: PlantLike | None = None,
    height_mm: float | None = None,
    stiffness: float | None = None,
    direction_deg: float = 0.0,
) -> tuple[dict[str, Any], Any]:
    """In light contact, raise the stiffness to 290 N/m by extending the arm until it folds; the
    ramp starts at ``height_mm`` or ``stiffness`` (default 200 N/m), on a wall ``direction_deg`` off
    the arm's axis."""
    z0 = configuration_height(params, height_mm, stiffness, 200.0)
    return _push(
        params,
        seed,
        "stiff",
        duration,
        z_start=z0,
        z_end=params.stiffness.height_for(model_max(params)),
        preload_mm=3.0,
        base_push_m_s=0.0,
        ramp_s=ramp_s,
        plant=plant,
        direction_deg=_direction(direction_deg),
    )


def push_soft(
    params: Params,
    seed: int = 0,
    duration: float = 40.0,
    push_m_s: float = 0.01,
    plant: PlantLike | None = None,
    height_mm: float | None = None,
    stiffness: float | None = None,
    direction_deg: float = 0.0,
    retract: bool = False,
    after_fold_s: float = 2.0,
    settle_s: float = 3.0,
    contact_settle_s: float = 2.0,
    preload_mm: float = 1.0,
) -> tuple[dict[str, Any], Any]:
    """Keep one configuration (default the softest; ``height_mm`` or ``stiffness``) and push further
    with the base at ``push_m_s`` on a wall ``direction_deg`` off the arm's axis until the arm
    folds (``retract``: with the safety state machine's fold retract). ``preload_mm`` < 0 starts with
    a gap: the contact is made by the push itself."""
    z = configuration_height(params, height_mm, stiffness, params.stiffness.k_range[0])
    return _push(
        params,
        seed,
        "soft",
        duration,
        z_start=z,
        z_end=z,
        preload_mm=preload_mm,
        base_push_m_s=push_m_s,
        ramp_s=1.0,
        plant=plant,
        direction_deg=_direction(direction_deg),
        retract=retract,
        after_fold_s=after_fold_s,
        settle_s=settle_s,
        contact_settle_s=contact_settle_s,
    )


def model_max(params: Params) -> float:
    return params.stiffness.k_range[1]
