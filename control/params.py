"""Robot parameters: frozen dataclasses loaded from a TOML file.

The shipped ``default_params.toml`` holds the paper's values and the assumptions of ERRATA.md, each
with its source. :func:`load_params` reads a user's file of the same layout and rejects a missing key,
an unknown key, a non-finite value or one outside its physical range with a message naming the key.
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pliant.control.delta import DeltaGeometry
from pliant.control.errors import InvalidInputError, ParamsError
from pliant.control.stiffness import StiffnessModel

DEFAULT_PARAMS_FILE = "default_params.toml"


@dataclass(frozen=True)
class VehicleParams:
    """Tri-tiltrotor platform. Allocation geometry in ERRATA.md 1: group 12 at y = -l1, group 34 at
    y = +l1, tail at x = -l2; all rotors in the CoM plane."""

    mass: float  # kg
    inertia_diag: tuple[float, float, float]  # kg m^2
    l1: float  # m
    l2: float  # m
    k_d: float  # m, rear rotor drag torque per N of thrust
    k_f: float  # N s^2, main rotor
    k_f_rear: float  # N s^2, rear rotor
    omega_max: float  # rad/s
    tilt_max: float  # rad, symmetric tilt range
    tilt_rate_max: float  # rad/s
    tilt_tau_s: float
    motor_tau_s: float
    gravity: float  # m/s^2

    @property
    def inertia(self) -> NDArray[np.float64]:
        """Inertia matrix in B, shape (3, 3)."""
        return np.diag(self.inertia_diag)

    @property
    def weight_N(self) -> float:
        return self.mass * self.gravity

    @property
    def group_thrust_max(self) -> float:
        """Maximum thrust of one coaxial group (two rotors), N."""
        return 2.0 * self.k_f * self.omega_max**2

    @property
    def tail_thrust_max(self) -> float:
        """Maximum thrust magnitude of the bidirectional tail rotor, N."""
        return self.k_f_rear * self.omega_max**2


@dataclass(frozen=True)
class MountParams:
    """Where the delta base sits on the body: ``p_BD`` (3,) m in B and ``R_BD`` (3, 3)."""

    p_BD: NDArray[np.float64]
    R_BD: NDArray[np.float64]
    # Plain-float copies for the hot paths (p_BD (3,), R_BD row-major (9,)).
    p_BD_t: tuple[float, ...] = field(init=False, repr=False, compare=False)
    R_BD_t: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.p_BD.setflags(write=False)
        self.R_BD.setflags(write=False)
        object.__setattr__(self, "p_BD_t", tuple(self.p_BD.tolist()))
        object.__setattr__(self, "R_BD_t", tuple(self.R_BD.ravel().tolist()))


@dataclass(frozen=True)
class FoldingLaw:
    """An identified fold law (``[folding_law]``, written by ``pliant params fit-folding``): the
    conservative fold force of each mode at measured nodes, ``knee_force_N[i][j]`` and
    ``ankle_force_N[i][j]`` at height ``heights_m[i]`` and load direction ``directions_rad[j]`` off
    the arm's axis (both ascending). Outside the nodes' range the law is extrapolated and scaled by
    ``unmeasured_factor`` (<= 1): conservative, and the monitor flags the configuration unmeasured.
    ``source`` and ``data_date`` say where the data came from and when it was taken."""

    heights_m: tuple[float, ...]
    directions_rad: tuple[float, ...]
    knee_force_N: tuple[tuple[float, ...], ...]
    ankle_force_N: tuple[tuple[float, ...], ...]
    unmeasured_factor: float
    source: str
    data_date: str

    def __post_init__(self) -> None:
        nh, nd = len(self.heights_m), len(self.directions_rad)
        if nh < 1 or nd < 1:
            raise ParamsError("folding_law: needs at least one height and one direction")
        for name, xs in (("heights_mm", self.heights_m), ("directions_deg", self.directions_rad)):
            if any(not math.isfinite(x) for x in xs) or any(b <= a for a, b in zip(xs, xs[1:], strict=False)):
                raise ParamsError(f"folding_law.{name} must be finite and strictly ascending")
        if self.directions_rad[0] < 0.0 or self.directions_rad[-1] > math.pi / 2:
            raise ParamsError("folding_law.directions_deg must lie within 0..90 deg off the arm's axis")
        for name, t in (("knee_force_N", self.knee_force_N), ("ankle_force_N", self.ankle_force_N)):
            if len(t) != nh or any(len(r) != nd for r in t):
                raise ParamsError(f"folding_law.{name} must be {nh} rows (heights) of {nd} (directions)")
            if any(not (math.isfinite(v) and 0.0 < v < 1e3) for r in t for v in r):
                raise ParamsError(f"folding_law.{name}: every fold force must be in (0, 1000) N")
        if not 0.0 < self.unmeasured_factor <= 1.0:
            raise ParamsError("folding_law.unmeasured_factor must be in (0, 1]")


@dataclass(frozen=True)
class FoldingParams:
    """Critical-folding model and monitor thresholds (control/folding.py). ``law``: the identified
    fold law when the file has one (``[folding_law]``); else the formula of the ``[folding]`` keys."""

    knee_force_extended_N: float
    ankle_force_retracted_N: float
    knee_exponent: float
    ankle_exponent: float
    h_floor: float
    lateral_weight: float
    caution_margin: float
    critical_margin: float
    joint_limit_caution: float  # rad
    workspace_caution_m: float
    singularity_caution: float
    law: FoldingLaw | None = None


@dataclass(frozen=True)
class BatteryParams:
    capacity_mAh: float
    cells: int
    cell_voltage_nominal: float
    usable_fraction: float
    mass_a_kg: float
    time_a_min: float
    mass_b_kg: float
    time_b_min: float

    @property
    def energy_Wh(self) -> float:
        """Nominal pack energy, Wh."""
        return self.capacity_mAh / 1000.0 * self.cells * self.cell_voltage_nominal


@dataclass(frozen=True)
class ControlGains:
    """Pose-controller gains (diagonal), body frame."""

    kp: tuple[float, float, float]
    kd: tuple[float, float, float]
    ki: tuple[float, float, float]
    integral_limit_N: float
    integral_zone_m: float
    kR: tuple[float, float, float]
    kw: tuple[float, float, float]
    position_error_max_m: float
    velocity_error_max: float  # m/s
    accel_ref_max: float  # m/s^2
    rate_max: float  # rad/s
    # Attitude integral (optional in a parameter file; 0 = off): gains N m/(rad s), bound N m, clip rad.
    kiR: tuple[float, float, float] = (0.0, 0.0, 0.0)
    integral_limit_Nm: float = 0.0
    integral_zone_rad: float = 0.1
    integral_speed_zone_m_s: float = 0.25
    # Kinematic coupling in contact (control/step.py): the compensation along the arm's axis z_D fades
    # out as the compressive contact force rises from ``contact_release_N`` to ``contact_hold_N`` (N).
    contact_release_N: float = 0.05
    contact_hold_N: float = 0.2
    # The arm's moving mass (kg, lumped at the end effector): its weight, which the servos hold, is
    # taken out of the force their currents give, so what is left is the contact force.
    arm_moving_mass_kg: float = 0.049


@dataclass(frozen=True)
class ArmServoParams:
    rate_max: float  # rad/s
    resolution: float  # rad
    tau_s: float
    delay_s: float
    # Servo calibration for the Dynamixel driver (hardware/dynamixel.py): the tick that reads at
    # theta = 0, the sign from ticks to the project's hip angle, and the current-to-torque constant.
    zero_ticks: tuple[float, float, float] = (1024.0, 1024.0, 1024.0)
    direction: tuple[float, float, float] = (1.0, 1.0, 1.0)
    torque_per_amp: float = 0.354  # N m / A
    profile_velocity: int = 0  # raw (0.229 rpm), 0 = the fastest
    profile_acceleration: int = 0  # raw (214.577 rev/min^2), 0 = the fastest


@dataclass(frozen=True)
class Params:
    """The whole parameter bundle. ``sources`` maps "section.key" to the value's stated source."""

    vehicle: VehicleParams
    delta: DeltaGeometry
    mount: MountParams
    stiffness: StiffnessModel
    folding: FoldingParams
    battery: BatteryParams
    control: ControlGains
    arm_servo: ArmServoParams
    sources: dict[str, str]
    path: str


