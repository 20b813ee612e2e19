"""The simulated robot's own description: what the robot *is*, apart from what the controller believes.

The controller flies with :class:`pliant.control.params.Params`; the simulator flies a
:class:`Plant`. A plant is built from the controller's parameters plus a plant file
(``default_plant.toml`` beside this module): deviations from the controller's model (mass, inertia,
per-rotor thrust coefficients, CoM, rotor and arm geometry, servo zeros, mocap biases) and plant-only
quantities the controller has no parameter for (rotor spin directions and drag, tilt backlash, crease
mechanics, latencies, dropouts, battery sag). Each entry has a default uncertainty (one standard
deviation) and its reason; :func:`sample_plant` draws one plant from them for a seed,
:func:`nominal_plant` is the controller's own model (every deviation zero).
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np

from pliant.control.delta import DeltaGeometry
from pliant.control.errors import ParamsError
from pliant.control.params import Params
from pliant.control.stiffness import StiffnessModel

V3 = tuple[float, float, float]
Mat3 = tuple[float, float, float, float, float, float, float, float, float]
DEFAULT_PLANT_FILE = "default_plant.toml"

# key -> (shape, lo, hi): shape () scalar, (n,) list, (n, 3) list of 3-vectors. The range clips draws
# and rejects a file's value outside it.
_INF = math.inf
PLANT_SCHEMA: dict[str, dict[str, tuple[tuple[int, ...], float, float]]] = {
    "body": {
        "mass_error_rel": ((), -0.5, 1.0),
        "inertia_error_rel": ((3,), -0.6, 2.0),
        "com_offset_m": ((3,), -0.1, 0.1),
        "drag_error_rel": ((), -0.9, 5.0),
    },
    "rotors": {
        "k_f_error_rel": ((5,), -0.5, 0.5),
        "k_m_m": ((5,), 0.0, 0.1),
        "spin": ((5,), -1.0, 1.0),
        "position_error_m": ((3, 3), -0.1, 0.1),
        "tilt_axis_error_rad": ((2, 3), -0.3, 0.3),
        "tail_axis_error_rad": ((3,), -0.3, 0.3),
        "motor_tau_error_rel": ((), -0.8, 3.0),
    },
    "tilt": {
        "offset_rad": ((2,), -0.3, 0.3),
        "backlash_rad": ((2,), 0.0, 0.2),
        "sign": ((2,), -1.0, 1.0),
        "tau_error_rel": ((), -0.8, 3.0),
    },
    "arm": {
        "mount_position_error_m": ((3,), -0.05, 0.05),
        "mount_rotation_error_rad": ((3,), -0.2, 0.2),
        "link_length_error_rel": ((5,), -0.2, 0.2),
        "servo_zero_offset_rad": ((3,), -0.2, 0.2),
        "delay_s": ((), 0.0, 0.5),
        "servo_tau_s": ((), 1e-3, 0.5),
        "servo_rate_max": ((), 0.1, 50.0),
        "moving_mass_kg": ((), 0.0, 1.0),
        "stiffness_error_rel": ((), -0.8, 2.0),
        "lateral_stiffness_ratio": ((), 0.2, 20.0),
    },
    "creases": {
        "knee_bending_stiffness_Nm2": ((), 1e-6, 10.0),
        "knee_capacity_Nm": ((), 1e-6, 10.0),
        "knee_eccentricity_m": ((), 1e-6, 0.05),
        "ankle_capacity_Nm": ((), 1e-6, 10.0),
        "ankle_exponent": ((), 0.0, 10.0),
        "leg_scatter_rel": ((), -0.5, 0.5),
        "fold_residual_stiffness": ((), 0.0, 1.0),
        "fold_collapse_m": ((), 0.0, 0.2),
    },
    "servo_current": {
        "torque_per_amp_error_rel": ((), -0.5, 1.0),
        "lsb_A": ((), 0.0, 0.1),
        "noise_A": ((), 0.0, 1.0),
    },
    "mocap": {
        "position_bias_m": ((3,), -0.05, 0.05),
        "attitude_bias_rad": ((3,), -0.1, 0.1),
        "latency_s": ((), 0.0, 0.2),
        "dropout_rate_hz": ((), 0.0, 100.0),
        "dropout_mean_s": ((), 0.0, 2.0),
    },
    "battery": {
        "internal_resistance_ohm": ((), 0.0, 1.0),
        "thrust_sag_per_V": ((), 0.0, 0.5),
    },
    "aero": {
        "ground_effect_radius_m": ((), 0.0, 1.0),
    },
}


@dataclass(frozen=True)
class PlantEntry:
    """One plant-file entry: its value, one standard deviation and the stated source."""

    value: Any
    uncertainty: Any
    source: str


@dataclass(frozen=True)
class PlantSpec:
    """A parsed plant file: ``entries[section][key]`` and the file it came from."""

    entries: dict[str, dict[str, PlantEntry]]
    path: str

    def value(self, section: str, key: str) -> Any:
        return self.entries[section][key].value

    def uncertainty_table(self) -> list[tuple[str, Any, Any, str]]:
        """(section.key, value, uncertainty, source) for every entry with an uncertainty."""
        rows = []
        for sec, ents in self.entries.items():
            for key, e in ents.items():
                if np.any(np.asarray(e.uncertainty, dtype=float) != 0.0):
                    rows.append((f"{sec}.{key}", e.value, e.uncertainty, e.source))
        return rows


def _array(x: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParamsError(f"{where}: expected numbers, got {x!r}") from None
    if a.shape != shape:
        raise ParamsError(f"{where}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParamsError(f"{where}: values must be finite")
    return a


def plant_spec_from_dict(doc: dict[str, Any], path: str = "<dict>") -> PlantSpec:
    """Validate a parsed plant document (every section and key of the schema, nothing else)."""
    entries: dict[str, dict[str, PlantEntry]] = {}
    for sec, keys in PLANT_SCHEMA.items():
        d = doc.get(sec)
        if not isinstance(d, dict):
            raise ParamsError(f"{path}: missing section [{sec}]")
        unknown = sorted(set(d) - set(keys))
        if unknown:
            raise ParamsError(f"{path}: unknown key {sec}.{unknown[0]}")
        entries[sec] = {}
        for key, (shape, lo, hi) in keys.items():
            where = f"{sec}.{key}"
            if key not in d:
                raise ParamsError(f"{path}: missing key {where}")
            raw = d[key]
            if isinstance(raw, dict):
                if "value" not in raw:
                    raise ParamsError(f"{path}: {where} is a table without 'value'")
                val, unc, src = raw["value"], raw.get("uncertainty", 0.0), str(raw.get("source", ""))
            else:
                val, unc, src = raw, 0.0, ""
            v = _array(val, shape, where)
            u = np.broadcast_to(_array(unc, np.shape(unc), f"{where}.uncertainty"), shape).copy()
            if np.any(u < 0.0):
                raise ParamsError(f"{path}: {where}.uncertainty must be >= 0")
            if np.any(v < lo) or np.any(v > hi):
                raise ParamsError(f"{path}: {where} = {val} is outside the allowed range [{lo}, {hi}]")
            if key in ("spin", "sign") and not np.all(np.isin(v, (-1.0, 1.0))):
                raise ParamsError(f"{path}: {where}: each entry must be 1 or -1")
            entries[sec][key] = PlantEntry(v, u, src)
    unknown_sec = sorted(set(doc) - set(PLANT_SCHEMA))
    if unknown_sec:
        raise ParamsError(f"{path}: unknown section [{unknown_sec[0]}]")
    return PlantSpec(entries, path)


def load_plant_spec(path: str | Path) -> PlantSpec:
    """Load and validate a plant file (TOML); errors name the key."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ParamsError(f"cannot read plant file {p}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamsError(f"{p}: not valid TOML: {exc}") from None
    return plant_spec_from_dict(doc, str(p))


