"""The built-in simulator: the default backend, the test bed for every closed-loop claim.

The simulator flies a :class:`pliant.hardware.sim.plant.Plant`, the robot's own description, kept
apart from the controller's parameters (``Simulator(params, config, plant)``; without a plant it is
the controller's own model, :func:`~pliant.hardware.sim.plant.nominal_plant`). Only the commands
cross over: thrusts become rotor-speed commands through the *controller's* ``k_f`` (what an ESC is
told), and the plant turns speeds into thrust with its own per-rotor coefficients.

Physics at 1 kHz, deterministic for a seed:

* Rigid body about the true CoM (mass, inertia and CoM offset of the plant; the arm's moving mass and
  a payload move the CoM). The motion capture and the controller's frame B are the body's reference
  point, ``p_WB = p_WC - R_WB c``: a CoM offset is a model error, not a frame change.
* Actuator forward map from the geometry, not from the allocation: each coaxial group's thrust
  direction is its zero-tilt direction rotated about its own tilt axis (Rodrigues), acting at the
  group's pivot; each rotor's drag torque is ``-spin * k_m * T * n``; the tail pushes along its own
  axis at its own position. Rotors: first-order speed lag and limits, the tail bidirectional, thrust
  scaled by battery sag and ground effect. Tilt servos: lag, rate and range limits, then the
  horn's offset, the gear backlash and the mounting sign.
* Arm servos: goals take effect after the plant's arm-chain delay, then a first-order lag with a
  rate limit; readings are the true angle plus the servo's zero offset, quantised to 0.088 deg. The
  arm's geometry and mount are the plant's (link-length and mount errors).
* Wind: per world axis an Ornstein-Uhlenbeck gust velocity (the Dryden model's low-order form,
  updated every 4 ms with the exact discretisation) acting through linear drag, plus gust torques.
* Motion capture: the pose ``latency`` ago with a position and attitude bias, white noise, and
  dropouts during which the last pose is held.
* Arm compliance: a massless spring in D (the plant's stiffness, lateral ``lateral_stiffness_ratio``
  times stiffer), deflected quasi-statically by contact, the moving mass's weight and a payload.
* Folding from mechanics (:mod:`pliant.hardware.sim.creases`): the plant's creases give way under the
  true link forces; a folded arm ignores its targets, loses most of its stiffness and collapses until
  :meth:`Simulator.reset_fold`.
* Servo load sensing: the hip torques that hold the true plate load, read as XL-330 current (the
  plant's torque constant, noise, 1 mA steps) and reported through the parameter file's constant,
  as the Dynamixel driver does.
* A surface with an F/T sensor; ground contact; battery drain with voltage sag.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field, replace

from pliant.control import _fast
from pliant.control.battery import power_W, state_of_charge, usable_energy_Wh
from pliant.control.coupling import free_load_tuple
from pliant.control.delta import _closure_parts, _solve3, fk_tuple
from pliant.control.dynamics import StateTuple
from pliant.control.folding import FoldingStatus
from pliant.control.params import Params
from pliant.hardware.sim.creases import crease_loads
from pliant.hardware.sim.plant import Plant, nominal_plant

V3 = tuple[float, float, float]
_FK_FULL_EVERY = 50
#: Slowly varying parts (gusts, battery sag, ground effect, the arm's CoM shift) are updated every
#: this many physics steps (4 ms at 1 kHz, the control period).
SLOW_EVERY = 4


@dataclass(frozen=True)
class Surface:
    """A plane: ``point_W`` on it and its unit ``normal_W`` pointing out of the surface (towards the
    robot)."""

    point_W: V3 = (1.0, 0.0, -1.0)
    normal_W: V3 = (-1.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        n = math.sqrt(sum(x * x for x in self.normal_W))
        if not n > 0 or not all(map(math.isfinite, (*self.point_W, *self.normal_W))):
            raise ValueError("surface needs a finite point and a non-zero normal")
        object.__setattr__(self, "normal_W", tuple(x / n for x in self.normal_W))


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings: the world and the run (the robot itself is the :class:`Plant`). Every value
    is an assumption of this simulator (the paper gives none of them) chosen to behave like the
    paper's indoor flights; replace them to match your setup. Drag, motion-capture noise and latency
    and the lateral stiffness ratio here are the *nominal* values a plant is built around."""

    dt_s: float = 0.001
    seed: int = 0
    #: RMS gust velocity per axis, m/s (0 = still air), and its correlation time.
    gust_m_s: float = 0.0
    gust_tau_s: float = 0.6
    #: RMS gust torque per axis, N m (scaled with gust_m_s / 1 m/s when ``gust_torque_Nm`` is None).
    gust_torque_Nm: float | None = None
    gust_torque_per_m_s: float = 0.06
    #: Linear drag of the airframe, N per m/s (2 kg frame, 0.3 m^2: C_d-like at low speed).
    drag_N_per_m_s: float = 0.8
    #: Motion-capture-like estimate: position noise (m), attitude noise (rad), velocity noise (m/s),
    #: rate noise (rad/s), latency (s).
    mocap_pos_noise_m: float = 0.0005
    mocap_att_noise_rad: float = 0.002
    mocap_vel_noise_m_s: float = 0.005
    mocap_rate_noise_rad_s: float = 0.005
    mocap_latency_s: float = 0.005
    #: Surface to push on (None: free flight).
    surface: Surface | None = None
    #: F/T sensor: noise (N RMS) and first-order filter time constant (s).
    ft_noise_N: float = 0.08
    ft_tau_s: float = 0.02
    #: Servo torque noise, N m, when the plant's current sensing is switched off (0 A noise and lsb).
    servo_torque_noise_Nm: float = 0.002
    #: Arm compliance across z_D relative to along it.
    lateral_stiffness_ratio: float = 3.0
    #: Folded arm: stiffness left (fraction) and collapse towards the base (m) (the plant's own
    #: values are used; these remain for compatibility).
    fold_residual_stiffness: float = 0.05
    fold_collapse_m: float = 0.04
    #: Height of the CoM above the ground when landed (landing gear), m.
    gear_height_m: float = 0.12
    #: Start hovering at this position (NED) with the motors spinning, or landed at (x, y) below it.
    start_p_WB: V3 = (0.0, 0.0, -1.0)
    start_hovering: bool = True
    start_yaw: float = 0.0
    #: Body clamped on a stand (the load-cell characterisation of the arm): no flight dynamics.
    hold_body: bool = False


