"""Fault injection: the specs (scenario ``faults:`` and ``--fault``), and each mechanism on its own."""

import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter

from legged_density_planner.common import faults
from legged_density_planner.common.scenario import ScenarioError, parse_scenario
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import RELIABLE
from legged_density_planner.stack import cli
from legged_density_planner.stack.bringup import RunOptions, node_parameters, run_faults
from legged_density_planner.stack.injector import FaultInjector
from mujoco_bridge.bridge_node import MujocoBridgeNode
from mujoco_bridge.sim import Go1Sim
from ros_helpers import spin_until

EXAMPLES = [
    {"type": "shove", "t": 4.0, "duration": 0.1, "force": [0, 60, 0]},
    {"type": "kill", "node": "nmpc", "t": 5.0},
    {"type": "restart", "node": "nmpc", "t": 7.0},
    {"type": "freeze", "node": "planner", "t": 3.0, "duration": 0.2},
    {"type": "drop", "topic": "/odom", "fraction": 0.05},
    {"type": "delay", "topic": "/odom", "ms": 50},
    {"type": "noise", "sensor": "imu", "gyro_noise_density": 0.01},
    {"type": "noise", "sensor": "encoders", "position": 0.001, "velocity": 0.05},
]


def test_every_example_parses_with_its_fields():
    parsed = faults.parse_faults(EXAMPLES)
    assert [f.type for f in parsed] == ["shove", "kill", "restart", "freeze", "drop", "delay", "noise", "noise"]
    shove, kill, restart, freeze, drop, delay, imu, enc = parsed
    assert shove.force == (0.0, 60.0, 0.0) and shove.t == 4.0 and shove.duration == 0.1
    assert (kill.node, kill.t, restart.t) == ("nmpc", 5.0, 7.0)
    assert (freeze.node, freeze.duration) == ("planner", 0.2)
    assert (drop.topic, drop.fraction, drop.seed) == ("/odom", 0.05, 0)
    assert delay.ms == 50.0
    assert imu.values == {"imu_gyro_noise_density": 0.01}
    assert faults.noise_parameters(parsed) == {"imu_gyro_noise_density": 0.01, "encoder_position_noise": 0.001,
                                               "encoder_velocity_noise": 0.05}
    assert faults.topic_faults(parsed) == {"/odom": {"fraction": 0.05, "ms": 50.0, "seed": 0}}
    assert shove.describe() == {"type": "shove", "t": 4.0, "duration": 0.1, "force": [0.0, 60.0, 0.0]}
    events = faults.timed_events(parsed)
    assert [(t, a) for t, a, _ in events] == [(3.0, "freeze"), (4.0, "shove_on"), (4.1, "shove_off"),
                                              (5.0, "kill"), (7.0, "restart")]
    assert faults.parse_faults(None) == ()


@pytest.mark.parametrize("raw, words", [
    ({"type": "push", "t": 1}, ["faults[0].type", "'push'", "shove"]),
    ("shove", ["faults[0] must be a mapping", "'shove'"]),
    ({"type": "shove", "t": 1, "force": [0, 1, 0]}, ["faults[0]", "shove", "['duration']"]),
    ({"type": "shove", "t": 1, "duration": 0.1, "force": [0, 1]}, ["faults[0].force", "[0, 1]"]),
    ({"type": "shove", "t": 1, "duration": -0.1, "force": [0, 1, 0]}, ["faults[0].duration", "> 0", "-0.1"]),
    ({"type": "shove", "t": 1, "duration": 0.1, "force": [0, 1e6, 0]}, ["faults[0].force[1]", "1000000"]),
    ({"type": "shove", "t": -1, "duration": 0.1, "force": [0, 1, 0]}, ["faults[0].t", ">= 0", "-1"]),
    ({"type": "shove", "t": "soon", "duration": 0.1, "force": [0, 1, 0]}, ["faults[0].t", "number", "'soon'"]),
    ({"type": "kill", "node": "brain", "t": 1}, ["faults[0].node", "'brain'", "nmpc"]),
    ({"type": "kill", "node": "nmpc", "t": 1, "signal": 9}, ["unknown fields", "['signal']"]),
    ({"type": "drop", "topic": "/cmd_vel", "fraction": 0.1}, ["faults[0].topic", "'/cmd_vel'", "/odom"]),
    ({"type": "drop", "topic": "/odom", "fraction": 1.0}, ["faults[0].fraction", "<= 0.99", "1.0"]),
    ({"type": "delay", "topic": "/odom", "ms": 0}, ["faults[0].ms", "> 0", "0"]),
    ({"type": "noise", "sensor": "lidar", "position": 0.1}, ["faults[0].sensor", "'lidar'", "imu"]),
    ({"type": "noise", "sensor": "imu", "position": 0.1}, ["['position']", "not imu noise fields"]),
    ({"type": "noise", "sensor": "imu"}, ["imu noise fault needs one of"]),
    ({"type": "noise", "sensor": "imu", "t": 3, "gyro_noise_density": 0.1}, ["faults[0].t", "from the start", "3"]),
])
def test_bad_faults_are_refused_naming_the_field_and_value(raw, words):
    with pytest.raises(ValueError) as err:
        faults.parse_faults([raw])
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_a_restart_needs_an_earlier_kill_of_its_node():
    with pytest.raises(ValueError, match=r"faults\[0\]: restart of 'nmpc' at t = 7 s has no kill"):
        faults.parse_faults([{"type": "restart", "node": "nmpc", "t": 7}])
    with pytest.raises(ValueError, match="has no kill"):
        faults.parse_faults([{"type": "kill", "node": "nmpc", "t": 8}, {"type": "restart", "node": "nmpc", "t": 7}])


