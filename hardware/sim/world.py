"""The simulated world, shared by both plants: the surface, the run's settings and the ground truth.

Kept apart from either plant (and from ``pliant.control``) so that the MuJoCo plant
(:mod:`pliant.hardware.sim.mujoco_plant`) shares nothing with the controller: these are the world's
and the run's quantities, in SI units and the project's frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

V3 = tuple[float, float, float]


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
