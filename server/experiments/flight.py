"""Free-flight experiments: thrust, hover at pitch references, flight time."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pliant.control.allocation import max_thrust_N
from pliant.control.battery import flight_time_min
from pliant.control.params import Params
from pliant.hardware.sim import SimConfig
from pliant.server.controller import Targets
from pliant.server.experiments.common import PlantLike, figure, make_rig, rot_of, run

PAPER_THRUST_KGF = 4.85
PAPER_TW = 2.43


def thrust(params: Params, seed: int = 0, plant: PlantLike | None = None) -> tuple[dict[str, Any], Any]:
    """Virtual thrust stand: the vehicle on the ground, every rotor commanded to full speed; thrust
    read from the plant's rotors (their own k_f) once their speeds have settled, against the model's
    maximum."""
    v = params.vehicle
    # On a stand 1 m above the floor: out of ground effect, as a thrust stand measures.
    rig = make_rig(
        params,
        SimConfig(seed=seed, start_p_WB=(0.0, 0.0, -1.0), start_hovering=True, hold_body=True),
        Targets(),
        plant,
    )
    sim = rig.sim
    sim.set_armed(True)
    speeds, thrusts = [], []
    for frac in np.linspace(0.0, 1.0, 21):
        Tg = frac * v.group_thrust_max
        sim.command_actuators(Tg, Tg, frac * v.tail_thrust_max, 0.0, 0.0)
        sim.run(0.3)  # 10 motor time constants
        om = sim.act.omega
        T = sum(abs(x) for x in sim.rotor_thrusts_N())
        speeds.append(om[0])
        thrusts.append(T)
    t_max = thrusts[-1]
    res = {
        "max_thrust_N": t_max,
        "max_thrust_kgf": t_max / v.gravity,
        "model_max_thrust_N": max_thrust_N(v),
        "thrust_to_weight": t_max / (sim.plant.mass * v.gravity),
        "mass_kg": sim.plant.mass,
        "omega_max_rad_s": v.omega_max,
        "paper": {"max_thrust_kgf": PAPER_THRUST_KGF, "thrust_to_weight": PAPER_TW},
        "curve": {"omega_rad_s": speeds, "thrust_N": thrusts},
    }
    fig, ax = figure(figsize=(6.4, 4.2))
    ax.plot(speeds, np.array(thrusts) / v.gravity, "-o", ms=3, label="simulated rotors (all five)")
    ax.axhline(sim.plant.mass, color="gray", ls="--", label=f"take-off mass {sim.plant.mass:.2f} kg")
    ax.axhline(PAPER_THRUST_KGF, color="C3", ls=":", label=f"paper: {PAPER_THRUST_KGF} kgf")
    ax.set_xlabel("main rotor speed ω (rad/s)")
    ax.set_ylabel("total thrust (kgf)")
    ax.set_title(f"Thrust: {t_max / v.gravity:.2f} kgf max, thrust-to-weight {res['thrust_to_weight']:.2f}")
    ax.grid(alpha=0.3)
    ax.legend()
    return res, fig


def hover_pitch(
    params: Params,
    seed: int = 0,
    pitches_deg: tuple[float, ...] = (-20, -15, -10, -5, 0, 5, 10, 15, 20),
    settle_s: float = 4.0,
    measure_s: float = 6.0,
    plant: PlantLike | None = None,
) -> tuple[dict[str, Any], Any]:
    """Hover at fixed pitch references in still air (the overactuated platform's point): the pitch is
    ramped over 2 s, held while settling, then position and pitch errors are measured."""
    results = []
    traces = []
    for k, pd in enumerate(pitches_deg):
        target = (0.0, 0.0, -1.0)
        rig = make_rig(params, SimConfig(seed=seed + k), Targets(p_WB=target, compensate=False), plant)
        ctl = rig.controller
        ramp = 2.0
        t = 0.0
        while t < ramp:
            ctl.set_targets(pitch=math.radians(pd) * min(t / ramp, 1.0))
            run(rig, 0.1)
            t += 0.1
        ctl.set_targets(pitch=math.radians(pd))
        run(rig, settle_s)
        pos_err: list[float] = []
        pitch_err: list[float] = []
        tilts: list[tuple[float, float]] = []
        ts: list[float] = []

        def rec(rig_, r, pd=pd, target=target, pos_err=pos_err, pitch_err=pitch_err, tilts=tilts, ts=ts):  # noqa: ANN001
            tr = rig_.sim.truth()
            pos_err.append(float(np.linalg.norm(np.array(tr.p_WB) - target)))
            R = rot_of(tr.q_WB)
            pitch_err.append(math.degrees(math.asin(max(-1.0, min(1.0, -R[2, 0])))) - pd)
            tilts.append((math.degrees(rig_.sim.act.tilt[0]), math.degrees(rig_.sim.act.tilt[1])))
            ts.append(tr.t_s)

        run(rig, measure_s, rec)
        pe, qe = np.array(pos_err), np.array(pitch_err)
        results.append(
            {
                "pitch_deg": pd,
                "position_error_rms_m": float(np.sqrt(np.mean(pe**2))),
                "position_error_max_m": float(pe.max()),
                "pitch_error_rms_deg": float(np.sqrt(np.mean(qe**2))),
                "tilt_alpha0_deg": float(np.mean([a for a, _ in tilts])),
                "tilt_alpha1_deg": float(np.mean([b for _, b in tilts])),
                "real_time_factor": rig.real_time_factor,
            }
        )
        traces.append((pd, np.array(ts), pe))
    res = {"results": results, "settle_s": settle_s, "measure_s": measure_s}
    fig, (a1, a2) = figure(1, 2, figsize=(12, 4.4), constrained_layout=True)
    pd_ = [r["pitch_deg"] for r in results]
    a1.bar(
        pd_,
        [1000 * r["position_error_rms_m"] for r in results],
        width=3.5,
        color="C0",
        label="position error RMS (mm)",
    )
    a1.plot(
        pd_,
        [100 * r["pitch_error_rms_deg"] for r in results],
        "k-o",
        ms=4,
        label="pitch error RMS (0.01 deg)",
    )
    a1.set_xlabel("pitch reference (deg)")
    a1.set_ylabel("error RMS (mm  |  0.01 deg)")
    a1.set_title("Hover at constant pitch, still air (acceptance: 30 mm)")
    a1.legend(loc="upper center")
    a1.grid(alpha=0.3)
    a2.plot(pd_, [r["tilt_alpha0_deg"] for r in results], "-o", label="α0 (group 34)")
    a2.plot(pd_, [r["tilt_alpha1_deg"] for r in results], "-s", label="α1 (group 12)")
    a2.set_xlabel("pitch reference (deg)")
    a2.set_ylabel("rotor tilt (deg)")
    a2.set_title("Tilts cancel the body pitch (thrust stays vertical)")
    a2.grid(alpha=0.3)
    a2.legend()
    return res, fig


def flight_time(
    params: Params, seed: int = 0, sim_check_s: float = 20.0, plant: PlantLike | None = None
) -> tuple[dict[str, Any], Any]:
    """Hover time against take-off mass from the battery model through the paper's two points, and a
    check at the configured mass: the simulator's drain over ``sim_check_s`` of hover, extrapolated."""
    b = params.battery
    masses = np.linspace(1.5, 2.8, 27)
    times = [flight_time_min(float(m), b) for m in masses]
    rig = make_rig(params, SimConfig(seed=seed), Targets(compensate=False), plant)
    run(rig, sim_check_s)
    used = rig.sim.energy_Wh
    # The plant's own battery (the MuJoCo plant's pack; the built-in one is the parameter file's).
    sim_minutes = rig.sim.usable_energy_Wh() / used * sim_check_s / 60.0 if used > 0 else math.inf
    m0 = params.vehicle.mass
    res = {
        "masses_kg": masses.tolist(),
        "flight_time_min": times,
        "paper_points": [
            {"mass_kg": b.mass_a_kg, "flight_time_min": b.time_a_min},
            {"mass_kg": b.mass_b_kg, "flight_time_min": b.time_b_min},
        ],
        "model_at_paper_points_min": [flight_time_min(b.mass_a_kg, b), flight_time_min(b.mass_b_kg, b)],
        "mass_kg": m0,
        "flight_time_at_mass_min": flight_time_min(m0, b),
        "simulated_hover_at_mass_min": sim_minutes,
        "simulated_mass_kg": rig.sim.plant.mass,
    }
    fig, ax = figure(figsize=(6.4, 4.2))
    ax.plot(masses, times, label="model t = t_a (m/m_a)^-n")
    ax.plot(
        [b.mass_a_kg, b.mass_b_kg],
        [b.time_a_min, b.time_b_min],
        "o",
        color="C3",
        ms=8,
        label="paper: 18 min @ 1.7 kg, 7 min @ 2.5 kg",
    )
    ax.plot([m0], [sim_minutes], "kx", ms=10, mew=2, label=f"simulated hover at {m0:.1f} kg")
    ax.set_xlabel("take-off mass (kg)")
    ax.set_ylabel("hover flight time (min)")
    ax.set_title("Flight time, 4S 5000 mAh")
    ax.grid(alpha=0.3)
    ax.legend()
    return res, fig


def attitude_error_deg(q_WB: tuple[float, float, float, float], pitch: float, yaw: float) -> float:
    """Angle (deg) of the rotation between the attitude and the reference ``Rz(yaw) Ry(pitch)``."""
    from pliant.control.pose import reference_rotation

    R = rot_of(q_WB)
    Rr = np.array(reference_rotation(pitch, yaw)).reshape(3, 3)
    c = (np.trace(Rr.T @ R) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, float(c)))))


