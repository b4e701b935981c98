"""The video of a run, rendered from its bag after the run (stack.video, mujoco_bridge.render):
a short synthetic bag (2 s, written with bag.write_bag) through `legged-nav report --video`
gives an H.264 MP4 of duration x fps frames that imageio decodes, a small GIF and a PNG in
which the goal and the plan are drawn (their colours are there, and absent from a frame drawn
without them); the track of the reference run's bag; the stand's video; and --no-bag."""

from __future__ import annotations

import math

import imageio.v3 as iio
import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from PIL import Image

from legged_density_planner.common import robot
from legged_density_planner.common.scenario import load_scenario
from legged_density_planner.ros import cdr, codec as ros_codec, topics
from legged_density_planner.stack import bag, bringup, cli, recorder, report, video
from mujoco_bridge import render

REFERENCE = "test/data/reference_run"
SCENARIO = "test/data/reference_scenario.yaml"      # start (0, 0), goal (2.5, 0), one disc at (1, 0.12)
NS = 1_000_000_000
DURATION = 2.0


def _pixels(image, rgba, tol: int = 60) -> int:
    """Pixels within ``tol`` of a colour in every channel (the decorations are lit to saturation)."""
    target = np.round(255 * np.asarray(rgba[:3])).astype(int)
    return int(np.count_nonzero(np.all(np.abs(image[..., :3].astype(int) - target) <= tol, axis=-1)))


def _synthetic_bag(path):
    """2 s of a Go1 trotting in place while moving along x (ground truth 100 Hz, the estimate
    beside it 2 cm off, joints 100 Hz), a plan at 0 and 1 s from the base to the goal around the
    disc, the goal, and the scenario in the custom data as legged-nav run writes it."""
    world = load_scenario(SCENARIO)
    height, stand = robot.nominal_stand()
    msgs = []
    for k in range(int(DURATION * 100) + 1):
        t = k / 100
        x, yaw = 0.3 * t, 0.2 * t
        quat = [0, 0, math.sin(yaw / 2), math.cos(yaw / 2)]
        msgs.append((topics.GROUND_TRUTH_ODOM, round(t * NS),
                     recorder.serialized(ros_codec.odometry(t, [x, 0.0, height], quat, [0.3, 0, 0], [0, 0, 0.2]))))
        msgs.append((topics.ODOM, round(t * NS), recorder.serialized(
            ros_codec.odometry(t, [x + 0.02, 0.0, height], quat, [0.3, 0, 0], [0, 0, 0.2]))))
        q = stand + 0.3 * np.sin(2 * np.pi * t / 0.5) * np.tile([0.0, 1.0, -1.0], 4)
        msgs.append((topics.JOINT_STATES, round(t * NS),
                     recorder.serialized(ros_codec.joint_state(t, q, np.zeros(12), np.zeros(12)))))
    for t in (0.0, 1.0):
        s = np.linspace(0, 1, 60)
        x0 = 0.3 * t
        pts = np.column_stack([x0 + (2.5 - x0) * s, -0.6 * np.sin(np.pi * s)])
        msgs.append((topics.PLAN, round(t * NS),
                     bag.Serialized("nav_msgs/msg/Path", cdr.encode_path(t, t + 4 * s, pts))))
    goal = PoseStamped()
    goal.header.frame_id = "odom"
    goal.pose.position.x, goal.pose.position.y = world.goal
    msgs.append((topics.GOAL_POSE, 0, recorder.serialized(goal)))
    msgs.sort(key=lambda m: m[1])
    bag.write_bag(path, [(topic, stamp, m) for topic, stamp, m in msgs])
    # the custom data legged-nav run gives its bags (the world)
    custom = report.bag_custom_data(world, 0.2)
    copy = path.parent / (path.name + "_world")
    bag.copy_bag(path, copy, custom_data=custom)
    return copy, world


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """The synthetic bag and `legged-nav report BAG --out DIR --no-plots --video` of it."""
    folder = tmp_path_factory.mktemp("video")
    path, world = _synthetic_bag(folder / "bag")
    out = folder / "out"
    assert cli.main(["report", str(path), "--out", str(out), "--no-plots", "--video"]) == 0
    return path, world, out


def test_the_mp4_has_a_frame_per_25th_of_a_second_and_decodes(rendered):
    _, _, out = rendered
    mp4 = out / "run.mp4"
    assert mp4.stat().st_size > 20_000
    meta = iio.immeta(mp4, plugin="FFMPEG")
    assert meta["codec"] == "h264" and meta["fps"] == render.FPS and meta["size"] == render.SIZE
    frames = list(iio.imiter(mp4, plugin="FFMPEG"))
    assert len(frames) == math.floor(DURATION * render.FPS) + 1 == 51
    assert frames[0].shape == (render.SIZE[1], render.SIZE[0], 3)
    first, last = (f.astype(float) for f in (frames[0], frames[-1]))
    assert first.std() > 10 and np.abs(first - last).mean() > 1.0      # a picture, and the robot moved


