"""A run's report from its bag alone: the metrics a bag determines and the three plots (no rclpy).

``legged-nav report BAG --out DIR`` and ``legged-nav run`` (after a live run) both come
here: :func:`write_report` writes ``DIR/summary.json`` (or the file named by
``summary_name``) and the plots of :mod:`legged_density_planner.stack.plots`.

**The world of a bag.** The bags ``legged-nav run`` writes carry their scenario as YAML
in the rosbag2 metadata's ``custom_data`` (:data:`SCENARIO_KEY`) and the planner's alpha
(:data:`ALPHA_KEY`). A bag without them (recorded by ``bag_recorder_node`` beside nodes
started by hand) still holds the latched ``/planner/markers``: the physical, inflated
and sensing discs and the goal sphere, from which :func:`world_from_markers` rebuilds
the obstacles (robot radius = inflated - physical radius); the goal is the last
``/goal_pose`` and the start the first ``/odom``. ``--scenario`` overrides both.

**Metrics** (:func:`bag_metrics`), each from recorded messages only. "The base" is the
robot's true motion, ``/ground_truth/odom`` (``/odom`` in a bag without it); ``/odom`` is
what the stack used (the state estimate):

* ``final_distance_m``: planar distance of the last ``/odom`` to the goal; ``reached_goal``:
  at most ``goal_tolerance`` and not fallen;
* ``min_clearance_m``: min over every ``/odom`` of ||p - c_k|| - physical radius_k;
* ``fell``: a base height under :data:`FALL_HEIGHT` unless the bridge's damping mode laid the
  robot down (``damped_down`` on ``/bridge/status``: lying, not fallen, as the supervisor
  rules), or a fall on ``/bridge/status``;
* ``tracking_rms_m``: sqrt(mean ||p(t) - r(t)||^2) over the ``/odom`` messages after the first
  ``/plan``, r the newest ``/body_reference`` (stamp <= t) sampled at t, as the live supervisor does;
* the bridge's counters (obstacle contact steps, clipped steps, command timeouts,
  catch-up, dropped and held ticks) from its last ``/bridge/status`` (cumulative, sent at
  2 Hz of wall time: a bag that ends between two can miss the last half second's);
* the stages' update times (median, p95, p99, max) from their last status messages, and the
  planner's ``stop_reason`` (empty while it plans) from its last status;
* ``max_base_speed_m_s``: the base's highest planar speed averaged over :data:`SPEED_WINDOW_S`
  (a trot's speed swings within a stride; :func:`max_window_speed`), None for a shorter run;
* ``sim_time_s`` (last ``/odom`` stamp) and the message count of every topic;
* ``estimation``: /odom against /ground_truth/odom at equal stamps (:func:`estimation_errors`),
  or None when /odom is the truth.

What a bag cannot know (wall time, CPU, the real-time factor of the whole run) is left to
the live run's summary.
"""

from __future__ import annotations

import collections
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from legged_density_planner.common.interfaces import CircularObstacle
from legged_density_planner.common.rotations import quat_to_matrix, quat_xyzw_to_rpy, yaw_of_quat
from legged_density_planner.common.scenario import Pose2D, Scenario, load_scenario, parse_scenario
from legged_density_planner.ros import cdr, layout, topics
from legged_density_planner.stack import bag, plots as _plots

ADD, CYLINDER = 0, 3         # visualization_msgs/Marker action and type
SCENARIO_KEY = "legged_nav.scenario"
ALPHA_KEY = "legged_nav.alpha"
FALL_HEIGHT = 0.12          # m: a base below this has fallen (the live supervisor's rule too)


def bridge_laid_down(bridge_status: dict) -> bool:
    """Whether the bridge's status values say its damping mode laid the robot down, upright
    (its commands stopped): low, not fallen (the live supervisor's rule too)."""
    return (layout.status_number(bridge_status.get("damped_down")) or 0) > 0
