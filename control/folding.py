"""Critical-folding monitor of the origami arm (paper Sec. IV-C, ERRATA.md's folding assumptions).

The paper observes two unrecoverable folds: the *knee* fold when pushing on the extended, stiff arm
(~4 N at 290 N/m) and the *ankle* fold when pushing on the retracted, soft arm (~2 N), with mid-range
configurations folding later. It gives no law between these points, so this model is an assumption to
calibrate (every number is in ``[folding]`` of the parameter file). With the normalised height
``h = (z - z_min) / (z_max - z_min)`` over the characterised stiffness range::

    F_knee(h)  = F_knee,ext  * max(h, h_floor)^-n_knee          (4 N at h = 1)
    F_ankle(h) = F_ankle,ret * max(1 - h, h_floor)^-n_ankle      (2 N at h = 0)

The load on the folds is the compressive axial contact force plus ``lateral_weight`` times the lateral
force. Each fold's margin is ``1 - load / F_fold``: 1 unloaded, 0 at the fold, negative beyond it.
The level is ``critical`` below ``critical_margin``, ``caution`` below ``caution_margin`` (or near a
joint limit, the workspace boundary or an IK singularity) and ``ok`` otherwise.

An *identified* law (``[folding_law]``, fitted to fold tests by ``pliant params fit-folding``,
:mod:`pliant.control.folding_fit`) replaces the formula: each mode's fold force is measured at nodes
of height and load direction (the angle of the load off the arm's axis). Between nodes the
reciprocal ``1 / F`` is interpolated linearly: the margin ``1 - load / F`` is then the interpolation
of the nodes' margins under the same load, and for fold forces that fall with height as a power law
(``1 / F`` convex) it is conservative. The load is the whole contact force's magnitude. Outside the
measured nodes the law extrapolates ``1 / F`` along the edge's slope (never below the edge's) and
divides by ``unmeasured_factor``: conservative, and the status says ``unmeasured``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from pliant.control._check import finite, vec
from pliant.control.delta import DeltaGeometry, WorkspaceMargins, margins_tuple
from pliant.control.params import FoldingLaw, FoldingParams
from pliant.control.stiffness import StiffnessModel

OK = "ok"
CAUTION = "caution"
CRITICAL = "critical"
LEVELS = (OK, CAUTION, CRITICAL)


def level_rank(level: str) -> int:
    """0 ok, 1 caution, 2 critical: for "did the level rise?" comparisons."""
    return LEVELS.index(level)


class FoldingStatus(NamedTuple):
    """Monitor output.

    ``level`` ok/caution/critical; ``knee_margin``, ``ankle_margin`` (1 unloaded .. 0 folding);
    ``mode`` the fold nearer to happening ("knee" or "ankle"); ``load_N`` the fold-relevant contact
    load; ``knee_force_N``/``ankle_force_N`` the fold forces at this configuration;
    ``compression_to_fold_m`` how much further the arm can be compressed at its stiffness before the
    nearer fold; ``height_m`` and ``stiffness_N_per_m`` the configuration; ``workspace`` the arm's
    other margins; ``reason`` a sentence for the operator; ``unmeasured`` True when an identified
    law is extrapolated here (the height, or a load's direction, outside the fold tests' range).
    """

    level: str
    knee_margin: float
    ankle_margin: float
    mode: str
    load_N: float
    knee_force_N: float
    ankle_force_N: float
    compression_to_fold_m: float
    height_m: float
    stiffness_N_per_m: float
    workspace: WorkspaceMargins
    reason: str
    unmeasured: bool = False

    @property
    def folded(self) -> bool:
        """True when the load has reached a fold force (margin <= 0): the arm folds."""
        return min(self.knee_margin, self.ankle_margin) <= 0.0


def margin_level(margin: float, p: FoldingParams) -> str:
    """The level of one fold margin alone: ``critical`` below ``critical_margin``, ``caution``
    below ``caution_margin``, else ``ok`` (the one definition: the monitor, the snapshot's knee and
    ankle levels and the level every screen shows use it)."""
    if margin < p.critical_margin:
        return CRITICAL
    if margin < p.caution_margin:
        return CAUTION
    return OK


def fold_forces(h: float, p: FoldingParams) -> tuple[float, float]:
    """(F_knee, F_ankle) in N at normalised height ``h`` (below 0 taken as 0). Beyond full extension
    (h > 1, past the characterised range) the knee law is extrapolated, not clamped: the legs only
    straighten further there and the simulated creases (hardware/sim/creases.py) fold earlier, 3.6 N
    at 197.5 mm against 4 N at 195 mm; a clamp let the monitor believe 4 N."""
    h = max(h, 0.0)
    fk = p.knee_force_extended_N * max(h, p.h_floor) ** (-p.knee_exponent)
    fa = p.ankle_force_retracted_N * max(1.0 - h, p.h_floor) ** (-p.ankle_exponent)
    return fk, fa


#: Below this fraction of the fold force a load's direction does not make the configuration
#: "unmeasured": the force estimate's noise in free flight points every way.
UNMEASURED_LOAD_FRACTION = 0.1


#: How far beyond a measured edge a configuration still counts as measured: the arm's measured height
#: scatters by a fraction of a millimetre about its commanded one (servo quantisation and zero
#: offsets) and a push's direction by a degree about the wall's, so the grid's own edge nodes would
#: otherwise read "unmeasured" half the time. Within it the edge's slope is extrapolated, unscaled.
EDGE_TOLERANCE_M = 0.002
EDGE_TOLERANCE_RAD = math.radians(2.0)


def _interp_compliance(
    xs: tuple[float, ...], cs: list[float], x: float, factor: float, tol: float
) -> tuple[float, bool]:
    """``1 / F`` at ``x`` from the nodes (xs ascending, cs their 1 / F): linear between nodes;
    outside, the edge's value or its slope's extrapolation (the larger), divided by ``factor`` when
    more than ``tol`` beyond the edge. Returns (1 / F, outside)."""
    n = len(xs)
    if n == 1:
        return (cs[0], False) if abs(x - xs[0]) <= tol else (cs[0] / factor, True)
    if x < xs[0] or x > xs[-1]:
        i, j = (0, 1) if x < xs[0] else (n - 1, n - 2)
        slope = (cs[i] - cs[j]) / (xs[i] - xs[j])
        ext = max(cs[i], cs[i] + slope * (x - xs[i]))
        if abs(x - xs[i]) <= tol:
            return ext, False
        return ext / factor, True
    k = 1
    while k < n - 1 and xs[k] < x:
        k += 1
    a = (x - xs[k - 1]) / (xs[k] - xs[k - 1])
    a = min(max(a, 0.0), 1.0)
    return cs[k - 1] + a * (cs[k] - cs[k - 1]), False


def law_forces(law: FoldingLaw, z: float, direction_rad: float) -> tuple[float, float, bool, bool]:
    """(F_knee, F_ankle, height outside, direction outside) of an identified law at height ``z`` (m)
    and a load ``direction_rad`` off the arm's axis (0 along it; beyond 90 deg extrapolated as 90)."""
    d = min(max(direction_rad, 0.0), math.pi / 2)
    out = []
    h_out = d_out = False
    for table in (law.knee_force_N, law.ankle_force_N):
        per_dir = []
        for j in range(len(law.directions_rad)):
            c, o = _interp_compliance(
                law.heights_m, [1.0 / row[j] for row in table], z, law.unmeasured_factor, EDGE_TOLERANCE_M
            )
            per_dir.append(c)
            h_out = h_out or o
        c, o = _interp_compliance(law.directions_rad, per_dir, d, law.unmeasured_factor, EDGE_TOLERANCE_RAD)
        d_out = d_out or o or direction_rad > math.pi / 2 + 1e-9
        out.append(1.0 / c)
    return out[0], out[1], h_out, d_out


