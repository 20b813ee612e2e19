"""The MuJoCo plant: the robot's own physics behind the simulator's interface.

:class:`MujocoSimulator` offers the backends and the experiments what :class:`~pliant.hardware.sim.
simulator.Simulator` offers (``step``, ``estimate``, ``command_actuators``, ``command_arm``,
``measured_theta``, ``servo_torques``, ``truth`` ...), on the MJCF model built from the robot's own
description (:mod:`pliant.hardware.sim.mjcf`, ``robot.toml``). It shares nothing with the controller
but the units: no import of ``pliant.control``, no parameter file. What crosses over is what crosses
over on the robot: thrust and tilt commands to the autopilot, goal angles to the servos, the motion
capture's pose, the servos' angles and currents, the wall's force sensor.

Per physics step (MuJoCo, ``config.dt_s``), in Python: each rotor's thrust ``k_f w|w|`` (the lower rotor
of a coaxial pair times its slipstream factor, near the floor the ground effect) and aerodynamic torque
``k_q w|w|`` from its spinning joint's speed; the creases' hardening and plasticity (a fold crease
whose moment reaches its capacity gives way and keeps the bend: a folded arm stays folded until
:meth:`reset_fold`). Everything else (the DC motors, the servos' stiffness, torque limit and back-EMF damping, the gyroscopic and reaction torques
of the spinning rotors, the arm's closed chains, contact with friction) is MuJoCo's. At the control
rate (4 ms): airframe and rotor drag against the gusty air, the battery (the motors' electrical power
drains it; its voltage sags through its internal resistance), the F/T sensor's filter and the
servo goals' delay queue.

The autopilot side: a group thrust command becomes the rotor speed its thrust curve promises (the
description's nominal k_f, as the autopilot was calibrated on these motors) and the ESC duty that
speed needs at the present pack voltage (voltage compensation); the plant's own (drawn) rotors,
motors and battery decide what thrust that gives.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pliant.hardware.sim.mjcf import Description, ModelInfo, _quat_of, build_model, leg_home, load_description
from pliant.hardware.sim.world import SimConfig, SimTruth, Surface

V3 = tuple[float, float, float]
#: The MuJoCo plant's physics step (the convergence check in bench/twin.py and
#: tests/unit/test_mujoco_plant.py: halving it moves the fold forces by < 2 %).
MUJOCO_DT_S = 0.001
#: XL-330 e-manual: stall torque 0.52 N m at 1.47 A (what a driver converts the current with unless
#: told its own constant).
XL330_TORQUE_PER_AMP = 0.52 / 1.47
CREASES = ("knee", "kfold", "kpiv", "apiv", "afold", "ankle")
_SLOW_EVERY_S = 0.004


@dataclass(frozen=True)
class MujocoPlantInfo:
    """What the experiments read off a plant: its take-off mass (kg, from the model) and its seed."""

    mass: float
    seed: int | None
    description: Description
    stiffness_scale: float | None = None  # no closed-form stiffness: the experiment identifies it


class _Act:
    """Rotor speeds (rad/s, rotors 1..5) and tilt servo outputs (alpha0, alpha1), as the built-in
    simulator's ``act``."""

    def __init__(self, sim: MujocoSimulator) -> None:
        self._sim = sim

    @property
    def omega(self) -> list[float]:
        q = self._sim.data.qvel
        return [float(q[i]) for i in self._sim._rotor_dofs]

    @property
    def tilt(self) -> list[float]:
        d = self._sim.data
        return [float(d.qpos[self._sim._tilt_qadr[1]]), float(d.qpos[self._sim._tilt_qadr[0]])]