DEFAULT_GOAL_TOLERANCE = 0.25
SPEED_WINDOW_S = 0.5        # s: max_base_speed_m_s is over this window (about one trot cycle, 0.48 s)
STATUS_TIMINGS = (("planner_ms", topics.PLANNER_STATUS), ("mpc_ms", topics.MPC_STATUS),
                  ("wbc_ms", topics.WBC_STATUS))
BRIDGE_COUNTERS = ("obstacle_contact_steps", "clipped_steps", "command_timeouts", "max_catch_up_ticks",
                   "dropped_ticks", "dropped_ticks_after_1s", "held_ticks", "falls")
REPORT_TOPICS = (topics.ODOM, topics.GROUND_TRUTH_ODOM, topics.GOAL_POSE, topics.PLAN, topics.BODY_REFERENCE, topics.PLANNER_MARKERS,
                 topics.BRIDGE_STATUS) + tuple(t for _, t in STATUS_TIMINGS)


class ReportError(ValueError):
    """A bag that cannot be reported on; the message says which part is missing."""


# ---- the world --------------------------------------------------------------------------
def scenario_to_dict(scenario: Scenario) -> dict:
    """The scenario as the mapping of its YAML file (``common.scenario.parse_scenario`` reads it back)."""
    return {"name": scenario.name, "description": scenario.description,
            "start": {"x": scenario.start.x, "y": scenario.start.y, "yaw": scenario.start.yaw},
            "goal": {"x": scenario.goal[0], "y": scenario.goal[1]},
            "obstacles": [{"center": list(o.center), "radius": o.physical_radius,
                           "sensing_radius": o.sensing_radius} for o in scenario.obstacles],
            "robot_radius": scenario.robot_radius, "max_sim_time": scenario.max_sim_time,
            **({"max_speed": scenario.max_speed} if scenario.max_speed is not None else {})}


def bag_custom_data(scenario: Scenario, alpha: float) -> dict[str, str]:
    """The ``custom_data`` entries a run's bag carries so that it can be reported on alone."""
    return {SCENARIO_KEY: yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False), ALPHA_KEY: repr(float(alpha))}


def world_from_markers(msg, source: str = "/planner/markers") -> tuple[list[CircularObstacle], float]:
    """The planner's obstacles (physical radius; sensing radius in the scenario's sense,
    i.e. before inflation) and the robot radius from one ``/planner/markers`` message
    (namespaces ``physical``, ``inflated``, ``sensing``: one cylinder per disc, diameter
    in scale.x, in the same order; the DELETEALL before them is not a disc)."""
    discs: dict[str, list] = {"physical": [], "inflated": [], "sensing": []}
    for m in msg.markers:
        if m.ns in discs and m.action == ADD and m.type == CYLINDER:
            discs[m.ns].append((m.pose.position.x, m.pose.position.y, 0.5 * m.scale.x))
    n = len(discs["physical"])
    if not (len(discs["inflated"]) == len(discs["sensing"]) == n):
        raise ReportError(f"{source}: {n} physical, {len(discs['inflated'])} inflated and "
                          f"{len(discs['sensing'])} sensing discs (one of each per obstacle expected)")
    robot_radius = discs["inflated"][0][2] - discs["physical"][0][2] if n else 0.0
    obstacles = [CircularObstacle(center=(x, y), radius=r, sensing_radius=s - robot_radius)
                 for (x, y, r), (_, _, s) in zip(discs["physical"], discs["sensing"])]
    return obstacles, max(0.0, robot_radius)


