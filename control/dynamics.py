"""Rigid-body model of the platform (paper eq. drone_model), NED, body-frame Newton-Euler.

    m (dv_B/dt + w_B x v_B) = f_g,B + f_B          (translation, in B)
    J dw_B/dt + w_B x J w_B = tau_B                 (rotation, in B)

The translational equation in B is the world-frame ``m dv_W/dt = m g e3 + R_WB f_B`` rewritten in a
rotating frame; the state keeps ``v_WB`` in W (the two are related by ``v_B = R_WB^T v_WB``) because a
world-frame velocity integrates without the ``w x v`` term. External forces (contact, wind drag) enter
in W, external torques in B.

:func:`step` advances the state by ``dt_s`` with semi-implicit Euler (velocities first, then positions)
and an exact exponential-map attitude update. At the simulator's 1 kHz it is accurate to well below
the disturbance level and costs a few microseconds in plain floats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control import _fast
from pliant.control._check import finite, vec
from pliant.control.errors import InvalidInputError
from pliant.control.frames import quat_normalize, quat_to_rot
from pliant.control.params import VehicleParams

# Plain-float state: (p_WB, v_WB, q_WB (wxyz), w_B)
StateTuple = tuple[
    tuple[float, float, float],
    tuple[float, float, float],
    tuple[float, float, float, float],
    tuple[float, float, float],
]


@dataclass(frozen=True)
class RigidBodyState:
    """Body state: ``p_WB`` (3,) m, ``v_WB`` (3,) m/s in W, ``q_WB`` (4,) wxyz, ``w_B`` (3,) rad/s."""

    p_WB: NDArray[np.float64]
    v_WB: NDArray[np.float64]
    q_WB: NDArray[np.float64]
    w_B: NDArray[np.float64]

    @staticmethod
    def hover(p_WB: ArrayLike = (0.0, 0.0, -1.0), q_WB: ArrayLike = (1.0, 0.0, 0.0, 0.0)) -> RigidBodyState:
        return RigidBodyState(vec(p_WB, 3, "p_WB"), np.zeros(3), quat_normalize(q_WB), np.zeros(3))

    @property
    def R_WB(self) -> NDArray[np.float64]:
        return quat_to_rot(self.q_WB)

    @property
    def v_B(self) -> NDArray[np.float64]:
        """Body-frame velocity ``R_WB^T v_WB``."""
        return self.R_WB.T @ self.v_WB

    def as_tuple(self) -> StateTuple:
        return (
            tuple(self.p_WB.tolist()),
            tuple(self.v_WB.tolist()),
            tuple(self.q_WB.tolist()),
            tuple(self.w_B.tolist()),
        )

    @staticmethod
    def from_tuple(s: StateTuple) -> RigidBodyState:
        return RigidBodyState(np.array(s[0]), np.array(s[1]), np.array(s[2]), np.array(s[3]))


def body_force_of_wrench(wrench5: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Split an allocation wrench [f_x, f_z, tau_x, tau_y, tau_z] into f_B (3,) (f_y = 0) and tau_B (3,)."""
    fx, fz, tx, ty, tz = vec(wrench5, 5, "wrench").tolist()
    return np.array([fx, 0.0, fz]), np.array([tx, ty, tz])


