"""Closed loop on the simulator: the kinematic coupling while the arm pushes on a surface.

The coupling moves the arm so the end effector stays where the body's reference would put it. In
contact the body is pushed back off the surface; compensating that along the arm's axis extends the
arm into the surface, which pushes the body further back: a loop of gain k_s / K_p,x (200 over
30 N/m here), a runaway that sets the arm's height (hence its stiffness) instead of the operator.
In contact the arm therefore extends no further than its reference to compensate (control/step.py).
"""

from __future__ import annotations

import dataclasses

from pliant.control.params import default_params
from pliant.hardware.sim import SimConfig, Surface
from pliant.server.controller import Targets
from pliant.server.experiments.common import make_rig, run

P = default_params()
BODY = (0.0, 0.0, -1.0)


def _push(params, base_push_m_s: float, seconds: float = 6.0):
    """Hover with compensation on, put a wall 2 mm into the end effector, then push the body target
    towards it at ``base_push_m_s`` (the paper's push with the base). Returns the reference height,
    the (t, measured height, true contact force) log and the fold (or "")."""
    z0 = params.stiffness.height_for(200.0)
    rig = make_rig(params, SimConfig(seed=0), Targets(p_WB=BODY, p_DE=(0.0, 0.0, z0), compensate=True))
    run(rig, 3.0)
    ee = rig.sim.truth().p_WE
    rig.sim.set_surface(Surface((ee[0] - 0.002, ee[1], ee[2]), (-1.0, 0.0, 0.0)))  # z_D is +x_W
    log: list[tuple[float, float, float]] = []
    t0 = rig.sim.t

    def rec(rg, _r):  # noqa: ANN001
        t = rg.sim.t - t0
        rg.controller.set_targets(p_WB=(BODY[0] + base_push_m_s * t, BODY[1], BODY[2]))
        tr = rg.sim.truth()
        log.append((t, tr.p_DE_kin[2], tr.contact_normal_N))

    run(rig, seconds, rec)
    return z0, log, rig.sim.folded


def test_contact_push_keeps_the_arm_at_its_height_and_the_force_follows_the_base():
    z0, log, folded = _push(P, 0.01)
    assert not folded
    # measured (seed 0): at most 2.4 mm above the reference in the first 0.5 s (the contact's onset,
    # inside the fade), then within 0.1 mm; the force rises steadily with the base: 3.2 N after 5.5 s
    heights = [h for t, h, _ in log if t > 1.0]
    assert max(heights) - z0 < 0.001 and min(heights) - z0 > -0.001
    assert max(h for _, h, _ in log) - z0 < 0.005
    f = [(t, F) for t, _, F in log]
    f_at = lambda s: next(F for t, F in f if t >= s)  # noqa: E731
    assert 0.2 < f_at(1.0) < f_at(3.0) < f_at(5.5)
    assert f_at(5.5) > 2.0


def test_contact_push_without_the_fade_runs_the_arm_out_and_folds_it():
    """The same push with the fade switched off (its forces out of reach): the runaway this guards
    against, so that the test above can tell the two apart."""
    off = dataclasses.replace(
        P, control=dataclasses.replace(P.control, contact_release_N=99.0, contact_hold_N=100.0)
    )
    z0, log, folded = _push(off, 0.01)
    # measured: the arm at its full extension (197 mm, from 158 mm) within 1 s, the knee folded at 3.5 s
    assert max(h for _, h, _ in log) - z0 > 0.02
    assert folded == "knee"
