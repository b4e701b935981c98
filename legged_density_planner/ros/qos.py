"""QoS profiles of the stack's topics (one place)."""

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

# State, commands and plans: reliable, so that lockstep never loses a tick.
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Gains, markers, maps: the last value is kept for late joiners.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Where only the newest message matters: the robot state for the controllers (NMPC,
# WBC), /plan for the body planner, /body_reference for the NMPC, /mpc/solution for the
# WBC. A node that fell behind in realtime mode takes the current one, not a backlog (an
# old plan judged against the robot's newest pose looks like a plan that starts a metre
# away); in lockstep at most one message of each is in flight, so nothing is lost.
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