@dataclass(frozen=True)
class SimTruth:
    """Ground truth at ``t_s``: body state (of B, the controller's reference point), end effector
    (W, kinematic and deflected), contact, and the plant's own quantities."""

    t_s: float
    p_WB: V3
    v_WB: V3
    q_WB: tuple[float, float, float, float]
    w_B: V3
    theta: V3
    p_DE_kin: V3
    p_DE: V3
    p_WE: V3
    contact_force_W: V3
    contact_normal_N: float
    ft_normal_N: float
    folded: str
    fold_time_s: float | None
    landed: bool
    armed: bool
    battery_used_Wh: float
    wind_W: V3
    com_B: V3 = (0.0, 0.0, 0.0)
    payload_kg: float = 0.0
    fold_ratio: float = 0.0
    mocap_dropout: bool = False


class _Normals:
    """Seeded standard normal draws, generated by numpy in blocks (random.gauss costs ~1 us a call)."""

    __slots__ = ("_rng", "_buf", "_i", "_ubuf", "_j")

    def __init__(self, seed: int) -> None:
        import numpy as np

        self._rng = np.random.default_rng(seed)
        self._buf: list[float] = []
        self._i = 0
        self._ubuf: list[float] = []
        self._j = 0

    def __call__(self, mu: float = 0.0, sigma: float = 1.0) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(8192).tolist()
            self._i = 0
        x = self._buf[self._i]
        self._i += 1
        return mu + sigma * x

    def take(self, n: int) -> list[float]:
        """``n`` standard normal draws at once."""
        if self._i + n > len(self._buf):
            self._buf = self._buf[self._i :] + self._rng.standard_normal(8192).tolist()
            self._i = 0
        i = self._i
        self._i = i + n
        return self._buf[i : i + n]

    def uniform(self) -> float:
        """A uniform draw on [0, 1), from its own buffered stream."""
        if self._j >= len(self._ubuf):
            self._ubuf = self._rng.random(1024).tolist()
            self._j = 0
        x = self._ubuf[self._j]
        self._j += 1
        return x


@dataclass
class _Actuators:
    omega: list[float] = field(default_factory=lambda: [0.0] * 5)
    omega_cmd: list[float] = field(default_factory=lambda: [0.0] * 5)
    tilt: list[float] = field(default_factory=lambda: [0.0, 0.0])  # servo outputs alpha0, alpha1
    tilt_cmd: list[float] = field(default_factory=lambda: [0.0, 0.0])
    tilt_true: list[float] = field(default_factory=lambda: [0.0, 0.0])  # the groups' real tilts


def _rodrigues_parts(axis: V3, v: V3) -> tuple[V3, V3, V3]:
    """Rot(axis, a) v = A + B cos a + C sin a: (A, B, C) for a unit ``axis``."""
    d = _fast.dot(axis, v)
    A = (axis[0] * d, axis[1] * d, axis[2] * d)
    return A, _fast.sub(v, A), _fast.cross(axis, v)


