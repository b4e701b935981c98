"""plot_run on a small synthetic bag of the paper's two-obstacle scenario (written offline
with bag.write_bag from the stack's own encoders), the arrays load_run gets from it, and
the report (metrics and plots, stack.report) in a process where rclpy cannot be imported."""

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message
import pytest
from nav_msgs.msg import Path as PathMsg

from legged_density_planner.stack import bag, plots, recorder
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.planning.density import DensityField
from legged_density_planner.planning.planner import plan_path
from legged_density_planner.planning.planner_node import DensityPlannerNode
from legged_density_planner.common.scenario import load_scenario

SCENARIO = "paper_two_obstacles"
NS = 1_000_000_000


def _synthetic_messages(duration=6.0):
    """A base that follows the first density plan at its flow timing, 20 Hz state, MPC
    solutions and body references at 10 Hz, /plan at 1 Hz (the planner node's encoder)."""
    from legged_density_planner.common.interfaces import MpcOutput
    from legged_density_planner.common.interfaces import BaseReference

    scenario = load_scenario(SCENARIO)
    field = DensityField(scenario.goal, scenario.planning_obstacles(), alpha=plots.default_alpha())
    plan = plan_path(field, (scenario.start.x, scenario.start.y))
    assert plan.reached_goal

    def along(t):
        x = np.interp(t, plan.times, plan.points[:, 0])
        y = np.interp(t, plan.times, plan.points[:, 1])
        return x, y

    msgs = []
    trot = lambda t, leg: (np.sin(2 * np.pi * t / 0.48 + (leg in (1, 2)) * np.pi) > 0)
    for k in range(int(duration * 20) + 1):
        t = k / 20
        x, y = along(t)
        yaw = 0.3 * np.sin(t)
        msgs.append((topics.ODOM, round(t * NS), ros_codec.odometry(
            t, [x + 0.02 * np.sin(5 * t), y, 0.27], [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)],
            [0.5, 0, 0], [0, 0, 0.3 * np.cos(t)])))
        contact = np.array([trot(t, leg) for leg in range(4)])
        force = np.zeros((4, 3))
        force[contact] = [5 * np.cos(t), -3 * np.sin(t), 64.0]
        msgs.append((topics.FOOT_CONTACTS, round(t * NS), ros_codec.foot_contacts(t, contact, force)))
    n = 17
    for k in range(int(duration * 10) + 1):
        t = k / 10
        contacts = np.array([[trot(t + i * 0.03, leg) for leg in range(4)] for i in range(n)])
        forces = np.zeros((n, 12))
        for leg in range(4):
            forces[:, 3 * leg:3 * leg + 3] = np.where(contacts[:, leg:leg + 1],
                                                      [[6 * np.cos(t), -4 * np.sin(t) + leg, 60.0 + leg]], 0.0)
        out = MpcOutput(t0=t, dt=0.03, forces=forces, contacts=contacts, states=np.zeros((n + 1, 12)),
                        swing=(None,) * 4, stance_now=contacts[0], gait="trot", ok=True, status="",
                        timings_ms={})
        msgs.append((topics.MPC_SOLUTION, round(t * NS), ros_codec.mpc_solution(out, t + 0.03)))
        times = t + 0.1 * np.arange(5)
        xy = np.array([along(s) for s in times])
        ref = BaseReference(times=times, pos=np.column_stack([xy, np.full(5, 0.27)]), yaw=np.zeros(5),
                            vel=np.zeros((5, 3)), yaw_rate=np.zeros(5))
        msgs.append((topics.BODY_REFERENCE, round(t * NS), ros_codec.base_reference_msg(ref)))
    for k in range(int(duration) + 1):
        start = along(float(k))
        replan = plan_path(field, start) if k else plan
        msgs.append((topics.PLAN, k * NS, deserialize_message(DensityPlannerNode.path_bytes(float(k), replan),
                                                              PathMsg)))
    msgs.append((topics.PLAN, (int(duration) + 1) * NS, PathMsg()))     # an empty plan is skipped
    msgs.sort(key=lambda m: m[1])
    return msgs, plan


def _write(path, msgs, **kwargs):
    """bag.write_bag of (topic, stamp, rclpy message) rows."""
    return bag.write_bag(path, [(topic, stamp, recorder.serialized(m)) for topic, stamp, m in msgs], **kwargs)


@pytest.fixture(scope="module")
def synthetic_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("plots") / "bag"
    msgs, plan = _synthetic_messages()
    _write(path, msgs)
    return path, msgs, plan