def derivatives(
    state: RigidBodyState,
    f_B: ArrayLike,
    tau_B: ArrayLike,
    vehicle: VehicleParams,
    f_ext_W: ArrayLike = (0.0, 0.0, 0.0),
    tau_ext_B: ArrayLike = (0.0, 0.0, 0.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Time derivatives (p_dot (3,), v_dot (3,), q_dot (4,), w_dot (3,)) of the state."""
    s = state.as_tuple()
    pd, vd, qd, wd = _deriv(
        s,
        tuple(vec(f_B, 3, "f_B").tolist()),
        tuple(vec(tau_B, 3, "tau_B").tolist()),
        vehicle,
        tuple(vec(f_ext_W, 3, "f_ext_W").tolist()),
        tuple(vec(tau_ext_B, 3, "tau_ext_B").tolist()),
    )
    return np.array(pd), np.array(vd), np.array(qd), np.array(wd)


def _deriv(s: StateTuple, f_B, tau_B, v: VehicleParams, f_ext_W, tau_ext_B):
    p, vel, q, w = s
    R = _fast.quat_to_mat(q)
    fw = _fast.mv(R, f_B)
    m = v.mass
    acc = ((fw[0] + f_ext_W[0]) / m, (fw[1] + f_ext_W[1]) / m, (fw[2] + f_ext_W[2]) / m + v.gravity)
    Jx, Jy, Jz = v.inertia_diag
    wx, wy, wz = w
    tx = tau_B[0] + tau_ext_B[0] - (wy * Jz * wz - wz * Jy * wy)
    ty = tau_B[1] + tau_ext_B[1] - (wz * Jx * wx - wx * Jz * wz)
    tz = tau_B[2] + tau_ext_B[2] - (wx * Jy * wy - wy * Jx * wx)
    qw, qx, qy, qz = q
    qd = (
        0.5 * (-qx * wx - qy * wy - qz * wz),
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx),
    )
    return vel, acc, qd, (tx / Jx, ty / Jy, tz / Jz)


def step_tuple(
    s: StateTuple,
    f_B: tuple[float, float, float],
    tau_B: tuple[float, float, float],
    v: VehicleParams,
    dt: float,
    f_ext_W: tuple[float, float, float] = (0.0, 0.0, 0.0),
    tau_ext_B: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> StateTuple:
    """Plain-float integrator step (semi-implicit Euler + exponential-map attitude)."""
    p, vel, q, w = s
    R = _fast.quat_to_mat(q)
    fx, fy, fz = f_B
    m = v.mass
    ax = (R[0] * fx + R[1] * fy + R[2] * fz + f_ext_W[0]) / m
    ay = (R[3] * fx + R[4] * fy + R[5] * fz + f_ext_W[1]) / m
    az = (R[6] * fx + R[7] * fy + R[8] * fz + f_ext_W[2]) / m + v.gravity
    vx, vy, vz = vel[0] + ax * dt, vel[1] + ay * dt, vel[2] + az * dt
    Jx, Jy, Jz = v.inertia_diag
    wx, wy, wz = w
    wx2 = wx + dt * (tau_B[0] + tau_ext_B[0] - (Jz - Jy) * wy * wz) / Jx
    wy2 = wy + dt * (tau_B[1] + tau_ext_B[1] - (Jx - Jz) * wz * wx) / Jy
    wz2 = wz + dt * (tau_B[2] + tau_ext_B[2] - (Jy - Jx) * wx * wy) / Jz
    w2 = (wx2, wy2, wz2)
    return (
        (p[0] + vx * dt, p[1] + vy * dt, p[2] + vz * dt),
        (vx, vy, vz),
        _fast.quat_exp_step(q, w2, dt),
        w2,
    )


def step(
    state: RigidBodyState,
    f_B: ArrayLike,
    tau_B: ArrayLike,
    vehicle: VehicleParams,
    dt_s: float,
    f_ext_W: ArrayLike = (0.0, 0.0, 0.0),
    tau_ext_B: ArrayLike = (0.0, 0.0, 0.0),
) -> RigidBodyState:
    """Advance the state by ``dt_s`` under body force ``f_B`` (3,) N and torque ``tau_B`` (3,) N m,
    plus an external force ``f_ext_W`` (3,) in W and torque ``tau_ext_B`` (3,) in B."""
    dt = finite(dt_s, "dt_s")
    if dt <= 0.0:
        raise InvalidInputError(f"dt_s must be > 0, got {dt}")
    s = step_tuple(
        state.as_tuple(),
        tuple(vec(f_B, 3, "f_B").tolist()),
        tuple(vec(tau_B, 3, "tau_B").tolist()),
        vehicle,
        dt,
        tuple(vec(f_ext_W, 3, "f_ext_W").tolist()),
        tuple(vec(tau_ext_B, 3, "tau_ext_B").tolist()),
    )
    return RigidBodyState.from_tuple(s)


def kinetic_energy(state: RigidBodyState, vehicle: VehicleParams) -> float:
    """Translational + rotational kinetic energy, J."""
    v = state.v_WB
    w = state.w_B
    J = np.asarray(vehicle.inertia_diag)
    return float(0.5 * vehicle.mass * v @ v + 0.5 * np.sum(J * w * w))


def angular_momentum_W(state: RigidBodyState, vehicle: VehicleParams) -> NDArray[np.float64]:
    """Angular momentum about the CoM in W, ``R_WB J w_B``."""
    return state.R_WB @ (np.asarray(vehicle.inertia_diag) * state.w_B)


__all__ = [
    "RigidBodyState",
    "StateTuple",
    "angular_momentum_W",
    "body_force_of_wrench",
    "derivatives",
    "kinetic_energy",
    "step",
    "step_tuple",
]
