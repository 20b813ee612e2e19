"""Folding from mechanics: the plant's own crease model under the true joint loads.

The paper reports two unrecoverable folds (Sec. V-C): the *knee* (joints R3/R4) when pushing hard on
the extended arm, ~4 N, where "the manipulator [is] slightly bent downwards due to gravity [so] the
forces pushing on [it are] not acting well centered" (commented text), and the *ankle* (joint R5)
snapping inwards on the retracted arm, ~2 N; mid-range configurations fold later. This module
models both with the plant's own geometry and parameters, so the folding monitor (which sees only
servo currents and uses the parameter file's nominal law, ``pliant.control.folding``) is tested
against something it does not contain.

Statics. The distal links are taken as two-force members along the knee-to-ankle direction ``u_i``;
with the external force ``f`` on the plate, ``sum_i N_i u_i = -f`` gives each link's compression
``N_i`` (positive in compression).

Knee: an imperfect strut. The leg (hip to ankle, length ``L_i``, bending stiffness ``B``) buckles
at the Euler load ``P = pi^2 B / L_i^2``; with an eccentricity ``e`` the knee crease carries
``M = N e / (1 - N / P)``, so the crease (capacity ``M_c``) gives way at ``N_k = P M_c / (P e + M_c)``.
Longer legs (extended arm) buckle earlier.

Ankle: the compressive link pushes the ankle fold segment (length ``l_e``) inwards with the moment
``N l_e s_i^n``, ``s_i`` the inward radial component of ``u_i`` and ``n`` a phenomenological exponent
(the snap-through depends steeply on the link's inclination); the crease gives way at its capacity.
Inclined links (retracted arm) load it most.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pliant.control.delta import DeltaGeometry, _solve3

V3 = tuple[float, float, float]


class CreaseLoads(NamedTuple):
    """Per-leg loads: ``N`` (3,) compression of each distal link, N; ``knee_ratio``/``ankle_ratio``
    (3,) load over capacity (>= 1: that crease gives way); ``mode`` of the larger ratio; ``ratio``."""

    N: V3
    knee_ratio: V3
    ankle_ratio: V3
    mode: str
    ratio: float


def leg_geometry(g: DeltaGeometry, th: tuple[float, ...], p: V3) -> tuple[list[V3], list[float], list[float]]:
    """(unit knee-to-ankle directions u_i, hip-to-ankle lengths L_i, inward components s_i)."""
    us: list[V3] = []
    Ls: list[float] = []
    ss: list[float] = []
    for (c, s), t in zip(g._cs, th, strict=True):
        # Leg frame: radial direction Rz(phi) [0, 1, 0] = (-s, c, 0).
        rk = g.r_D + g.l_p * math.cos(t)
        kz = g.l_p * math.sin(t)
        knee = (-s * rk, c * rk, kz)
        ankle = (p[0] - s * g.r_E, p[1] + c * g.r_E, p[2])
        hip = (-s * g.r_D, c * g.r_D, 0.0)
        d = (ankle[0] - knee[0], ankle[1] - knee[1], ankle[2] - knee[2])
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        u = (d[0] / n, d[1] / n, d[2] / n)
        us.append(u)
        h = (ankle[0] - hip[0], ankle[1] - hip[1], ankle[2] - hip[2])
        Ls.append(math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]))
        ss.append(max(0.0, -(-s * u[0] + c * u[1])))  # inward = against the leg's radial direction
    return us, Ls, ss


def link_forces(
    g: DeltaGeometry, th: tuple[float, ...], p: V3, f_D: V3
) -> tuple[V3, list[V3], list[float], list[float]] | None:
    """Distal-link compressions N (3,) for the plate force ``f_D`` (D, N); None if singular."""
    us, Ls, ss = leg_geometry(g, th, p)
    A = (us[0][0], us[1][0], us[2][0], us[0][1], us[1][1], us[2][1], us[0][2], us[1][2], us[2][2])
    N = _solve3(A, (-f_D[0], -f_D[1], -f_D[2]))
    if N is None:
        return None
    return N, us, Ls, ss


def crease_loads(
    g: DeltaGeometry,
    th: tuple[float, ...],
    p: V3,
    f_D: V3,
    knee_stiffness: V3,
    knee_capacity: V3,
    knee_eccentricity: float,
    ankle_capacity: V3,
    ankle_exponent: float = 4.0,
) -> CreaseLoads | None:
    """Load ratios of every crease for the plate force ``f_D`` at the configuration (th, p)."""
    r = link_forces(g, th, p, f_D)
    if r is None:
        return None
    N, _us, Ls, ss = r
    kr = [0.0, 0.0, 0.0]
    ar = [0.0, 0.0, 0.0]
    for i in range(3):
        n = N[i]
        if n <= 0.0:  # a link in tension loads neither crease this way
            continue
        P = 9.869604401089358 * knee_stiffness[i] / (Ls[i] * Ls[i])  # pi^2 B / L^2
        mc = knee_capacity[i]
        nk = P * mc / (P * knee_eccentricity + mc)
        kr[i] = n / nk
        ar[i] = n * g.l_e * ss[i] ** ankle_exponent / ankle_capacity[i]
    km, am = max(kr), max(ar)
    mode = "knee" if km >= am else "ankle"
    return CreaseLoads(N, (kr[0], kr[1], kr[2]), (ar[0], ar[1], ar[2]), mode, max(km, am))


def fold_force_N(
    g: DeltaGeometry,
    th: tuple[float, ...],
    p: V3,
    direction_D: V3,
    knee_stiffness: V3,
    knee_capacity: V3,
    knee_eccentricity: float,
    ankle_capacity: V3,
    ankle_exponent: float = 4.0,
) -> tuple[float, str]:
    """Magnitude of a plate force along ``direction_D`` (unit) that folds the arm, and the mode.

    Every ratio is linear in the plate force, so the fold force is 1 / ratio(1 N)."""
    # The ankle ratio is linear in the force; the knee ratio N / N_k too (N_k does not depend on N).
    cl = crease_loads(
        g,
        th,
        p,
        direction_D,
        knee_stiffness,
        knee_capacity,
        knee_eccentricity,
        ankle_capacity,
        ankle_exponent,
    )
    if cl is None or cl.ratio <= 0.0:
        return math.inf, ""
    return 1.0 / cl.ratio, cl.mode