def test_the_command_line_form():
    f = faults.parse_cli_fault("shove:t=4,duration=0.1,force=0/60/0")
    assert (f.type, f.t, f.duration, f.force) == ("shove", 4.0, 0.1, (0.0, 60.0, 0.0))
    assert faults.parse_cli_fault("kill:node=nmpc,t=5").node == "nmpc"
    assert faults.parse_cli_fault("drop:topic=/odom,fraction=0.05,seed=3").seed == 3
    assert faults.parse_cli_fault("noise:sensor=encoders,position=0.002").values == {"encoder_position_noise": 0.002}
    with pytest.raises(ValueError, match=r"--fault 'kill:node=nmpc,5': '5' must be key=value"):
        faults.parse_cli_fault("kill:node=nmpc,5")
    with pytest.raises(ValueError, match=r"--fault 'kill:t=5'.*needs \['node'\]"):
        faults.parse_cli_fault("kill:t=5")


def test_the_layout_decides_which_faults_it_can_apply():
    kill = faults.parse_faults([{"type": "kill", "node": "nmpc", "t": 1}])
    with pytest.raises(ValueError, match="kill fault \\(node 'nmpc'\\) needs --processes"):
        faults.check_layout(kill, processes=False, separate_wbc=False)
    faults.check_layout(kill, processes=True, separate_wbc=False)
    wbc = faults.parse_faults([{"type": "kill", "node": "wbc", "t": 1}])
    with pytest.raises(ValueError, match=r"node must be one of the layout's processes .*'control_loop'.*'wbc'"):
        faults.check_layout(wbc, processes=True, separate_wbc=False)
    faults.check_layout(wbc, processes=True, separate_wbc=True)
    imu = faults.parse_faults([{"type": "drop", "topic": "/imu", "fraction": 0.1}])
    with pytest.raises(ValueError, match="'/imu' crosses nodes only with --separate-wbc"):
        faults.check_layout(imu, processes=True, separate_wbc=False)
    faults.check_layout(imu, processes=False, separate_wbc=True)
    joints = faults.parse_faults([{"type": "drop", "topic": "/joint_states", "fraction": 0.1}])
    with pytest.raises(ValueError, match="'/joint_states' crosses no nodes in this layout"):
        faults.check_layout(joints, processes=False, separate_wbc=False)
    faults.check_layout(joints, processes=True, separate_wbc=False)
    for node in ("control_loop", "bridge"):
        again = faults.parse_faults([{"type": "kill", "node": node, "t": 1}, {"type": "restart", "node": node, "t": 2}])
        with pytest.raises(ValueError, match=f"restart of {node!r}: the simulator's process"):
            faults.check_layout(again, processes=True, separate_wbc=node == "bridge")


def test_scenario_faults_and_the_runs_faults(tmp_path):
    base = {"name": "w", "start": {"x": 0, "y": 0}, "goal": {"x": 1, "y": 0}}
    world = parse_scenario(dict(base, faults=EXAMPLES[:1] + EXAMPLES[4:]), source="w.yaml")
    assert [f.type for f in world.faults] == ["shove", "drop", "delay", "noise", "noise"]
    with pytest.raises(ScenarioError, match=r"w.yaml: faults\[0\].type must be one of"):
        parse_scenario(dict(base, faults=[{"type": "oops"}]), source="w.yaml")
    extra = [faults.parse_cli_fault("kill:node=nmpc,t=5")]
    options = RunOptions(scenario="w", out=tmp_path, faults=extra)
    with pytest.raises(ValueError, match="needs --processes"):
        run_faults(options, world)
    options.processes = True
    run = run_faults(options, world)
    assert [f.type for f in run] == ["shove", "drop", "delay", "noise", "noise", "kill"]
    p = node_parameters(options, world, "", run)
    assert p["bridge"]["imu_gyro_noise_density"] == 0.01 and p["bridge"]["encoder_velocity_noise"] == 0.05


