"""config/foxglove_layout.json (stack.foxglove_layout): written by the generator, and every topic
and message path it names exists (in the stack's message types, the live server's channels, the
supervisor's live numbers). No viewer runs here (README, "Watching a run")."""

import json
import re

import numpy as np

from legged_density_planner.ros import layout as msg_layout, topics
from legged_density_planner.stack import bag, foxglove_layout as fl_layout, transforms as tf

LAYOUT = json.loads(fl_layout.DEFAULT_PATH.read_text())
TYPES = {topics.resolve(t.topic, topics.ROOT): t.msgtype for t in bag.STACK_TOPICS + tf.DERIVED_TOPICS}
LIVE_JSON = topics.resolve(fl_layout.SUMMARY_TOPIC, topics.ROOT)
LIVE_SCENE = topics.resolve(fl_layout.GRF_TOPIC, topics.ROOT)


def _walk(node, found):
    if isinstance(node, dict):
        if node.get("type") == "panel":
            found.append(node)
        for value in node.values():
            _walk(value, found)
    elif isinstance(node, list):
        for value in node:
            _walk(value, found)
    return found


PANELS = _walk(LAYOUT, [])


def _field_type(msgtype: str, path: str):
    """Follow ``a.b[3].c`` through the Jazzy typestore's field definitions; the last field's node."""
    store = bag.typestore()
    node = (2, msgtype)                      # Nodetype.NAME
    for part in path.split("."):
        name, index = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", part).groups()
        assert int(node[0]) == 2, f"{msgtype}: {part!r} of a non-message"
        fields = dict(store.fielddefs[node[1]][1])
        assert name in fields, f"{node[1]} has no field {name!r} (path {path})"
        node = fields[name]
        if index is not None:
            assert int(node[0]) in (3, 4), f"{name} is not an array"   # ARRAY, SEQUENCE
            node = node[1][0]
    return node


def test_the_config_file_is_what_the_generator_writes():
    assert fl_layout.DEFAULT_PATH.read_text() == fl_layout.to_json()


def test_the_3d_panel_shows_the_model_the_plan_and_the_obstacles():
    scene = next(p for p in PANELS if p["panelType"] == "ThreeDee")
    config = scene["config"]
    assert config["fixedFrame"] == "odom" and config["followTf"] == "base"
    urdf = config["layers"]["go1"]
    assert urdf["sourceType"] == "topic" and TYPES[urdf["topic"]] == "std_msgs/msg/String"
    for topic in ("/plan", "/plan/horizon", "/mpc/predicted_path", "/density_grid", "/obstacles/markers",
                  "/planner/markers"):
        assert config["topics"][topic]["visible"], topic
    assert set(config["topics"]) <= set(TYPES) | {LIVE_SCENE}


def test_every_plotted_path_names_a_field_that_exists(ros_context):
    from legged_density_planner.common import scenario
    from legged_density_planner.stack.bringup import RunOptions
    from legged_density_planner.stack.supervisor import Supervisor

    sup = Supervisor(ros_context, scenario.load_scenario("paper_two_obstacles"),
                     RunOptions(scenario="paper_two_obstacles", out="/tmp/unused"))
    try:
        live_keys = set(sup.live_numbers())
    finally:
        sup.destroy()
    values = [s["value"] for p in PANELS if p["panelType"] == "Plot" for s in p["config"]["paths"]]
    assert len(values) >= 20
    for value in values:
        topic, _, path = value.partition(".")
        if topic == LIVE_JSON:
            assert path in live_keys, value
            continue
        node = _field_type(TYPES[topic], path)
        assert int(node[0]) == 1 and node[1][0] in ("float64", "float32"), value      # a number
    # the GRF series point at the fz channels of the named vectors
    grf = next(p for p in PANELS if p["config"].get("paths") and "GRF" in p["title"])
    indices = [int(re.search(r"\[(\d+)\]$", s["value"]).group(1)) for s in grf["config"]["paths"]]
    assert [msg_layout.FOOT_CHANNELS[i] for i in indices[:4]] == [f"{leg}_fz" for leg in ("FL", "FR", "RL", "RR")]
    assert [msg_layout.MPC_CHANNELS[i] for i in indices[4:]] == [f"{leg}_fz" for leg in ("FL", "FR", "RL", "RR")]
    assert np.all(np.diff(indices[:4]) > 0)


def test_the_layouts_topics_are_all_served():
    served = set(TYPES) | {LIVE_JSON, LIVE_SCENE}
    topics_shown = fl_layout.layout_topics()
    assert {"/tf", "/tf_static", "/robot_description", "/plan", "/foot_contacts", LIVE_JSON} <= topics_shown
    assert topics_shown <= served
