"""The built-in simulator: the default backend, the test bed for every closed-loop claim.

Physics at 1 kHz from :mod:`pliant.control.dynamics`, deterministic for a seed. What it models, and the
assumptions behind each part (all in :class:`SimConfig`, with their reasons):

* Rotors: first-order speed lag (``motor_tau_s``) and speed limits; the tail is bidirectional.
  Thrust ``k_f w^2``. Tilt servos: first-order lag, rate and range limits.
* Arm servos: goals take effect after ``delay_s``, then the position follows a first-order lag with a
  rate limit; readings are quantised to the servo resolution (0.088 deg).
* Wind: per world axis an Ornstein-Uhlenbeck (first-order filtered white noise) gust velocity, the
  Dryden model's low-order form, acting through linear drag; plus filtered gust torques (the airframe
  is not symmetric), so the body oscillates in position and attitude around its reference.
* State estimate: motion-capture-like, with white noise and a latency (``mocap_*``).
* Arm compliance: the arm is a massless spring in D, stiffness ``k_s(z)`` of the stiffness model along
  z_D and ``lateral_stiffness_ratio * k_s`` across it (assumption: the parallelograms are stiffer
  sideways; the paper characterises only the axial stiffness). On a frictionless plane the contact
  force is ``F = d / (n^T C n)`` along the surface normal, ``d`` the kinematic penetration, ``C`` the
  compliance in W.
* Critical folding is an event: when the folding model's load reaches its fold force the arm folds
  (knee or ankle), ignores its targets, loses most of its stiffness and collapses towards the base,
  and stays so until :meth:`Simulator.reset_fold`.
* A surface with an F/T sensor (noise, first-order filter) measures the contact force; the servos
  report the torques that hold it (statics through the arm).
* Ground contact for take-off and landing; battery drain from the thrust-dependent hover power.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field, replace

from pliant.control import _fast
from pliant.control.allocation import wrench_of_actuators
from pliant.control.battery import power_W, state_of_charge, usable_energy_Wh
from pliant.control.delta import fk_tuple, torques_for_force_tuple
from pliant.control.dynamics import StateTuple, step_tuple
from pliant.control.folding import FoldingStatus, assess_tuple
from pliant.control.params import Params

V3 = tuple[float, float, float]
_FK_FULL_EVERY = 50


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
    """Simulator settings. Every value is an assumption of this simulator (the paper gives none of
    them) chosen to behave like the paper's indoor flights; replace them to match your setup."""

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
    #: Servo torque measurement noise, N m (XL-330 current resolution, ~1 mA at 0.6 N m/A).
    servo_torque_noise_Nm: float = 0.002
    #: Arm compliance across z_D relative to along it.
    lateral_stiffness_ratio: float = 3.0
    #: Folded arm: stiffness left (fraction) and collapse towards the base (m).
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
    """Ground truth at ``t_s``: body state, end effector (W, kinematic and deflected), contact."""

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


class _Normals:
    """Seeded standard normal draws, generated by numpy in blocks (random.gauss costs ~1 us a call)."""

    __slots__ = ("_rng", "_buf", "_i")

    def __init__(self, seed: int) -> None:
        import numpy as np

        self._rng = np.random.default_rng(seed)
        self._buf: list[float] = []
        self._i = 0

    def __call__(self, mu: float = 0.0, sigma: float = 1.0) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(8192).tolist()
            self._i = 0
        x = self._buf[self._i]
        self._i += 1
        return mu + sigma * x


@dataclass
class _Actuators:
    omega: list[float] = field(default_factory=lambda: [0.0] * 5)
    omega_cmd: list[float] = field(default_factory=lambda: [0.0] * 5)
    tilt: list[float] = field(default_factory=lambda: [0.0, 0.0])  # alpha0, alpha1
    tilt_cmd: list[float] = field(default_factory=lambda: [0.0, 0.0])