def test_load_run_reads_the_synthetic_bag(synthetic_bag):
    path, msgs, plan = synthetic_bag
    run = bag.load_run(path)
    assert run.base.t.shape == (121,) and run.base.t[-1] == pytest.approx(6.0)
    assert run.base.z == pytest.approx(np.full(121, 0.27))
    assert run.base.yaw == pytest.approx(0.3 * np.sin(run.base.t), abs=1e-12)
    assert run.measured_forces.force.shape == (121, 4, 3)
    assert run.mpc_forces.t == pytest.approx(np.arange(61) / 10)
    first = next(m for topic, _, m in msgs if topic == topics.MPC_SOLUTION)
    out, _ = ros_codec.mpc_output(first)
    np.testing.assert_array_equal(run.mpc_forces.force[0], out.forces[0].reshape(4, 3))
    assert run.reference.t == pytest.approx(np.arange(61) / 10)
    assert len(run.plans) == 8
    t0, points, stamps = run.plans[0]
    assert t0 == 0.0 and points == pytest.approx(plan.points) and stamps == pytest.approx(plan.times)
    assert len(run.plans[-1][1]) == 0
    assert plots._first_plan(run)[0] == 0.0


def test_plot_run_writes_the_three_figures(synthetic_bag, tmp_path):
    path, _, _ = synthetic_bag
    files = plots.plot_run(path, SCENARIO, tmp_path / "out")
    assert [f.name for f in files] == list(plots.FILES)
    for f in files:
        assert f.is_file() and f.stat().st_size > 30_000, f
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_grf_zooms_on_two_gait_cycles_beside_the_whole_run(synthetic_bag):
    """grf.png: per leg the whole run and a zoom of two gait cycles (the synthetic trot's 0.48 s,
    found from the touchdowns), and the legend clear of the title and of every axes."""
    path, _, _ = synthetic_bag
    run = bag.load_run(path)
    fig, axes, (t0, t1, period) = plots.grf_plot(run)
    try:
        assert period == pytest.approx(0.48, abs=0.03)
        assert t1 - t0 == pytest.approx(2 * period) and 0.0 <= t0 < t1 <= 6.0
        assert len(axes["whole"]) == 4 and [len(row) for row in axes["zoom"]] == [3, 3, 3, 3]
        for ax in axes["whole"]:
            assert ax.get_xlim() == pytest.approx((0.0, 6.0))
        for row in axes["zoom"]:
            for ax in row:
                assert ax.get_xlim() == pytest.approx((t0, t1))
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        (legend,) = fig.legends
        box = legend.get_window_extent(renderer)
        title = fig._suptitle.get_window_extent(renderer)
        assert not box.overlaps(title), (box, title)
        for ax in fig.axes:
            assert not box.overlaps(ax.get_tightbbox(renderer)), ax.get_gid()
            assert not ax.get_tightbbox(renderer).overlaps(title), ax.get_gid()
        assert box.y1 < min(ax.get_tightbbox(renderer).y0 for ax in fig.axes)     # under the axes
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def test_plot_run_with_a_standing_run_only(tmp_path):
    """No planner, no MPC (the stand demo): the figures are still written, saying what is missing."""
    scenario = load_scenario(SCENARIO)
    msgs = []
    for k in range(50):
        t = k * 0.02
        msgs.append((topics.ODOM, round(t * NS), ros_codec.odometry(t, [0, 0, 0.27], [0, 0, 0, 1],
                                                                          [0, 0, 0], [0, 0, 0])))
        msgs.append((topics.FOOT_CONTACTS, round(t * NS),
                     ros_codec.foot_contacts(t, [True] * 4, np.tile([0.0, 0.0, 32.0], (4, 1)))))
    _write(tmp_path / "bag", msgs, storage="sqlite3")
    files = plots.plot_run(bag.load_run(tmp_path / "bag"), scenario, tmp_path / "out", alpha=0.5)
    assert all(f.stat().st_size > 10_000 for f in files)


# Run in a fresh interpreter: any import of rclpy, of rclpy's C extension or of a ROS
# message package (what a machine without a ROS install lacks) raises ImportError.
_NO_ROS = textwrap.dedent("""
    import importlib.abc, sys

    class NoRos(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            top, _, rest = name.partition(".")
            if top.startswith(("rclpy", "rosidl", "rpyutils", "rcl_interfaces")) or (
                    rest.split(".")[0] in ("msg", "srv", "action") and top != "rosbags"):
                raise ImportError(f"{name} is blocked: no ROS here")
            return None

    sys.meta_path.insert(0, NoRos())
    try:
        import rclpy
    except ImportError:
        pass
    else:
        raise SystemExit("the blocker let rclpy through")
    from legged_density_planner.stack import report
    files = report.write_report(sys.argv[1], sys.argv[2], scenario="paper_two_obstacles")["plots"]
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "nav_msgs", "std_msgs"))
    print(len(files), loaded)
""")


def test_report_and_its_plots_need_no_rclpy(synthetic_bag, tmp_path):
    path, _, _ = synthetic_bag
    repo = Path(__file__).resolve().parent.parent
    result = subprocess.run([sys.executable, "-c", _NO_ROS, str(path), str(tmp_path / "out")],
                            cwd=repo, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.split() == ["3", "[]"]
    for name in plots.FILES:
        produced = tmp_path / "out" / name
        assert produced.stat().st_size > 30_000 and produced.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
