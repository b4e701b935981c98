"""The Foxglove layout of a run (``config/foxglove_layout.json``), built with the Foxglove SDK's
``foxglove.layouts`` (no rclpy): the same layout for a bag and for ``--foxglove``.

* left, a 3D panel in ``odom`` following ``base``: the Go1 from ``/robot_description`` (its
  links on ``/tf``), the plan and the horizon, the MPC's predicted path, the density field,
  the obstacles with their sensing rings, the GRF arrows (live);
* right, tabs of plots: tracking (the true base against the body reference), the estimate
  against the truth, the vertical GRFs measured (``/foot_contacts``) and planned
  (``/mpc/solution``'s first node), the stage timings (live, ``/foxglove/summary``), and the
  stages' statuses.

The plots' indices into the named-vector messages come from ``ros.layout``'s channel lists,
so the layout follows the message layout. Write the file with

    python -m legged_density_planner.stack.foxglove_layout [PATH]

(test_foxglove_layout.py checks that the file in config/ is what this writes).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from legged_density_planner.common import robot
from legged_density_planner.ros import layout as msg_layout, topics
from legged_density_planner.stack import transforms as tf

DEFAULT_PATH = Path(__file__).resolve().parents[2] / "config" / "foxglove_layout.json"
GRF_TOPIC = "foxglove/grf"             # the live server's own channels (stack.foxglove_live)
SUMMARY_TOPIC = "foxglove/summary"
STAGES = ("planner", "nmpc", "wbc", "estimator")      # supervisor.STATUS_TOPICS
LEG_COLORS = {"FL": "#1f77b4", "FR": "#ff7f0e", "RL": "#2ca02c", "RR": "#d62728"}


def _abs(topic: str) -> str:
    return topics.resolve(topic, topics.ROOT)


def _plot(title: str, series):
    import foxglove.layouts as fl

    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[fl.PlotSeries(**s) for s in series],
                                                          legend_display="top"))


def build():
    """The layout (a ``foxglove.layouts.Layout``)."""
    import foxglove.layouts as fl

    visible = {"visible": True}
    scene_topics = {
        _abs(topics.PLAN): fl.BaseRendererPosesTopicSettings(type="line", line_width=0.03, gradient=("#2ca02c", "#2ca02c"),
                                                              **visible),
        _abs(topics.PLAN_HORIZON): fl.BaseRendererPosesTopicSettings(type="line", line_width=0.05,
                                                                      gradient=("#1f77b4", "#1f77b4"), **visible),
        _abs(topics.MPC_PREDICTED_PATH): fl.BaseRendererPosesTopicSettings(type="line", line_width=0.03,
                                                                            gradient=("#ff7f0e", "#ff7f0e"), **visible),
        _abs(topics.DENSITY_GRID): fl.BaseRendererRosOccupancyGridTopicSettings(color_mode="map", alpha=0.6,
                                                                                draw_behind=True, **visible),
        _abs(topics.OBSTACLE_MARKERS): fl.BaseRendererRosMarkerTopicSettings(**visible),
        _abs(topics.PLANNER_MARKERS): fl.BaseRendererRosMarkerTopicSettings(**visible),
        _abs(GRF_TOPIC): fl.BaseRendererSceneUpdateTopicSettings(**visible),
        # --perception lidar: the scan, the mapper's discs and what has been seen (silent on the known map)
        _abs(topics.SCAN): fl.BaseRendererLaserScanTopicSettings(point_size=3.0, color_mode="flat",
                                                                 flat_color="#ff3b30", **visible),
        _abs(topics.MAPPED_OBSTACLE_MARKERS): fl.BaseRendererRosMarkerTopicSettings(**visible),
        _abs(topics.SEEN_MAP): fl.BaseRendererRosOccupancyGridTopicSettings(color_mode="map", alpha=0.3,
                                                                            draw_behind=True, visible=False),
    }
    scene = fl.ThreeDeePanel(title="Go1, plan, obstacles", config=fl.ThreeDeeConfig(
        follow_tf="base", fixed_frame="odom", follow_mode="follow-position", topics=scene_topics,
        layers={"grid": fl.BaseRendererGridLayerSettings(frame_id="odom", size=10, divisions=20, instance_id="grid",
                                                         layer_id="foxglove.Grid", **visible),
                "go1": fl.BaseRendererUrdfLayerSettings(source_type="topic", topic=_abs(tf.ROBOT_DESCRIPTION),
                                                        instance_id="go1", layer_id="foxglove.Urdf", label="Go1",
                                                        **visible)},
        camera_state=fl.ThreeDeeCameraState(distance=4.0, perspective=True, phi=55.0, target=(0.0, 0.0, 0.0))))

    summary = _abs(SUMMARY_TOPIC)
    truth, odom, ref = _abs(topics.GROUND_TRUTH_ODOM), _abs(topics.ODOM), _abs(topics.BODY_REFERENCE)
    tracking = _plot("Tracking: the true base against the body reference (m)", [
        {"value": f"{truth}.pose.pose.position.{a}", "label": f"true {a}"} for a in "xy"] + [
        {"value": f"{ref}.points[0].transforms[0].translation.{a}", "label": f"reference {a}",
         "line_style": "dashed"} for a in "xy"])
    estimate = _plot("Estimate against the truth (m)", [
        {"value": f"{src}.pose.pose.position.{a}", "label": f"{name} {a}",
         **({"line_style": "dashed"} if name == "estimate" else {})}
        for a in "xyz" for name, src in (("true", truth), ("estimate", odom))])
    feet, mpc = _abs(topics.FOOT_CONTACTS), _abs(topics.MPC_SOLUTION)
    grf = _plot("Vertical GRF: measured and MPC's first node (N)", [
        {"value": f"{feet}.position[{msg_layout.FOOT_CHANNELS.index(f'{leg}_fz')}]", "label": f"{leg} measured",
         "color": LEG_COLORS[leg]} for leg in robot.LEGS] + [
        {"value": f"{mpc}.points[0].positions[{msg_layout.MPC_CHANNELS.index(f'{leg}_fz')}]", "label": f"{leg} MPC",
         "color": LEG_COLORS[leg], "line_style": "dashed"} for leg in robot.LEGS])
    timings = _plot("Stage update times, median and max (ms; live)", [
        {"value": f"{summary}.{stage}_update_ms_{q}", "label": f"{stage} {q}",
         **({"line_style": "dashed"} if q == "max" else {})} for stage in STAGES for q in ("median", "max")])
    errors = _plot("Tracking and estimate errors (m; live)", [
        {"value": f"{summary}.{key}", "label": key} for key in ("tracking_error_m", "estimate_error_m",
                                                                       "distance_to_goal_m")])
    statuses = fl.DiagnosticsSummaryPanel(title="Stage statuses")
    tabs = fl.TabContainer(tabs=[fl.TabItem(title=title, content=content) for title, content in (
        ("Tracking", fl.SplitContainer(direction="column", items=[fl.SplitItem(content=tracking),
                                                                  fl.SplitItem(content=errors)])),
        ("Estimator", estimate), ("GRF", grf), ("Timings", timings), ("Status", statuses))])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=2, content=tabs)]))


def layout_topics() -> set[str]:
    """The topics a viewer of this layout subscribes to: the 3D panel's, the URDF's, the
    transforms, and those the plots read."""
    config = json.loads(build().to_json())
    found = {"/tf", "/tf_static"}

    def walk(node):
        if isinstance(node, dict):
            if node.get("panelType") == "ThreeDee":
                found.update(node["config"]["topics"])
                found.update(layer["topic"] for layer in node["config"]["layers"].values() if layer.get("topic"))
            if node.get("panelType") == "Plot":
                found.update(path["value"].partition(".")[0] for path in node["config"]["paths"])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(config)
    return found


def to_json() -> str:
    return json.dumps(json.loads(build().to_json()), indent=2) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = Path(argv[0]) if argv else DEFAULT_PATH
    path.write_text(to_json())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
