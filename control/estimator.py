"""Interaction-wrench estimator for flight without an F/T sensor: a momentum-based observer.

With the generalised momenta ``P = m v_WB`` (W) and ``L = J w_B`` (B) the dynamics are
``dP/dt = m g e3 + R_WB f_B + f_ext`` and ``dL/dt = tau_B - w x J w + tau_ext``. The observer
(De Luca's momentum observer, first order)::

    f_hat   = K_f   ( P(t) - P(0) - integral( m g e3 + R_WB f_B,cmd + f_hat ) dt )
    tau_hat = K_tau ( L(t) - L(0) - integral( tau_B,cmd - w x J w + tau_hat ) dt )

makes ``f_hat`` a first-order low-pass of the true external force with bandwidth ``K_f`` (1/s),
using only the commanded wrench and the measured velocity and body rates (no accelerations). The
estimate includes everything the model does not: contact, wind, thrust-model error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pliant.control import _fast
from pliant.control._check import finite, positive, rotation, vec
from pliant.control.params import VehicleParams


@dataclass(frozen=True)
class WrenchEstimate:
    """Observer state: the estimates ``f_ext_W`` (3,) N, ``tau_ext_B`` (3,) N m and the internal
    integrals. ``initialized`` is False until the first measurement."""

    f_ext_W: NDArray[np.float64]
    tau_ext_B: NDArray[np.float64]
    p_int: NDArray[np.float64]
    l_int: NDArray[np.float64]
    initialized: bool = False

    @staticmethod
    def zero() -> WrenchEstimate:
        z = np.zeros(3)
        return WrenchEstimate(z, z, z, z, False)

    def f_ext_D(self, R_WB: ArrayLike, R_BD: ArrayLike) -> NDArray[np.float64]:
        """The force estimate expressed in the delta frame D (3,): ``R_DB R_BW f_ext_W``."""
        return rotation(R_BD, "R_BD").T @ (rotation(R_WB, "R_WB").T @ self.f_ext_W)


def update_wrench_estimate(
    est: WrenchEstimate,
    v_WB: ArrayLike,
    R_WB: ArrayLike,
    w_B: ArrayLike,
    f_cmd_B: ArrayLike,
    tau_cmd_B: ArrayLike,
    vehicle: VehicleParams,
    dt_s: float,
    gain_force: float = 10.0,
    gain_torque: float = 20.0,
) -> WrenchEstimate:
    """One observer step.

    Takes the measured velocity (W) and body rates, the attitude the command acted at (the previous
    measurement; at high body rates the new one biases the estimate by |f| w dt), and the wrench
    commanded over the last ``dt_s`` (``f_cmd_B`` (3,) N and ``tau_cmd_B`` (3,) N m in B).
    ``gain_force``/``gain_torque`` are the observer bandwidths in 1/s; keep ``gain * dt_s < 1``."""
    v = vec(v_WB, 3, "v_WB")
    R = rotation(R_WB, "R_WB")
    w = vec(w_B, 3, "w_B")
    f = vec(f_cmd_B, 3, "f_cmd_B")
    t = vec(tau_cmd_B, 3, "tau_cmd_B")
    dt = positive(dt_s, "dt_s")
    kf = positive(gain_force, "gain_force")
    kt = positive(gain_torque, "gain_torque")
    finite(kf * dt, "gain_force * dt_s")
    m = vehicle.mass
    J = np.asarray(vehicle.inertia_diag)
    P = m * v
    L = J * w
    if not est.initialized:
        # Start the integrals at the current momenta: the estimate starts at zero.
        return WrenchEstimate(np.zeros(3), np.zeros(3), P.copy(), L.copy(), True)
    model_f = np.array([0.0, 0.0, m * vehicle.gravity]) + R @ f
    wt = tuple(w.tolist())
    gyro = np.array(_fast.cross(wt, tuple((J * w).tolist())))
    model_t = t - gyro
    p_int = est.p_int + (model_f + est.f_ext_W) * dt
    l_int = est.l_int + (model_t + est.tau_ext_B) * dt
    return WrenchEstimate(kf * (P - p_int), kt * (L - l_int), p_int, l_int, True)