class MujocoSimulator:
    """The robot in MuJoCo. ``config`` is the world and the run (a
    :class:`pliant.hardware.sim.simulator.SimConfig`: surface, gusts, start, seed, ``dt_s`` the physics
    step); ``description`` the robot (default: the shipped ``robot.toml``; a drawn one for a plant of
    ``--runs``); ``driver_torque_per_amp`` the constant the arm's driver converts servo current with."""

    def __init__(
        self,
        config: SimConfig | None = None,
        description: Description | None = None,
        driver_torque_per_amp: float = XL330_TORQUE_PER_AMP,
    ) -> None:
        self.config = config if config is not None else SimConfig(dt_s=MUJOCO_DT_S)
        self.description = description if description is not None else load_description()
        self.driver_torque_per_amp = float(driver_torque_per_amp)
        self._built: tuple[int, str, Any] | None = None
        self.reset()

    # --- lifecycle -----------------------------------------------------------------------------

    def _compile(self) -> None:
        import mujoco

        key = id(self.description)
        if self._built is None or self._built[0] != key:
            xml, info = build_model(self.description)
            self._built = (key, xml, info)
        _, xml, info = self._built
        self.info: ModelInfo = info
        # A model of its own per reset: the plant edits it (payload mass, plastic creases, servo gains).
        self.model = m = mujoco.MjModel.from_xml_string(xml)
        self._base_mass = m.body_mass.copy()
        self._base_inertia = m.body_inertia.copy()
        m.opt.timestep = self.config.dt_s
        self.data = mujoco.MjData(m)

    def reset(self, config: SimConfig | None = None, plant: Description | None = None) -> None:
        import mujoco

        if config is not None:
            self.config = config
        if plant is not None:
            self.description = plant
        c = self.config
        d_ = self.description
        self._compile()
        m, d = self.model, self.data
        self.plant = MujocoPlantInfo(float(np.sum(m.body_mass[2:])), d_.seed, d_)
        self._mujoco = mujoco
        self.rng = np.random.default_rng(c.seed)
        self._nbuf: list[float] = []
        self._ni = 0
        # Indices.
        jid = lambda n: m.joint(n).id  # noqa: E731
        self._rotor_dofs = [int(m.jnt_dofadr[jid(f"spin_r{i}")]) for i in range(1, 6)]
        r0 = self._rotor_dofs[0]
        self._rot_slice = slice(r0, self._rotor_dofs[-1] + 1)  # r1 r2 tilt1 r3 r4 r5
        self._tilt_qadr = [int(m.jnt_qposadr[jid(f"tilt{g}")]) for g in range(2)]
        self._hip_qadr = [int(m.jnt_qposadr[jid(f"hip{i}")]) for i in range(3)]
        self._hip_act = [m.actuator(f"hip{i}").id for i in range(3)]
        self._tilt_act = [m.actuator(f"tilt{g}").id for g in range(2)]
        self._motor_act0 = m.actuator("motor_r1").id
        self._thrust_act0 = m.actuator("thrust_r1").id
        self._rotor_bodies = [m.body(f"r{i}").id for i in range(1, 6)]
        self._airframe = m.body("airframe").id
        self._plate = m.body("plate").id
        self._ee_site = m.site("ee").id
        self._delta = m.body("delta").id
        self._wall = m.body("wall").id
        self._wall_mocap = int(m.body_mocapid[self._wall])
        self._ft_adr = int(m.sensor_adr[m.sensor("wall_force").id])
        # Arm creases: qpos addresses (contiguous: the three legs follow the rotors), their yield moments.
        arm0 = int(m.jnt_qposadr[jid("hip0")])
        arm1 = int(m.jnt_qposadr[jid("ankle2")]) + 1
        self._arm_q = slice(arm0, arm1)
        names = [m.joint(j).name for j in range(m.njnt) if arm0 <= m.jnt_qposadr[j] < arm1]
        cr = d_.values["creases"]
        # The knee and ankle creases are the mechanism's hinges (they turn through the workspace); the
        # fold creases hold the fold segments' kink and yield when the moment they carry reaches the
        # laminate's capacity (a moment, so its scatter scatters the fold force in proportion: a yield
        # bend on the hardening crease, F ~ bend^3, tripled it).
        yield_of = {"kfold": cr["knee_fold_yield_Nm"], "afold": cr["ankle_fold_yield_Nm"]}
        self._crease_names = names
        self._yield = np.array([yield_of.get(n.rstrip("012"), math.inf) for n in names])
        # The fold creases stiffen as they close (the laminate's plates bear on each other): the
        # moment k x (1 + (x / x_h)^2); MuJoCo carries the linear part, the cubic one is applied here.
        k_fold, x_h = cr["fold_Nm_per_rad"], cr["fold_hardening_rad"]
        self._k3 = np.array([k_fold / (x_h * x_h) if n.rstrip("012") in yield_of else 0.0 for n in names])
        self._arm_v = slice(self._arm_q.start - 1, self._arm_q.stop - 1)  # hinges: dof = qpos - 1
        self._arm_jnt = [j for j in range(m.njnt) if arm0 <= m.jnt_qposadr[j] < arm1]
        self._stiff0 = m.jnt_stiffness[self._arm_jnt].copy()
        self._k30 = self._k3.copy()
        self._yield0 = self._yield.copy()
        self._fold_residual = cr["fold_residual_stiffness"]
        # (qpos address, cubic coefficient, yield moment, linear stiffness, rest angle) of each fold
        # crease.
        self._fold_terms0 = [
            (
                arm0 + i,
                float(self._k3[i]),
                float(self._yield[i]),
                float(self._stiff0[i]),
                float(m.qpos_spring[arm0 + i]),
            )
            for i in range(len(names))
            if self._k3[i] > 0.0
        ]
        self._fold_terms = list(self._fold_terms0)
        self._spring0 = m.qpos_spring[self._arm_q].copy()
        self._mode_of = ["knee" if n.startswith("k") else "ankle" for n in names]
        # Rotor constants (the plant's own, drawn).
        rot = d_.values["rotor"]
        mot = d_.values["motor"]
        kf, kfr = rot["k_f"], rot["k_f_rear"]
        co = rot["coax_lower_thrust"]
        self._kf = np.array([kf, kf * co, 0.0, kf, kf * co, kfr])  # over r1 r2 (tilt1) r3 r4 r5
        kq = rot["torque_to_thrust_m"]
        self._kq = kq * np.array([kf, kf, 0.0, kf, kf, kfr])
        self._k_t = 60.0 / (2.0 * math.pi * mot["kv_rpm_per_V"])
        self._R_ohm = mot["resistance_ohm"]
        # The autopilot's thrust curve and ESC mapping: the description's nominal values.
        nom = load_description(text=None) if d_.seed is not None else d_
        nr, nm = nom.values["rotor"], nom.values["motor"]
        self._ap_kf = nr["k_f"]
        self._ap_kf_rear = nr["k_f_rear"]
        self._ap_kq = nr["torque_to_thrust_m"]
        self._ap_kt = 60.0 / (2.0 * math.pi * nm["kv_rpm_per_V"])
        self._ap_R = nm["resistance_ohm"]
        self._esc_eta = mot["esc_efficiency"]
        # Battery.
        b = d_.values["battery"]
        self._cells = int(b["cells"])
        self._v_full, self._v_empty = b["cell_full_V"], b["cell_empty_V"]
        self._usable_Wh = (
            b["usable_fraction"]
            * b["capacity_Ah"]
            * self._cells
            * 0.5
            * (b["cell_full_V"] + b["cell_empty_V"])
        )
        self._r_int = b["internal_resistance_ohm"]
        self._avionics_W = b["avionics_W"]
        self.energy_Wh = 0.0
        self._soc = 1.0
        self._voltage = self._cells * self._v_full
        self._i_pack = 0.0
        # Aero.
        ae = d_.values["aero"]
        self._rho = ae["air_density_kg_m3"]
        self._cda = np.asarray(ae["frame_drag_area_m2"], dtype=float)
        self._rotor_drag = rot["drag_coefficient"]
        self._ground_effect = bool(ae["ground_effect"])
        self._rotor_R = np.array(
            [0.1143, 0.1143, 0.1143, 0.1143, 0.1016]
        )  # 9-inch mains, 8-inch tail (paper)
        self._ge = np.ones(6)
        self._ge_on = True
        self._set_rotor_terms()
        self._rot_sel = np.array([0, 1, 3, 4, 5])
        self._rb_idx = np.array(self._rotor_bodies)
        self._half_rho_cda = -0.5 * self._rho * self._cda
        self._slow_count = 0
        self._servo_key: tuple[bool, float] | None = None
        self._hip_ctrl = np.array(self._hip_act)
        # Servos (arm and tilts).
        sv = d_.values["servo"]
        self._servo_kp = sv["stiffness_Nm_per_rad"]
        self._servo_tau_max = sv["stall_torque_Nm"]
        self._servo_kt = sv["stall_torque_Nm"] / sv["stall_current_A"]
        self._servo_res = math.radians(sv["resolution_deg"])
        self._servo_delay = sv["delay_s"]
        self._servo_zero = (
            np.full(3, sv["zero_offset_rad"])
            if np.ndim(sv["zero_offset_rad"]) == 0
            else np.asarray(sv["zero_offset_rad"])
        )
        self._current_noise = sv["current_noise_A"]
        tl = d_.values["tilt"]
        self._tilt_offset = tl["offset_rad"]
        self._tilt_max = math.radians(tl["range_deg"])
        mc = d_.values["mocap"]
        mb_ = [float(x) for x in np.ravel(mc["position_bias_m"])]
        self._mocap_bias_t = (mb_[0], mb_[1], mb_[2])
        # State.
        self.t = 0.0
        self.k = 0
        self._slow_every = max(1, int(round(_SLOW_EVERY_S / c.dt_s)))
        th_home = leg_home(d_).theta
        d.ctrl[self._hip_act] = th_home
        self.theta_goal = [th_home] * 3
        self._goal_queue: collections.deque[tuple[float, V3]] = collections.deque()
        self.torque_enabled = True
        self.servo_speed_fraction = 1.0
        self.servo_faults = ["", "", ""]
        self.payload_kg = 0.0
        self.folded = ""
        self.fold_time: float | None = None
        self.fold_ratio = 0.0
        self.armed = bool(c.start_hovering)
        self.landed = not c.start_hovering
        self.wind = np.zeros(3)
        self._ft = np.zeros(3)
        self.contact_W: V3 = (0.0, 0.0, 0.0)
        self.contact_N = 0.0
        self.set_surface(c.surface)
        # Pose: hovering at start_p_WB, or on the floor below it.
        half = 0.5 * c.start_yaw
        q = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
        p = np.asarray(c.start_p_WB, dtype=float)
        self._gear_z = self._gear_clearance()
        if not c.start_hovering:
            p = np.array([p[0], p[1], -self._gear_z])
        d.qpos[0:3] = p
        d.qpos[3:7] = q
        # The stand: welded to it (a body clamped for the load cell or the thrust stand) or free.
        st = int(m.body_mocapid[m.body("stand").id])
        d.mocap_pos[st] = p
        d.mocap_quat[st] = q
        d.eq_active[m.equality("stand").id] = 1 if c.hold_body else 0
        if c.start_hovering:
            w = math.sqrt(self.plant.mass * 9.80665 / (2.0 * (1.0 + 0.8) * self._ap_kf))
            d.qvel[self._rotor_dofs[:4]] = w
            self.command_actuators(*(2 * 9.80665 * self.plant.mass / 4.0,) * 2, 0.0, 0.0, 0.0)
        self._apply_rotor_forces()
        mujoco.mj_forward(m, d)
        self._creases_after_step()
        # Motion capture latency buffer.
        n = max(1, int(round(mc["latency_s"] / c.dt_s)) + 1)
        self._history: collections.deque[tuple[list[float], list[float]]] = collections.deque(maxlen=n)
        self._record()
        self._slow_update()
        if not c.start_hovering and not c.hold_body:
            self._settle_on_floor()

    def _settle_on_floor(self) -> None:
        """Let the robot come to rest on its gear, motors off (placed at the gear's geometric height,
        MuJoCo's soft contact settles it some millimetres from there and it slides a little), for at
        most a second; then the run's clock starts at 0. A robot standing on the floor is landed from
        the first step, as a real one is (the server arms only a landed robot)."""
        d = self.data
        n_min = int(round(0.2 / self.config.dt_s))
        for _ in range(int(round(1.0 / self.config.dt_s))):
            self.step()
            if self.k >= n_min and self.landed and float(np.max(np.abs(d.qvel[0:6]))) < 0.01:
                break
        self.t = 0.0
        self.k = 0
        self.energy_Wh = 0.0
        self._history.clear()
        self._record()
        self._slow_update()

    def _gear_clearance(self) -> float:
        """Height of the airframe's origin above the floor when it rests on its gear."""
        import mujoco

        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        low = 0.0
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == self._airframe and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                p = m.geom_pos[g]
                R = d.geom_xmat[g].reshape(3, 3)
                half = m.geom_size[g][1]
                for s in (-1.0, 1.0):
                    z = (p + s * half * R[:, 2])[2] - 0.0
                    low = max(low, float(z) + float(m.geom_size[g][0]))
        return low

    # --- commands ----------------------------------------------------------------------------------

    def command_actuators(self, T12: float, T34: float, T5: float, alpha0: float, alpha1: float) -> None:
        """The autopilot: each group's thrust becomes a speed on its thrust curve (both rotors alike),
        the speed an ESC duty at the present pack voltage; the tilts go to their servos."""
        if not self.armed:
            T12 = T34 = T5 = 0.0
        kf, kfr = self._ap_kf, self._ap_kf_rear
        w12 = math.sqrt(max(T12, 0.0) / (2.0 * kf))
        w34 = math.sqrt(max(T34, 0.0) / (2.0 * kf))
        w5 = math.copysign(math.sqrt(abs(T5) / kfr), T5)
        kt, R, kq = self._ap_kt, self._ap_R, self._ap_kq
        vmax = self._voltage
        ctrl = self.data.ctrl
        a = self._motor_act0
        for n, (w, k) in enumerate(((w12, kf), (w12, kf), (w34, kf), (w34, kf), (w5, kfr))):
            v = kt * w + R * kq * k * w * abs(w) / kt
            ctrl[a + n] = vmax if v > vmax else (-vmax if v < -vmax else v)
        d = self.data
        tm = self._tilt_max
        # Group 12 (tilt0 joint) turns with alpha1, group 34 (tilt1) with alpha0.
        d.ctrl[self._tilt_act[0]] = min(max(alpha1, -tm), tm) + self._tilt_offset
        d.ctrl[self._tilt_act[1]] = min(max(alpha0, -tm), tm) + self._tilt_offset

    def command_arm(self, theta: V3) -> None:
        self._goal_queue.append((self.t + self._servo_delay, theta))

    def set_armed(self, armed: bool) -> None:
        self.armed = bool(armed)
        if not armed:
            self.data.ctrl[self._motor_act0 : self._motor_act0 + 5] = 0.0

    def kill(self) -> None:
        self.armed = False
        self.data.ctrl[self._motor_act0 : self._motor_act0 + 5] = 0.0

    def attach_payload(self, mass_kg: float) -> None:
        """A payload grasped at the plate: its mass and inertia join the plate's body."""
        if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
            raise ValueError(f"payload mass must be finite and >= 0, got {mass_kg}")
        m = self.model
        b = self._plate
        m.body_mass[b] = self._base_mass[b] + mass_kg
        r = 0.02  # a 2 cm sphere of payload
        m.body_inertia[b] = self._base_inertia[b] + 0.4 * mass_kg * r * r
        self.payload_kg = float(mass_kg)

    def reset_fold(self) -> None:
        """Unfold the arm by hand: the creases get their shape and stiffness back and the arm is put
        back in its home configuration (the servos then go to their last goals)."""
        m, d = self.model, self.data
        m.qpos_spring[self._arm_q] = self._spring0
        m.jnt_stiffness[self._arm_jnt] = self._stiff0
        self._fold_terms = list(self._fold_terms0)
        d.qpos[self._arm_q] = m.qpos0[self._arm_q]
        d.qvel[self._arm_v] = 0.0
        self._creases_after_step()
        self.folded = ""
        self.fold_time = None

    def set_surface(self, surface: Surface | None) -> None:
        self.config = replace(self.config, surface=surface)
        d = self.data
        i = self._wall_mocap
        if surface is None:
            d.mocap_pos[i] = (1e3, 0.0, -1.0)
            d.mocap_quat[i] = (1.0, 0.0, 0.0, 0.0)
            self.contact_W, self.contact_N = (0.0, 0.0, 0.0), 0.0
            return
        s = surface
        n = np.asarray(s.normal_W, dtype=float)
        # The wall box's -x face is the surface: its x axis is -n.
        x = -n
        a = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        y = np.cross(a, x)
        y /= np.linalg.norm(y)
        z = np.cross(x, y)
        R = np.column_stack([x, y, z])
        d.mocap_pos[i] = s.point_W
        d.mocap_quat[i] = _quat_of(R)

    def set_gust(self, gust_m_s: float) -> None:
        self.config = replace(self.config, gust_m_s=max(0.0, float(gust_m_s)))

    def inject_servo_fault(self, index: int, fault: str) -> None:
        self.servo_faults[index] = fault

    # --- the step --------------------------------------------------------------------------------

    def _set_rotor_terms(self) -> None:
        """(dof, k_f, k_q, ground effect, thrust actuator offset) per rotor, for the per-step loop."""
        self._rotor_terms = [
            (dof, float(self._kf[j]), float(self._kq[j]), float(self._ge[j]), k)
            for k, (dof, j) in enumerate(zip(self._rotor_dofs, (0, 1, 3, 4, 5), strict=True))
        ]

    def _apply_rotor_forces(self) -> None:
        """Each rotor's thrust k_f w|w| (times its slipstream and ground-effect factors) and its
        aerodynamic torque -k_q w|w| on its spinning joint, from the joint's speed (plain floats: five
        rotors cost less than the numpy calls would)."""
        d = self.data
        qv, ctrl, qf = d.qvel, d.ctrl, d.qfrc_applied
        a = self._thrust_act0
        for dof, kf, kq, ge, act in self._rotor_terms:
            w = float(qv[dof])
            s = w * abs(w)
            ctrl[a + act] = kf * ge * s
            qf[dof] = -kq * s

    def step(self) -> None:
        if self.k % self._slow_every == 0 and self.k > 0:
            self._slow_update()
        self._apply_rotor_forces()
        d = self.data
        self._mujoco.mj_step(self.model, d)
        self._creases_after_step()
        self.t += self.config.dt_s
        self.k += 1
        # The pose for the motion capture's latency queue (plain lists: cheaper than array copies).
        self._history.append((d.qpos[0:7].tolist(), d.qvel[0:6].tolist()))

    def _creases_after_step(self) -> None:
        """One pass over the fold creases after a step (their bend read once): a crease whose moment
        has reached its capacity gives way (it keeps the whole bend and is left with a fraction of its
        stiffness: the creased laminate is broken, so the arm stays folded until it is unfolded by
        hand, :meth:`reset_fold`); the others' hardening, the cubic part of their moment (MuJoCo
        carries the linear one), is applied for the next step."""
        qpos, qf = self.data.qpos, self.data.qfrc_applied
        for n, (qa, k3, y, k1, q0) in enumerate(self._fold_terms):
            e = float(qpos[qa]) - q0
            if abs(e * (k1 + k3 * e * e)) > y:
                self._give_way(n)
                qf[qa - 1] = 0.0
            else:
                qf[qa - 1] = -k3 * e * e * e

    def _give_way(self, n: int) -> None:
        m, d = self.model, self.data
        qa, k3, _, k1, _ = self._fold_terms[n]
        r = self._fold_residual
        i = qa - self._arm_q.start
        m.qpos_spring[qa] = d.qpos[qa]
        m.jnt_stiffness[self._arm_jnt[i]] = r * self._stiff0[i]
        self._fold_terms[n] = (qa, r * k3, math.inf, r * k1, float(d.qpos[qa]))
        if not self.folded:
            self.folded = self._mode_of[i]
            self.fold_time = self.t

    def _record(self) -> None:
        d = self.data
        self._history.append((d.qpos[0:7].tolist(), d.qvel[0:6].tolist()))

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.config.dt_s))):
            self.step()

    def advance_to(self, t_s: float) -> int:
        n = 0
        while self.t + 0.5 * self.config.dt_s < t_s:
            self.step()
            n += 1
        return n

    def _slow_update(self) -> None:
        m, d = self.model, self.data
        c = self.config
        dts = self._slow_every * c.dt_s
        # Arm servo goals after the chain's delay; torque off or limited (the servo parameters are
        # written only when they change).
        q = self._goal_queue
        if q and q[0][0] <= self.t + 1e-12:
            while q and q[0][0] <= self.t + 1e-12:
                goal = q.popleft()[1]
                if not self.folded:
                    z = self._servo_zero
                    self.theta_goal = [goal[0] - z[0], goal[1] - z[1], goal[2] - z[2]]
            d.ctrl[self._hip_ctrl] = self.theta_goal
        key = (self.torque_enabled, self.servo_speed_fraction)
        if key != self._servo_key:
            self._servo_key = key
            kp = self._servo_kp if self.torque_enabled else 0.0
            tau = self._servo_tau_max * self.servo_speed_fraction
            for a in self._hip_act:
                m.actuator_gainprm[a, 0] = kp
                m.actuator_biasprm[a, 1] = -kp
                m.actuator_forcerange[a] = (-tau, tau)
        self._slow_count += 1
        if self._slow_count % 5 == 0:
            # Air, ground and battery change over tens of milliseconds: 50 Hz.
            self._air(5 * dts)
            self._battery(5 * dts)
        # Contact: the wall's force sensor (MuJoCo's), filtered as the F/T is plotted (first order).
        if c.surface is not None:
            f = -d.sensordata[self._ft_adr : self._ft_adr + 3]
            Rw = d.xmat[self._wall].reshape(3, 3)
            fW = Rw @ f
            n = np.asarray(c.surface.normal_W, dtype=float)
            Fn = max(0.0, -float(fW @ n))
            # fW is the push on the wall; contact_W the wall's on the robot.
            self.contact_W = (-float(fW[0]), -float(fW[1]), -float(fW[2]))
            self.contact_N = Fn
            a_ = dts / (c.ft_tau_s + dts)
            meas = fW + c.ft_noise_N * self.rng.standard_normal(3)
            self._ft += a_ * (meas - self._ft)
        # Landed: resting on the gear and slow.
        self.landed = bool(d.qpos[2] > -self._gear_z - 0.01 and abs(d.qvel[2]) + abs(d.qvel[0]) < 0.05)

    def _air(self, dt_air: float) -> None:
        """Gusts, drag and ground effect (every 20 ms)."""
        d = self.data
        c = self.config
        # Gusts (OU per world axis) and drag: the airframe's bluff-body drag on the airspeed in body
        # axes, each rotor's drag (c T v in its plane) at the rotor.
        if c.gust_m_s > 0.0:
            a_ = math.exp(-dt_air / c.gust_tau_s)
            self.wind = a_ * self.wind + c.gust_m_s * math.sqrt(1.0 - a_ * a_) * self.rng.standard_normal(3)
        R = d.xmat[self._airframe].reshape(3, 3)
        v_air = d.qvel[0:3] - self.wind
        vb = R.T @ v_air
        d.xfrc_applied[self._airframe, :3] = R @ (self._half_rho_cda * np.abs(vb) * vb)
        w = d.qvel[self._rot_slice]
        T = np.abs(self._kf * w * w * self._ge)[self._rot_sel]
        n = d.xmat[self._rb_idx][:, 2::3]  # each rotor's axis in W, (5, 3)
        vi = v_air - (n @ v_air)[:, None] * n
        d.xfrc_applied[self._rb_idx, :3] = (-self._rotor_drag * T)[:, None] * vi
        # Ground effect (Cheeseman-Bennett) per rotor, from its height over the floor.
        if self._ground_effect and d.qpos[2] > -1.0:
            h = np.maximum(-d.xpos[self._rb_idx][:, 2], 0.5 * self._rotor_R)
            x = self._rotor_R / (4.0 * h)
            ge = np.where(h < 5.0 * self._rotor_R, 1.0 / (1.0 - x * x), 1.0)
            self._ge[self._rot_sel] = ge
            self._set_rotor_terms()
        elif self._ge_on:
            self._ge[:] = 1.0
            self._set_rotor_terms()
        self._ge_on = bool(d.qpos[2] > -1.0)

    def _battery(self, dts: float) -> None:
        """The motors' electrical power (V I, through the ESCs) and the avionics drain the pack; its
        voltage is the open-circuit voltage of its charge less the sag through its resistance."""
        d = self.data
        V = d.ctrl[self._motor_act0 : self._motor_act0 + 5]
        w = d.qvel[self._rotor_dofs]
        current = (V - self._k_t * w) / self._R_ohm
        P = float(np.sum(np.abs(V * current))) / self._esc_eta + (self._avionics_W if self.armed else 0.0)
        self.energy_Wh += P * dts / 3600.0
        self._soc = max(0.0, 1.0 - self.energy_Wh / self._usable_Wh)
        v_oc = self._cells * (self._v_empty + (self._v_full - self._v_empty) * self._soc)
        self._i_pack = P / max(self._voltage, 1.0)
        self._voltage = v_oc - self._r_int * self._i_pack
        # Fold ratio: the most loaded fold crease's moment against its capacity.
        self.fold_ratio = max(
            abs(e * (k1 + k3 * e * e)) / y
            for qa, k3, y, k1, q0 in self._fold_terms
            for e in (float(d.qpos[qa]) - q0,)
        )

    # --- measurements ----------------------------------------------------------------------------

    @property
    def state(self) -> tuple[V3, V3, tuple[float, float, float, float], V3]:
        d = self.data
        p, v, q, w = d.qpos[0:3], d.qvel[0:3], d.qpos[3:7], d.qvel[3:6]
        return (
            (float(p[0]), float(p[1]), float(p[2])),
            (float(v[0]), float(v[1]), float(v[2])),
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            (float(w[0]), float(w[1]), float(w[2])),
        )

    def _normals(self, n: int) -> list[float]:
        """``n`` standard normal draws from the run's generator, drawn in blocks (a numpy call per
        draw costs a microsecond)."""
        b = self._nbuf
        if self._ni + n > len(b):
            self._nbuf = b = b[self._ni :] + self.rng.standard_normal(4096).tolist()
            self._ni = 0
        i = self._ni
        self._ni = i + n
        return b[i : i + n]

    def estimate(self) -> tuple[V3, V3, tuple[float, float, float, float], V3]:
        """Motion capture: the pose ``latency`` ago with the marker calibration's bias and noise."""
        c = self.config
        qp, qv = self._history[0]
        z = self._normals(12)
        qw, qx, qy, qz = float(qp[3]), float(qp[4]), float(qp[5]), float(qp[6])
        bx, by, bz = self._mocap_bias_t
        pn, vn, an, wn = (
            c.mocap_pos_noise_m,
            c.mocap_vel_noise_m_s,
            c.mocap_att_noise_rad,
            c.mocap_rate_noise_rad_s,
        )
        # The markers' calibration error, a fixed offset in the body frame, rotated into W.
        px = (
            float(qp[0])
            + (1 - 2 * (qy * qy + qz * qz)) * bx
            + 2 * (qx * qy - qw * qz) * by
            + 2 * (qx * qz + qw * qy) * bz
        )
        py = (
            float(qp[1])
            + 2 * (qx * qy + qw * qz) * bx
            + (1 - 2 * (qx * qx + qz * qz)) * by
            + 2 * (qy * qz - qw * qx) * bz
        )
        pz = (
            float(qp[2])
            + 2 * (qx * qz - qw * qy) * bx
            + 2 * (qy * qz + qw * qx) * by
            + (1 - 2 * (qx * qx + qy * qy)) * bz
        )
        # Attitude noise: a small body-frame rotation (first order: q (1, r/2)).
        rx, ry, rz = 0.5 * an * z[6], 0.5 * an * z[7], 0.5 * an * z[8]
        w2 = qw - qx * rx - qy * ry - qz * rz
        x2 = qx + qw * rx + qy * rz - qz * ry
        y2 = qy + qw * ry + qz * rx - qx * rz
        z2 = qz + qw * rz + qx * ry - qy * rx
        nq = 1.0 / math.sqrt(w2 * w2 + x2 * x2 + y2 * y2 + z2 * z2)
        return (
            (px + pn * z[0], py + pn * z[1], pz + pn * z[2]),
            (float(qv[0]) + vn * z[3], float(qv[1]) + vn * z[4], float(qv[2]) + vn * z[5]),
            (w2 * nq, x2 * nq, y2 * nq, z2 * nq),
            (float(qv[3]) + wn * z[9], float(qv[4]) + wn * z[10], float(qv[5]) + wn * z[11]),
        )

    def measured_theta(self) -> V3:
        q = self.data.qpos
        r = self._servo_res
        z = self._servo_zero
        a0, a1, a2 = self._hip_qadr
        return (
            round((float(q[a0]) + z[0]) / r) * r,
            round((float(q[a1]) + z[1]) / r) * r,
            round((float(q[a2]) + z[2]) / r) * r,
        )

    @property
    def theta(self) -> list[float]:
        q = self.data.qpos
        return [float(q[a]) for a in self._hip_qadr]

    def servo_torques(self) -> V3:
        """What the servos report: their output torque read as current (the plant's XL-330 torque
        constant, noise, 1 mA steps) and converted with the driver's constant."""
        f = self.data.actuator_force
        out = []
        for a in self._hip_act:
            i_a = float(f[a]) / self._servo_kt + self._current_noise * self._normals(1)[0]
            i_a = round(i_a / 0.001) * 0.001
            out.append(i_a * self.driver_torque_per_amp)
        return (out[0], out[1], out[2])

    def rotor_thrusts_N(self) -> tuple[float, ...]:
        w = self.data.qvel[self._rot_slice]
        f = self._kf * w * np.abs(w) * self._ge
        return (float(f[0]), float(f[1]), float(f[3]), float(f[4]), float(f[5]))

    def ft_force_W(self) -> V3:
        return (float(self._ft[0]), float(self._ft[1]), float(self._ft[2]))

    def ft_normal_N(self) -> float:
        s = self.config.surface
        if s is None:
            return 0.0
        n = s.normal_W
        f = self._ft
        return -(float(f[0]) * n[0] + float(f[1]) * n[1] + float(f[2]) * n[2])

    def battery_remaining(self) -> float:
        return self._soc

    def battery_voltage(self) -> float:
        return self._voltage

    def usable_energy_Wh(self) -> float:
        return self._usable_Wh

    def plate_in_D(self) -> np.ndarray:
        """The plate's centre in the delta's base frame D, m. Shape (3,)."""
        d = self.data
        R = d.xmat[self._delta].reshape(3, 3)
        return R.T @ (d.site_xpos[self._ee_site] - d.xpos[self._delta])

    def truth(self) -> SimTruth:
        d = self.data
        p, v, q, w = self.state
        pD = self.plate_in_D()
        pW = d.site_xpos[self._ee_site]
        com = d.subtree_com[self._airframe]
        R = d.xmat[self._airframe].reshape(3, 3)
        cB = R.T @ (com - d.qpos[0:3])
        t3 = lambda a: (float(a[0]), float(a[1]), float(a[2]))  # noqa: E731
        return SimTruth(
            self.t,
            p,
            v,
            q,
            w,
            t3(self.theta),
            t3(pD),
            t3(pD),
            t3(pW),
            self.contact_W,
            self.contact_N,
            self.ft_normal_N(),
            self.folded,
            self.fold_time,
            self.landed,
            self.armed,
            self.energy_Wh,
            t3(self.wind),
            t3(cB),
            self.payload_kg,
            self.fold_ratio,
            False,
        )

    @property
    def act(self) -> _Act:
        return _Act(self)
