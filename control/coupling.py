"""Kinematic coupling: move the arm so the end effector stays at its reference (ERRATA.md 5).

The end effector's world position is ``p_WB + R_WB (p_BD + R_BD p_DE)``. Requiring it to equal the
position it would have with the body exactly at its reference,
``p_WB_ref + R_WB_ref (p_BD + R_BD p_DE_ref)``, gives the exact compensation::

    p_DE_des = R_DB [ e_p + R_WB^T R_WB_ref (p_BD + R_BD p_DE_ref) - p_BD ],  e_p = R_BW (p_WB_ref - p_WB)

With no rotation error it reduces to ``p_DE_ref + R_DB e_p`` (the paper's translational part); with no
error at all it is ``p_DE_ref`` (the paper's printed last term does not vanish there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control import _fast
from pliant.control._check import rotation, vec
from pliant.control.delta import IK_OK, DeltaGeometry, clamp_tuple, home_position, ik_tuple

V3 = tuple[float, float, float]


def compensated_tuple(
    p_DE_ref: V3,
    p_WB: V3,
    R_WB: _fast.Mat3,
    p_WB_ref: V3,
    R_WB_ref: _fast.Mat3,
    p_BD: V3,
    R_BD: _fast.Mat3,
) -> V3:
    """Plain-float form of :func:`compensated_arm_target`."""
    e_p = _fast.mtv(R_WB, _fast.sub(p_WB_ref, p_WB))
    arm_ref_B = _fast.add(p_BD, _fast.mv(R_BD, p_DE_ref))  # p_BE at the reference, in B
    rot = _fast.mtm(R_WB, R_WB_ref)  # R_WB^T R_WB_ref
    inner = _fast.sub(_fast.add(e_p, _fast.mv(rot, arm_ref_B)), p_BD)
    return _fast.mtv(R_BD, inner)


def free_load_tuple(
    m_kg: float, R_WB: _fast.Mat3, R_BD: _fast.Mat3, gravity: float, a_W: V3 = (0.0, 0.0, 0.0)
) -> V3:
    """Load on the end-effector plate in D (N) of a mass ``m_kg`` lumped there, without contact: its
    weight and its inertia against the body's acceleration ``a_W`` (quasi-static), W being NED:
    ``R_BD^T R_WB^T m (g e_z - a_W)``. The servos hold it (the simulator) and the controller takes it
    out of the force their currents give."""
    gW = (-m_kg * a_W[0], -m_kg * a_W[1], m_kg * (gravity - a_W[2]))
    return _fast.mtv(R_BD, _fast.mtv(R_WB, gW))


def compensated_arm_target(
    p_DE_ref: ArrayLike,
    p_WB: ArrayLike,
    R_WB: ArrayLike,
    p_WB_ref: ArrayLike,
    R_WB_ref: ArrayLike,
    p_BD: ArrayLike,
    R_BD: ArrayLike,
) -> NDArray[np.float64]:
    """Arm target in D (3,) that puts the end effector where the reference pose would.

    Args: ``p_DE_ref`` (3,) the arm reference in D; ``p_WB``, ``R_WB`` the measured body pose;
    ``p_WB_ref``, ``R_WB_ref`` the body reference; ``p_BD`` (3,), ``R_BD`` (3, 3) the arm mount.
    The result may be unreachable: see :func:`compensated_arm_target_clamped`.
    """
    out = compensated_tuple(
        tuple(vec(p_DE_ref, 3, "p_DE_ref").tolist()),
        tuple(vec(p_WB, 3, "p_WB").tolist()),
        tuple(rotation(R_WB, "R_WB").ravel().tolist()),  # type: ignore[arg-type]
        tuple(vec(p_WB_ref, 3, "p_WB_ref").tolist()),
        tuple(rotation(R_WB_ref, "R_WB_ref").ravel().tolist()),  # type: ignore[arg-type]
        tuple(vec(p_BD, 3, "p_BD").tolist()),
        tuple(rotation(R_BD, "R_BD").ravel().tolist()),  # type: ignore[arg-type]
    )
    return np.array(out)


@dataclass(frozen=True)
class ClampedTarget:
    """``p_DE`` (3,) the reachable target; ``clamped`` whether it differs from the exact one;
    ``requested`` (3,) the exact compensation; ``error_m`` their distance."""

    p_DE: NDArray[np.float64]
    clamped: bool
    requested: NDArray[np.float64]
    error_m: float


def clamp_target_tuple(g: DeltaGeometry, p: V3, home: V3) -> tuple[V3, bool]:
    if ik_tuple(g, *p)[0] == IK_OK:
        return p, False
    return clamp_tuple(g, p, home)


def compensated_arm_target_clamped(
    p_DE_ref: ArrayLike,
    p_WB: ArrayLike,
    R_WB: ArrayLike,
    p_WB_ref: ArrayLike,
    R_WB_ref: ArrayLike,
    p_BD: ArrayLike,
    R_BD: ArrayLike,
    geometry: DeltaGeometry,
) -> ClampedTarget:
    """As :func:`compensated_arm_target`, clamped into the reachable workspace (joint limits
    included) towards the workspace centre, and reporting whether it was."""
    req = compensated_arm_target(p_DE_ref, p_WB, R_WB, p_WB_ref, R_WB_ref, p_BD, R_BD)
    home = tuple(home_position(geometry).tolist())
    q, clamped = clamp_target_tuple(geometry, tuple(req.tolist()), home)
    qa = np.array(q)
    return ClampedTarget(qa, clamped, req, float(np.linalg.norm(qa - req)))


def end_effector_W(
    p_WB: ArrayLike, R_WB: ArrayLike, p_BD: ArrayLike, R_BD: ArrayLike, p_DE: ArrayLike
) -> NDArray[np.float64]:
    """World position of the end effector, ``p_WB + R_WB (p_BD + R_BD p_DE)``, shape (3,)."""
    R = rotation(R_WB, "R_WB")
    p = end_effector_tuple(
        tuple(vec(p_WB, 3, "p_WB").tolist()),
        tuple(R.reshape(9).tolist()),  # type: ignore[arg-type]
        tuple(vec(p_BD, 3, "p_BD").tolist()),
        tuple(rotation(R_BD, "R_BD").reshape(9).tolist()),  # type: ignore[arg-type]
        tuple(vec(p_DE, 3, "p_DE").tolist()),
    )
    return np.array(p)


def end_effector_tuple(p_WB: V3, R_WB: _fast.Mat3, p_BD: V3, R_BD: _fast.Mat3, p_DE: V3) -> V3:
    """Plain-float :func:`end_effector_W` (rotations row-major, 9 floats): the one place the
    formula is written (the server's snapshots, the experiments, the simulator's plant)."""
    return _fast.add(p_WB, _fast.mv(R_WB, _fast.add(p_BD, _fast.mv(R_BD, p_DE))))


def body_keeping_end_effector(
    p_WB: ArrayLike, R_WB: ArrayLike, R_BD: ArrayLike, p_DE_from: ArrayLike, p_DE_to: ArrayLike
) -> NDArray[np.float64]:
    """Body position that keeps the end effector where it was when the arm's reference moves from
    ``p_DE_from`` to ``p_DE_to`` (D, m) at attitude ``R_WB``: ``p_WB - R_WB R_BD (p_DE_to -
    p_DE_from)``, shape (3,). A stiffness change (the arm's height) then moves the body, not the
    end effector: :func:`end_effector_W` is the same before and after."""
    R = rotation(R_WB, "R_WB")
    d = vec(p_DE_to, 3, "p_DE_to") - vec(p_DE_from, 3, "p_DE_from")
    return vec(p_WB, 3, "p_WB") - R @ rotation(R_BD, "R_BD") @ d