def hover_payload(
    params: Params,
    seed: int = 0,
    payload_kg: float = 0.2,
    attach_s: float = 5.0,
    after_s: float = 15.0,
    plant: PlantLike | None = None,
) -> tuple[dict[str, Any], Any]:
    """Hover holding the end effector still (compensation on); ``payload_kg`` is grasped at the end
    effector ``attach_s`` in. The controller is not told: the integrals have to find the extra
    weight (thrust) and its moment (tail and attitude integral). The errors are the truth's."""
    target = (0.0, 0.0, -1.0)
    rig = make_rig(params, SimConfig(seed=seed), Targets(p_WB=target, compensate=True), plant)
    log: dict[str, list[float]] = {"t": [], "pos": [], "att": [], "ee": []}
    from pliant.server.experiments.common import ee_reference_W

    ee_ref = ee_reference_W(params, rig.controller.targets)
    n = [0]

    def rec(rig_, r) -> None:  # noqa: ANN001
        n[0] += 1
        if n[0] % 5:
            return
        tr = rig_.sim.truth()
        log["t"].append(tr.t_s)
        log["pos"].append(float(np.linalg.norm(np.asarray(tr.p_WB) - target)))
        log["att"].append(attitude_error_deg(tr.q_WB, 0.0, 0.0))
        log["ee"].append(float(np.linalg.norm(np.asarray(tr.p_WE) - ee_ref)))

    run(rig, attach_s, rec)
    t0 = rig.sim.t
    rig.sim.attach_payload(payload_kg)
    run(rig, after_s, rec)
    t = np.array(log["t"]) - t0
    pos, att, ee = np.array(log["pos"]), np.array(log["att"]), np.array(log["ee"])
    after = t >= 10.0
    win = (t >= 10.0) & (t <= 11.0)
    out_of_2cm = t[(t > 0) & (pos >= 0.02)]
    res: dict[str, Any] = {
        "payload_kg": payload_kg,
        "attach_s": attach_s,
        # The largest body position error in the second after 10 s (truth, m).
        "error_after_10s_m": float(pos[win].max()) if win.any() else math.nan,
        "error_after_10s_definition": "max of the true body position error over 10-11 s after attaching",
        "error_max_after_10s_m": float(pos[after].max()) if after.any() else math.nan,
        "attitude_error_after_10s_deg": float(att[win].max()) if win.any() else math.nan,
        "ee_error_after_10s_m": float(ee[win].max()) if win.any() else math.nan,
        "peak_error_m": float(pos[t > 0].max()),
        "peak_attitude_error_deg": float(att[t > 0].max()),
        "back_within_2cm_s": float(out_of_2cm[-1]) if out_of_2cm.size else 0.0,
        "real_time_factor": rig.real_time_factor,
        "series": {"t_s": t.tolist()[::2], "position_error_m": pos.tolist()[::2]},
    }
    fig, (a1, a2) = figure(1, 2, figsize=(11, 4.2))
    a1.plot(t, 100 * pos, label="body position error")
    a1.plot(t, 100 * ee, lw=0.8, label="end-effector error")
    a1.axhline(2.0, color="k", ls=":", label="2 cm")
    a1.axvline(0.0, color="gray", ls="--", label=f"{1000 * payload_kg:.0f} g attached")
    a1.axvline(10.0, color="C3", ls=":", label="10 s later")
    a1.set_xlabel("time since the payload was attached (s)")
    a1.set_ylabel("error (cm)")
    a1.set_title(f"Payload {1000 * payload_kg:.0f} g: {100 * res['error_after_10s_m']:.2f} cm after 10 s")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(t, att, color="C2")
    a2.axhline(0.5, color="k", ls=":", label="0.5 deg")
    a2.set_xlabel("time since the payload was attached (s)")
    a2.set_ylabel("attitude error (deg)")
    a2.set_title("attitude error (truth)")
    a2.legend()
    a2.grid(alpha=0.3)
    return res, fig
