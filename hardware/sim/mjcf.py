"""The MuJoCo model of the robot, written from its own description (``robot.toml`` beside this module).

:func:`load_description` reads the description (optionally drawn over its uncertainties for a seed);
:func:`build_model` writes the MJCF text and the numbers the plant needs (indices, the home
configuration). ``robot.xml`` beside this module is the nominal model as written here (a test checks
that the file and this builder agree). Nothing here imports the controller (``pliant.control``): the
geometry is solved from the description alone.

The model, in the world frame W (NED, gravity +z) and FRD body axes:

* ``airframe``: a free body whose frame is the plant's centre of mass with the arm at home (the
  battery is placed along x so that the CoM lies on the tilt axes, as the paper's builders shift it).
  Its inertia is the sum of its parts (hub, battery, avionics, motor arms, tail boom, landing gear,
  bumpers, tilt servos, the delta's base), each a MuJoCo geom with the table's mass: nothing is taken
  from the controller's assumed inertia.
* Two tilt groups (hinges about their arms, driven by position servos with the XL-320's stiffness,
  torque limit and back-EMF damping, so the rate limit is the servo's own), each carrying two rotors
  (hinges about the thrust axis: their spin inertia gives the gyroscopic and reaction torques), and the
  tail rotor. Each rotor's motor is a DC motor (an affine MuJoCo actuator: torque = k_t (V - k_e w) / R)
  between its stator and its rotor; thrust and aerodynamic torque come from the rotor speed (applied by
  the plant each step).
* The origami delta: three legs, each hip -> proximal limb -> knee crease -> knee fold segment ->
  fold crease + parallelogram pivot -> bar -> parallelogram pivot + fold crease -> ankle fold segment ->
  ankle crease -> flap; the plate hangs from the first leg's flap and the other two flaps are welded to
  it (the three legs close on the plate). The parallelogram keeps its far pivot at minus the near one
  (a joint equality). Every crease is a hinge with a rotational stiffness about its rest angle (the
  shape it was folded in); the fold segments are creased out of line with the bar by a kink angle, so
  an axial load bends the creases: the arm's stiffness against height and its folding come from these.
* A wall (a mocap body whose pose the plant sets) with a MuJoCo force sensor, and the floor.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

ROBOT_FILE = "robot.toml"
MODEL_FILE = "robot.xml"
LEG_ANGLES_DEG = (0.0, 120.0, 240.0)  # about z_D from y_D (the standard delta layout)
#: Rotors 1..5: group 12 (upper, lower), group 34 (upper, lower), tail.
ROTORS = ("r1", "r2", "r3", "r4", "r5")


class DescriptionError(ValueError):
    """The robot description is malformed (the message names the key)."""


# ---------------------------------------------------------------------------------------------------
# The description


@dataclass(frozen=True)
class Description:
    """The robot description: ``values[section][key]`` (floats, lists or bools) and the sources."""

    values: dict[str, dict[str, Any]]
    sources: dict[str, str] = field(default_factory=dict)
    seed: int | None = None

    def __getitem__(self, dotted: str) -> Any:
        sec, key = dotted.split(".", 1)
        return self.values[sec][key]

    def with_values(self, **changes: Any) -> Description:
        """A copy with entries replaced, by ``section__key=value``."""
        vals = {s: dict(d) for s, d in self.values.items()}
        for k, v in changes.items():
            sec, key = k.split("__", 1)
            if key not in vals.get(sec, {}):
                raise DescriptionError(f"no entry {sec}.{key}")
            vals[sec][key] = v
        return Description(vals, self.sources, self.seed)


def description_text() -> str:
    return resources.files("pliant.hardware.sim").joinpath(ROBOT_FILE).read_text(encoding="utf-8")


def load_description(
    path: str | Path | None = None, seed: int | None = None, text: str | None = None
) -> Description:
    """The robot description (default: the shipped ``robot.toml``); with ``seed``, every entry with an
    uncertainty drawn from a normal distribution truncated at 3 sigma (deterministic for the seed)."""
    if text is None:
        text = Path(path).read_text(encoding="utf-8") if path is not None else description_text()
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DescriptionError(f"robot description is not valid TOML: {exc}") from None
    rng = np.random.default_rng([0x5EED, seed]) if seed is not None else None
    values: dict[str, dict[str, Any]] = {}
    sources: dict[str, str] = {}
    for sec in sorted(doc):
        values[sec] = {}
        for key in sorted(doc[sec]):
            e = doc[sec][key]
            where = f"{sec}.{key}"
            if not isinstance(e, dict) or "value" not in e or "source" not in e:
                raise DescriptionError(f"{where}: needs a table with 'value' and 'source'")
            v = e["value"]
            sources[where] = str(e["source"])
            if rng is not None and not isinstance(v, bool):
                a = np.asarray(v, dtype=float)
                z = np.clip(rng.standard_normal(a.shape), -3.0, 3.0)
                if "uncertainty" in e:
                    a = a + float(e["uncertainty"]) * z
                elif "uncertainty_rel_sd" in e:
                    a = a * (1.0 + float(e["uncertainty_rel_sd"]) * z)
                v = a.tolist() if a.ndim else float(a)
            values[sec][key] = v
    return Description(values, sources, seed)


# ---------------------------------------------------------------------------------------------------
# Geometry (solved here from the description alone)


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _quat_of(R: np.ndarray) -> np.ndarray:
    """wxyz of a rotation matrix (Shepperd)."""
    t = np.trace(R)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    qa = np.array(q)
    return qa / np.linalg.norm(qa) * (1.0 if qa[0] >= 0 else -1.0)


@dataclass(frozen=True)
class LegHome:
    """One leg at home, in its leg frame (x along the hip axis, y radial, z along z_D): the hip angle
    and the points hip, knee, fold (near pivot), far pivot, ankle (m); the bar's unit direction and the
    swing axis (unit, in the leg plane, normal to the bar)."""

    theta: float
    hip: np.ndarray
    knee: np.ndarray
    near: np.ndarray
    far: np.ndarray
    ankle: np.ndarray
    bar_dir: np.ndarray
    swing_axis: np.ndarray


def leg_home(d: Description) -> LegHome:
    """Solve one leg for the plate centred at the home height, the fold segments kinked by the fold
    angle (a symmetric C: the chord knee -> ankle is along the bar, of length l_m + 2 l_e cos(kink)),
    knee-outward branch."""
    r_D, r_E = d["delta.r_D_m"], d["delta.r_E_m"]
    l_p, l_m, l_e = d["delta.l_p_m"], d["delta.l_m_m"], d["delta.l_e_m"]
    z = d["delta.home_height_m"]
    psi = math.radians(d["delta.fold_kink_deg"])
    chord = l_m + 2.0 * l_e * math.cos(psi)
    ankle = np.array([0.0, r_E, z])

    def gap(th: float) -> float:
        knee = np.array([0.0, r_D + l_p * math.cos(th), l_p * math.sin(th)])
        return float(np.linalg.norm(ankle - knee) - chord)

    # Knee outward of the ankle: from the base plane up, the chord first shortens; the root on that
    # branch (the first sign change of the gap) is the configuration.
    grid = np.linspace(-0.6, 2.5, 311)
    gaps = [gap(float(t)) for t in grid]
    idx = next((i for i in range(len(grid) - 1) if gaps[i] > 0.0 >= gaps[i + 1]), None)
    if idx is None:
        raise DescriptionError(f"delta geometry: the height {z:.4f} m is not reachable")
    lo, hi = float(grid[idx]), float(grid[idx + 1])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if gap(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    th = 0.5 * (lo + hi)
    hip = np.array([0.0, r_D, 0.0])
    knee = np.array([0.0, r_D + l_p * math.cos(th), l_p * math.sin(th)])
    b = (ankle - knee) / np.linalg.norm(ankle - knee)
    n_p = np.array([0.0, -b[2], b[1]])  # in the leg plane, normal to the bar
    d1 = math.cos(psi) * b + math.sin(psi) * n_p
    near = knee + l_e * d1
    far = near + l_m * b
    return LegHome(th, hip, knee, near, far, ankle, b, n_p)


# ---------------------------------------------------------------------------------------------------
# The model


@dataclass(frozen=True)
class ModelInfo:
    """What the plant needs besides the MJCF: the home hip angle, the build frame's CoM offset, the
    total mass (kg) and the derived motor constants."""

    theta_home: float
    com_A: np.ndarray
    mass_kg: float
    k_t: float
    p_BD: np.ndarray
    R_BD: np.ndarray


def _f(x: Any) -> str:
    a = np.atleast_1d(np.asarray(x, dtype=float))
    return " ".join(f"{v:.9g}" for v in a)


def build_model(d: Description) -> tuple[str, ModelInfo]:
    """The MJCF text of the robot and its :class:`ModelInfo`."""
    m = d.values["mass"]
    fr = d.values["frame"]
    dl = d.values["delta"]
    cr = d.values["creases"]
    l1, l2 = fr["l1_m"], fr["l2_m"]
    gap = fr["coax_gap_m"]
    leg = leg_home(d)
    # Mass layout in the build frame A (tilt axes at x = 0, z = 0), before the battery is placed.
    parts: list[tuple[str, float, np.ndarray]] = []
    hub_z = 0.0
    parts.append(("hub", m["hub_kg"], np.array([0.0, 0.0, hub_z])))
    parts.append(("avionics", m["electronics_kg"], np.array([0.0, 0.0, fr["electronics_z_m"]])))
    for s in (-1.0, 1.0):
        parts.append(("arm", m["motor_arm_kg"], np.array([0.0, s * 0.5 * (l1 + 0.05), 0.0])))
        parts.append(("tiltservo", m["tilt_servo_kg"], np.array([0.0, s * 0.06, 0.0])))
    parts.append(("boom", m["tail_boom_kg"], np.array([-0.5 * (l2 + 0.07), 0.0, 0.0])))
    gx, gy, gz = fr["gear_m"]
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            parts.append(("gear", 0.25 * m["gear_kg"], np.array([sx * gx, sy * gy, 0.5 * gz])))
    bx, by = fr["bumper_m"]
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            parts.append(("bumper", 0.25 * m["bumpers_kg"], np.array([sx * bx, sy * by, 0.0])))
    motors = [
        np.array([0.0, -l1, -0.5 * gap]),
        np.array([0.0, -l1, 0.5 * gap]),
        np.array([0.0, l1, -0.5 * gap]),
        np.array([0.0, l1, 0.5 * gap]),
        np.array([-l2, 0.0, 0.0]),
    ]
    for p in motors:
        parts.append(("motor", m["motor_kg"], p))
    # The arm: its base and (at home) its moving parts, relative to its base, in D.
    R_BD = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # z_D forward (mount)
    moving: list[tuple[float, np.ndarray]] = []
    for phi in LEG_ANGLES_DEG:
        Rl = _rz(math.radians(phi))
        moving.append((m["proximal_kg"], Rl @ (0.5 * (leg.hip + leg.knee))))
        moving.append((m["fold_segment_kg"], Rl @ (0.5 * (leg.knee + leg.near))))
        moving.append((m["bar_kg"], Rl @ (0.5 * (leg.near + leg.far))))
        moving.append((m["fold_segment_kg"], Rl @ (0.5 * (leg.far + leg.ankle))))
        moving.append((m["ankle_flap_kg"], Rl @ leg.ankle))
    moving.append((m["plate_kg"], np.array([0.0, 0.0, dl["home_height_m"]])))
    m_arm_moving = float(sum(w for w, _ in moving))
    c_arm_D = np.sum([w * p for w, p in moving], axis=0) / m_arm_moving
    # Solve for the battery's x and the mount's place in A: the CoM on the tilt axes' line (x = 0)
    # and the mount at mount_from_com below and ahead of the CoM. Linear in both: two passes of the
    # fixed point are exact to rounding.
    m_fixed = float(sum(w for _, w, _ in parts))
    s_fixed = np.sum([w * p for _, w, p in parts], axis=0)
    mb = m["battery_kg"]
    m_base = m["delta_base_kg"]
    M = m_fixed + mb + m_base + m_arm_moving
    off = np.asarray(fr["mount_from_com_m"], dtype=float)
    com = np.zeros(3)
    mount_A = off.copy()
    bat = np.zeros(3)
    for _ in range(8):
        mount_A = com + off
        arm_A = m_base * mount_A + m_arm_moving * (mount_A + R_BD @ c_arm_D)
        bat = np.array([-(s_fixed[0] + arm_A[0]) / mb, 0.0, fr["battery_z_m"]])  # CoM x = 0
        com = (s_fixed + mb * bat + arm_A) / M

    def B(p: Any) -> str:  # a build-frame point in the airframe body frame (origin at the CoM)
        return _f(np.asarray(p) - com)

    rot = d.values["rotor"]
    mot = d.values["motor"]
    k_t = 60.0 / (2.0 * math.pi * mot["kv_rpm_per_V"])
    R_ohm = mot["resistance_ohm"]
    rotor_I = rot["rotor_inertia_kgm2"]
    tl = d.values["tilt"]
    sv = d.values["servo"]
    contact = d.values["contact"]
    x: list[str] = []
    a = x.append
    a('<mujoco model="pliant-robot">')
    a("  <!-- Generated by pliant.hardware.sim.mjcf from robot.toml (the plant's own description). -->")
    a('  <compiler angle="radian" autolimits="true"/>')
    a('  <option timestep="0.001" gravity="0 0 9.80665" integrator="implicitfast" cone="elliptic">')
    a('    <flag energy="disable"/>')
    a("  </option>")
    a("  <default>")
    a(
        '    <geom contype="1" conaffinity="2" condim="3" friction="'
        + _f([contact["friction"], 0.005, 0.0001])
        + '"/>'
    )
    a('    <default class="visual"><geom contype="0" conaffinity="0" density="0"/></default>')
    a('    <default class="link"><geom type="capsule" size="0.002" contype="1" conaffinity="2"/></default>')
    a("  </default>")
    a("  <worldbody>")
    a(
        '    <geom name="floor" type="plane" size="20 20 0.1" pos="0 0 0" quat="0 1 0 0" contype="2" conaffinity="1"/>'
    )
    a('    <body name="wall" mocap="true" pos="50 0 -1">')
    a(
        '      <geom name="wall" type="box" size="0.01 1.5 1.5" pos="0.01 0 0" contype="2" conaffinity="1" '
        f'solref="{contact["wall_timeconst_s"]:.6g} 1"/>'
    )
    a('      <site name="ft" pos="0 0 0"/>')
    a("    </body>")
    # A stand (a mocap body) the airframe can be welded to: the load-cell and thrust-stand experiments.
    a('    <body name="stand" mocap="true" pos="0 0 -1"/>')
    a('    <body name="airframe" pos="0 0 -1">')
    a('      <freejoint name="root"/>')
    a('      <site name="mocap" pos="0 0 0"/>')
    hs = np.asarray(fr["hub_size_m"]) / 2
    a(
        f'      <geom name="hub" type="box" size="{_f(hs)}" pos="{B([0, 0, hub_z])}" mass="{m["hub_kg"]:.9g}"/>'
    )
    a(
        f'      <geom name="avionics" type="box" size="0.05 0.04 0.015" pos="{B([0, 0, fr["electronics_z_m"]])}" mass="{m["electronics_kg"]:.9g}"/>'
    )
    bs = np.asarray(fr["battery_size_m"]) / 2
    a(f'      <geom name="battery" type="box" size="{_f(bs)}" pos="{B(bat)}" mass="{mb:.9g}"/>')
    for s in (-1.0, 1.0):
        a(
            f'      <geom type="capsule" size="0.006" fromto="{B([0, s * 0.05, 0])} {B([0, s * l1, 0])}" mass="{m["motor_arm_kg"]:.9g}"/>'
        )
        a(
            f'      <geom class="visual" type="box" size="0.012 0.018 0.012" pos="{B([0, s * 0.06, 0])}" mass="{m["tilt_servo_kg"]:.9g}" density="1000"/>'
        )
    a(
        f'      <geom type="capsule" size="0.006" fromto="{B([-0.07, 0, 0])} {B([-l2, 0, 0])}" mass="{m["tail_boom_kg"]:.9g}"/>'
    )
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            a(
                f'      <geom name="gear{int(sx)}{int(sy)}" type="capsule" size="0.005" fromto="{B([sx * gx * 0.5, sy * gy * 0.5, 0.02])} {B([sx * gx, sy * gy, gz])}" mass="{0.25 * m["gear_kg"]:.9g}"/>'
            )
            a(
                f'      <geom name="bumper{int(sx)}{int(sy)}" type="sphere" size="0.02" pos="{B([sx * bx, sy * by, 0])}" mass="{0.25 * m["bumpers_kg"]:.9g}"/>'
            )
    # Tilt groups: group 12 at y = -l1 tilts about -y, group 34 at y = +l1 about +y (positive tilt
    # then points group 12's thrust forward-down... see the plant: f_x = T12 sin a1 - T34 sin a0).
    stator = m["motor_kg"] - m["rotor_kg"]
    for g, (name, sy, rs) in enumerate((("g12", -1.0, ("r1", "r2")), ("g34", 1.0, ("r3", "r4")))):
        a(f'      <body name="{name}" pos="{B([0, sy * l1, 0])}">')
        a(
            f'        <joint name="tilt{g}" type="hinge" axis="0 {sy:.0f} 0" range="{-math.radians(tl["range_deg"]):.6g} {math.radians(tl["range_deg"]):.6g}" damping="{tl["stall_torque_Nm"] / tl["no_load_speed_rad_s"]:.6g}" armature="{tl["armature_kgm2"]:.6g}"/>'
        )
        for j, (r, zz) in enumerate(zip(rs, (-0.5 * gap, 0.5 * gap), strict=True)):
            a(
                f'        <geom class="visual" type="cylinder" size="0.014 0.012" pos="0 0 {zz:.6g}" mass="{stator:.9g}" density="1000"/>'
            )
            spin = 1.0 if j == 0 else -1.0  # counter-rotating pair
            a(f'        <body name="{r}" pos="0 0 {zz - 0.02 if j == 0 else zz + 0.02:.6g}">')
            a(f'          <joint name="spin_{r}" type="hinge" axis="0 0 {-spin:.0f}"/>')
            a(
                f'          <inertial pos="0 0 0" mass="{m["rotor_kg"]:.9g}" diaginertia="{0.5005 * rotor_I:.9g} {0.5005 * rotor_I:.9g} {rotor_I:.9g}"/>'
            )
            a(f'          <geom name="disk_{r}" type="cylinder" size="0.114 0.004" density="0"/>')
            a(f'          <site name="thrust_{r}" pos="0 0 0"/>')
            a("        </body>")
        a("      </body>")
    a(f'      <body name="tail" pos="{B([-l2, 0, 0])}">')
    a(f'        <geom class="visual" type="cylinder" size="0.014 0.012" mass="{stator:.9g}" density="1000"/>')
    a('        <body name="r5" pos="0 0 -0.02">')
    a('          <joint name="spin_r5" type="hinge" axis="0 0 1"/>')
    a(
        f'          <inertial pos="0 0 0" mass="{m["rotor_kg"]:.9g}" diaginertia="{0.5005 * rotor_I:.9g} {0.5005 * rotor_I:.9g} {rotor_I:.9g}"/>'
    )
    a('          <geom name="disk_r5" type="cylinder" size="0.1016 0.004" density="0"/>')
    a('          <site name="thrust_r5" pos="0 0 0"/>')
    a("        </body>")
    a("      </body>")
    # The delta: base fixed to the airframe, frame D.
    qBD = _quat_of(R_BD)
    a(f'      <body name="delta" pos="{B(mount_A)}" quat="{_f(qBD)}">')
    a(f'        <geom name="delta_base" type="cylinder" size="0.07 0.015" pos="0 0 0" mass="{m_base:.9g}"/>')
    kd = cr["damping_Nms_per_rad"]
    arm_c = cr["armature_kgm2"]
    for i, phi in enumerate(LEG_ANGLES_DEG):
        Rl = _rz(math.radians(phi))
        ql = _quat_of(Rl)
        ax = leg.swing_axis
        a(f'        <body name="prox{i}" pos="{_f(Rl @ leg.hip)}" quat="{_f(ql)}">')
        a(
            f'          <joint name="hip{i}" type="hinge" axis="1 0 0" ref="{leg.theta:.9g}" range="-0.35 1.92" damping="{sv["stall_torque_Nm"] / sv["no_load_speed_rad_s"]:.6g}" armature="{sv["armature_kgm2"]:.6g}"/>'
        )
        a(
            f'          <geom class="link" fromto="0 0 0 {_f(leg.knee - leg.hip)}" mass="{m["proximal_kg"]:.9g}"/>'
        )
        a(f'          <body name="kseg{i}" pos="{_f(leg.knee - leg.hip)}">')
        a(
            f'            <joint name="knee{i}" armature="{arm_c:.6g}" type="hinge" axis="1 0 0" stiffness="{cr["knee_Nm_per_rad"]:.6g}" damping="{kd:.6g}"/>'
        )
        a(
            f'            <geom class="link" fromto="0 0 0 {_f(leg.near - leg.knee)}" mass="{m["fold_segment_kg"]:.9g}"/>'
        )
        a(f'            <body name="bar{i}" pos="{_f(leg.near - leg.knee)}">')
        a(
            f'              <joint name="kfold{i}" armature="{arm_c:.6g}" type="hinge" axis="1 0 0" stiffness="{cr["fold_Nm_per_rad"]:.6g}" damping="{kd:.6g}"/>'
        )
        a(
            f'              <joint name="kpiv{i}" armature="{arm_c:.6g}" type="hinge" axis="{_f(ax)}" stiffness="{cr["pivot_Nm_per_rad"]:.6g}" damping="{kd:.6g}"/>'
        )
        a(
            f'              <geom class="link" fromto="0 0 0 {_f(leg.far - leg.near)}" mass="{m["bar_kg"]:.9g}"/>'
        )
        a(f'              <body name="aseg{i}" pos="{_f(leg.far - leg.near)}">')
        a(
            f'                <joint name="apiv{i}" armature="{arm_c:.6g}" type="hinge" axis="{_f(ax)}" stiffness="{cr["pivot_Nm_per_rad"]:.6g}" damping="{kd:.6g}"/>'
        )
        a(
            f'                <joint name="afold{i}" armature="{arm_c:.6g}" type="hinge" axis="1 0 0" stiffness="{cr["fold_Nm_per_rad"]:.6g}" damping="{kd:.6g}"/>'
        )
        a(
            f'                <geom class="link" fromto="0 0 0 {_f(leg.ankle - leg.far)}" mass="{m["fold_segment_kg"]:.9g}"/>'
        )
        a(f'                <body name="flap{i}" pos="{_f(leg.ankle - leg.far)}">')
        a(
            f'                  <joint name="ankle{i}" armature="{arm_c:.6g}" type="hinge" axis="1 0 0" stiffness="{cr["ankle_Nm_per_rad"]:.6g}" damping="{kd:.6g}"/>'
        )
        a(
            f'                  <geom class="visual" type="sphere" size="0.003" mass="{m["ankle_flap_kg"]:.9g}" density="1000"/>'
        )
        if i == 0:
            # The plate hangs from the first leg's flap: its frame is D's orientation at the plate's
            # centre (the flap's frame is the leg frame, rotated by -phi_0 = 0 from D).
            pc = np.array([0.0, 0.0, dl["home_height_m"]]) - Rl @ leg.ankle
            a(f'                  <body name="plate" pos="{_f(Rl.T @ pc)}" quat="{_f(_quat_of(Rl.T))}">')
            # The plate (4 mm thick, its far face 3 mm beyond the ankles: the creases' flaps sit behind
            # it) is the end effector; its far face is what touches a surface.
            a(
                f'                    <geom name="plate" type="cylinder" size="{d["delta.r_E_m"] + 0.004:.6g} 0.002" pos="0 0 0.001" mass="{m["plate_kg"]:.9g}"/>'
            )
            a('                    <site name="ee" pos="0 0 0.003"/>')
            a("                  </body>")
        a("                </body>")
        a("              </body>")
        a("            </body>")
        a("          </body>")
        a("        </body>")
    a("      </body>")
    a("    </body>")
    a("  </worldbody>")
    a("  <equality>")
    a('    <weld name="stand" body1="stand" body2="airframe" solref="0.002 1" active="false"/>')
    for i in range(3):
        # The parallelogram: the far pivot turns back what the near one turned (the ankle fold segment
        # stays parallel to the knee's).
        a(f'    <joint joint1="apiv{i}" joint2="kpiv{i}" polycoef="0 -1 0 0 0" solref="0.002 1"/>')
    for i in (1, 2):
        a(f'    <weld body1="flap{i}" body2="plate" solref="0.002 1"/>')
    a("  </equality>")
    a("  <actuator>")
    for g in range(2):
        a(
            f'    <position name="tilt{g}" joint="tilt{g}" kp="{tl["stiffness_Nm_per_rad"]:.6g}" forcerange="{-tl["stall_torque_Nm"]:.6g} {tl["stall_torque_Nm"]:.6g}"/>'
        )
    for i in range(3):
        a(
            f'    <position name="hip{i}" joint="hip{i}" kp="{sv["stiffness_Nm_per_rad"]:.6g}" forcerange="{-sv["stall_torque_Nm"]:.6g} {sv["stall_torque_Nm"]:.6g}"/>'
        )
    for r in ROTORS:
        # DC motor between stator and rotor: torque = k_t (V - k_e w) / R, ctrl = V.
        a(
            f'    <general name="motor_{r}" joint="spin_{r}" gainprm="{k_t / R_ohm:.9g}" biastype="affine" biasprm="0 0 {-k_t * k_t / R_ohm:.9g}"/>'
        )
    for r in ROTORS:
        a(f'    <general name="thrust_{r}" site="thrust_{r}" gear="0 0 -1 0 0 0"/>')
    a("  </actuator>")
    a("  <sensor>")
    a('    <force name="wall_force" site="ft"/>')
    a("  </sensor>")
    a("</mujoco>")
    p_BD = off.copy()
    info = ModelInfo(leg.theta, com, M, k_t, p_BD, R_BD)
    return "\n".join(x) + "\n", info


def shipped_model_text() -> str:
    return resources.files("pliant.hardware.sim").joinpath(MODEL_FILE).read_text(encoding="utf-8")