class Simulator:
    """Stepped rigid-body + actuator + arm + contact simulation. ``step()`` advances ``dt_s``."""

    def __init__(self, params: Params, config: SimConfig | None = None) -> None:
        self.params = params
        self.config = config or SimConfig()
        self.reset()

    # --- lifecycle -----------------------------------------------------------------------------

    def reset(self, config: SimConfig | None = None) -> None:
        if config is not None:
            self.config = config
        c = self.config
        P = self.params
        v = P.vehicle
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
        self.state: StateTuple = (p, (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0))
        self.act = _Actuators()
        if c.start_hovering:
            w = math.sqrt(v.mass * v.gravity / (4.0 * v.k_f))
            self.act.omega = [w, w, w, w, 0.0]
            self.act.omega_cmd = list(self.act.omega)
        # Arm: start at the middle of the characterised range, on axis.
        from pliant.control.delta import home_position, inverse_kinematics

        th0 = tuple(inverse_kinematics(home_position(P.delta), P.delta).theta.tolist())
        self.theta: list[float] = list(th0)
        self.theta_goal: list[float] = list(th0)
        self._goal_queue: collections.deque[tuple[float, V3]] = collections.deque()
        self.torque_enabled = True
        self.servo_speed_fraction = 1.0  # a torque-limited servo moves slower
        self._fk_key: tuple[float, ...] | None = None
        self._fk_count = 0
        self._fk_dirty = True
        self._p_DE_kin: V3 = (0.0, 0.0, 0.0)
        self._update_fk()
        # Disturbances.
        self.wind = [0.0, 0.0, 0.0]
        self.gust_torque = [0.0, 0.0, 0.0]
        # Contact, F/T, folding.
        self.folded = ""
        self.fold_time: float | None = None
        self.contact_W: V3 = (0.0, 0.0, 0.0)
        self.contact_D: V3 = (0.0, 0.0, 0.0)
        self.contact_N = 0.0
        self.p_DE: V3 = self._p_DE_kin
        self.ft = [0.0, 0.0, 0.0]
        self.last_folding: FoldingStatus | None = None
        self.servo_faults: list[str] = ["", "", ""]
        g = P.delta
        self._reach_bound = (
            math.sqrt(sum(x * x for x in P.mount.p_BD_t)) + g.r_D + g.l_p + g.l_d_classical + 0.05
        )
        # Battery.
        self.energy_Wh = 0.0
        self._weight = v.mass * v.gravity
        self._p_hover = power_W(v.mass, self._weight, v.gravity, P.battery)
        # Estimate latency buffer: (t, state).
        n = max(1, int(round(c.mocap_latency_s / c.dt_s)) + 1)
        self._history: collections.deque[tuple[float, StateTuple]] = collections.deque(maxlen=n)
        self._history.append((self.t, self.state))

    def reset_fold(self) -> None:
        """Unfold the arm (done by hand on the real robot, after landing)."""
        self.folded = ""
        self.fold_time = None

    # --- commands (already validated by the backend adapter) ------------------------------------

    def command_actuators(self, T12: float, T34: float, T5: float, alpha0: float, alpha1: float) -> None:
        v = self.params.vehicle
        if not self.armed:
            T12 = T34 = T5 = 0.0
        w12 = math.sqrt(max(T12, 0.0) / (2.0 * v.k_f))
        w34 = math.sqrt(max(T34, 0.0) / (2.0 * v.k_f))
        w5 = math.copysign(math.sqrt(abs(T5) / v.k_f_rear), T5)
        self.act.omega_cmd = [w12, w12, w34, w34, w5]
        self.act.tilt_cmd = [alpha0, alpha1]

    def command_arm(self, theta: V3) -> None:
        self._goal_queue.append((self.t + self.params.arm_servo.delay_s, theta))

    def set_armed(self, armed: bool) -> None:
        self.armed = armed
        if not armed:
            self.act.omega_cmd = [0.0] * 5

    def kill(self) -> None:
        self.armed = False
        self.act.omega_cmd = [0.0] * 5
        self.act.omega = [0.0] * 5  # ESCs cut: the rotors stop producing thrust at once

    # --- the step ---------------------------------------------------------------------------------

    def step(self) -> None:
        c = self.config
        P = self.params
        v = P.vehicle
        dt = c.dt_s
        gauss = self.gauss
        self._step_actuators(dt)
        self._step_arm(dt)
        om = self.act.omega
        kf = v.k_f
        T12 = kf * (om[0] * om[0] + om[1] * om[1])
        T34 = kf * (om[2] * om[2] + om[3] * om[3])
        T5 = v.k_f_rear * om[4] * abs(om[4])
        fx, fz, tx, ty, tz = wrench_of_actuators(T12, T34, T5, self.act.tilt[0], self.act.tilt[1], v)
        p, vel, q, w = self.state
        R = _fast.quat_to_mat(q)
        # Wind: OU gust velocity per axis (Dryden low-order form), linear drag on the airspeed.
        fe = [0.0, 0.0, 0.0]
        te = [0.0, 0.0, 0.0]
        if c.gust_m_s > 0.0:
            a = dt / c.gust_tau_s
            sq = math.sqrt(2.0 * a)
            gt = c.gust_torque_Nm if c.gust_torque_Nm is not None else c.gust_torque_per_m_s * c.gust_m_s
            for i in range(3):
                self.wind[i] += -a * self.wind[i] + c.gust_m_s * sq * gauss()
                self.gust_torque[i] += -a * self.gust_torque[i] + gt * sq * gauss()
                te[i] = self.gust_torque[i]
        d = c.drag_N_per_m_s
        for i in range(3):
            fe[i] = d * (self.wind[i] - vel[i])
        # Contact through the compliant arm.
        self._contact(p, R, fe, te)
        if c.hold_body:
            self._finish_step(dt, 0.0)
            return
        # Ground.
        ground_z = -c.gear_height_m
        fB = (fx, 0.0, fz)
        tB = (tx, ty, tz)
        if self.landed:
            # Resting on the gear: lift off only when the thrust (plus any push) exceeds the weight.
            up = -(R[6] * fx + R[8] * fz) - fe[2]
            if up > v.mass * v.gravity * 1.001 and self.armed:
                self.landed = False
            else:
                self.state = ((p[0], p[1], ground_z), (0.0, 0.0, 0.0), _level(q), (0.0, 0.0, 0.0))
                self._finish_step(dt, T12 + T34 + abs(T5))
                return
        s = step_tuple(self.state, fB, tB, v, dt, (fe[0], fe[1], fe[2]), (te[0], te[1], te[2]))
        if s[0][2] >= ground_z and s[1][2] >= 0.0:
            # Touch-down: the gear stops the descent; soft enough landings come to rest.
            if s[1][2] < 1.0:
                self.landed = True
                s = ((s[0][0], s[0][1], ground_z), (0.0, 0.0, 0.0), _level(s[2]), (0.0, 0.0, 0.0))
            else:  # a crash: bounce with losses (still stops below the ground)
                s = ((s[0][0], s[0][1], ground_z), (0.2 * s[1][0], 0.2 * s[1][1], -0.2 * s[1][2]), s[2], s[3])
        self.state = s
        self._finish_step(dt, T12 + T34 + abs(T5))

    def _finish_step(self, dt: float, thrust: float) -> None:
        c = self.config
        if self.armed and thrust > 0.0:
            # power_W inlined: hover power scaled by (T / m g)^1.5 (control.battery.power_W)
            self.energy_Wh += self._p_hover * (thrust / self._weight) ** 1.5 * dt / 3600.0
        # F/T sensor (on the surface): first-order filter of the force on it plus noise.
        a = dt / (c.ft_tau_s + dt)
        for i in range(3 if c.surface is not None else 0):
            meas = -self.contact_W[i] + (self.gauss(0.0, c.ft_noise_N) if c.ft_noise_N > 0 else 0.0)
            self.ft[i] += a * (meas - self.ft[i])
        self.t += dt
        self.k += 1
        self._history.append((self.t, self.state))

    def _step_actuators(self, dt: float) -> None:
        v = self.params.vehicle
        a = dt / (v.motor_tau_s + dt)
        om, cmd = self.act.omega, self.act.omega_cmd
        wmax = v.omega_max
        for i in range(5):
            o = om[i] + a * (cmd[i] - om[i])
            lo = -wmax if i == 4 else 0.0
            om[i] = lo if o < lo else (wmax if o > wmax else o)
        at = dt / (v.tilt_tau_s + dt)
        rmax = v.tilt_rate_max * dt
        tmax = v.tilt_max
        for i in range(2):
            tcmd = self.act.tilt_cmd[i]
            tcmd = tmax if tcmd > tmax else (-tmax if tcmd < -tmax else tcmd)
            dtilt = at * (tcmd - self.act.tilt[i])
            dtilt = rmax if dtilt > rmax else (-rmax if dtilt < -rmax else dtilt)
            self.act.tilt[i] += dtilt

    def _step_arm(self, dt: float) -> None:
        s = self.params.arm_servo
        g = self.params.delta
        q = self._goal_queue
        while q and q[0][0] <= self.t:
            goal = q.popleft()[1]
            if not self.folded:  # a folded arm no longer follows its targets
                self.theta_goal = list(goal)
        if self.torque_enabled and not self.folded:
            a = dt / (s.tau_s + dt)
            rmax = s.rate_max * dt * self.servo_speed_fraction
            moved = False
            for i in range(3):
                d = a * (self.theta_goal[i] - self.theta[i])
                if d > rmax:
                    d = rmax
                elif d < -rmax:
                    d = -rmax
                if d != 0.0:
                    t = self.theta[i] + d
                    self.theta[i] = min(max(t, g.theta_min), g.theta_max)
                    moved = True
            if moved:
                self._fk_dirty = True

    @property
    def p_DE_kin(self) -> V3:
        """Kinematic end effector (FK of the present angles), computed when needed."""
        if self._fk_dirty:
            self._update_fk()
        return self._p_DE_kin

    def _update_fk(self) -> None:
        """End effector of the present angles. The servos move a little every step, so one Newton
        iteration from the last solution tracks the exact closure (error ~ step^2, below 1e-9 m);
        a full solve every ``_FK_FULL_EVERY`` steps and on large moves keeps it exact."""
        th = (self.theta[0], self.theta[1], self.theta[2])
        if th == self._fk_key:
            return
        g = self.params.delta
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

    def _contact(self, p: V3, R: _fast.Mat3, fe: list[float], te: list[float]) -> None:
        c = self.config
        P = self.params
        surf = c.surface
        if surf is None:
            if self.contact_N:
                self.contact_W = self.contact_D = (0.0, 0.0, 0.0)
                self.contact_N = 0.0
            self.last_folding = None
            return
        n = surf.normal_W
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
            self.last_folding = None
            return
        p_DE = self.p_DE_kin
        folded = bool(self.folded)
        if folded:
            p_DE = (p_DE[0], p_DE[1], p_DE[2] - c.fold_collapse_m)
        self.p_DE = p_DE
        mount = P.mount
        R_BD = mount.R_BD_t
        r_B = _fast.add(mount.p_BD_t, _fast.mv(R_BD, p_DE))  # type: ignore[arg-type]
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
            self.last_folding = None
            return
        # Compliance along the surface normal, in D: n_D = R_DB R_BW n.
        n_B = _fast.mtv(R, n)
        n_D = _fast.mtv(R_BD, n_B)  # type: ignore[arg-type]
        k_ax = P.stiffness.stiffness_clamped(self._p_DE_kin[2])
        if folded:
            k_ax *= c.fold_residual_stiffness
        k_lat = c.lateral_stiffness_ratio * k_ax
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
        tq = _fast.cross(r_B, fB)
        te[0] += tq[0]
        te[1] += tq[1]
        te[2] += tq[2]
        if not folded:
            th = (self.theta[0], self.theta[1], self.theta[2])
            st = assess_tuple(self._p_DE_kin, f_D, None, P.delta, P.stiffness, P.folding, False, th)
            self.last_folding = st
            if st.folded:
                self.folded = st.mode
                self.fold_time = self.t
        else:
            self.last_folding = None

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
        """Motion-capture-like estimate: the state ``mocap_latency_s`` ago, plus noise."""
        c = self.config
        _, (p, vel, q, w) = self._history[0]
        g = self.gauss
        pn, an, vn, wn = (
            c.mocap_pos_noise_m,
            c.mocap_att_noise_rad,
            c.mocap_vel_noise_m_s,
            c.mocap_rate_noise_rad_s,
        )
        if pn > 0.0:
            p = (p[0] + g(0.0, pn), p[1] + g(0.0, pn), p[2] + g(0.0, pn))
        if vn > 0.0:
            vel = (vel[0] + g(0.0, vn), vel[1] + g(0.0, vn), vel[2] + g(0.0, vn))
        if an > 0.0:
            q = _fast.quat_exp_step(q, (g(0.0, an), g(0.0, an), g(0.0, an)), 1.0)
        if wn > 0.0:
            w = (w[0] + g(0.0, wn), w[1] + g(0.0, wn), w[2] + g(0.0, wn))
        return (p, vel, q, w)

    def measured_theta(self) -> V3:
        """Servo readings: the present angles quantised to the servo resolution."""
        r = self.params.arm_servo.resolution
        if r <= 0.0:
            return (self.theta[0], self.theta[1], self.theta[2])
        return (round(self.theta[0] / r) * r, round(self.theta[1] / r) * r, round(self.theta[2] / r) * r)

    def servo_torques(self) -> V3:
        """Torques the servos hold against the contact force, plus measurement noise (N m)."""
        n = self.config.servo_torque_noise_Nm
        g = self.gauss
        tau: V3 | None = (0.0, 0.0, 0.0)
        if self.contact_N > 0.0 and not self.folded:
            th = (self.theta[0], self.theta[1], self.theta[2])
            tau = torques_for_force_tuple(self.params.delta, th, self._p_DE_kin, self.contact_D)
        if tau is None:
            tau = (0.0, 0.0, 0.0)
        if n > 0.0:
            tau = (tau[0] + g(0.0, n), tau[1] + g(0.0, n), tau[2] + g(0.0, n))
        return tau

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
        return state_of_charge(self.energy_Wh, self.params.battery)

    def battery_voltage(self) -> float:
        """Pack voltage: linear 4.2 V -> 3.5 V per cell over the usable energy (simple LiPo curve)."""
        soc = self.battery_remaining()
        return self.params.battery.cells * (3.5 + 0.7 * soc)

    def truth(self) -> SimTruth:
        p, vel, q, w = self.state
        R = _fast.quat_to_mat(q)
        kin = self.p_DE_kin
        if self.contact_N > 0.0:
            p_DE = self.p_DE  # deflected by the contact
        elif self.folded:
            p_DE = (kin[0], kin[1], kin[2] - self.config.fold_collapse_m)
        else:
            p_DE = kin
        r_B = _fast.add(self.params.mount.p_BD_t, _fast.mv(self.params.mount.R_BD_t, p_DE))  # type: ignore[arg-type]
        p_WE = _fast.add(p, _fast.mv(R, r_B))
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
        )

    # --- fault injection and world changes (simulator-only extras) ------------------------------

    def set_surface(self, surface: Surface | None) -> None:
        self.config = replace(self.config, surface=surface)

    def set_gust(self, gust_m_s: float) -> None:
        self.config = replace(self.config, gust_m_s=max(0.0, float(gust_m_s)))

    def inject_servo_fault(self, index: int, fault: str) -> None:
        """Mark servo ``index`` as faulty ("overload", "overheating", "voltage", "missing")."""
        self.servo_faults[index] = fault

    def usable_energy_Wh(self) -> float:
        return usable_energy_Wh(self.params.battery)


def _level(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Keep only the yaw of an attitude (the airframe rests level on its gear)."""
    w, x, y, z = q
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
