"""The start-up handshake of the separated stages (in process, lockstep): a node that comes up
after the first NMPC update still gets it, and a WBC whose MPC never comes answers after its
wall-time wait although the bridge re-announces the state it waits on.

Before: the NMPC answered tick 0 once; a WBC (or a control loop in another process) that
matched /mpc/solution after that waited for it for ever while the bridge re-announced tick 0
every 0.05 s, and each re-announcement restarted the WBC's own mpc_wait_timeout: the run sat
at t = 0 (one multi-process start in four here, benchmarks/start_repeat.py)."""

import time

from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from centroidal_nmpc.nmpc_node import CentroidalNmpcNode
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import RELIABLE
from ros_helpers import Recorder, spin_until
from test_bridge_node import make_bridge
from wbc_qp.wbc_node import WbcNode


def test_an_nmpc_update_missed_by_a_late_node_is_sent_again_with_the_re_announced_tick(executor):
    bridge = make_bridge(executor)
    nmpc = CentroidalNmpcNode(context=executor.context)
    executor.add_node(nmpc)
    spin_until(executor, lambda: nmpc.counters["updates"] >= 1, timeout=60)
    late = Recorder(executor.context, [(topics.MPC_SOLUTION, JointTrajectory, RELIABLE)],
                    keep_all=(topics.MPC_SOLUTION,))
    executor.add_node(late)
    spin_until(executor, lambda: late.all[topics.MPC_SOLUTION], timeout=10)
    assert bridge.sim.time == 0.0 and not bridge.got_first_command       # still waiting to start
    assert ros_codec.from_time(late.all[topics.MPC_SOLUTION][0].header.stamp) == 0.0
    assert nmpc.counters["updates"] == 1 and nmpc.counters_resent >= 1     # sent again, not solved again
    for node in (late, nmpc, bridge):
        executor.remove_node(node)
        node.destroy_node()


def test_a_wbc_whose_mpc_never_comes_answers_after_its_wait_although_the_state_comes_again(executor):
    bridge = make_bridge(executor)
    wbc = WbcNode(context=executor.context, parameter_overrides=[Parameter("mpc_wait_timeout", value=0.3)])
    executor.add_node(wbc)
    commands = Recorder(executor.context, [(topics.JOINT_COMMAND, JointState, RELIABLE)],
                        keep_all=(topics.JOINT_COMMAND,))
    executor.add_node(commands)
    t0 = time.monotonic()
    spin_until(executor, lambda: commands.all[topics.JOINT_COMMAND], timeout=10)
    waited = time.monotonic() - t0
    assert waited >= 0.3 and wbc.counters["mpc_wait_timeouts"] >= 1        # after its wait, not before
    assert ros_codec.from_time(commands.all[topics.JOINT_COMMAND][0].header.stamp) == 0.0
    spin_until(executor, lambda: bridge.got_first_command, timeout=10)       # and the clock can start
    for node in (commands, wbc, bridge):
        executor.remove_node(node)
        node.destroy_node()


def test_a_realtime_control_loop_whose_remote_nmpc_comes_up_late_starts(executor):
    """--processes --mode realtime: the loop waits at t = 0 for the NMPC process's first output.
    An NMPC that comes up after the loop published tick 0 gets it again (every 0.05 s wall) and
    answers; the clock starts. (Before: tick 0 went out once, and the run sat at t = 0.)"""
    from legged_density_planner.stack.control_loop import compose

    loop = compose({"bridge": {"mode": "realtime", "state_source": "ground_truth"}}, "topic",
                   context=executor.context)
    for node in loop.nodes:
        executor.add_node(node)
    loop.start()
    try:
        t0 = time.monotonic()
        spin_until(executor, lambda: time.monotonic() - t0 > 0.5)
        assert loop.bridge.sim.time == 0.0 and not loop.bridge.got_first_command    # no NMPC: waiting
        nmpc = CentroidalNmpcNode(context=executor.context)
        executor.add_node(nmpc)
        spin_until(executor, lambda: loop.bridge.sim.time >= 0.1, timeout=30)
        assert nmpc.counters["updates"] >= 1
    finally:
        loop.close()
    executor.remove_node(nmpc)
    nmpc.destroy_node()
    for node in loop.nodes:
        executor.remove_node(node)
        node.destroy_node()