def assess_tuple(
    p_DE: tuple[float, float, float],
    f_D: tuple[float, float, float],
    k: float | None,
    geometry: DeltaGeometry,
    model: StiffnessModel,
    p: FoldingParams,
    with_reason: bool = True,
    theta: tuple[float, ...] | None = None,
    margins: WorkspaceMargins | None = None,
) -> FoldingStatus:
    """Plain-float form of :func:`assess` (``theta``: the measured angles behind ``p_DE``;
    ``margins``: its workspace margins when already known)."""
    z = p_DE[2]
    span = model.z_max - model.z_min
    h = (z - model.z_min) / span
    if k is None or not math.isfinite(k) or k <= 0.0:
        k = model.stiffness_clamped(z)
    fx, fy, fz = f_D
    unmeasured = False
    if p.law is not None:
        lat = math.hypot(fx, fy)
        load = math.hypot(lat, fz)
        psi = math.atan2(lat, -fz)
        fk, fa, h_out, d_out = law_forces(p.law, z, psi)
        if d_out and not h_out:
            # Against the fold force of the nearest measured direction, not the extrapolated one.
            dirs = p.law.directions_rad
            ek, ea, _, _ = law_forces(p.law, z, min(max(psi, dirs[0]), dirs[-1]))
            d_out = load >= UNMEASURED_LOAD_FRACTION * min(ek, ea)
        unmeasured = h_out or d_out
    else:
        load = max(0.0, -fz) + p.lateral_weight * math.hypot(fx, fy)
        fk, fa = fold_forces(h, p)
    mk = 1.0 - load / fk
    ma = 1.0 - load / fa
    # A tie (a node where only one mode was seen to fold holds the other at the same lower bound):
    # the paper's modes, the knee when extended, the ankle when retracted.
    mode = "knee" if (mk < ma or (mk == ma and h >= 0.5)) else "ankle"
    m = min(mk, ma)
    f_fold = fk if mode == "knee" else fa
    to_fold = max(f_fold - load, 0.0) / k
    ws = margins if margins is not None else margins_tuple(geometry, p_DE[0], p_DE[1], p_DE[2], theta)
    ml = margin_level(m, p)
    if ml == CRITICAL:
        level = CRITICAL
    elif (
        ml == CAUTION
        or ws.joint_limit_rad < p.joint_limit_caution
        or ws.boundary_m < p.workspace_caution_m
        or ws.ik_singularity < p.singularity_caution
    ):
        level = CAUTION
    else:
        level = OK
    reason = ""
    if with_reason:
        reason = _reason(level, mode, m, load, f_fold, to_fold, z, k, ws, p)
        if unmeasured:
            reason += "; unmeasured configuration: the fold law is extrapolated (conservatively)"
    return FoldingStatus(level, mk, ma, mode, load, fk, fa, to_fold, z, k, ws, reason, unmeasured)


