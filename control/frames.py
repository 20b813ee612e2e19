"""SO(3) and quaternion helpers, hat/vee, and the NED conventions of the project.

Conventions (STYLE.md): ``W`` is North-East-Down, ``B`` is Forward-Right-Down at the centre of mass.
``R_WB`` maps B coordinates into W (``p_W = R_WB @ p_B``). Quaternions are ``(w, x, y, z)`` with
``w >= 0`` where a canonical sign is needed. Euler angles are the aerospace ZYX sequence
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control import _fast
from pliant.control._check import mat3, vec
from pliant.control.errors import InvalidInputError

#: Standard gravity, m/s^2.
GRAVITY_M_S2 = 9.80665
#: Unit "down" in NED: gravity acts along +z_W.
E3 = np.array([0.0, 0.0, 1.0])


def hat(v: ArrayLike) -> NDArray[np.float64]:
    """Skew-symmetric matrix of a vector: ``hat(a) @ b == cross(a, b)``. Shape (3,) -> (3, 3)."""
    x, y, z = vec(v, 3, "v")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(S: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`hat` for a skew-symmetric (3, 3) matrix (the antisymmetric part is used)."""
    M = mat3(S, "S")
    return 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])


def rot_x(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_rot(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (radians): the body attitude R_WB in NED."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def rot_to_euler(R: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a rotation matrix, ZYX sequence; pitch in [-pi/2, pi/2]."""
    return _fast.euler_of(tuple(mat3(R, "R").ravel().tolist()))  # type: ignore[arg-type]


def quat_normalize(q: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion (wxyz) with w >= 0. Raises InvalidInputError for a zero quaternion."""
    a = vec(q, 4, "q")
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise InvalidInputError("quaternion has zero norm")
    a = a / n
    return -a if a[0] < 0.0 else a


def quat_to_rot(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of a quaternion (wxyz, normalised here). Shape (4,) -> (3, 3)."""
    w, x, y, z = quat_normalize(q).tolist()
    return np.array(_fast.quat_to_mat((w, x, y, z))).reshape(3, 3)


def rot_to_quat(R: ArrayLike) -> NDArray[np.float64]:
    """Quaternion (wxyz, w >= 0) of a rotation matrix (Shepperd's method, robust near 180 deg)."""
    M = mat3(R, "R")
    t = M[0, 0] + M[1, 1] + M[2, 2]
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (M[2, 1] - M[1, 2]) / s, (M[0, 2] - M[2, 0]) / s, (M[1, 0] - M[0, 1]) / s]
    elif M[0, 0] > M[1, 1] and M[0, 0] > M[2, 2]:
        s = 2.0 * math.sqrt(1.0 + M[0, 0] - M[1, 1] - M[2, 2])
        q = [(M[2, 1] - M[1, 2]) / s, 0.25 * s, (M[0, 1] + M[1, 0]) / s, (M[0, 2] + M[2, 0]) / s]
    elif M[1, 1] > M[2, 2]:
        s = 2.0 * math.sqrt(1.0 + M[1, 1] - M[0, 0] - M[2, 2])
        q = [(M[0, 2] - M[2, 0]) / s, (M[0, 1] + M[1, 0]) / s, 0.25 * s, (M[1, 2] + M[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + M[2, 2] - M[0, 0] - M[1, 1])
        q = [(M[1, 0] - M[0, 1]) / s, (M[0, 2] + M[2, 0]) / s, (M[1, 2] + M[2, 1]) / s, 0.25 * s]
    return quat_normalize(q)


def quat_mul(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product a ⊗ b (wxyz): ``quat_to_rot(a ⊗ b) == quat_to_rot(a) @ quat_to_rot(b)``."""
    qa = vec(a, 4, "a").tolist()
    qb = vec(b, 4, "b").tolist()
    return np.array(_fast.quat_mul(tuple(qa), tuple(qb)))


def exp_so3(w: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix exp(hat(w)) (Rodrigues). Shape (3,) -> (3, 3)."""
    v = vec(w, 3, "w")
    th = float(np.linalg.norm(v))
    K = hat(v)
    if th < 1e-9:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th**2 * K @ K


def log_so3(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector w with ``exp_so3(w) == R``, |w| <= pi."""
    q = rot_to_quat(R)
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return np.zeros(3)
    ang = 2.0 * math.atan2(s, q[0])
    return q[1:] / s * ang


def gravity_W(mass_kg: float) -> NDArray[np.float64]:
    """Gravity force in W (NED: along +z, down), N."""
    return np.array([0.0, 0.0, mass_kg * GRAVITY_M_S2])


def ned_to_enu(v_ned: ArrayLike) -> NDArray[np.float64]:
    """Vector NED -> ENU (x east, y north, z up), for viewers that use ENU. Shape (3,)."""
    n, e, d = vec(v_ned, 3, "v_ned").tolist()
    return np.array([e, n, -d])


def is_rotation(R: ArrayLike, tol: float = 1e-9) -> bool:
    M = np.asarray(R, dtype=np.float64)
    return (
        M.shape == (3, 3)
        and bool(np.all(np.isfinite(M)))
        and bool(np.allclose(M.T @ M, np.eye(3), atol=tol))
        and abs(float(np.linalg.det(M)) - 1.0) < tol
    )