def test_cli_refuses_a_bad_fault_with_exit_code_2(tmp_path, capsys):
    assert cli.main(["run", "paper_two_obstacles", "--out", str(tmp_path), "--fault", "kill:node=nmpc,t=5"]) == 2
    assert "needs --processes" in capsys.readouterr().err


def test_drops_are_seeded_and_near_their_fraction():
    def run(seed):
        f = faults.TopicFault(fraction=0.05, seed=seed)
        return [bool(f.admit(k * 0.002, k)) for k in range(4000)], f

    kept, f = run(1)
    assert kept == run(1)[0] and kept != run(2)[0]
    assert 150 <= f.dropped <= 250 and f.passed == 4000 - f.dropped


def test_a_delay_holds_each_message_for_its_stamps_time():
    f = faults.TopicFault(ms=50.0)
    released = {}
    for k in range(100):
        for m in f.admit(k * 0.01, k):
            released[m] = k
    assert all(released[m] == m + 5 for m in range(95))
    assert f.admit(None, "unstamped") == ["unstamped"]


def test_the_subscriber_hook_applies_the_installed_faults():
    calls = []
    ros_codec.install_topic_faults({topics.ODOM: {"fraction": 0.0, "ms": 20.0, "seed": 0}})
    try:
        cb = ros_codec.faulty(topics.ODOM, calls.append)
        assert ros_codec.faulty(topics.IMU, calls.append) == calls.append       # no fault: unchanged
        for k in range(5):
            cb(Odometry(header=ros_codec.header(k * 0.01)))
        assert [ros_codec.from_time(m.header.stamp) for m in calls] == pytest.approx([0.0, 0.01, 0.02])
    finally:
        ros_codec.install_topic_faults(None)
    assert ros_codec.faulty(topics.ODOM, calls.append) == calls.append


def test_the_hook_reaches_node_processes_through_the_environment():
    code = ("from legged_density_planner.ros import codec; f = codec.topic_fault('/odom'); "
            "print(f.fraction, f.delay, codec.topic_fault('/imu'))")
    env = {"LEGGED_NAV_TOPIC_FAULTS": '{"/odom": {"fraction": 0.05, "ms": 30, "seed": 1}}', "PYTHONPATH":
           str(Path(__file__).resolve().parents[1])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(__import__("os").environ, **env)).stdout.split()
    assert out == ["0.05", "0.03", "None"]


def test_a_base_wrench_pushes_the_trunk_for_its_duration():
    sim = Go1Sim()
    sim.apply_base_wrench((0.0, 60.0, 0.0))
    for _ in range(50):              # 0.1 s
        sim.step_control()
    assert sim.base_wrench[1] == 60.0
    sim.apply_base_wrench((0.0, 0.0, 0.0))
    vy = sim.state().base_lin_vel[1]
    assert vy > 0.1                    # 6 N s on 13 kg, less what the feet's friction took
    assert not sim.base_wrench.any()
    with pytest.raises(ValueError, match="base wrench must be 6 finite values"):
        sim.apply_base_wrench((0.0, float("nan"), 0.0))


def test_the_bridge_takes_a_wrench_from_its_topic(executor):
    bridge = MujocoBridgeNode(context=executor.context, parameter_overrides=[Parameter("state_source",
                                                                                       value="ground_truth")])
    executor.add_node(bridge)
    pub_node = rclpy.create_node("pusher", context=executor.context)
    executor.add_node(pub_node)
    pub = pub_node.create_publisher(WrenchStamped, topics.BASE_WRENCH, RELIABLE)
    msg = WrenchStamped(header=ros_codec.header(0.0, "world"))
    msg.wrench.force.y = 60.0
    spin_until(executor, lambda: pub.get_subscription_count() > 0)
    pub.publish(msg)
    spin_until(executor, lambda: bridge.counters["wrenches"] == 1)
    assert np.allclose(bridge.sim.base_wrench, [0, 60, 0, 0, 0, 0])
    msg.header.frame_id = "base"
    msg.wrench.force.y = 10.0
    pub.publish(msg)
    spin_until(executor, lambda: "header.frame_id 'base' must be one of" in bridge.last_reject_reason)
    assert bridge.refusals.count(topics.BASE_WRENCH) == 1
    assert bridge.sim.base_wrench[1] == 60.0


def _state(pid) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


