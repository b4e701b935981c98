#!/usr/bin/env python3
"""How well the stack's bag tools keep up, on the committed reference run (test/data/reference_run:
5 s of sim, 18 topics, 10.7k messages, 3.1 MB MCAP, zstd):

1. ``legged-nav replay`` pacing at rate 1 (every topic): how late each message goes out
   against its due wall time (median, p95, max ms), with an in-process subscriber on /odom;
2. its throughput flat out (rate 1000): messages per wall second;
3. ``legged-nav report``: wall seconds for the metrics and the three plots;
4. ``stack.regression.feed_node``: wall seconds per bag second for the body planner and the WBC.

Writes benchmarks/results/replay.json. Run from the repository root:

    .venv/bin/python benchmarks/bench_replay.py
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from body_planner.body_planner_node import BodyPlannerNode  # noqa: E402
from legged_density_planner.ros import topics  # noqa: E402
from legged_density_planner.stack import bag, playback, regression, report  # noqa: E402
from legged_density_planner.stack.player import BagPlayer  # noqa: E402
from wbc_qp.wbc_node import WbcNode  # noqa: E402

REFERENCE = Path(__file__).resolve().parent.parent / "test" / "data" / "reference_run"


def play(rate: float) -> dict:
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    sink = Node("sink", context=context)
    got = []
    sink.create_subscription(Odometry, topics.ODOM, lambda raw: got.append(raw),
                             QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
    player = BagPlayer(REFERENCE, playback.PlaybackOptions(rate=rate, progress_period=0.0), context=context,
                       log=lambda s: None)
    executor.add_node(sink)
    executor.add_node(player)
    while not player.publishers_by_topic[topics.resolve(topics.ODOM)].get_subscription_count():
        executor.spin_once(timeout_sec=0.02)
    t0 = time.perf_counter()
    player.play(executor)
    wall = time.perf_counter() - t0
    sent = sum(player.published.values())
    late = player.lateness.summary()
    for node in (player, sink):
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()
    rclpy.shutdown(context=context)
    return {"rate": rate, "wall_s": round(wall, 3), "messages": sent, "messages_per_s": round(sent / wall),
            "lateness_ms": {k: round(v, 3) for k, v in late.items()}}


def feed(name: str, make, inputs, outputs, before_clock=()) -> dict:
    t0 = time.perf_counter()
    regression.feed_node(REFERENCE, make, inputs=inputs, outputs=outputs, before_clock=before_clock)
    wall = time.perf_counter() - t0
    span = bag.bag_info(REFERENCE)
    seconds = (span.end_ns - span.start_ns) * 1e-9
    return {"node": name, "wall_s": round(wall, 2), "wall_s_per_bag_s": round(wall / seconds, 3)}


def main() -> int:
    info = machine_info()
    paced = play(1.0)
    flat = play(1000.0)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        report.write_report(REFERENCE, tmp)
        report_s = time.perf_counter() - t0
    state = [topics.ODOM, topics.JOINT_STATES, topics.FOOT_CONTACTS]
    feeds = [feed("body_planner", lambda ctx: BodyPlannerNode(context=ctx), [topics.PLAN], [topics.BODY_REFERENCE],
                  before_clock=[topics.ODOM]),
             feed("wbc", lambda ctx: WbcNode(context=ctx, parameter_overrides=[Parameter("wait_for_mpc", value=True)]),
                  [topics.MPC_SOLUTION] + state, [topics.JOINT_COMMAND])]
    print_table(["replay", "rate", "wall s", "messages", "msg/s", "late median ms", "late p95 ms", "late max ms"],
                [["paced", paced["rate"], paced["wall_s"], paced["messages"], paced["messages_per_s"],
                  *paced["lateness_ms"].values()],
                 ["flat out", flat["rate"], flat["wall_s"], flat["messages"], flat["messages_per_s"], "-", "-", "-"]],
                title="legged-nav replay of test/data/reference_run (5 s)")
    print_table(["tool", "wall s", "wall s per bag s"],
                [["report (metrics + 3 plots)", round(report_s, 2), round(report_s / 5.0, 3)]]
                + [[f"feed_node: {f['node']}", f["wall_s"], f["wall_s_per_bag_s"]] for f in feeds])
    write_json(RESULTS_DIR / "replay.json", {"machine": info, "paced": paced, "flat_out": flat,
                                             "report_s": round(report_s, 3), "feed_node": feeds})
    return 0


if __name__ == "__main__":
    sys.exit(main())
