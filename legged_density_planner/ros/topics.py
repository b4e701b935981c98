"""Topic names of the stack and the layout of the standard messages between stages.

One place for the interface contract (the README table is written from this).
Only standard messages are used (no custom interfaces can be built here).

Names are relative, as ROS 2 names a robot's topics: a node resolves them in its
namespace (``/joint_states`` in the root namespace, ``/robot1/joint_states`` under
``__ns:=/robot1``). A bag stores fully qualified names; :func:`resolve` gives one.
"""

from __future__ import annotations

# Frames (REP 105): the state estimate's odom -> base; the links below base as the URDF names them.
ODOM_FRAME = "odom"
BASE_FRAME = "base"

CLOCK = "clock"                     # rosgraph_msgs/Clock, published by the bridge (nodes under a namespace
                                    # need -r /clock:=/NS/clock: rclpy's TimeSource takes the absolute /clock)
JOINT_STATES = "joint_states"      # sensor_msgs/JointState: name, q, dq, applied effort
ODOM = "odom"                      # nav_msgs/Odometry: the estimated base pose/twist (with covariance), odom -> base
GROUND_TRUTH_ODOM = "ground_truth/odom"  # nav_msgs/Odometry: the simulator's true base (evaluation, plots)
IMU = "imu"                        # sensor_msgs/Imu: the trunk IMU (orientation, angular velocity, specific force)
FOOT_CONTACTS = "foot_contacts"    # sensor_msgs/JointState as a stamped named vector (ros_codec)
OBSTACLE_MARKERS = "obstacles/markers"  # visualization_msgs/MarkerArray (cylinders)
OBSTACLES = "obstacles"            # std_msgs/Float64MultiArray rows (cx, cy, r, s): run-time obstacles
BRIDGE_STATUS = "bridge/status"    # diagnostic_msgs/DiagnosticArray
BASE_WRENCH = "bridge/base_wrench"  # geometry_msgs/WrenchStamped: world-frame push on the trunk, held until the next
JOINT_COMMAND = "joint_command"    # sensor_msgs/JointState: position=q*, velocity=qd*, effort=tau_ff
JOINT_GAINS = "joint_gains"        # sensor_msgs/JointState: position=Kp, velocity=Kd (transient local)
SCAN = "scan"                      # sensor_msgs/LaserScan: the trunk lidar (frame lidar, common.lidar), --perception lidar
GOAL_POSE = "goal_pose"            # geometry_msgs/PoseStamped (as RViz publishes it)
CMD_VEL = "cmd_vel"                # geometry_msgs/Twist (teleoperation)

# /foot_contacts channels: "<foot>_<field>" for foot in FOOT_ORDER, field in CONTACT_FIELDS.
# contact is 1.0 or 0.0; the force is the total force the floor exerts on the foot,
# in the world (odom) frame, newtons.
FOOT_ORDER = ("FL", "FR", "RL", "RR")
CONTACT_FIELDS = ("contact", "fx", "fy", "fz")

# Density planner (legged_density_planner.planning.planner_node)
PLAN = "plan"                      # nav_msgs/Path: the whole path from the current pose to the goal
PLAN_HORIZON = "plan/horizon"      # nav_msgs/Path: the feedback plan over the horizon (pose stamps = now + flow time)
DENSITY_GRID = "density_grid"      # nav_msgs/OccupancyGrid: rho as a 0-100 heat map (transient local)
PLANNER_MARKERS = "planner/markers"  # visualization_msgs/MarkerArray: physical, inflated, sensing discs
PLANNER_RINGS = "planner/rings"    # std_msgs/Float64MultiArray rows (cx, cy, r, s): the discs the density uses
                                   # (inflated, rings repaired; transient local): the body planner's room to turn
PLANNER_STATUS = "planner/status"  # diagnostic_msgs/DiagnosticArray

# Obstacle mapper (obstacle_mapper: /scan + /odom -> /obstacles), --perception lidar
MAPPED_OBSTACLE_MARKERS = "obstacles/mapped_markers"  # visualization_msgs/MarkerArray: the mapped discs, inflated
SEEN_MAP = "map/seen"              # nav_msgs/OccupancyGrid: -1 not yet seen, 0 seen free, 100 a return (transient local)
MAPPER_STATUS = "obstacle_mapper/status"  # diagnostic_msgs/DiagnosticArray

# ---- locomotion (centroidal_nmpc -> wbc_qp) ---------------------------------------
MPC_SOLUTION = "mpc/solution"      # trajectory_msgs/JointTrajectory, layout in ros_codec.MPC_CHANNELS
MPC_PREDICTED_PATH = "mpc/predicted_path"  # nav_msgs/Path of the predicted CoM (RViz)
MPC_STATUS = "mpc/status"          # diagnostic_msgs/DiagnosticArray
WBC_STATUS = "wbc/status"          # diagnostic_msgs/DiagnosticArray
GAIT_COMMAND = "gait_command"      # std_msgs/String: stand | trot | pace | walk

# ---- state estimation (state_estimator) -------------------------------------------------
ESTIMATOR_STATUS = "estimator/status"  # diagnostic_msgs/DiagnosticArray

# ---- body planner (body_planner -> centroidal_nmpc) -----------------------------------
BODY_REFERENCE = "body_reference"  # trajectory_msgs/MultiDOFJointTrajectory, layout in ros_codec
BODY_PLANNER_STATUS = "body_planner/status"  # diagnostic_msgs/DiagnosticArray


ROOT = "/"


def resolve(name: str, namespace: str = ROOT) -> str:
    """The fully qualified name of topic ``name`` in ``namespace`` (an absolute name stays)."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def normalize_namespace(namespace: str) -> str:
    """``"robot1"`` -> ``"/robot1"``; ``""`` -> ``"/"`` (the root namespace: none). Only the
    leading slash: rclpy's ``validate_namespace`` checks the rest (stack.bringup)."""
    if not isinstance(namespace, str):
        raise ValueError(f"namespace must be a string, got {namespace!r}")
    if namespace in ("", ROOT):
        return ROOT
    return namespace if namespace.startswith("/") else "/" + namespace
