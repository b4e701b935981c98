"""Topic names of the stack and the layout of the standard messages between stages.

One place for the interface contract (the README table is written from this).
Only standard messages are used (no custom interfaces can be built here).
"""

from __future__ import annotations

CLOCK = "/clock"                    # rosgraph_msgs/Clock, published by the bridge
JOINT_STATES = "/joint_states"      # sensor_msgs/JointState: name, q, dq, applied effort
ODOM = "/odom"                      # nav_msgs/Odometry: ground-truth base pose/twist, frame odom -> base
FOOT_CONTACTS = "/foot_contacts"    # std_msgs/Float64MultiArray, layout below
OBSTACLE_MARKERS = "/obstacles/markers"  # visualization_msgs/MarkerArray (cylinders)
OBSTACLES = "/obstacles"            # std_msgs/Float64MultiArray rows (cx, cy, r, s): run-time obstacles
BRIDGE_STATUS = "/bridge/status"    # diagnostic_msgs/DiagnosticArray
JOINT_COMMAND = "/joint_command"    # sensor_msgs/JointState: position=q*, velocity=qd*, effort=tau_ff
JOINT_GAINS = "/joint_gains"        # sensor_msgs/JointState: position=Kp, velocity=Kd (transient local)
GOAL_POSE = "/goal_pose"            # geometry_msgs/PoseStamped (as RViz publishes it)
CMD_VEL = "/cmd_vel"                # geometry_msgs/Twist (teleoperation)

# /foot_contacts: a 4 x 4 Float64MultiArray, row-major, one row per foot in
# FOOT_ORDER, columns CONTACT_FIELDS. contact is 1.0 or 0.0; the force is the
# total force the floor exerts on the foot, in the world (odom) frame, newtons.
FOOT_ORDER = ("FL", "FR", "RL", "RR")
CONTACT_FIELDS = ("contact", "fx", "fy", "fz")
