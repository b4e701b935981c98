#!/usr/bin/env python3
"""What the stack's plumbing costs per call, each against the way rclpy does it by default, in one run:

1. one executor wait (timeout 0) over six nodes with four publishers and four subscriptions
   each: rclpy's Node (two QoS-event handlers per endpoint) against ros.node.StackNode (none);
2. /plan (400 poses) and /body_reference (67 points) written and read: rclpy message objects
   and serialize/deserialize against ros.cdr's bytes.

CPU time per call (time.process_time), median of 5 batches. Writes benchmarks/results/overhead.json:

    .venv/bin/python benchmarks/bench_overhead.py
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from legged_density_planner.common.interfaces import BaseReference  # noqa: E402
from legged_density_planner.ros import cdr, codec, layout  # noqa: E402
from legged_density_planner.ros.node import StackNode  # noqa: E402


def per_call_ms(fn, calls: int, batches: int = 5) -> float:
    times = []
    for _ in range(batches):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        times.append((time.process_time() - t0) / calls * 1e3)
    return statistics.median(times)


def executor_wait_ms(node_class) -> float:
    ctx = Context()
    rclpy.init(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    nodes = []
    try:
        for i in range(6):
            node = node_class(f"n{i}", context=ctx)
            for j in range(4):
                node.create_publisher(Float64, f"t{i}_{j}", 1)
                node.create_subscription(Float64, f"t{(i + 1) % 6}_{j}", lambda _msg: None, 1)
            executor.add_node(node)
            nodes.append(node)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.0)
        return per_call_ms(lambda: executor.spin_once(timeout_sec=0.0), 200)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=ctx)


def path_with_messages(stamp, stamps, xy) -> bytes:
    """nav_msgs/Path built field by field from message objects, as a node does by default."""
    msg = PathMsg(header=codec.header(stamp))
    for t, (x, y) in zip(stamps.tolist(), xy.tolist()):
        pose = PoseStamped(header=codec.header(t))
        pose.pose.position.x, pose.pose.position.y = x, y
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return serialize_message(msg)


def path_arrays_from_messages(raw):
    msg = deserialize_message(raw, PathMsg)
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses])


def main() -> int:
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    rng = np.random.default_rng(0)
    stamps, xy = 0.05 * np.arange(400), rng.normal(0, 5, (400, 2))
    n = 67
    ref = BaseReference(times=1.0 + 0.03 * np.arange(n), pos=rng.normal(0, 2, (n, 3)),
                        yaw=np.cumsum(rng.normal(0, 0.3, n)), vel=rng.normal(0, 1, (n, 3)),
                        yaw_rate=rng.normal(0, 1, n))
    raw_path, raw_ref = cdr.encode_path(0.0, stamps, xy), cdr.encode_base_reference(ref)
    cases = {
        "executor wait, 6 nodes x 8 endpoints": (lambda: executor_wait_ms(Node), lambda: executor_wait_ms(StackNode)),
        "/plan 400 poses: write": (lambda: per_call_ms(lambda: path_with_messages(0.0, stamps, xy), 10),
                                   lambda: per_call_ms(lambda: cdr.encode_path(0.0, stamps, xy), 50)),
        "/plan 400 poses: read": (lambda: per_call_ms(lambda: path_arrays_from_messages(raw_path), 10),
                                  lambda: per_call_ms(lambda: cdr.decode_path(raw_path), 50)),
        "/body_reference 67 points: write": (
            lambda: per_call_ms(lambda: serialize_message(codec.base_reference_msg(ref)), 20),
            lambda: per_call_ms(lambda: cdr.encode_base_reference(ref), 100)),
        "/body_reference 67 points: read": (
            lambda: per_call_ms(lambda: layout.base_reference(deserialize_message(raw_ref, MultiDOFJointTrajectory)), 20),
            lambda: per_call_ms(lambda: cdr.decode_base_reference(raw_ref), 100)),
    }
    rows, results = [], {}
    for name, (default, stack) in cases.items():
        a, b = default(), stack()
        results[name] = {"rclpy_default_ms": a, "stack_ms": b, "ratio": a / b}
        rows.append((name, a, b, a / b))
    print_table(["per call (CPU ms)", "rclpy default", "stack", "ratio"], rows,
                title=f"plumbing cost, {info['nproc']} cores")
    path = write_json(RESULTS_DIR / "overhead.json", {"benchmark": "overhead", **info, "cases": results})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