# --- schema ---------------------------------------------------------------------------------------
#: Keys a parameter file may leave out (added after files were written): their dataclass defaults.
OPTIONAL_KEYS = {
    "control.kiR",
    "control.integral_limit_Nm",
    "control.integral_zone_rad",
    "control.integral_speed_zone_m_s",
    "control.contact_release_N",
    "control.contact_hold_N",
    "control.arm_moving_mass_kg",
}

# (key, kind, lo, hi): kind is "f" scalar, "i" integer, "v3" three scalars, "m3" 3x3; the range is
# inclusive and applies to every element. Ranges are physical plausibility bounds, not tuning advice.
_INF = math.inf
SCHEMA: dict[str, list[tuple[str, str, float, float]]] = {
    "vehicle": [
        ("mass", "f", 0.05, 50.0),
        ("inertia_diag", "v3", 1e-5, 10.0),
        ("l1", "f", 0.01, 2.0),
        ("l2", "f", 0.01, 2.0),
        ("k_d", "f", 0.0, 1.0),
        ("k_f", "f", 1e-9, 1e-2),
        ("k_f_rear", "f", 1e-9, 1e-2),
        ("omega_max", "f", 10.0, 1e4),
        ("tilt_max_deg", "f", 1.0, 90.0),
        ("tilt_rate_max", "f", 0.1, 100.0),
        ("tilt_tau_s", "f", 1e-4, 1.0),
        ("motor_tau_s", "f", 1e-4, 1.0),
        ("gravity", "f", 9.0, 10.0),
    ],
    "delta": [
        ("r_D", "f", 1e-3, 1.0),
        ("r_E", "f", 1e-3, 1.0),
        ("l_p", "f", 1e-3, 1.0),
        ("l_m", "f", 1e-3, 1.0),
        ("l_e", "f", 0.0, 1.0),
        ("leg_angles_deg", "v3", -360.0, 360.0),
        ("theta_min_deg", "f", -179.0, 179.0),
        ("theta_max_deg", "f", -179.0, 180.0),
    ],
    "mount": [("p_BD", "v3", -2.0, 2.0), ("R_BD", "m3", -1.0, 1.0)],
    "stiffness": [
        ("c0", "f", -1e6, 1e6),
        ("c1", "f", -1e7, 1e7),
        ("c2", "f", -1e8, 1e8),
        ("z_min", "f", 1e-3, 1.0),
        ("z_max", "f", 1e-3, 1.0),
    ],
    "folding": [
        ("knee_force_extended_N", "f", 0.01, 1e3),
        ("ankle_force_retracted_N", "f", 0.01, 1e3),
        ("knee_exponent", "f", 0.0, 10.0),
        ("ankle_exponent", "f", 0.0, 10.0),
        ("h_floor", "f", 1e-3, 1.0),
        ("lateral_weight", "f", 0.0, 10.0),
        ("caution_margin", "f", 0.0, 1.0),
        ("critical_margin", "f", 0.0, 1.0),
        ("joint_limit_caution_deg", "f", 0.0, 45.0),
        ("workspace_caution_m", "f", 0.0, 0.1),
        ("singularity_caution", "f", 0.0, 1.0),
    ],
    "battery": [
        ("capacity_mAh", "f", 10.0, 1e6),
        ("cells", "i", 1, 14),
        ("cell_voltage_nominal", "f", 1.0, 5.0),
        ("usable_fraction", "f", 0.05, 1.0),
        ("mass_a_kg", "f", 0.05, 50.0),
        ("time_a_min", "f", 0.1, 600.0),
        ("mass_b_kg", "f", 0.05, 50.0),
        ("time_b_min", "f", 0.1, 600.0),
    ],
    "control": [
        ("kp", "v3", 0.0, 1e4),
        ("kd", "v3", 0.0, 1e4),
        ("ki", "v3", 0.0, 1e4),
        ("integral_limit_N", "f", 0.0, 1e3),
        ("integral_zone_m", "f", 0.0, 100.0),
        ("kR", "v3", 0.0, 1e4),
        ("kw", "v3", 0.0, 1e4),
        ("position_error_max_m", "f", 0.01, 100.0),
        ("velocity_error_max", "f", 0.01, 100.0),
        ("accel_ref_max", "f", 0.1, 1000.0),
        ("rate_max", "f", 1.0, 1000.0),
        ("kiR", "v3", 0.0, 1e4),
        ("integral_limit_Nm", "f", 0.0, 100.0),
        ("integral_zone_rad", "f", 0.0, 3.2),
        ("integral_speed_zone_m_s", "f", 0.0, 100.0),
        ("contact_release_N", "f", 0.0, 100.0),
        ("contact_hold_N", "f", 0.0, 100.0),
        ("arm_moving_mass_kg", "f", 0.0, 10.0),
    ],
    "arm_servo": [
        ("rate_max", "f", 0.01, 100.0),
        ("resolution_deg", "f", 0.0, 10.0),
        ("tau_s", "f", 1e-4, 1.0),
        ("delay_s", "f", 0.0, 1.0),
        ("zero_ticks", "v3", 0.0, 4095.0),
        ("direction", "v3", -1.0, 1.0),
        ("torque_per_amp", "f", 0.01, 10.0),
        ("profile_velocity", "i", 0.0, 32767.0),
        ("profile_acceleration", "i", 0.0, 32767.0),
    ],
}


