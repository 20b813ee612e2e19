"""The Foxglove layout shipped with pliant (docs/foxglove-layout.json): the 3D view of the frame tree
and the scene, plots of the contact force, the stiffness, the end-effector error and the fold
margins, and the log. Built with the ``foxglove-sdk`` package's layout types from the channels of
server/foxglove_channels.py; ``python -m pliant.web.foxglove_layout`` prints it (the shipped file is
that output: a test keeps them equal)."""

from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

#: where the shipped layout lives in the repository
LAYOUT_FILE = "docs/foxglove-layout.json"


def _plot(title: str, series: list[tuple[str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=v, label=label, timestamp_method="receiveTime") for v, label in series
            ],
            show_legend=True,
            legend_display="top",
            x_axis_val="timestamp",
        ),
    )


def layout() -> fl.Layout:
    """The layout (a ``foxglove.layouts.Layout``)."""
    three_d = fl.ThreeDeePanel(
        title="pliant: the robot in W (viewed in map, z up)",
        config=fl.ThreeDeeConfig(follow_tf="body", fixed_frame="map", follow_mode="follow-position"),
    )
    plots = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(content=_plot("contact force (N)", [
                ("/contact.estimate_N", "estimate (along the arm)"), ("/contact.true_N", "truth (simulator)"),
                ("/contact.ft_sensor_N", "F/T sensor (simulator)")])),
            fl.SplitItem(content=_plot("stiffness (N/m)", [
                ("/stiffness.stiffness_N_per_m", "at the measured height"),
                ("/stiffness.target_N_per_m", "of the commanded height")])),
            fl.SplitItem(content=_plot("end-effector error (mm)", [("/ee.error_mm", "|ee_W - ee_ref_W|")])),
            fl.SplitItem(content=_plot("fold margins (1 unloaded, 0 folded)", [
                ("/folding.knee_margin", "knee"), ("/folding.ankle_margin", "ankle")])),
        ],
    )  # fmt: skip
    log_panel = fl.LogPanel(title="alerts, warnings, safety", config=fl.LogConfig(topic_to_render="/log"))
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(
                    proportion=3,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(content=log_panel)],
                    ),
                ),
                fl.SplitItem(proportion=2, content=plots),
            ],
        )
    )


def layout_json() -> str:
    """The layout as the JSON file Foxglove imports (indented, one trailing newline)."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())