def test_the_png_shows_the_goal_the_plan_and_the_trail(rendered):
    _, _, out = rendered
    image = np.asarray(Image.open(out / "run.png").convert("RGB"))
    assert image.shape == (render.SIZE[1], render.SIZE[0], 3)
    assert _pixels(image, render.PLAN_RGBA) > 500
    assert _pixels(image, render.GOAL_RGBA) > 100
    assert _pixels(image, render.TRAIL_RGBA) > 50


def test_the_colours_come_from_the_drawn_goal_and_plan(rendered):
    """The same scene drawn without plans, goals and trail has none of their colours (so the
    counts above are the decorations, not the robot, the floor or an obstacle)."""
    path, world, _ = rendered
    track = video.bag_track(path, world=world).track
    bare = render.RunTrack(track.base_t, track.base_pos, track.base_quat, track.joint_t, track.joint_names,
                           track.joint_pos, plans=[], goals=[])
    drawer = render.RunRenderer(bare, video.scenery_of(world))
    try:
        assert drawer.robot == "meshes", drawer.note
        image = drawer.frame(1.0)
    finally:
        drawer.close()
    for colour in (render.PLAN_RGBA, render.GOAL_RGBA, render.TRAIL_RGBA):
        assert _pixels(image, colour) == 0, colour


def test_the_gif_is_a_small_preview(rendered):
    _, _, out = rendered
    gif = Image.open(out / "run.gif")
    step = render.gif_step(51, render.FPS)
    assert gif.n_frames == math.ceil(51 / step)
    assert gif.size == (int(render.SIZE[0] * render.GIF_SCALE), int(render.SIZE[1] * render.GIF_SCALE))
    assert gif.info["duration"] == round(1000 * step / render.FPS / render.GIF_SPEED)
    assert (out / "run.gif").stat().st_size < 600_000
    # a run of any length: at most GIF_MAX_FRAMES frames (30 s at 25 fps: 126 of 751)
    assert math.ceil(751 / render.gif_step(751, render.FPS)) <= render.GIF_MAX_FRAMES


def test_the_track_of_the_reference_bag():
    """A bag without /ground_truth/odom (the reference run): the base from /odom, said so."""
    made = video.bag_track(REFERENCE)
    assert made.base_topic == topics.ODOM
    track = made.track
    assert track.joint_names == robot.JOINT_NAMES and track.joint_pos.shape == (len(track.joint_t), 12)
    assert len(track.plans) > 10 and all(p.shape[1] == 2 for _, p in track.plans)
    assert len(track.frame_times()) == math.floor((track.base_t[-1] - track.base_t[0]) * 25 + 1e-6) + 1
    assert track.goals and track.goals[-1][1] == (2.5, 0.0)


def test_the_camera_keeps_the_whole_scene_in_view(rendered):
    path, world, _ = rendered
    track = video.bag_track(path, world=world).track
    scenery = video.scenery_of(world)
    points = render.scene_points(track, scenery, 0.8)
    cam = render.fit_camera(points, 90.0, render.OVERVIEW_ELEVATION, render.FOVY, 16 / 9)
    px = render.project(cam, points, render.FOVY, render.SIZE)
    assert np.all(px[:, 0] >= 0) and np.all(px[:, 0] <= render.SIZE[0])
    assert np.all(px[:, 1] >= 0) and np.all(px[:, 1] <= render.SIZE[1])
    # and fills it: the points span most of the width
    assert np.ptp(px[:, 0]) > 0.6 * render.SIZE[0]


def test_the_stand_video(tmp_path):
    options = bringup.RunOptions(scenario="", out=tmp_path, video=True, quiet=True)
    summary = bringup.run_stand(options, 0.4)
    assert [p.split("/")[-1] for p in summary["outputs"]] == ["stand.mp4", "stand.gif", "stand.png"]
    frames = list(iio.imiter(tmp_path / "stand.mp4", plugin="FFMPEG"))
    assert len(frames) >= 10 and frames[-1].std() > 10


def test_no_bag_no_video(tmp_path):
    options = bringup.RunOptions(scenario="paper_two_obstacles", out=tmp_path, video=True, record=False)
    said = []
    result = bringup._video(options, tmp_path / "bag", None, said.append)
    assert result == {"files": [], "note": "no bag (--no-bag)"} and "--no-bag" in said[0]
