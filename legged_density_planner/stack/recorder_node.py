"""bag_recorder_node: the stack's rosbag2 recorder as a node of its own (``ros2 bag record``
is not available with the PyPI ROS 2; this records every topic of the stack).

    ros2 run legged_density_planner bag_recorder_node OUT_DIR [--storage mcap|sqlite3] [--best-effort]
        [--custom-data KEY=VALUE ...] [--wait-for TOPIC=NODE ...] [--lidar-mount X,Y,Z,ROLL,PITCH,YAW]

OUT_DIR must not exist yet. The bag is finished (index, metadata.yaml) on Ctrl-C or
SIGTERM. See :class:`legged_density_planner.stack.recorder.BagRecorder` for the topics, QoS and
time stamps. The bringup runs it in its own process with ``--processes``.
"""

from __future__ import annotations

import argparse
import sys

from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.stack import bag, recorder
from legged_density_planner.ros.spin import run_node


def parse_args(argv):
    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser(prog="bag_recorder_node", description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", help="the bag folder to create")
    parser.add_argument("--storage", choices=bag.STORAGES, default=bag.DEFAULT_STORAGE)
    parser.add_argument("--best-effort", action="store_true",
                        help="take the volatile topics best effort: never slow a publisher down (realtime)")
    parser.add_argument("--wait-for", action="append", default=[], metavar="TOPIC=NODE",
                        help="subscribe to the other topics once TOPIC has a matched publisher of node NODE "
                             "(repeatable; BagRecorder's wait_for_publishers)")
    parser.add_argument("--custom-data", action="append", default=[], metavar="KEY=VALUE",
                        help="an entry of the bag's metadata custom_data (repeatable)")
    parser.add_argument("--lidar-mount", default=None, metavar="X,Y,Z,ROLL,PITCH,YAW",
                        help="the run has a lidar mounted on the base at this pose (m, rad): base -> lidar "
                             "goes on /tf_static (the bridge's lidar_mount_xyz, lidar_mount_rpy)")
    options = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        options.custom_data = dict(item.split("=", 1) for item in options.custom_data)
    except ValueError:
        parser.error(f"--custom-data needs KEY=VALUE, got {options.custom_data!r}")
    try:
        options.wait_for = dict(item.split("=", 1) for item in options.wait_for)
    except ValueError:
        parser.error(f"--wait-for needs TOPIC=NODE, got {options.wait_for!r}")
    if options.lidar_mount is not None:
        try:
            values = [float(v) for v in options.lidar_mount.split(",")]
            if len(values) != 6:
                raise ValueError(f"6 values, got {len(values)}")
            options.lidar_mount = LidarSpec(mount_xyz=values[:3], mount_rpy=values[3:])
        except ValueError as exc:
            parser.error(f"--lidar-mount needs X,Y,Z,ROLL,PITCH,YAW ({exc}), got {options.lidar_mount!r}")
    return options


def main(args=None) -> int:
    argv = sys.argv if args is None else args
    options = parse_args(argv)
    return run_node(lambda: recorder.BagRecorder(options.out_dir, storage=options.storage,
                                                 best_effort=options.best_effort, custom_data=options.custom_data,
                                                 wait_for_publishers=options.wait_for, lidar=options.lidar_mount),
                    "bag_recorder_node", argv)


if __name__ == "__main__":
    sys.exit(main())
