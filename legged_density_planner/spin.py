"""The ``main()`` of every node executable: init, spin, and a clean shutdown."""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from legged_density_planner.params import ParameterError


def run_node(make_node, executable: str, args=None) -> int:
    """Spin the node that ``make_node()`` builds until Ctrl-C or an external shutdown.

    A bad parameter exits with status 2 and a line naming it. An exception raised by
    rclpy while the context is already shutting down (a SIGINT landing inside
    ``take_message`` raises RuntimeError in rclpy 7.1) is a clean exit, not a crash.
    """
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as exc:
        print(f"{executable}: {exc}", file=sys.stderr)
        status = 2
    except Exception:
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status