def _reason(
    level: str,
    mode: str,
    m: float,
    load: float,
    f_fold: float,
    to_fold: float,
    z: float,
    k: float,
    ws: WorkspaceMargins,
    p: FoldingParams,
) -> str:
    where = f"at {z * 1e3:.0f} mm ({k:.0f} N/m)"
    if m <= 0.0:
        return (
            f"{mode} fold force reached: {load:.2f} N of {f_fold:.2f} N {where}; "
            "the arm folds and cannot recover in flight"
        )
    if m < p.caution_margin:
        what = "retract or reduce the push" if mode == "knee" else "extend the arm or reduce the push"
        return (
            f"{mode} folding risk: {load:.2f} N of {f_fold:.2f} N {where}, "
            f"{to_fold * 1e3:.1f} mm more compression folds it; {what}"
        )
    if ws.joint_limit_rad < p.joint_limit_caution:
        deg = math.degrees(ws.joint_limit_rad)
        return "a hip joint is at its limit" if deg < 0.05 else f"a hip joint is {deg:.1f} deg from its limit"
    if ws.boundary_m < p.workspace_caution_m:
        return f"end effector {ws.boundary_m * 1e3:.1f} mm from the workspace boundary"
    if ws.ik_singularity < p.singularity_caution:
        return "a leg is near full stretch or fold (IK singularity)"
    return f"{load:.2f} N load {where}: {mode} margin {m * 100:.0f} %"


def assess(
    p_DE: ArrayLike,
    f_contact_D: ArrayLike,
    geometry: DeltaGeometry,
    model: StiffnessModel,
    params: FoldingParams,
    stiffness_N_per_m: float | None = None,
) -> FoldingStatus:
    """Folding status of the arm.

    Args:
        p_DE: the arm's configuration as its end-effector position in D, shape (3,) m (from the
            forward kinematics of the measured joint angles).
        f_contact_D: force the environment applies to the end effector, in D, shape (3,) N (pushing
            on a surface ahead gives a negative z component).
        geometry, model, params: the arm, its stiffness model and the folding parameters.
        stiffness_N_per_m: the arm's stiffness; default the model's at this height.
    """
    pv = vec(p_DE, 3, "p_DE")
    fv = vec(f_contact_D, 3, "f_contact_D")
    k = None if stiffness_N_per_m is None else finite(stiffness_N_per_m, "stiffness_N_per_m")
    return assess_tuple(
        tuple(pv.tolist()),
        tuple(fv.tolist()),
        k,
        geometry,
        model,
        params,
    )


def force_to_fold_N(p_DE: ArrayLike, model: StiffnessModel, params: FoldingParams) -> float:
    """Axial push (N) that folds the arm at this configuration: min(F_knee, F_ankle)."""
    z = float(np.asarray(p_DE, dtype=np.float64)[2])
    if params.law is not None:
        fk, fa, _, _ = law_forces(params.law, z, 0.0)
        return min(fk, fa)
    fk, fa = fold_forces((z - model.z_min) / (model.z_max - model.z_min), params)
    return min(fk, fa)