def bag_world(path, messages=None, scenario=None) -> tuple[Scenario, float | None, str]:
    """(scenario, planner alpha or None, where they came from) of a bag: ``scenario`` (a
    Scenario, a name or a path) if given, else the bag's custom data, else its markers."""
    info = bag.bag_info(path)
    alpha = info.custom_data.get(ALPHA_KEY)
    alpha = float(alpha) if alpha not in (None, "") else None
    if scenario is not None:
        world = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        return world, alpha, f"scenario {world.source}"
    if SCENARIO_KEY in info.custom_data:
        world = parse_scenario(yaml.safe_load(info.custom_data[SCENARIO_KEY]), f"{path} custom_data {SCENARIO_KEY}")
        return world, alpha, "bag custom_data"
    messages = messages if messages is not None else bag.read_bag(path, REPORT_TOPICS)
    markers, goals, odom = (messages.get(t, []) for t in (topics.PLANNER_MARKERS, topics.GOAL_POSE, topics.ODOM))
    name = lambda topic: bag.resolve_in(info, topic)   # noqa: E731 - the bag's name of a topic
    if not markers or not odom:
        raise ReportError(f"{path}: no scenario in its custom data and no {name(topics.PLANNER_MARKERS)} and "
                          f"{name(topics.ODOM)} "
                          "to rebuild the world from: give --scenario")
    obstacles, robot_radius = world_from_markers(markers[-1][1])
    if goals:
        p = goals[-1][1].pose.position
        goal = (p.x, p.y)
    else:
        goal = next((m.pose.position.x, m.pose.position.y) for m in markers[-1][1].markers if m.ns == "goal")
    pos, quat, _, _ = layout.odometry_arrays(odom[0][1])
    start = Pose2D(float(pos[0]), float(pos[1]), yaw_of_quat(quat))
    world = Scenario(name=Path(path).name, start=start, goal=tuple(map(float, goal)), obstacles=tuple(obstacles),
                     robot_radius=robot_radius, max_sim_time=math.inf, source=f"{path} {name(topics.PLANNER_MARKERS)}")
    return world, alpha, f"{name(topics.PLANNER_MARKERS)} and {name(topics.GOAL_POSE)}"


# ---- metrics ----------------------------------------------------------------------------
def _last_status(messages, topic) -> dict[str, str]:
    entries = messages.get(topic, [])
    if not entries:
        return {}
    msg = entries[-1][1]
    return layout.status_values(msg) if msg.status else {}


def tracking_rms(odom, references, plans) -> float | None:
    """sqrt(mean ||p - r||^2) over the /odom after the first /plan; r: the newest
    /body_reference (by stamp) sampled at the odom's stamp."""
    if not plans or not references:
        return None
    first_plan = bag.path_data(plans[0][1]).stamp
    refs = []
    for stamp, msg in references:
        try:
            refs.append((stamp, bag.base_reference_of(msg)))
        except ValueError:
            continue
    stamps = np.array([s for s, _ in refs], np.int64)
    total, n = 0.0, 0
    for stamp, msg in odom:
        t = layout.from_time(msg.header.stamp)
        k = int(np.searchsorted(stamps, stamp, side="right")) - 1
        if t < first_plan or k < 0:
            continue
        pos, _, _, _ = layout.odometry_arrays(msg)
        ref_pos, _, _, _ = refs[k][1].sample(t)
        total += float(np.sum((pos[:2] - ref_pos[:2]) ** 2))
        n += 1
    return round(math.sqrt(total / n), 4) if n else None


class WindowSpeed:
    """The highest planar speed averaged over ``window`` s, sample by sample (the live supervisor
    and a bag's report both feed it): at each sample j, |xy(j) - xy(i)| / (t(j) - t(i)) with i the
    latest earlier sample at least ``window`` before it. Keeps only the samples of the last window."""

    def __init__(self, window: float = SPEED_WINDOW_S):
        self.window = window
        self.samples = collections.deque()      # (t, x, y), the oldest at least window before the newest
        self.max = None                         # None until the samples span the window

    def add(self, t: float, x: float, y: float) -> None:
        samples = self.samples
        samples.append((t, x, y))
        while len(samples) > 1 and t - samples[1][0] >= self.window:
            samples.popleft()
        t0, x0, y0 = samples[0]
        if t - t0 >= self.window:
            speed = math.hypot(x - x0, y - y0) / (t - t0)
            self.max = speed if self.max is None else max(self.max, speed)


def max_window_speed(times, xy, window: float = SPEED_WINDOW_S) -> float | None:
    """:class:`WindowSpeed` over these samples; None when they span less than ``window``."""
    speed = WindowSpeed(window)
    for t, (x, y) in zip(np.asarray(times, float), np.asarray(xy, float).reshape(-1, 2)):
        speed.add(float(t), float(x), float(y))
    return speed.max


