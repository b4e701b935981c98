"""Closed loop with --perception lidar (lockstep, estimated state): the robot is not told the
obstacles; the trunk lidar and the obstacle mapper find them while it walks at 1 m/s. A post
hidden behind a cylinder (seen late), a row of thin posts, and the paper's two-obstacle world:
each reached with 0 contacts and no fall, every true obstacle mapped inside its published disc,
nothing mapped that is not there, the unsafe set never entered. Each run is made once and shared
by its tests."""

from __future__ import annotations

import numpy as np
import pytest

from legged_density_planner.common import scenario as scenarios
from legged_density_planner.stack import bag
from legged_density_planner.stack.bringup import RunOptions, node_parameters, perception_of

# Sim time: each world is walked to its goal at max_speed 1.0 (12-21 s; 18-29 s at the default 0.5
# m/s): what is asserted is the whole walk on what the lidar found, discovery included, at the trot's
# top speed. Each world's run is made once, on one worker, for all of its tests.
WORLDS = [pytest.param(w, marks=pytest.mark.xdist_group(f"perception_{w}"))
          for w in ("hidden_post", "post_row", "paper_two_obstacles")]


# only hidden_post's run records a bag (the bag's test looks at it): the recorder and the bag's
# reading cost the others about a tenth of their run for nothing asserted
RECORD = {"hidden_post": True, "post_row": False, "paper_two_obstacles": False}


def _run(closed_loop, world):
    return closed_loop(world, perception="lidar", record=RECORD[world], max_speed=1.0)


@pytest.mark.slow
@pytest.mark.parametrize("world", WORLDS)
def test_reached_safely_on_what_the_lidar_found(closed_loop, world):
    run = _run(closed_loop, world)
    s = run.summary
    truth = scenarios.load_scenario(world)
    assert s["reached_goal"], s["stop_reason"]
    assert s["obstacle_contacts"] == 0 and not s["fell"]
    # the unsafe set (the disc inflated by the robot radius) never entered: the supervisor's
    # clearance is the base centre's distance to the physical surface
    assert s["min_clearance_m"] > truth.robot_radius * 0.5, s["min_clearance_m"]
    p = s["perception"]
    assert p["mode"] == "lidar" and p["scans"] >= 35 * s["sim_time_s"]
    assert p["unmapped"] == 0 and p["phantom_count"] == 0 and p["holds_all"], p
    assert p["center_error_m_max"] < 0.05 and p["radius_error_m_max"] < 0.05, p
    assert p["refused_scans"] == 0


@pytest.mark.slow
@pytest.mark.xdist_group("perception_post_row")
def test_the_gaps_between_the_posts_leave_no_room_to_turn_at_one_metre_per_second(closed_loop):
    """The mapper's rings (0.5 m) are repaired to 0.25 m between posts 1.5 m apart: from there a
    turn or a stop clears a disc only from about 0.5 m/s, so the walk slows in them and says so."""
    run = _run(closed_loop, "post_row")
    turn = run.summary["room_to_turn"]
    assert turn["rings"] == 4 and len(turn["tight_rings"]) == 4, turn
    assert all(0.4 < r["head_on_speed_m_s"] < 0.6 for r in turn["tight_rings"]), turn
    assert turn["ring_limited_paths"] > 0


@pytest.mark.slow
@pytest.mark.xdist_group("perception_hidden_post")
def test_the_bag_holds_the_scans_and_the_growing_map(closed_loop):
    world = "hidden_post"
    run = _run(closed_loop, world)
    rows = bag.read_bag(run.bag, ["/scan", "/obstacles", "/map/seen", "/obstacle_mapper/status", "/tf_static"],
                        decode="rosbags")
    scans = rows["/scan"]
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in scans])
    assert len(scans) > 30 * run.summary["sim_time_s"] and np.all(np.diff(stamps) > 0)
    assert abs(float(np.median(np.diff(stamps))) - 0.025) < 0.002
    assert {m.header.frame_id for _, m in scans} == {"lidar"}
    frames = {t.child_frame_id for _, m in rows["/tf_static"] for t in m.transforms}
    assert "lidar" in frames
    updates = bag.obstacle_updates(rows)
    assert updates and len(updates[-1][1]) == len(scenarios.load_scenario(world).obstacles)
    assert rows["/map/seen"]


@pytest.mark.slow
@pytest.mark.xdist_group("perception_hidden_post")
def test_the_hidden_post_is_mapped_only_once_it_comes_into_view(closed_loop):
    run = _run(closed_loop, "hidden_post")
    p = run.summary["perception"]
    first, hidden = p["obstacles"]
    assert first["first_seen_s"] < 0.1                      # in view from the start
    assert hidden["first_seen_s"] > 1.0                     # behind it: seen later, from closer
    assert hidden["first_range_m"] < 4.0
    assert run.summary["perception"]["sight_limited_paths"] > 0


def test_the_known_map_stays_the_default():
    world = scenarios.load_scenario("paper_two_obstacles")
    opts = RunOptions(scenario="paper_two_obstacles", out="/tmp/unused")
    assert perception_of(opts, world) == "map"
    p = node_parameters(opts, world, "x")
    assert "lidar" not in p["bridge"] and "use_scenario_obstacles" not in p["planner"]
    hidden = scenarios.load_scenario("hidden_post")
    assert perception_of(RunOptions(scenario="hidden_post", out="/tmp/unused"), hidden) == "lidar"
    assert perception_of(RunOptions(scenario="hidden_post", out="/tmp/unused", perception="map"), hidden) == "map"
    with pytest.raises(ValueError, match="perception must be one of"):
        RunOptions(scenario="x", out="/tmp/unused", perception="sonar")
