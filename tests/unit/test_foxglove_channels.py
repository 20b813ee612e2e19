"""The Foxglove channels' geometry and the shipped layout (server/foxglove_channels.py,
web/foxglove_layout.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from pliant.control.delta import forward_kinematics
from pliant.control.params import default_params
from pliant.server.foxglove_channels import Q_MAP_WORLD, _rot_q, channel_specs, leg_poses, margin_color
from pliant.web.foxglove_layout import LAYOUT_FILE, layout_json

P = default_params()
ROOT = Path(__file__).resolve().parents[2]


@settings(max_examples=60, deadline=None)
@given(st.tuples(*[st.floats(0.3, 1.2)] * 3))
def test_foxglove_legs_close_the_origami_chain_at_the_fk_solution(theta):
    g = P.delta
    fk = forward_kinematics(theta, g)
    if not fk.ok:
        return
    p = tuple(fk.p_DE.tolist())
    for leg, phi in zip(leg_poses(P, theta, p), g.leg_angles, strict=True):
        # the proximal link is l_p long; the knee-ankle distance is the configuration's distal
        # length (paper eq. distal_len), with p_par the plate's offset along the hip axis
        assert (
            math.dist(leg.hip_D, leg.knee_D) - g.l_p < 1e-12
            and math.dist(leg.hip_D, leg.knee_D) - g.l_p > -1e-12
        )
        p_par = math.cos(phi) * p[0] + math.sin(phi) * p[1]
        l_d = math.sqrt(g.l_m**2 + 4 * g.l_e**2 + 4 * g.l_e * math.sqrt(g.l_m**2 - p_par**2))
        assert abs(math.dist(leg.knee_D, leg.ankle_D) - l_d) < 1e-9
        # the distal frame's +y points from the knee to the ankle
        y = _rot_q(leg.q_D_proximal, _rot_q(leg.q_proximal_distal, (0.0, 1.0, 0.0)))
        d = [a - k for a, k in zip(leg.ankle_D, leg.knee_D, strict=True)]
        n = math.sqrt(sum(c * c for c in d))
        assert all(abs(yi - di / n) < 1e-9 for yi, di in zip(y, d, strict=True))


def test_foxglove_world_is_ned_in_the_enu_map():
    # north -> the map's y, east -> x, down -> -z
    assert all(
        abs(a - b) < 1e-12 for a, b in zip(_rot_q(Q_MAP_WORLD, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), strict=True)
    )
    assert all(
        abs(a - b) < 1e-12 for a, b in zip(_rot_q(Q_MAP_WORLD, (0.0, 1.0, 0.0)), (1.0, 0.0, 0.0), strict=True)
    )
    assert all(
        abs(a - b) < 1e-12
        for a, b in zip(_rot_q(Q_MAP_WORLD, (0.0, 0.0, 1.0)), (0.0, 0.0, -1.0), strict=True)
    )


def test_foxglove_margin_colours_go_from_green_to_red():
    assert margin_color(1.0)[1] > margin_color(1.0)[0] and margin_color(0.0)[0] > margin_color(0.0)[1]
    assert margin_color(None) == margin_color(math.nan)


def test_foxglove_layout_is_the_shipped_file_and_plots_fields_the_channels_have():
    assert (ROOT / LAYOUT_FILE).read_text() == layout_json()
    specs = channel_specs()
    doc = json.loads(layout_json())
    paths: list[str] = []

    def walk(o):
        if isinstance(o, dict):
            if o.get("panelType") == "Plot":
                paths.extend(p["value"] for p in o["config"]["paths"])
            if o.get("panelType") == "Log":
                assert o["config"]["topicToRender"] in specs
            for v in o.values():
                walk(v)
        elif isinstance(o, list):
            for v in o:
                walk(v)

    walk(doc)
    assert len(paths) >= 8
    for p in paths:
        topic, field = p.split(".", 1)
        schema = json.loads(specs[topic].schema_data)
        assert field in schema["properties"], p
    for spec in specs.values():
        assert "frame_id" in spec.metadata and "units" in spec.metadata, spec.topic