def odom_sample(msg) -> tuple:
    """(stamp, position (3,), quaternion (4,), world velocity (3,)) of an Odometry message
    (rclpy's or rosbags'), or of its arrays read from the bytes (``cdr.OdometryData``)."""
    if isinstance(msg, cdr.OdometryData):
        stamp, pos, quat, v_body = msg.stamp, msg.position, msg.orientation, msg.linear
    else:
        pos, quat, v_body, _ = layout.odometry_arrays(msg)
        stamp = layout.from_time(msg.header.stamp)
    return stamp, pos, quat, quat_to_matrix(quat) @ v_body


def estimation_errors(pairs) -> dict | None:
    """The estimate against the truth over ``pairs`` of (truth, estimate) samples of one stamp,
    each (position (3,), quaternion (4,), world velocity (3,)): horizontal position error
    (rms and at the last pair), velocity error norm (rms), height error (rms), and tilt error
    sqrt(d_roll^2 + d_pitch^2) (rms, degrees). None without pairs."""
    if not pairs:
        return None
    truth = [np.array([p[k] for p, _ in pairs]) for k in range(3)]
    est = [np.array([e[k] for _, e in pairs]) for k in range(3)]
    dp = est[0] - truth[0]
    horizontal = np.hypot(dp[:, 0], dp[:, 1])
    rpy = lambda quats: np.array([quat_xyzw_to_rpy(q)[:2] for q in quats])  # noqa: E731
    tilt = np.degrees(np.linalg.norm(rpy(est[1]) - rpy(truth[1]), axis=1))
    rms = lambda v: round(float(np.sqrt(np.mean(np.square(v)))), 5)  # noqa: E731
    return {"position_error_m": {"rms": rms(horizontal), "final": round(float(horizontal[-1]), 5)},
            "velocity_error_m_s": {"rms": rms(np.linalg.norm(est[2] - truth[2], axis=1))},
            "height_error_m": {"rms": rms(dp[:, 2])},
            "tilt_error_deg": {"rms": rms(tilt)},
            "samples": len(pairs)}


def bag_estimation(messages) -> dict | None:
    """estimation_errors of the bag's /odom against its /ground_truth/odom, matched by stamp
    (None when the bag has no ground truth, or /odom is the truth itself)."""
    truth = {s[0]: s[1:] for s in (odom_sample(m) for _, m in messages.get(topics.GROUND_TRUTH_ODOM, []))}
    pairs = []
    for _, msg in messages.get(topics.ODOM, []):
        stamp, *estimate = odom_sample(msg)
        if stamp in truth:
            pairs.append((truth[stamp], estimate))
    if pairs and all(np.array_equal(t[0], e[0]) and np.array_equal(t[2], e[2]) for t, e in pairs):
        return None     # ground truth on /odom: nothing was estimated
    return estimation_errors(pairs)