def default_plant_text() -> str:
    return resources.files("pliant.hardware.sim").joinpath(DEFAULT_PLANT_FILE).read_text(encoding="utf-8")


@functools.cache
def default_plant_spec() -> PlantSpec:
    return plant_spec_from_dict(tomllib.loads(default_plant_text()), DEFAULT_PLANT_FILE)


# ---------------------------------------------------------------------------------------------------
# The plant itself


@dataclass(frozen=True)
class Plant:
    """The true robot the simulator integrates. Geometry in the controller's body frame B (FRD, at the
    point the controller believes is the CoM and the motion capture tracks); SI units.

    Rotors 1..5 in the allocation's order. ``group_pivot_B`` (2, 3): where the tilt axes of group 12
    and group 34 cross the group's thrust line; ``tilt_axis_B`` (2, 3) unit axes (positive tilt is a
    right-handed rotation about them); ``thrust_dir0_B`` (3, 3): each group's and the tail's thrust
    direction at zero tilt; ``tail_B`` (3,). ``spin`` (5,): +1 when a rotor spins about its thrust
    direction, so its drag torque on the body is ``-spin * k_m * T * n``.
    """

    mass: float
    inertia_diag: V3
    com_B: V3
    gravity: float
    drag_N_per_m_s: float
    group_pivot_B: tuple[V3, V3]
    tilt_axis_B: tuple[V3, V3]
    thrust_dir0_B: tuple[V3, V3, V3]
    tail_B: V3
    k_f: tuple[float, ...]
    k_m: tuple[float, ...]
    spin: tuple[float, ...]
    omega_max: float
    motor_tau_s: float
    # Tilt servos, index 0 = alpha0 (group 34), 1 = alpha1 (group 12).
    tilt_offset: tuple[float, float]
    tilt_backlash: tuple[float, float]
    tilt_sign: tuple[float, float]
    tilt_tau_s: float
    tilt_rate_max: float
    tilt_max: float
    # Arm.
    delta: DeltaGeometry
    p_BD: V3
    R_BD: Mat3
    servo_zero: V3
    arm_delay_s: float
    arm_tau_s: float
    arm_rate_max: float
    arm_resolution: float
    arm_moving_mass_kg: float
    stiffness: StiffnessModel
    stiffness_scale: float
    lateral_stiffness_ratio: float
    # Creases (hardware/sim/creases.py).
    knee_bending_stiffness: tuple[float, float, float]
    knee_capacity: tuple[float, float, float]
    knee_eccentricity: float
    ankle_capacity: tuple[float, float, float]
    ankle_exponent: float
    fold_residual_stiffness: float
    fold_collapse_m: float
    # Servo current sensing.
    torque_per_amp: float
    current_lsb_A: float
    current_noise_A: float
    # Motion capture.
    mocap_position_bias_m: V3
    mocap_attitude_bias_rad: V3
    mocap_latency_s: float
    mocap_dropout_rate_hz: float
    mocap_dropout_mean_s: float
    mocap_pos_noise_m: float
    mocap_att_noise_rad: float
    mocap_vel_noise_m_s: float
    mocap_rate_noise_rad_s: float
    # Battery and aerodynamics.
    internal_resistance_ohm: float
    thrust_sag_per_V: float
    ground_effect_radius_m: float
    #: Seed the plant was drawn with (None: nominal or hand-built).
    seed: int | None = None

    def with_changes(self, **changes: Any) -> Plant:
        """A copy with some fields replaced (e.g. ``tilt_sign=(1, -1)`` for a sign-error test)."""
        return replace(self, **changes)


