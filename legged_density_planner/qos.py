"""QoS profiles of the stack's topics (one place)."""

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

# State, commands and plans: reliable, so that lockstep never loses a tick.
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Gains, markers, maps: the last value is kept for late joiners.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The robot state for the controllers (NMPC, WBC): only the newest tick matters. A
# controller that fell behind in realtime mode takes the current state, not a backlog;
# in lockstep at most one tick is in flight, so nothing is lost.
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