def test_the_injector_freezes_kills_and_restarts_processes():
    started = []

    class Runner:
        processes = {}

        def restart_process(self, name):
            started.append(name)
            self.processes[name] = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])

    runner = Runner()
    runner.processes["nmpc"] = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    runner.processes["planner"] = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    spec = faults.parse_faults([{"type": "freeze", "node": "planner", "t": 1.0, "duration": 0.2},
                                {"type": "kill", "node": "nmpc", "t": 2.0},
                                {"type": "restart", "node": "nmpc", "t": 3.0}])
    injector = FaultInjector(None, spec, runner)
    try:
        injector.tick(0.5)
        assert injector.applied == []
        injector.tick(1.0)
        deadline = time.monotonic() + 5
        while _state(runner.processes["planner"].pid) != "T" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _state(runner.processes["planner"].pid) == "T"
        time.sleep(0.25)
        injector.tick(1.5)
        assert _state(runner.processes["planner"].pid) in ("S", "R")
        injector.tick(2.0)
        assert runner.processes["nmpc"].poll() is not None and injector.killed == {"nmpc"}
        injector.tick(3.0)
        assert started == ["nmpc"] and runner.processes["nmpc"].poll() is None and not injector.killed
        assert [(e["action"], e["at_sim_time_s"]) for e in injector.applied] == [
            ("freeze", 1.0), ("thaw", 1.5), ("kill", 2.0), ("restart", 3.0)]
    finally:
        for p in runner.processes.values():
            p.kill()
            p.wait()


def test_an_unfinished_freeze_is_thawed_when_the_run_ends():
    runner = SimpleNamespace(processes={"planner": subprocess.Popen([sys.executable, "-c",
                                                                      "import time; time.sleep(60)"])})
    injector = FaultInjector(None, faults.parse_faults([{"type": "freeze", "node": "planner", "t": 0.0,
                                                         "duration": 30.0}]), runner)
    try:
        injector.tick(0.0)
        injector.finish(0.1)
        assert [e["action"] for e in injector.applied] == ["freeze", "thaw"] and not injector.frozen
    finally:
        runner.processes["planner"].kill()
        runner.processes["planner"].wait()


def test_damping_lays_a_robot_whose_commands_stopped_down_without_a_fall():
    """What a killed WBC leaves: the driver's damping mode after command_timeout lowers the trunk
    to the floor, upright; that is lying, not a fall (a tip past fall_tilt still is)."""
    from mujoco_bridge.loop import ControlLoop
    from mujoco_bridge.stand import StandController

    sim = Go1Sim()
    loop = ControlLoop(sim, StandController())
    while sim.time < 0.5:
        loop.tick(True)
    heights = []
    while sim.time < 2.0:               # no more commands
        sim.step_control()
        heights.append(sim.data.qpos[2])
    assert sim.damping_mode and sim.lowered and not sim.fallen
    assert sim.counters["damped_down"] == 1 and sim.counters["falls"] == 0
    assert min(heights) < 0.12
    sim.apply_base_wrench((0.0, 0.0, 0.0), (30.0, 0.0, 0.0))     # rolled over while lying
    for _ in range(250):
        sim.step_control()
    assert sim.fallen and np.isfinite(sim.data.qpos).all()
    fresh = Go1Sim()                  # no command ever: the start, not a robot laid down
    for _ in range(750):
        fresh.step_control()
    assert fresh.fallen and not fresh.lowered


def test_the_control_loop_gives_a_silent_mpc_up_and_takes_it_back(executor):
    """The composed loop with its NMPC over topics (as with --processes), in lockstep: an NMPC
    that stops answering (its node no longer spun) is given up after mpc_lost_after
    lockstep timeouts, the loop goes on with the WBC's safe stand, and the NMPC's next answer
    ends it."""
    from centroidal_nmpc.nmpc_node import CentroidalNmpcNode
    from legged_density_planner.ros.spin import lockstep_slice
    from legged_density_planner.stack.control_loop import compose

    loop = compose({"bridge": {"lockstep_timeout": 0.05, "mpc_lost_after": 2, "state_source": "ground_truth"}},
                   "topic", context=executor.context)
    nmpc = CentroidalNmpcNode(context=executor.context)
    for node in loop.nodes + [nmpc]:
        executor.add_node(node)
    sim = loop.bridge.sim

    def run(done, wall=120.0):
        deadline = time.monotonic() + wall
        while not done():
            assert time.monotonic() < deadline, f"sim time {sim.time:.3f} s"
            lockstep_slice(executor, loop.step)

    run(lambda: sim.time >= 0.3)
    assert loop.bridge.counters["mpc_lost"] == 0
    executor.remove_node(nmpc)                       # silent from here
    t_silent = sim.time
    run(lambda: sim.time >= t_silent + 0.3)          # the loop went on without it
    assert loop.bridge.counters["mpc_lost"] == 1 and loop.bridge.loop.mpc_lost
    assert loop.wbc.controller.safe_stand
    executor.add_node(nmpc)
    run(lambda: not loop.bridge.loop.mpc_lost)
    run(lambda: not loop.wbc.controller.safe_stand)
    assert not sim.fallen and sim.time < t_silent + 1.5
    executor.remove_node(nmpc)
    nmpc.destroy_node()