def bag_metrics(path, world: Scenario, messages=None, goal_tolerance: float = DEFAULT_GOAL_TOLERANCE) -> dict:
    """The summary metrics this bag determines (see the module docstring): of the robot's
    true motion (/ground_truth/odom; /odom in a bag that has no ground truth), and of the
    estimate against it."""
    messages = messages if messages is not None else bag.read_bag(path, REPORT_TOPICS)
    odom = messages.get(topics.GROUND_TRUTH_ODOM) or messages.get(topics.ODOM, [])
    if not odom:
        raise ReportError(f"{path}: no {bag.resolve_in(bag.bag_info(path), topics.ODOM)} messages: nothing to report")
    goal = world.goal
    goals = messages.get(topics.GOAL_POSE, [])
    if goals:
        p = goals[-1][1].pose.position
        goal = (float(p.x), float(p.y))
    pos = np.array([layout.odometry_arrays(m)[0] for _, m in odom], float)
    final = math.hypot(pos[-1, 0] - goal[0], pos[-1, 1] - goal[1])
    speed = max_window_speed([layout.from_time(m.header.stamp) for _, m in odom], pos[:, :2])
    clearance = math.inf
    for o in world.obstacles:
        d = np.hypot(pos[:, 0] - o.center[0], pos[:, 1] - o.center[1]) - o.physical_radius
        clearance = min(clearance, float(d.min()))
    bridge = _last_status(messages, topics.BRIDGE_STATUS)
    counters = {k: int(layout.status_number(bridge.get(k)) or 0) for k in BRIDGE_COUNTERS}
    fell = bool((pos[:, 2].min() < FALL_HEIGHT and not bridge_laid_down(bridge))
                or counters.pop("falls") > 0 or bridge.get("fallen") == "True")
    timings = {key: layout.timings_from_status(_last_status(messages, topic)) for key, topic in STATUS_TIMINGS}
    counts = {t: n for t, (_, n) in sorted(bag.bag_topics(path).items())}
    return {
        "scenario": world.name,
        "reached_goal": bool(final <= goal_tolerance and not fell),
        "final_distance_m": round(final, 4),
        "goal": list(goal),
        "min_clearance_m": round(clearance, 4) if math.isfinite(clearance) else None,
        "obstacle_contacts": counters.pop("obstacle_contact_steps"),
        **counters,
        "fell": fell,
        "sim_time_s": round(layout.from_time(odom[-1][1].header.stamp), 3),
        "max_base_speed_m_s": round(speed, 4) if speed is not None else None,
        "tracking_rms_m": tracking_rms(odom, messages.get(topics.BODY_REFERENCE, []), messages.get(topics.PLAN, [])),
        "timings": timings,
        "planner_stop_reason": _last_status(messages, topics.PLANNER_STATUS).get("stop_reason", ""),
        "estimation": bag_estimation(messages),
        "message_counts": counts,
        "namespace": bag.bag_namespace(bag.bag_info(path)),
    }


def plot_bag(path, world: Scenario, out_dir, alpha: float | None, messages=None,
             skipped: list | None = None) -> tuple[list[str], list[str]]:
    """The three plots of the bag at ``path`` into ``out_dir`` (``plots.plot_run``), and the
    messages left out of them because they could not be decoded (after ``skipped``, those the
    caller's read of ``messages`` left out): what ``legged-nav report`` and a run both write."""
    run = bag.load_run(path, messages, skipped)
    return [str(p) for p in _plots.plot_run(run, world, out_dir, alpha=alpha)], list(run.skipped)


def skipped_line(skipped) -> str:
    """The one line that says what :func:`plot_bag` left out ("" for nothing)."""
    if not skipped:
        return ""
    return (f"the plots left out {len(skipped)} message(s) that could not be decoded, "
            f"the first: {skipped[0]}")


def write_report(path, out_dir, *, scenario=None, alpha: float | None = None,
                 goal_tolerance: float = DEFAULT_GOAL_TOLERANCE, summary_name: str | None = "summary.json",
                 plots: bool = True) -> dict:
    """Metrics and plots of the bag at ``path`` into ``out_dir``; returns the report
    (``plots``: the files written, none with ``plots=False``). ``summary_name=None`` writes no
    summary file (the live run writes its own, which holds these metrics and the ones a bag
    cannot know)."""
    skipped = []        # messages that cannot be decoded: left out of the metrics and the plots, named
    messages = bag.read_bag(path, tuple(dict.fromkeys(REPORT_TOPICS + bag.RUN_TOPICS)),   # one read for both
                            raw_topics=(topics.PLAN, topics.BODY_REFERENCE),   # the metrics read the rest
                            skipped=skipped)
    world, bag_alpha, source = bag_world(path, messages, scenario)
    report = bag_metrics(path, world, messages, goal_tolerance)
    report["world_from"] = source
    report["bag"] = str(path)
    alpha = alpha if alpha is not None else bag_alpha
    if world.max_sim_time == math.inf:   # rebuilt from markers: plotted as it is
        world = replace(world, max_sim_time=report["sim_time_s"])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report["plots"], report["skipped_messages"] = plot_bag(path, world, out, alpha, messages, skipped) \
        if plots else ([], skipped)
    if summary_name:
        (out / summary_name).write_text(json.dumps(report, indent=2) + "\n")
    return report