class Simulator:
    """Stepped rigid-body + actuator + arm + contact simulation of a plant. ``step()`` advances
    ``dt_s``. ``plant`` defaults to the controller's own model (:func:`nominal_plant`)."""

    def __init__(self, params: Params, config: SimConfig | None = None, plant: Plant | None = None) -> None:
        self.params = params
        self.config = config or SimConfig()
        self._plant_given = plant
        self.reset()

    # --- lifecycle -----------------------------------------------------------------------------

    def reset(self, config: SimConfig | None = None, plant: Plant | None = None) -> None:
        if config is not None:
            self.config = config
        if plant is not None:
            self._plant_given = plant
        c = self.config
        P = self.params
        self.plant = pl = self._plant_given or nominal_plant(P, c)
        self.gauss = _Normals(c.seed)
        self.t = 0.0
        self.k = 0
        half = 0.5 * c.start_yaw
        q = (math.cos(half), 0.0, 0.0, math.sin(half))
        if c.start_hovering:
            p = c.start_p_WB
            self.landed = False
            self.armed = True
        else:
            p = (c.start_p_WB[0], c.start_p_WB[1], -c.gear_height_m)
            self.landed = True
            self.armed = False
        self.act = _Actuators()
        if c.start_hovering:
            # Spinning at the controller's hover speed (what it would command); the plant may differ.
            v = P.vehicle
            w = math.sqrt(v.mass * v.gravity / (4.0 * v.k_f))
            self.act.omega = [w, w, w, w, 0.0]
            self.act.omega_cmd = list(self.act.omega)
        # Arm: start at the middle of the characterised range, on axis (as the servos read).
        from pliant.control.delta import home_position, inverse_kinematics

        th0 = tuple(inverse_kinematics(home_position(P.delta), P.delta).theta.tolist())
        z0 = pl.servo_zero
        self.theta: list[float] = [th0[0] - z0[0], th0[1] - z0[1], th0[2] - z0[2]]  # true angles
        self.theta_goal: list[float] = list(self.theta)
        self._goal_queue: collections.deque[tuple[float, V3]] = collections.deque()
        self.torque_enabled = True
        self.servo_speed_fraction = 1.0  # a torque-limited servo moves slower
        self._fk_key: tuple[float, ...] | None = None
        self._fk_count = 0
        self._fk_dirty = True
        self._p_DE_kin: V3 = (0.0, 0.0, 0.0)
        self._update_fk()
        self._p_DE_home = self._p_DE_kin
        # Mass properties (a payload changes them).
        self.payload_kg = 0.0
        self._mass = pl.mass
        self._J = pl.inertia_diag
        self._com = pl.com_B
        self._com_static = pl.com_B
        self._accel_W: V3 = (0.0, 0.0, 0.0)
        self._sag = 1.0
        self._ge = 1.0
        self._v_start: float | None = None
        self._thrust_sum = 0.0
        self._com_kin_key = None
        self._statics_key = None
        self._tau_free = None
        self._slow_count = 0
        self._voltage = 0.0
        self._soc = 1.0
        self._tilt_moving = True
        self._tilt_trig = (1.0, 0.0, 1.0, 0.0)
        self._arm_moving = True
        self._spin_km = tuple(pl.spin[i] * pl.k_m[i] for i in range(5))
        self._inv_weight = 1.0 / (pl.mass * pl.gravity)
        self._precompute_geometry()
        self._update_mass_properties()
        # Integrated state: the CoM (W), attitude, body rates.
        R = _fast.quat_to_mat(q)
        cW = _fast.mv(R, self._com)
        self._pc = [p[0] + cW[0], p[1] + cW[1], p[2] + cW[2]]
        self._vc = [0.0, 0.0, 0.0]
        self._q = q
        self._w = (0.0, 0.0, 0.0)
        # Disturbances.
        self.wind = [0.0, 0.0, 0.0]
        self.gust_torque = [0.0, 0.0, 0.0]
        # Contact, F/T, folding.
        self.folded = ""
        self.fold_time: float | None = None
        self.fold_ratio = 0.0
        self.contact_W: V3 = (0.0, 0.0, 0.0)
        self.contact_D: V3 = (0.0, 0.0, 0.0)
        self.contact_N = 0.0
        self.p_DE: V3 = self._p_DE_kin
        self.ft = [0.0, 0.0, 0.0]
        self.last_folding: FoldingStatus | None = None
        self.servo_faults: list[str] = ["", "", ""]
        g = pl.delta
        self._reach_bound = math.sqrt(sum(x * x for x in pl.p_BD)) + g.r_D + g.l_p + g.l_d_classical + 0.05
        # Battery.
        self.energy_Wh = 0.0
        self._p_hover = power_W(pl.mass, pl.mass * pl.gravity, pl.gravity, P.battery)
        self._e_per_step = self._p_hover * c.dt_s / 3600.0
        # Motion capture: latency buffer of (t, CoM state, CoM offset), dropouts.
        n = max(1, int(round(pl.mocap_latency_s / c.dt_s)) + 1)
        self._history: collections.deque[tuple[float, StateTuple, V3]] = collections.deque(maxlen=n)
        self._history.append((self.t, self._com_state(), self._com))
        self._dropout = False
        self._est_last: StateTuple | None = None
        self._est_t: float | None = None
        self._slow_update()

    def _precompute_geometry(self) -> None:
        pl = self.plant
        # Group 12 tilts with alpha1 (command index 1), group 34 with alpha0 (index 0).
        self._grp = []
        for gi, ti in ((0, 1), (1, 0)):
            A, B, C = _rodrigues_parts(pl.tilt_axis_B[gi], pl.thrust_dir0_B[gi])
            self._grp.append((ti, pl.group_pivot_B[gi], A, B, C))
        self._a_mot = self.config.dt_s / (pl.motor_tau_s + self.config.dt_s)
        self._a_tilt = self.config.dt_s / (pl.tilt_tau_s + self.config.dt_s)

    def _update_mass_properties(self) -> None:
        """Mass, CoM and inertia with the arm's present configuration and any payload."""
        pl = self.plant
        mp = self.payload_kg
        ma = pl.arm_moving_mass_kg
        e = self._end_effector_B(self._p_DE_kin)
        h = self._end_effector_B(self._p_DE_home)
        m0 = pl.mass
        cs = self._com_static
        # The CoM was measured with the arm at home; the moving mass shifts it as the arm moves.
        c = tuple(cs[i] + ma / m0 * (e[i] - h[i]) for i in range(3))
        if mp > 0.0:
            m = m0 + mp
            c2 = tuple((m0 * c[i] + mp * e[i]) / m for i in range(3))
            r = (e[0] - c2[0], e[1] - c2[1], e[2] - c2[2])
            d = (c[0] - c2[0], c[1] - c2[1], c[2] - c2[2])
            J0 = pl.inertia_diag
            J = (
                J0[0] + mp * (r[1] ** 2 + r[2] ** 2) + m0 * (d[1] ** 2 + d[2] ** 2),
                J0[1] + mp * (r[0] ** 2 + r[2] ** 2) + m0 * (d[0] ** 2 + d[2] ** 2),
                J0[2] + mp * (r[0] ** 2 + r[1] ** 2) + m0 * (d[0] ** 2 + d[1] ** 2),
            )
            self._mass, self._J, new_c = m, J, c2
        else:
            self._mass, self._J, new_c = m0, pl.inertia_diag, c
        self._set_com((new_c[0], new_c[1], new_c[2]))

    def _set_com(self, c: V3) -> None:
        pl = self.plant
        self._com = c
        # Moment-arm terms relative to the CoM (constant between slow updates).
        grp = []
        for ti, piv, A, B, C in self._grp:
            r = _fast.sub(piv, c)
            grp.append((ti, A, B, C, _fast.cross(r, A), _fast.cross(r, B), _fast.cross(r, C)))
        self._grp_m = grp
        n5 = pl.thrust_dir0_B[2]
        r5 = _fast.sub(pl.tail_B, c)
        m5 = _fast.cross(r5, n5)
        s5 = pl.spin[4] * pl.k_m[4]
        self._tail = (n5, (m5[0] - s5 * n5[0], m5[1] - s5 * n5[1], m5[2] - s5 * n5[2]))

    def _end_effector_B(self, p_DE: V3) -> V3:
        pl = self.plant
        return _fast.add(pl.p_BD, _fast.mv(pl.R_BD, p_DE))

    def reset_fold(self) -> None:
        """Unfold the arm (done by hand on the real robot, after landing)."""
        self.folded = ""
        self.fold_time = None

    # --- commands (already validated by the backend adapter) ------------------------------------

    def command_actuators(self, T12: float, T34: float, T5: float, alpha0: float, alpha1: float) -> None:
        """Thrusts become rotor-speed commands through the controller's k_f (what the ESCs are told)."""
        v = self.params.vehicle
        if not self.armed:
            T12 = T34 = T5 = 0.0
        w12 = math.sqrt(max(T12, 0.0) / (2.0 * v.k_f))
        w34 = math.sqrt(max(T34, 0.0) / (2.0 * v.k_f))
        w5 = math.copysign(math.sqrt(abs(T5) / v.k_f_rear), T5)
        self.act.omega_cmd = [w12, w12, w34, w34, w5]
        self.act.tilt_cmd = [alpha0, alpha1]

    def command_arm(self, theta: V3) -> None:
        self._goal_queue.append((self.t + self.plant.arm_delay_s, theta))

    def set_armed(self, armed: bool) -> None:
        self.armed = armed
        if not armed:
            self.act.omega_cmd = [0.0] * 5

    def kill(self) -> None:
        self.armed = False
        self.act.omega_cmd = [0.0] * 5
        self.act.omega = [0.0] * 5  # ESCs cut: the rotors stop producing thrust at once

    def attach_payload(self, mass_kg: float) -> None:
        """A payload of ``mass_kg`` grasped at the end effector (its weight loads the arm, the CoM and
        the inertia change; the body's reference point does not jump)."""
        if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
            raise ValueError(f"payload mass must be finite and >= 0, got {mass_kg}")
        p = self._com_state()
        pB = self.state[0]
        self.payload_kg = float(mass_kg)
        self._update_mass_properties()
        R = _fast.quat_to_mat(p[2])
        cW = _fast.mv(R, self._com)
        self._pc = [pB[0] + cW[0], pB[1] + cW[1], pB[2] + cW[2]]

    # --- the step ---------------------------------------------------------------------------------

    def _com_state(self) -> StateTuple:
        pc, vc = self._pc, self._vc
        return ((pc[0], pc[1], pc[2]), (vc[0], vc[1], vc[2]), self._q, self._w)

    @property
    def state(self) -> StateTuple:
        """State of the body's reference point B (what the motion capture tracks): (p_WB, v_WB, q_WB,
        w_B)."""
        return _b_state(self._com_state(), self._com)

    def _slow_update(self) -> None:
        c = self.config
        pl = self.plant
        dts = SLOW_EVERY * c.dt_s
        # Gusts: exact OU discretisation over the slow period.
        if c.gust_m_s > 0.0:
            a = math.exp(-dts / c.gust_tau_s)
            sq = math.sqrt(1.0 - a * a)
            gt = c.gust_torque_Nm if c.gust_torque_Nm is not None else c.gust_torque_per_m_s * c.gust_m_s
            z = self.gauss.take(6)
            sv, st = c.gust_m_s * sq, gt * sq
            wd, tq = self.wind, self.gust_torque
            self.wind = [a * wd[0] + sv * z[0], a * wd[1] + sv * z[1], a * wd[2] + sv * z[2]]
            self.gust_torque = [a * tq[0] + st * z[3], a * tq[1] + st * z[4], a * tq[2] + st * z[5]]
        # Battery sag on thrust: V = V_oc(soc) - R I, thrust scaled by 1 - k (V_start - V); at 50 Hz
        # (the charge moves by 1e-4 a second, the load with the thrust's slow part).
        self._slow_count += 1
        if self._slow_count % 5 == 1 or self._v_start is None:
            self._soc = state_of_charge(self.energy_Wh, self.params.battery)
            V = self._pack_voltage()
            self._voltage = V
            if pl.thrust_sag_per_V > 0.0 or pl.internal_resistance_ohm > 0.0:
                if self._v_start is None:
                    self._v_start = V
                self._sag = max(0.5, 1.0 - pl.thrust_sag_per_V * (self._v_start - V))
        # Ground effect (Cheeseman-Bennett) with the rotors near the CoM plane.
        R_ = pl.ground_effect_radius_m
        h = -self._pc[2]
        if R_ > 0.0 and h < 5.0 * R_:
            x = R_ / (4.0 * max(h, 0.5 * R_))
            self._ge = 1.0 / (1.0 - x * x)
        else:
            self._ge = 1.0
        # The arm's moving mass shifts the CoM as the arm moves (every 10th slow update, 40 ms: the
        # shift is 2.5 % of the end effector's motion, a fraction of a millimetre).
        if (
            (pl.arm_moving_mass_kg > 0.0 or self.payload_kg > 0.0)
            and not self.config.hold_body
            and self._slow_count % 10 == 1
        ):
            kin = self.p_DE_kin
            if kin != self._com_kin_key:
                # The CoM (integrated) stays where it is and the body's reference point moves: the
                # free-floating system keeps its momentum when the arm moves.
                self._com_kin_key = kin
                self._update_mass_properties()

    _com_kin_key: V3 | None = None

    def _pack_voltage(self) -> float:
        b = self.params.battery
        v_oc = b.cells * (3.5 + 0.7 * self._soc)
        thrust = self._thrust_sum
        if thrust <= 0.0:
            return v_oc
        pl = self.plant
        P_el = self._p_hover * (thrust / (pl.mass * pl.gravity)) ** 1.5
        return v_oc - pl.internal_resistance_ohm * P_el / v_oc

    def step(self) -> None:
        c = self.config
        pl = self.plant
        dt = c.dt_s
        if self.k % SLOW_EVERY == 0 and self.k > 0:
            self._slow_update()
        act = self.act
        # Rotors: first-order speed lag and limits (unrolled: this runs at 1 kHz).
        om, cmd = act.omega, act.omega_cmd
        a = self._a_mot
        wmax = pl.omega_max
        o0 = om[0] + a * (cmd[0] - om[0])
        o1 = om[1] + a * (cmd[1] - om[1])
        o2 = om[2] + a * (cmd[2] - om[2])
        o3 = om[3] + a * (cmd[3] - om[3])
        o4 = om[4] + a * (cmd[4] - om[4])
        o0 = 0.0 if o0 < 0.0 else (wmax if o0 > wmax else o0)
        o1 = 0.0 if o1 < 0.0 else (wmax if o1 > wmax else o1)
        o2 = 0.0 if o2 < 0.0 else (wmax if o2 > wmax else o2)
        o3 = 0.0 if o3 < 0.0 else (wmax if o3 > wmax else o3)
        o4 = -wmax if o4 < -wmax else (wmax if o4 > wmax else o4)
        act.omega = [o0, o1, o2, o3, o4]
        # Tilt servos: lag, rate and range limits; then horn offset, backlash and mounting sign.
        tilt, tcmds, ttrue = act.tilt, act.tilt_cmd, act.tilt_true
        if tilt[0] != tcmds[0] or tilt[1] != tcmds[1] or self._tilt_moving:
            at = self._a_tilt
            rmax = pl.tilt_rate_max * dt
            tmax = pl.tilt_max
            for i in (0, 1):
                tcmd = tcmds[i]
                tcmd = tmax if tcmd > tmax else (-tmax if tcmd < -tmax else tcmd)
                d = at * (tcmd - tilt[i])
                d = rmax if d > rmax else (-rmax if d < -rmax else d)
                tilt[i] += d
                out = tilt[i] + pl.tilt_offset[i]
                half = 0.5 * pl.tilt_backlash[i]
                sg = pl.tilt_sign[i]
                tt = ttrue[i] * sg  # back to the servo side
                if out - tt > half:
                    tt = out - half
                elif tt - out > half:
                    tt = out + half
                ttrue[i] = tt * sg
            self._tilt_moving = tilt[0] != tcmds[0] or tilt[1] != tcmds[1]
            self._tilt_trig = (
                math.cos(ttrue[0]),
                math.sin(ttrue[0]),
                math.cos(ttrue[1]),
                math.sin(ttrue[1]),
            )
        trig = self._tilt_trig
        # Thrusts of the plant's rotors (its own k_f), battery sag and ground effect.
        gain = self._sag * self._ge
        kf = pl.k_f
        T0 = kf[0] * o0 * o0 * gain
        T1 = kf[1] * o1 * o1 * gain
        T2 = kf[2] * o2 * o2 * gain
        T3 = kf[3] * o3 * o3 * gain
        T5 = kf[4] * o4 * abs(o4) * gain
        self._thrust_sum = T0 + T1 + T2 + T3 + abs(T5)
        fx, fy, fz, tx, ty, tz = self._wrench(T0, T1, T2, T3, T5, trig)
        q = self._q
        R = _fast.quat_to_mat(q)
        vc = self._vc
        # Wind: linear drag on the airspeed, gust torques.
        d = pl.drag_N_per_m_s
        w_ = self.wind
        gt = self.gust_torque
        if c.surface is not None:
            fe = [d * (w_[0] - vc[0]), d * (w_[1] - vc[1]), d * (w_[2] - vc[2])]
            te = [gt[0], gt[1], gt[2]]
            self._contact(R, fe, te)
            fex, fey, fez = fe
            tex, tey, tez = te
        else:
            fex, fey, fez = d * (w_[0] - vc[0]), d * (w_[1] - vc[1]), d * (w_[2] - vc[2])
            tex, tey, tez = gt
        if c.hold_body:
            self._finish_step(dt)
            return
        m = self._mass
        if self.landed:
            # Resting on the gear: lift off only when the thrust (plus any push) exceeds the weight.
            up = -(R[6] * fx + R[7] * fy + R[8] * fz) - fez
            if up > m * pl.gravity * 1.001 and self.armed:
                self.landed = False
            else:
                self._rest_on_ground(_level(q))
                self._finish_step(dt)
                return
        # Semi-implicit Euler about the CoM, exponential-map attitude update.
        ax = (R[0] * fx + R[1] * fy + R[2] * fz + fex) / m
        ay = (R[3] * fx + R[4] * fy + R[5] * fz + fey) / m
        az = (R[6] * fx + R[7] * fy + R[8] * fz + fez) / m + pl.gravity
        self._accel_W = (ax, ay, az)  # kinematic acceleration of the CoM
        vx, vy, vz = vc[0] + ax * dt, vc[1] + ay * dt, vc[2] + az * dt
        Jx, Jy, Jz = self._J
        wx, wy, wz = self._w
        wx2 = wx + dt * (tx + tex - (Jz - Jy) * wy * wz) / Jx
        wy2 = wy + dt * (ty + tey - (Jx - Jz) * wz * wx) / Jy
        wz2 = wz + dt * (tz + tez - (Jy - Jx) * wx * wy) / Jz
        pc = self._pc
        pcz = pc[2] + vz * dt
        self._vc = [vx, vy, vz]
        self._pc = [pc[0] + vx * dt, pc[1] + vy * dt, pcz]
        w2 = (wx2, wy2, wz2)
        self._w = w2
        q2 = _fast.quat_exp_step(q, w2, dt)
        self._q = q2
        # Ground: the gear (below B) stops the descent (checked near the floor only).
        if pcz > -c.gear_height_m - 0.3 and vz >= 0.0:
            com = self._com
            qw, qx, qy, qz = q2
            zB = pcz - (
                2.0 * (qx * qz - qw * qy) * com[0]
                + 2.0 * (qy * qz + qw * qx) * com[1]
                + (1.0 - 2.0 * (qx * qx + qy * qy)) * com[2]
            )
            if zB >= -c.gear_height_m:
                if vz < 1.0:  # touch-down: soft enough landings come to rest
                    self.landed = True
                    self._rest_on_ground(_level(q2))
                else:  # a crash: bounce with losses
                    self._pc[2] -= zB + c.gear_height_m
                    self._vc = [0.2 * vx, 0.2 * vy, -0.2 * vz]
        # _finish_step, inlined for the common case (no surface, armed).
        thrust = self._thrust_sum
        if self.armed and thrust > 0.0:
            self.energy_Wh += self._e_per_step * (thrust * self._inv_weight) ** 1.5
        if c.surface is not None:
            self._ft_step(dt)
        if self._goal_queue or self._arm_moving:
            self._step_arm(dt)
        self.t += dt
        self.k += 1
        pc, vc = self._pc, self._vc
        self._history.append((self.t, ((pc[0], pc[1], pc[2]), (vc[0], vc[1], vc[2]), q2, w2), self._com))

    def _wrench(
        self, T0: float, T1: float, T2: float, T3: float, T5: float, trig: tuple[float, float, float, float]
    ) -> tuple[float, float, float, float, float, float]:
        """Body force and torque about the CoM (B axes) of the rotor thrusts ``T0..T3, T5`` at the
        groups' true tilts (``trig``: cos, sin of alpha0 then alpha1), from the plant's geometry:
        group 12 (rotors 1, 2) turns with alpha1 about its own axis, group 34 (rotors 3, 4) with
        alpha0, the tail pushes along its axis; each rotor adds its drag torque ``-spin k_m T n``."""
        sk = self._spin_km
        (_, A, B, C, mA, mB, mC), (_, A2, B2, C2, mA2, mB2, mC2) = self._grp_m
        ca, sa = trig[2], trig[3]
        n0 = A[0] + B[0] * ca + C[0] * sa
        n1 = A[1] + B[1] * ca + C[1] * sa
        n2 = A[2] + B[2] * ca + C[2] * sa
        Tg = T0 + T1
        D = sk[0] * T0 + sk[1] * T1
        fx = Tg * n0
        fy = Tg * n1
        fz = Tg * n2
        tx = Tg * (mA[0] + mB[0] * ca + mC[0] * sa) - D * n0
        ty = Tg * (mA[1] + mB[1] * ca + mC[1] * sa) - D * n1
        tz = Tg * (mA[2] + mB[2] * ca + mC[2] * sa) - D * n2
        ca, sa = trig[0], trig[1]
        n0 = A2[0] + B2[0] * ca + C2[0] * sa
        n1 = A2[1] + B2[1] * ca + C2[1] * sa
        n2 = A2[2] + B2[2] * ca + C2[2] * sa
        Tg = T2 + T3
        D = sk[2] * T2 + sk[3] * T3
        fx += Tg * n0
        fy += Tg * n1
        fz += Tg * n2
        tx += Tg * (mA2[0] + mB2[0] * ca + mC2[0] * sa) - D * n0
        ty += Tg * (mA2[1] + mB2[1] * ca + mC2[1] * sa) - D * n1
        tz += Tg * (mA2[2] + mB2[2] * ca + mC2[2] * sa) - D * n2
        n5, m5 = self._tail
        return (
            fx + T5 * n5[0],
            fy + T5 * n5[1],
            fz + T5 * n5[2],
            tx + T5 * m5[0],
            ty + T5 * m5[1],
            tz + T5 * m5[2],
        )

    def body_wrench(self, thrusts_N: tuple[float, ...], alpha_true: tuple[float, float]) -> tuple[V3, V3]:
        """(force, torque about the CoM) in B for rotor thrusts (5,) N and the groups' true tilts
        (alpha0, alpha1) rad: the plant's forward map, for tests and diagnostics."""
        a0, a1 = alpha_true
        T = thrusts_N
        w = self._wrench(
            T[0], T[1], T[2], T[3], T[4], (math.cos(a0), math.sin(a0), math.cos(a1), math.sin(a1))
        )
        return (w[0], w[1], w[2]), (w[3], w[4], w[5])

    def _rest_on_ground(self, q: tuple[float, float, float, float]) -> None:
        c = self.config
        pB = _b_state(self._com_state(), self._com)[0]
        R = _fast.quat_to_mat(q)
        cW = _fast.mv(R, self._com)
        self._q = q
        self._w = (0.0, 0.0, 0.0)
        self._vc = [0.0, 0.0, 0.0]
        self._pc = [pB[0] + cW[0], pB[1] + cW[1], -c.gear_height_m + cW[2]]

    def _finish_step(self, dt: float) -> None:
        thrust = self._thrust_sum
        if self.armed and thrust > 0.0:
            # power_W inlined: hover power scaled by (T / m g)^1.5 (control.battery.power_W)
            self.energy_Wh += self._e_per_step * (thrust * self._inv_weight) ** 1.5
        if self.config.surface is not None:
            self._ft_step(dt)
        self._step_arm(dt)
        self.t += dt
        self.k += 1
        self._history.append((self.t, self._com_state(), self._com))

    def _ft_step(self, dt: float) -> None:
        c = self.config
        # F/T sensor (on the surface): first-order filter of the force on it plus noise.
        a = dt / (c.ft_tau_s + dt)
        for i in range(3):
            meas = -self.contact_W[i] + (self.gauss(0.0, c.ft_noise_N) if c.ft_noise_N > 0 else 0.0)
            self.ft[i] += a * (meas - self.ft[i])

    def _step_arm(self, dt: float) -> None:
        pl = self.plant
        g = pl.delta
        q = self._goal_queue
        if q:
            z0 = pl.servo_zero
            while q and q[0][0] <= self.t + 1e-12:
                goal = q.popleft()[1]
                if not self.folded:  # a folded arm no longer follows its targets
                    # The servo drives its reading (true angle + zero offset) to the goal.
                    self.theta_goal = [goal[0] - z0[0], goal[1] - z0[1], goal[2] - z0[2]]
        if self.torque_enabled and not self.folded:
            a = dt / (pl.arm_tau_s + dt)
            rmax = pl.arm_rate_max * dt * self.servo_speed_fraction
            th, gl = self.theta, self.theta_goal
            moved = False
            for i in range(3):
                d = a * (gl[i] - th[i])
                if d > rmax:
                    d = rmax
                elif d < -rmax:
                    d = -rmax
                if d != 0.0:
                    t = th[i] + d
                    th[i] = g.theta_min if t < g.theta_min else (g.theta_max if t > g.theta_max else t)
                    moved = True
            if moved:
                self._fk_dirty = True
            self._arm_moving = moved
        else:
            self._arm_moving = False

    @property
    def p_DE_kin(self) -> V3:
        """Kinematic end effector (FK of the present true angles, the plant's geometry)."""
        if self._fk_dirty:
            self._update_fk()
        return self._p_DE_kin

    def _update_fk(self) -> None:
        """End effector of the present angles. The servos move a little every step, so one Newton
        iteration from the last solution tracks the exact closure (error ~ step^2, below 1e-9 m);
        a full solve every ``_FK_FULL_EVERY`` steps and on large moves keeps it exact."""
        th = (self.theta[0], self.theta[1], self.theta[2])
        if th == self._fk_key:
            self._fk_dirty = False
            return
        g = self.plant.delta
        key = self._fk_key
        self._fk_count += 1
        if (
            key is not None
            and self._fk_count % _FK_FULL_EVERY
            and max(abs(a - b) for a, b in zip(th, key, strict=False)) < 2e-3
        ):
            ok, p, *_ = fk_tuple(g, th, tol_m=1e-10, max_iter=1, start=self._p_DE_kin, accept=True)
        else:
            ok, p, *_ = fk_tuple(g, th, tol_m=1e-12, start=self._p_DE_kin if key is not None else None)
        if ok:
            self._p_DE_kin = p
            self._fk_key = th
        self._fk_dirty = False

    def _stiffness(self, z: float) -> tuple[float, float]:
        pl = self.plant
        k_ax = pl.stiffness.stiffness_clamped(z) * pl.stiffness_scale
        if self.folded:
            k_ax *= pl.fold_residual_stiffness
        return k_ax, pl.lateral_stiffness_ratio * k_ax

    def _free_load_D(self, R: _fast.Mat3) -> V3:
        """Load on the plate in D without contact: weight of the moving mass and any payload, and
        their inertia against the body's acceleration (quasi-static)."""
        pl = self.plant
        m = pl.arm_moving_mass_kg + self.payload_kg
        if m <= 0.0:
            return (0.0, 0.0, 0.0)
        return free_load_tuple(m, R, pl.R_BD, pl.gravity, self._accel_W)

    def _contact(self, R: _fast.Mat3, fe: list[float], te: list[float]) -> None:
        c = self.config
        pl = self.plant
        surf = c.surface
        assert surf is not None
        n = surf.normal_W
        p = _b_state(self._com_state(), self._com)[0]
        # Far from the surface (farther than the mount plus the arm's longest reach): no contact, and
        # no need for the arm's forward kinematics this step.
        gap = (
            (p[0] - surf.point_W[0]) * n[0]
            + (p[1] - surf.point_W[1]) * n[1]
            + (p[2] - surf.point_W[2]) * n[2]
        )
        if gap > self._reach_bound:
            if self.contact_N:
                self.contact_W = self.contact_D = (0.0, 0.0, 0.0)
                self.contact_N = 0.0
            return
        kin = self.p_DE_kin
        folded = bool(self.folded)
        p_DE = (kin[0], kin[1], kin[2] - pl.fold_collapse_m) if folded else kin
        k_ax, k_lat = self._stiffness(kin[2])
        # Sag under the free load, then the contact on top (the spring is linear).
        fl = self._free_load_D(R)
        p_DE = (p_DE[0] + fl[0] / k_lat, p_DE[1] + fl[1] / k_lat, p_DE[2] + fl[2] / k_ax)
        self.p_DE = p_DE
        R_BD = pl.R_BD
        r_B = _fast.add(pl.p_BD, _fast.mv(R_BD, p_DE))
        e_W = _fast.add(p, _fast.mv(R, r_B))
        self.contact_W = (0.0, 0.0, 0.0)
        self.contact_D = (0.0, 0.0, 0.0)
        self.contact_N = 0.0
        depth = -(
            (e_W[0] - surf.point_W[0]) * n[0]
            + (e_W[1] - surf.point_W[1]) * n[1]
            + (e_W[2] - surf.point_W[2]) * n[2]
        )
        if depth <= 0.0:
            self.fold_ratio = 0.0
            return
        # Compliance along the surface normal, in D: n_D = R_DB R_BW n.
        n_B = _fast.mtv(R, n)
        n_D = _fast.mtv(R_BD, n_B)
        cn = (n_D[0] * n_D[0] + n_D[1] * n_D[1]) / k_lat + n_D[2] * n_D[2] / k_ax
        F = depth / cn
        fW = (F * n[0], F * n[1], F * n[2])
        self.contact_W = fW
        self.contact_N = F
        f_D = (F * n_D[0], F * n_D[1], F * n_D[2])
        self.contact_D = f_D
        # Deflected end effector (along the compliance): delta_D = C_D f_D.
        self.p_DE = (p_DE[0] + f_D[0] / k_lat, p_DE[1] + f_D[1] / k_lat, p_DE[2] + f_D[2] / k_ax)
        # The push reaches the body at the end effector: force and its moment about the CoM.
        fe[0] += fW[0]
        fe[1] += fW[1]
        fe[2] += fW[2]
        fB = _fast.mtv(R, fW)
        tq = _fast.cross(_fast.sub(r_B, self._com), fB)
        te[0] += tq[0]
        te[1] += tq[1]
        te[2] += tq[2]
        if not folded:
            th = (self.theta[0], self.theta[1], self.theta[2])
            load = (f_D[0] + fl[0], f_D[1] + fl[1], f_D[2] + fl[2])
            cl = crease_loads(
                pl.delta,
                th,
                kin,
                load,
                pl.knee_bending_stiffness,
                pl.knee_capacity,
                pl.knee_eccentricity,
                pl.ankle_capacity,
                pl.ankle_exponent,
            )
            if cl is not None:
                self.fold_ratio = cl.ratio
                if cl.ratio >= 1.0:
                    self.folded = cl.mode
                    self.fold_time = self.t

    # --- running ------------------------------------------------------------------------------------

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.config.dt_s))):
            self.step()

    def advance_to(self, t_s: float) -> int:
        """Step until the simulated time reaches ``t_s`` (real-time use); returns the steps taken."""
        n = 0
        while self.t + 0.5 * self.config.dt_s < t_s:
            self.step()
            n += 1
        return n

    # --- measurements -----------------------------------------------------------------------------

    def estimate(self) -> StateTuple:
        """Motion-capture-like estimate: the pose ``latency`` ago with the plant's bias and noise;
        during a dropout the last estimate is held."""
        pl = self.plant
        g = self.gauss
        t = self.t
        if pl.mocap_dropout_rate_hz > 0.0 and self._est_last is not None and self._est_t is not None:
            dt = t - self._est_t
            if self._dropout:
                if g.uniform() < dt / max(pl.mocap_dropout_mean_s, 1e-6):
                    self._dropout = False
            elif g.uniform() < pl.mocap_dropout_rate_hz * dt:
                self._dropout = True
            if self._dropout:
                self._est_t = t
                return self._est_last
        _, s, com = self._history[0]
        p, vel, q, w = s
        R = None
        if com != (0.0, 0.0, 0.0):  # the reference point B, not the CoM (see _b_state)
            R = _fast.quat_to_mat(q)
            cW = _fast.mv(R, com)
            wc = _fast.mv(R, _fast.cross(w, com))
            p = (p[0] - cW[0], p[1] - cW[1], p[2] - cW[2])
            vel = (vel[0] - wc[0], vel[1] - wc[1], vel[2] - wc[2])
        b = pl.mocap_position_bias_m
        if b != (0.0, 0.0, 0.0):
            bW = _fast.mv(R or _fast.quat_to_mat(q), b)
            p = (p[0] + bW[0], p[1] + bW[1], p[2] + bW[2])
        pn, an, vn, wn = (
            pl.mocap_pos_noise_m,
            pl.mocap_att_noise_rad,
            pl.mocap_vel_noise_m_s,
            pl.mocap_rate_noise_rad_s,
        )
        z = g.take(12)
        if pn > 0.0:
            p = (p[0] + pn * z[0], p[1] + pn * z[1], p[2] + pn * z[2])
        if vn > 0.0:
            vel = (vel[0] + vn * z[3], vel[1] + vn * z[4], vel[2] + vn * z[5])
        # Attitude bias and noise as one small body-frame rotation (they commute to second order:
        # the error is |bias| |noise| ~ 1e-5 rad).
        ab = pl.mocap_attitude_bias_rad
        if an > 0.0:
            ab = (ab[0] + an * z[6], ab[1] + an * z[7], ab[2] + an * z[8])
        if ab != (0.0, 0.0, 0.0):
            q = _fast.quat_exp_step(q, ab, 1.0)
        if wn > 0.0:
            w = (w[0] + wn * z[9], w[1] + wn * z[10], w[2] + wn * z[11])
        est = (p, vel, q, w)
        self._est_last = est
        self._est_t = t
        return est

    def measured_theta(self) -> V3:
        """Servo readings: the true angles plus the servos' zero offsets, quantised to the resolution."""
        pl = self.plant
        r = pl.arm_resolution
        z = pl.servo_zero
        th = (self.theta[0] + z[0], self.theta[1] + z[1], self.theta[2] + z[2])
        if r <= 0.0:
            return th
        return (round(th[0] / r) * r, round(th[1] / r) * r, round(th[2] / r) * r)

    def true_joint_torques(self) -> V3:
        """Hip torques (N m) holding the plate's true load: contact, the moving mass and a payload."""
        if self.folded:
            return (0.0, 0.0, 0.0)
        free = self.contact_N == 0.0 and self.payload_kg == 0.0
        if free and self._tau_free is not None and self.t - self._tau_free[0] < 0.02:
            # In free flight the arm carries only its moving parts' weight: its torques change by
            # well under the 1 mA current step over 20 ms, so they are refreshed at 50 Hz.
            return self._tau_free[1]
        R = _fast.quat_to_mat(self._q)
        fl = self._free_load_D(R)
        f = self.contact_D
        load = (f[0] + fl[0], f[1] + fl[1], f[2] + fl[2])
        if load == (0.0, 0.0, 0.0):
            return load
        parts = self._statics_parts()
        if parts is None:
            return (0.0, 0.0, 0.0)
        At, B = parts
        y = _solve3(At, load)
        if y is None:
            return (0.0, 0.0, 0.0)
        tau = (B[0] * y[0], B[1] * y[1], B[2] * y[2])
        self._tau_free = (self.t, tau) if free else None
        return tau

    _tau_free: tuple[float, V3] | None = None

    def _statics_parts(self) -> tuple[tuple[float, ...], V3] | None:
        """The arm's statics (tau = B A^-T f) at the present configuration, reused while the angles
        move less than 10 mrad in all (the Jacobian changes by ~1 % over that: with the moving
        parts' 0.5 N weight, below the 1 mA current steps the servos report)."""
        th = (self.theta[0], self.theta[1], self.theta[2])
        key = self._statics_key
        if key is not None and abs(th[0] - key[0]) + abs(th[1] - key[1]) + abs(th[2] - key[2]) < 1e-2:
            return self._statics
        parts = _closure_parts(self.plant.delta, th, self.p_DE_kin)
        if parts is None:
            self._statics_key, self._statics = None, None
            return None
        A, B = parts
        At = (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])
        self._statics_key, self._statics = th, (At, B)
        return self._statics

    _statics_key: V3 | None = None
    _statics: tuple[tuple[float, ...], V3] | None = None

    def servo_torques(self) -> V3:
        """What the servos report as their load (N m): the true hip torques read as current by the
        plant's servos (its torque constant, noise, the current register's 1 mA steps), converted back
        with the parameter file's constant, as the Dynamixel driver does."""
        pl = self.plant
        g = self.gauss
        tau = self.true_joint_torques()
        if pl.current_lsb_A <= 0.0 and pl.current_noise_A <= 0.0:
            n = self.config.servo_torque_noise_Nm
            if n > 0.0:
                tau = (tau[0] + g(0.0, n), tau[1] + g(0.0, n), tau[2] + g(0.0, n))
            return tau
        kt = pl.torque_per_amp
        kn = self.params.arm_servo.torque_per_amp
        lsb = pl.current_lsb_A
        sd = pl.current_noise_A
        out = []
        for x in tau:
            i_a = x / kt + (g(0.0, sd) if sd > 0.0 else 0.0)
            if lsb > 0.0:
                i_a = round(i_a / lsb) * lsb
            out.append(i_a * kn)
        return (out[0], out[1], out[2])

    def rotor_thrusts_N(self) -> tuple[float, ...]:
        """Present thrust of each plant rotor (N; the tail signed)."""
        pl = self.plant
        om = self.act.omega
        gain = self._sag * self._ge
        return tuple(pl.k_f[i] * om[i] * abs(om[i]) * gain for i in range(5))

    def ft_force_W(self) -> V3:
        """F/T sensor reading: the (filtered, noisy) force on the surface, in W, N."""
        return (self.ft[0], self.ft[1], self.ft[2])

    def ft_normal_N(self) -> float:
        """F/T reading along the surface normal, into the surface (positive when pushed), N."""
        s = self.config.surface
        if s is None:
            return 0.0
        n = s.normal_W
        return -(self.ft[0] * n[0] + self.ft[1] * n[1] + self.ft[2] * n[2])

    def battery_remaining(self) -> float:
        """State of charge (updated at 50 Hz with the pack voltage)."""
        return self._soc

    def battery_voltage(self) -> float:
        """Pack voltage: linear 4.2 V -> 3.5 V per cell over the usable energy, less the sag under
        load through the plant's internal resistance."""
        return self._voltage

    def truth(self) -> SimTruth:
        p, vel, q, w = self.state
        R = _fast.quat_to_mat(q)
        kin = self.p_DE_kin
        pl = self.plant
        if self.contact_N > 0.0:
            p_DE = self.p_DE  # deflected by the contact
        else:
            p_DE = (kin[0], kin[1], kin[2] - pl.fold_collapse_m) if self.folded else kin
            fl = self._free_load_D(R)
            if fl != (0.0, 0.0, 0.0):
                k_ax, k_lat = self._stiffness(kin[2])
                p_DE = (p_DE[0] + fl[0] / k_lat, p_DE[1] + fl[1] / k_lat, p_DE[2] + fl[2] / k_ax)
        p_WE = _fast.add(p, _fast.mv(R, self._end_effector_B(p_DE)))
        return SimTruth(
            self.t,
            p,
            vel,
            q,
            w,
            (self.theta[0], self.theta[1], self.theta[2]),
            kin,
            p_DE,
            p_WE,
            self.contact_W,
            self.contact_N,
            self.ft_normal_N(),
            self.folded,
            self.fold_time,
            self.landed,
            self.armed,
            self.energy_Wh,
            (self.wind[0], self.wind[1], self.wind[2]),
            self._com,
            self.payload_kg,
            self.fold_ratio,
            self._dropout,
        )

    # --- fault injection and world changes (simulator-only extras) ------------------------------

    def set_surface(self, surface: Surface | None) -> None:
        self.config = replace(self.config, surface=surface)
        if surface is None and self.contact_N:
            self.contact_W = self.contact_D = (0.0, 0.0, 0.0)
            self.contact_N = 0.0

    def set_gust(self, gust_m_s: float) -> None:
        self.config = replace(self.config, gust_m_s=max(0.0, float(gust_m_s)))

    def inject_servo_fault(self, index: int, fault: str) -> None:
        """Mark servo ``index`` as faulty ("overload", "overheating", "voltage", "missing")."""
        self.servo_faults[index] = fault

    def usable_energy_Wh(self) -> float:
        return usable_energy_Wh(self.params.battery)


def _b_state(s: StateTuple, com: V3) -> StateTuple:
    """State of the reference point B from the CoM state: p_B = p_C - R c, v_B = v_C - R (w x c)."""
    p, v, q, w = s
    if com == (0.0, 0.0, 0.0):
        return s
    R = _fast.quat_to_mat(q)
    cW = _fast.mv(R, com)
    wc = _fast.mv(R, _fast.cross(w, com))
    return ((p[0] - cW[0], p[1] - cW[1], p[2] - cW[2]), (v[0] - wc[0], v[1] - wc[1], v[2] - wc[2]), q, w)


def _level(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Keep only the yaw of an attitude (the airframe rests level on its gear)."""
    w, x, y, z = q
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
