"""QoS profiles of the stack's topics (one place)."""

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

# State, commands and plans: reliable, so that lockstep never loses a tick.
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Gains, markers, maps: the last value is kept for late joiners.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