def _value_and_source(raw: Any) -> tuple[Any, str]:
    if isinstance(raw, dict):
        if "value" not in raw:
            raise KeyError("value")
        return raw["value"], str(raw.get("source", ""))
    return raw, ""


def _number(x: Any, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ParamsError(f"{where}: expected a number, got {x!r}")
    v = float(x)
    if not math.isfinite(v):
        raise ParamsError(f"{where}: value must be finite, got {v}")
    return v


def _check(where: str, kind: str, lo: float, hi: float, x: Any) -> Any:
    if kind in ("f", "i"):
        v = _number(x, where)
        if kind == "i" and v != int(v):
            raise ParamsError(f"{where}: expected an integer, got {x!r}")
        vals = [v]
        out: Any = int(v) if kind == "i" else v
    elif kind == "v3":
        if not isinstance(x, list) or len(x) != 3:
            raise ParamsError(f"{where}: expected a list of 3 numbers, got {x!r}")
        vals = [_number(e, f"{where}[{i}]") for i, e in enumerate(x)]
        out = tuple(vals)
    elif kind == "m3":
        if not isinstance(x, list) or len(x) != 3 or any(not isinstance(r, list) or len(r) != 3 for r in x):
            raise ParamsError(f"{where}: expected a 3x3 list of lists, got {x!r}")
        vals = [_number(e, f"{where}[{i}][{j}]") for i, r in enumerate(x) for j, e in enumerate(r)]
        out = np.array(vals).reshape(3, 3)
    else:  # pragma: no cover - schema error
        raise AssertionError(kind)
    for v in vals:
        if not lo <= v <= hi:
            raise ParamsError(f"{where}: {v} is outside the allowed range [{lo}, {hi}]")
    return out


def params_from_dict(doc: dict[str, Any], path: str = "<dict>") -> Params:
    """Validate a parsed parameter document and build :class:`Params`."""
    sources: dict[str, str] = {}
    vals: dict[str, dict[str, Any]] = {}
    errors: list[str] = []  # every key's problem, not only the first
    for section, fields in SCHEMA.items():
        sec = doc.get(section)
        if not isinstance(sec, dict):
            errors.append(f"missing section [{section}]")
            continue
        known = {f[0] for f in fields}
        errors += [f"unknown key {section}.{k}" for k in sorted(set(sec) - known)]
        vals[section] = {}
        for key, kind, lo, hi in fields:
            where = f"{section}.{key}"
            if key not in sec:
                if where in OPTIONAL_KEYS:
                    sources[where] = "default: not in the file"
                    continue
                errors.append(f"missing key {where}")
                continue
            try:
                raw, src = _value_and_source(sec[key])
            except KeyError:
                errors.append(f"{where} is a table without 'value'")
                continue
            try:
                vals[section][key] = _check(where, kind, lo, hi, raw)
            except ParamsError as exc:
                errors.append(str(exc))
                continue
            sources[where] = src
    errors += [f"unknown section [{s}]" for s in sorted(set(doc) - set(SCHEMA) - {"folding_law"})]
    if errors:
        raise ParamsError(f"{path}: " + "; ".join(errors), errors=[f"{path}: {e}" for e in errors])

    v = vals["vehicle"]
    vehicle = VehicleParams(
        mass=v["mass"],
        inertia_diag=v["inertia_diag"],
        l1=v["l1"],
        l2=v["l2"],
        k_d=v["k_d"],
        k_f=v["k_f"],
        k_f_rear=v["k_f_rear"],
        omega_max=v["omega_max"],
        tilt_max=math.radians(v["tilt_max_deg"]),
        tilt_rate_max=v["tilt_rate_max"],
        tilt_tau_s=v["tilt_tau_s"],
        motor_tau_s=v["motor_tau_s"],
        gravity=v["gravity"],
    )
    d = vals["delta"]
    if d["theta_min_deg"] >= d["theta_max_deg"]:
        raise ParamsError(f"{path}: delta.theta_min_deg must be below delta.theta_max_deg")
    try:
        delta = DeltaGeometry(
            d["r_D"],
            d["r_E"],
            d["l_p"],
            d["l_m"],
            d["l_e"],
            tuple(math.radians(a) for a in d["leg_angles_deg"]),  # type: ignore[arg-type]
            math.radians(d["theta_min_deg"]),
            math.radians(d["theta_max_deg"]),
        )
    except InvalidInputError as exc:
        raise ParamsError(f"{path}: [delta] {exc}") from None
    R_BD = vals["mount"]["R_BD"]
    if not np.allclose(R_BD.T @ R_BD, np.eye(3), atol=1e-6) or abs(np.linalg.det(R_BD) - 1) > 1e-6:
        raise ParamsError(f"{path}: mount.R_BD must be a rotation matrix (orthonormal, det = +1)")
    mount = MountParams(np.array(vals["mount"]["p_BD"]), R_BD)
    s = vals["stiffness"]
    try:
        stiffness = StiffnessModel(s["c0"], s["c1"], s["c2"], s["z_min"], s["z_max"])
    except InvalidInputError as exc:
        raise ParamsError(f"{path}: [stiffness] {exc}") from None
    f = vals["folding"]
    if f["critical_margin"] >= f["caution_margin"]:
        raise ParamsError(f"{path}: folding.critical_margin must be below folding.caution_margin")
    folding = FoldingParams(
        f["knee_force_extended_N"],
        f["ankle_force_retracted_N"],
        f["knee_exponent"],
        f["ankle_exponent"],
        f["h_floor"],
        f["lateral_weight"],
        f["caution_margin"],
        f["critical_margin"],
        math.radians(f["joint_limit_caution_deg"]),
        f["workspace_caution_m"],
        f["singularity_caution"],
        folding_law_from_dict(doc["folding_law"], path) if "folding_law" in doc else None,
    )
    b = vals["battery"]
    if (
        b["mass_a_kg"] == b["mass_b_kg"]
        or (b["mass_a_kg"] - b["mass_b_kg"]) * (b["time_a_min"] - b["time_b_min"]) >= 0
    ):
        raise ParamsError(
            f"{path}: battery points must have distinct masses, the heavier with the shorter time"
        )
    battery = BatteryParams(**b)
    control = ControlGains(**vals["control"])
    if control.contact_release_N >= control.contact_hold_N:
        raise ParamsError(f"{path}: control.contact_release_N must be below control.contact_hold_N")
    a = vals["arm_servo"]
    if any(d not in (-1.0, 1.0) for d in a["direction"]):
        raise ParamsError(f"arm_servo.direction: each entry must be 1 or -1, got {list(a['direction'])}")
    arm_servo = ArmServoParams(
        a["rate_max"],
        math.radians(a["resolution_deg"]),
        a["tau_s"],
        a["delay_s"],
        tuple(a["zero_ticks"]),
        tuple(a["direction"]),
        a["torque_per_amp"],
        int(a["profile_velocity"]),
        int(a["profile_acceleration"]),
    )
    return Params(vehicle, delta, mount, stiffness, folding, battery, control, arm_servo, sources, path)


_LAW_KEYS = (
    "source",
    "data_date",
    "heights_mm",
    "directions_deg",
    "knee_force_N",
    "ankle_force_N",
    "unmeasured_factor",
)


def folding_law_from_dict(d: Any, path: str = "<dict>") -> FoldingLaw:
    """Validate a ``[folding_law]`` section (see :class:`FoldingLaw`)."""
    if not isinstance(d, dict):
        raise ParamsError(f"{path}: [folding_law] must be a table")
    unknown = sorted(set(d) - set(_LAW_KEYS))
    missing = [k for k in _LAW_KEYS if k not in d]
    if unknown or missing:
        what = [f"unknown key folding_law.{k}" for k in unknown] + [
            f"missing key folding_law.{k}" for k in missing
        ]
        raise ParamsError(f"{path}: " + "; ".join(what))

    def nums(x: Any, where: str) -> tuple[float, ...]:
        if not isinstance(x, list) or not x:
            raise ParamsError(f"{path}: folding_law.{where}: expected a list of numbers, got {x!r}")
        return tuple(_number(e, f"folding_law.{where}[{i}]") for i, e in enumerate(x))

    def table(x: Any, where: str) -> tuple[tuple[float, ...], ...]:
        if not isinstance(x, list) or not x:
            raise ParamsError(f"{path}: folding_law.{where}: expected a list of rows, got {x!r}")
        return tuple(nums(r, f"{where}[{i}]") for i, r in enumerate(x))

    for k in ("source", "data_date"):
        if not isinstance(d[k], str) or not d[k].strip():
            raise ParamsError(f"{path}: folding_law.{k} must be a non-empty string")
    try:
        return FoldingLaw(
            tuple(h / 1000.0 for h in nums(d["heights_mm"], "heights_mm")),
            tuple(math.radians(a) for a in nums(d["directions_deg"], "directions_deg")),
            table(d["knee_force_N"], "knee_force_N"),
            table(d["ankle_force_N"], "ankle_force_N"),
            _number(d["unmeasured_factor"], "folding_law.unmeasured_factor"),
            d["source"],
            d["data_date"],
        )
    except ParamsError as exc:
        raise ParamsError(f"{path}: {exc}") from None


def load_params(path: str | Path) -> Params:
    """Load and validate a parameter file (TOML). Raises ParamsError naming the offending key."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParamsError(f"cannot read parameter file {p}: {exc.strerror}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParamsError(f"{p}: not valid TOML: {exc}") from None
    return params_from_dict(doc, str(p))


def default_params_text() -> str:
    return resources.files("pliant.control").joinpath(DEFAULT_PARAMS_FILE).read_text(encoding="utf-8")


@functools.cache
def default_params() -> Params:
    """The shipped defaults (the paper's robot). Parsed once; the result is immutable."""
    return params_from_dict(tomllib.loads(default_params_text()), DEFAULT_PARAMS_FILE)
