"""The video of a run, made from its bag after the run (no rclpy; ``legged-nav run --video``,
``legged-nav report --video``).

:func:`bag_track` reads what the video shows from a bag with :mod:`legged_density_planner.stack.bag`'s
readers: the robot's true base pose (``/ground_truth/odom``; ``/odom`` in a bag without it, which
is then the estimate, and the result says so), the joint positions (``/joint_states``), the plans
(``/plan``) and the goals (``/goal_pose``; the world's goal when the bag has none). The world
(obstacles, robot radius, start, goal) is the bag's (``report.bag_world``) or the one given.
:func:`write_video` hands them to :func:`mujoco_bridge.render.render_run`, which writes
``run.mp4``, ``run.gif`` and ``run.png`` (that module says how they are drawn).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from legged_density_planner.common.scenario import Scenario
from legged_density_planner.ros import cdr, layout, topics
from legged_density_planner.stack import bag, report
from mujoco_bridge import render

VIDEO_TOPICS = (topics.GROUND_TRUTH_ODOM, topics.ODOM, topics.JOINT_STATES, topics.PLAN, topics.GOAL_POSE)
RAW = (topics.GROUND_TRUTH_ODOM, topics.ODOM, topics.JOINT_STATES, topics.PLAN)


class VideoError(ValueError):
    """A bag a video cannot be made of (the message says what is missing)."""


@dataclass
class BagTrack:
    track: render.RunTrack
    base_topic: str          # the topic the base pose came from


def bag_track(path, messages: dict | None = None, world: Scenario | None = None) -> BagTrack:
    """The :class:`mujoco_bridge.render.RunTrack` of a bag (``messages``: a ``bag.read_bag``
    dict of :data:`VIDEO_TOPICS`, the raw ones in :data:`RAW` as CDR bytes)."""
    messages = messages if messages is not None else bag.read_bag(path, VIDEO_TOPICS, raw_topics=RAW)
    base_topic = topics.GROUND_TRUTH_ODOM if messages.get(topics.GROUND_TRUTH_ODOM) else topics.ODOM
    odom = [cdr.decode_odometry(raw) for _, raw in messages.get(base_topic, [])]
    if not odom:
        raise VideoError(f"{path}: no {topics.GROUND_TRUTH_ODOM} or {topics.ODOM} messages: no motion to draw")
    order = np.argsort([o.stamp for o in odom], kind="stable")
    odom = [odom[i] for i in order]
    joints = [cdr.decode_joint_state(raw) for _, raw in messages.get(topics.JOINT_STATES, [])]
    joints.sort(key=lambda j: j.stamp)
    names = joints[0].name if joints else ()
    joint_t, rows = [], []
    for j in joints:
        if j.name == names:
            rows.append(j.position)
        else:                   # another order (or set) of names: by name, as the first message names them
            value = dict(zip(j.name, j.position))
            if not all(n in value for n in names):
                continue        # a message without some joint: the one before it holds
            rows.append(np.array([value[n] for n in names]))
        joint_t.append(j.stamp)
    plans = [(t, pts) for t, pts in bag.planned_paths(messages)]
    plans.sort(key=lambda p: p[0])
    goals = []
    for stamp, msg in messages.get(topics.GOAL_POSE, []):
        p = msg.pose.position
        goals.append((layout.from_time(msg.header.stamp) if msg.header.stamp.sec or msg.header.stamp.nanosec
                      else stamp * 1e-9, (float(p.x), float(p.y))))
    if not goals and world is not None:
        goals = [(odom[0].stamp, tuple(map(float, world.goal)))]
    goals.sort(key=lambda g: g[0])
    track = render.RunTrack(base_t=[o.stamp for o in odom], base_pos=[o.position for o in odom],
                            base_quat=[o.orientation for o in odom], joint_t=joint_t, joint_names=names,
                            joint_pos=np.array(rows, float).reshape(len(rows), len(names)),
                            plans=plans, goals=goals)
    return BagTrack(track, base_topic)


def scenery_of(world: Scenario | None, goal_tolerance: float = report.DEFAULT_GOAL_TOLERANCE) -> render.Scenery:
    if world is None:
        return render.Scenery(goal_tolerance=goal_tolerance)
    return render.Scenery(obstacles=tuple(world.obstacles), robot_radius=float(world.robot_radius),
                          goal_tolerance=goal_tolerance, start=(world.start.x, world.start.y))


def write_video(path, out_dir, *, world: Scenario | None = None, scenario=None, stem: str = "run",
                fps: float = render.FPS, goal_tolerance: float = report.DEFAULT_GOAL_TOLERANCE,
                use_meshes: bool = True, log=None, **render_options) -> render.RenderResult:
    """Render the bag at ``path`` into ``out_dir``/``stem``.{mp4,gif,png}. ``world``: the run's
    Scenario (else ``scenario``, a name or path, else the bag's own world: ``report.bag_world``)."""
    if world is None:
        try:
            world, _, _ = report.bag_world(path, scenario=scenario)
        except report.ReportError:
            world = None        # no world in the bag: the robot, its plans and goals alone
    messages = bag.read_bag(path, VIDEO_TOPICS, raw_topics=RAW)
    made = bag_track(path, messages, world)
    if made.base_topic != topics.GROUND_TRUTH_ODOM and log is not None:
        log(f"video: the bag has no {topics.GROUND_TRUTH_ODOM}: the base drawn where {topics.ODOM} (the estimate) puts it")
    result = render.render_run(made.track, out_dir, scenery_of(world, goal_tolerance), stem=stem, fps=fps,
                               use_meshes=use_meshes, log=log, **render_options)
    if log is not None:
        per_frame = 1000 * result.wall_s / max(result.frames, 1)
        log(f"video: {result.frames} frames ({result.frames / result.fps:.1f} s at {result.fps:g} fps, robot in "
            f"{result.robot}) in {result.wall_s:.1f} s ({per_frame:.0f} ms a frame): "
            + ", ".join(f"{Path(f).name} {Path(f).stat().st_size / 1e6:.2f} MB" for f in result.files))
    return result