def _rotvec_mat(r: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(r))
    if a < 1e-15:
        return np.eye(3)
    k = r / a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(a) * K + (1.0 - math.cos(a)) * (K @ K)


def _t3(a: Any) -> V3:
    x = np.asarray(a, dtype=np.float64).ravel().tolist()
    return (x[0], x[1], x[2])


def _draw(spec: PlantSpec, rng: np.random.Generator | None) -> dict[str, dict[str, np.ndarray]]:
    """Every entry's value, plus a truncated normal draw of its uncertainty when ``rng`` is given."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for sec, keys in PLANT_SCHEMA.items():
        out[sec] = {}
        for key, (shape, lo, hi) in keys.items():
            e = spec.entries[sec][key]
            v = np.array(e.value, dtype=np.float64)
            if rng is not None:
                z = np.clip(rng.standard_normal(shape), -3.0, 3.0)
                v = np.clip(v + e.uncertainty * z, lo, hi)
            out[sec][key] = v
    return out


def build_plant(
    params: Params,
    config: Any = None,
    spec: PlantSpec | None = None,
    seed: int | None = None,
    nominal: bool = False,
) -> Plant:
    """The plant for ``params`` (the controller's model), ``config`` (a
    :class:`pliant.hardware.sim.SimConfig`; its drag and motion-capture noise are the nominal ones)
    and a plant file ``spec`` (default: the shipped one).

    ``nominal=True``: the controller's own model (every deviation zero, latencies and servo dynamics
    as the parameter file assumes, no backlash, no dropouts, no sag), with the crease mechanics at
    their calibrated values. Otherwise the spec's values, and with ``seed`` a draw over its
    uncertainties (deterministic for the seed)."""
    from pliant.hardware.sim.simulator import SimConfig

    c = config if config is not None else SimConfig()
    spec = spec or default_plant_spec()
    rng = np.random.default_rng([0x9E37, seed]) if (seed is not None and not nominal) else None
    d = _draw(spec, rng)
    v = params.vehicle
    g = params.delta
    b, r, t, a, cr, sc, mc, bt = (
        d["body"],
        d["rotors"],
        d["tilt"],
        d["arm"],
        d["creases"],
        d["servo_current"],
        d["mocap"],
        d["battery"],
    )
    if nominal:
        # Only the plant-only quantities the controller's model implicitly has (spin directions that
        # cancel, drag ratios, crease mechanics) are kept; every deviation is zero.
        for sec in d.values():
            for key, val in sec.items():
                if key.endswith(("_error_rel", "_error_m", "_error_rad")) or key in (
                    "com_offset_m",
                    "offset_rad",
                    "backlash_rad",
                    "servo_zero_offset_rad",
                    "position_bias_m",
                    "attitude_bias_rad",
                    "leg_scatter_rel",
                ):
                    sec[key] = np.zeros_like(val)
    # Rotor geometry from the controller's allocation geometry (ERRATA 1), as built.
    pos_err = r["position_error_m"]
    p12 = np.array([0.0, -v.l1, 0.0]) + pos_err[0]
    p34 = np.array([0.0, v.l1, 0.0]) + pos_err[1]
    p5 = np.array([-v.l2, 0.0, 0.0]) + pos_err[2]
    # Tilt axes point outwards along each group's arm: group 34 (y = +l1) about +y_B, group 12
    # (y = -l1) about -y_B. A positive tilt then gives group 34 a thrust (-sin a0, 0, -cos a0) and
    # group 12 (sin a1, 0, -cos a1): f_x = T12 sin a1 - T34 sin a0, the allocation's mirrored tilts.
    ax12 = _rotvec_mat(r["tilt_axis_error_rad"][0]) @ np.array([0.0, -1.0, 0.0])
    ax34 = _rotvec_mat(r["tilt_axis_error_rad"][1]) @ np.array([0.0, 1.0, 0.0])
    down = np.array([0.0, 0.0, -1.0])
    n5 = _rotvec_mat(r["tail_axis_error_rad"]) @ down
    k_f_nom = np.array([v.k_f, v.k_f, v.k_f, v.k_f, v.k_f_rear])
    k_m = r["k_m_m"].copy()
    if nominal:
        k_m[4] = v.k_d  # the allocation's tail drag ratio exactly
    kf = k_f_nom * (1.0 + r["k_f_error_rel"])
    # Arm.
    le = a["link_length_error_rel"]
    delta = DeltaGeometry(
        float(g.r_D * (1 + le[0])),
        float(g.r_E * (1 + le[1])),
        float(g.l_p * (1 + le[2])),
        float(g.l_m * (1 + le[3])),
        float(g.l_e * (1 + le[4])),
        g.leg_angles,
        g.theta_min,
        g.theta_max,
    )
    R_BD = _rotvec_mat(a["mount_rotation_error_rad"]) @ params.mount.R_BD
    p_BD = params.mount.p_BD + a["mount_position_error_m"]
    s = params.arm_servo
    scatter = np.ones(3)
    if rng is not None:  # each leg's creases scatter on their own (hand folding)
        sd = spec.entries["creases"]["leg_scatter_rel"].uncertainty
        scatter = 1.0 + sd * np.clip(rng.standard_normal(3), -3.0, 3.0)
    kc = float(cr["knee_bending_stiffness_Nm2"])
    return Plant(
        mass=v.mass * (1.0 + float(b["mass_error_rel"])),
        inertia_diag=_t3(np.asarray(v.inertia_diag) * (1.0 + b["inertia_error_rel"])),
        com_B=_t3(b["com_offset_m"]),
        gravity=v.gravity,
        drag_N_per_m_s=c.drag_N_per_m_s * (1.0 + float(b["drag_error_rel"])),
        group_pivot_B=(_t3(p12), _t3(p34)),
        tilt_axis_B=(_t3(ax12), _t3(ax34)),
        thrust_dir0_B=(_t3(down), _t3(down), _t3(n5)),
        tail_B=_t3(p5),
        k_f=tuple(kf.tolist()),
        k_m=tuple(k_m.tolist()),
        spin=tuple(r["spin"].tolist()),
        omega_max=v.omega_max,
        motor_tau_s=v.motor_tau_s * (1.0 + float(r["motor_tau_error_rel"])),
        tilt_offset=(float(t["offset_rad"][0]), float(t["offset_rad"][1])),
        tilt_backlash=(float(t["backlash_rad"][0]), float(t["backlash_rad"][1])),
        tilt_sign=(float(t["sign"][0]), float(t["sign"][1])),
        tilt_tau_s=v.tilt_tau_s * (1.0 + float(t["tau_error_rel"])),
        tilt_rate_max=v.tilt_rate_max,
        tilt_max=v.tilt_max,
        delta=delta,
        p_BD=_t3(p_BD),
        R_BD=cast(Mat3, tuple(R_BD.ravel().tolist())),
        servo_zero=_t3(a["servo_zero_offset_rad"]),
        arm_delay_s=s.delay_s if nominal else float(a["delay_s"]),
        arm_tau_s=s.tau_s if nominal else float(a["servo_tau_s"]),
        arm_rate_max=s.rate_max if nominal else float(a["servo_rate_max"]),
        arm_resolution=s.resolution,
        arm_moving_mass_kg=float(a["moving_mass_kg"]),
        stiffness=params.stiffness,
        stiffness_scale=1.0 + float(a["stiffness_error_rel"]),
        lateral_stiffness_ratio=c.lateral_stiffness_ratio if nominal else float(a["lateral_stiffness_ratio"]),
        knee_bending_stiffness=_t3(kc * scatter),
        knee_capacity=_t3(float(cr["knee_capacity_Nm"]) * scatter),
        knee_eccentricity=float(cr["knee_eccentricity_m"]),
        ankle_capacity=_t3(float(cr["ankle_capacity_Nm"]) * scatter),
        ankle_exponent=float(cr["ankle_exponent"]),
        fold_residual_stiffness=float(cr["fold_residual_stiffness"]),
        fold_collapse_m=float(cr["fold_collapse_m"]),
        torque_per_amp=s.torque_per_amp * (1.0 + float(sc["torque_per_amp_error_rel"])),
        current_lsb_A=float(sc["lsb_A"]),
        current_noise_A=float(sc["noise_A"]),
        mocap_position_bias_m=_t3(mc["position_bias_m"]),
        mocap_attitude_bias_rad=_t3(mc["attitude_bias_rad"]),
        mocap_latency_s=c.mocap_latency_s if nominal else float(mc["latency_s"]),
        mocap_dropout_rate_hz=0.0 if nominal else float(mc["dropout_rate_hz"]),
        mocap_dropout_mean_s=float(mc["dropout_mean_s"]),
        mocap_pos_noise_m=c.mocap_pos_noise_m,
        mocap_att_noise_rad=c.mocap_att_noise_rad,
        mocap_vel_noise_m_s=c.mocap_vel_noise_m_s,
        mocap_rate_noise_rad_s=c.mocap_rate_noise_rad_s,
        internal_resistance_ohm=0.0 if nominal else float(bt["internal_resistance_ohm"]),
        thrust_sag_per_V=0.0 if nominal else float(bt["thrust_sag_per_V"]),
        ground_effect_radius_m=float(d["aero"]["ground_effect_radius_m"]),
        seed=None if nominal else seed,
    )


def nominal_plant(params: Params, config: Any = None) -> Plant:
    """The controller's own model as a plant (what ``Simulator(params, config)`` flies by default)."""
    return build_plant(params, config, nominal=True)


def sample_plant(params: Params, seed: int, config: Any = None, spec: PlantSpec | None = None) -> Plant:
    """One plant drawn over the plant file's uncertainties, deterministic for ``seed``."""
    return build_plant(params, config, spec, seed=seed)
